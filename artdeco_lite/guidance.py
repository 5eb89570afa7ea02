"""The guidance interface that SDS depends on, and a closed-form Gaussian guidance for tests and teaching.

The SDS code (``artdeco_lite.losses``) only ever talks to a :class:`Guidance`:

* ``schedule`` -- the VP noise schedule (:class:`artdeco_lite.diffusion.NoiseSchedule`);
* ``encode_images(rgb)`` -- rendered RGB in [0, 1], (N, 3, H, W) -> the model's space (N, C, h, w)
  (pixel models: resize to ``image_size`` and map to [-1, 1]; latent models such as Stable Diffusion /
  MVDream would run their VAE encoder here);
* ``encode_prompt(prompts)`` -- a list of B strings -> a conditioning tensor (B, ...); ``""`` is the null prompt;
* ``predict_noise(x_t, t, cond, c2w)`` -- epsilon prediction for N = B * num_views images, group-major,
  with per-image conditioning (N, ...) and camera-to-world matrices (N, 4, 4) (or None for a
  camera-agnostic model);
* ``predict_noise_cfg(...)`` -- classifier-free guidance, ``eps_u + s * (eps_c - eps_u)``.

A real MVDream implements the same five members (its camera input is ``c2w`` with unit-normalised
translation flattened to 16 numbers, see :func:`artdeco_lite.cameras.mvdream_camera_condition`) and then
works with the unchanged SDS code and trainer.

**Render kinds and the view condition** (DEPARTURE; the paper distils albedo renders only): a prior
says which renders it has learned, ``render_kinds`` (default ``("albedo",)``; the toy prior v2 also ``"normal"``,
camera-space normal maps), and whether it reads each view's (fovy, look-at) (``view_condition``, for zoom-in
groups). :meth:`Guidance.conditioned` returns the prior seen through one kind and view condition, as a
:class:`Guidance` the unchanged SDS code takes; for albedo without a view condition it is the prior itself.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from .diffusion import NoiseSchedule

__all__ = ["Guidance", "GaussianGuidance", "ConditionedGuidance"]


class Guidance(nn.Module):
    """Base class of every guidance model (toy prior, Gaussian, a real MVDream adapter).

    Attributes
    ----------
    num_views : int
        Views denoised jointly per group (MVDream: 4; a single-view model: 1).
    image_size : int
        Side of the square images the model works on (after ``encode_images``).
    schedule : NoiseSchedule
        The training noise schedule.
    render_kinds : tuple of str
        The renders the prior has learned (``predict_noise(..., kind=...)`` where there are several). A real
        MVDream: ``("albedo",)`` (it saw RGB images only).
    view_condition : bool
        Whether ``predict_noise`` takes ``view`` (N, 4) = (fovy, look-at) (:func:`artdeco_lite.cameras.view_condition`).
    """

    num_views: int = 4
    image_size: int = 32
    render_kinds: tuple[str, ...] = ("albedo",)
    view_condition: bool = False

    def __init__(self, schedule: NoiseSchedule | None = None) -> None:
        super().__init__()
        self.schedule = schedule if schedule is not None else NoiseSchedule()

    # -- images ---------------------------------------------------------------------------
    def encode_images(self, rgb: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) RGB in [0, 1] -> (N, 3, image_size, image_size) in [-1, 1] (pixel-space default)."""
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"expected rgb of shape (N, 3, H, W); got {tuple(rgb.shape)}")
        if rgb.shape[-1] != self.image_size or rgb.shape[-2] != self.image_size:
            # Area averaging = the anti-aliased downsampling a renderer at higher resolution implies.
            rgb = F.interpolate(rgb, size=(self.image_size, self.image_size), mode="area")
        return rgb * 2.0 - 1.0

    def decode_images(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`encode_images` (up to resizing): model space -> RGB in [0, 1]."""
        return ((x + 1.0) * 0.5).clamp(0.0, 1.0)

    # -- conditioning ---------------------------------------------------------------------
    def encode_prompt(self, prompts: Sequence[str]) -> torch.Tensor:  # pragma: no cover - interface
        """B prompts -> conditioning (B, ...). The empty string is the null (unconditional) prompt."""
        raise NotImplementedError

    def null_cond(self, device: torch.device | str | None = None) -> torch.Tensor:
        """``encode_prompt([""])`` (1, ...) on ``device``, encoded once per device and cached on this object.

        CFG needs the null prompt at every SDS step; with a real MVDream each encode is an OpenCLIP forward, so
        caching it leaves one text-encoder forward per run (the prompt's) instead of one per step. Assumes, as
        every prior here has, that ``encode_prompt`` is a pure function of the prompt (a frozen text encoder);
        a subclass whose encoder trains must ``self.__dict__.pop("_null_cache", None)`` after each update.
        """
        cache = self.__dict__.setdefault("_null_cache", {})  # plain attribute: not a buffer, not in state_dict
        key = str(torch.device(device)) if device is not None else "default"
        if key not in cache:
            null = self.encode_prompt([""]).detach()
            cache[key] = null.to(device) if device is not None else null
        return cache[key]

    def predict_noise(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                      c2w: torch.Tensor | None = None) -> torch.Tensor:  # pragma: no cover - interface
        """Epsilon prediction. x_t (N, C, h, w); t (N,) long; cond (N, ...); c2w (N, 4, 4) or None."""
        raise NotImplementedError

    def conditioned(self, kind: str = "albedo", view: torch.Tensor | None = None) -> "Guidance":
        """This prior for renders of ``kind`` from views with the view condition ``view`` (N, 4) (ignored by a prior
        without ``view_condition``): itself where there is nothing to add, else a :class:`ConditionedGuidance`.
        A kind the prior has not learned is a ValueError."""
        if kind not in self.render_kinds:
            raise ValueError(f"this prior ({type(self).__name__}) has learned the render kinds {self.render_kinds}, "
                             f"not {kind!r}")
        if len(self.render_kinds) == 1 and not (self.view_condition and view is not None):
            return self
        return ConditionedGuidance(self, kind, view if self.view_condition else None)

    def predict_noise_cfg(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                          c2w: torch.Tensor | None = None, guidance_scale: float = 50.0
                          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Classifier-free guidance (Ho & Salimans): ``eps = eps_u + s (eps_c - eps_u)``.

        Text and null branches run as one batch of 2N; the null prompt is encoded once (:meth:`null_cond`).
        Returns ``(eps_cfg, eps_text, eps_uncond)``, each (N, C, h, w).
        """
        n = x_t.shape[0]
        null = self.null_cond(cond.device)
        null = null.expand(n, *null.shape[1:]) if null.shape[0] == 1 else null
        both = self.predict_noise(torch.cat([x_t, x_t]), torch.cat([t, t]), torch.cat([cond, null]),
                                  None if c2w is None else torch.cat([c2w, c2w]))
        eps_text, eps_uncond = both[:n], both[n:]
        return eps_uncond + guidance_scale * (eps_text - eps_uncond), eps_text, eps_uncond


class GaussianGuidance(Guidance):
    """An exact "diffusion model" for a Gaussian image prior, for tests and teaching.

    For a prompt ``y`` the data distribution is ``x_0 ~ N(mu_y, s^2 I)``; then
    ``x_t ~ N(alpha_t mu_y, (alpha_t^2 s^2 + sigma_t^2) I)`` and the MMSE noise estimate is exact::

        eps_hat(x_t, t, y) = sigma_t (x_t - alpha_t mu_y) / (alpha_t^2 s^2 + sigma_t^2)

    so the expected SDS gradient has the closed form
    ``E[w (eps_hat - eps)] = w sigma_t alpha_t (x - mu_y) / (alpha_t^2 s^2 + sigma_t^2)``: SDS pulls x
    toward the prior's mode ``mu_y`` (mode seeking).

    Parameters
    ----------
    means : dict[str, Tensor]
        Prompt -> mean image in model space, each (C, h, w). ``""`` (the null prompt) defaults to zeros.
    std : float
        The prior's per-pixel standard deviation ``s``.
    num_views : int
        Views per group (only used to describe the model; the prior treats views independently).
    """

    def __init__(self, means: dict[str, torch.Tensor], std: float = 0.1, num_views: int = 4,
                 schedule: NoiseSchedule | None = None) -> None:
        super().__init__(schedule)
        if not means:
            raise ValueError("GaussianGuidance needs at least one prompt -> mean image")
        shapes = {tuple(m.shape) for m in means.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 3:
            raise ValueError(f"all mean images must share one (C, h, w) shape; got {shapes}")
        shape = next(iter(shapes))
        if shape[1] != shape[2]:
            raise ValueError(f"mean images must be square; got {shape}")
        table = dict(means)
        table.setdefault("", torch.zeros(shape))
        self.prompts = list(table)
        self.register_buffer("mu", torch.stack([table[p].float() for p in self.prompts]))  # (P, C, h, w)
        self.std = float(std)
        self.num_views = int(num_views)
        self.image_size = shape[-1]

    def encode_prompt(self, prompts: Sequence[str]) -> torch.Tensor:
        """Prompts -> integer ids (B,) into the table of means."""
        unknown = [p for p in prompts if p not in self.prompts]
        if unknown:
            raise ValueError(f"unknown prompt(s) {unknown}; this GaussianGuidance knows {self.prompts}")
        return torch.tensor([self.prompts.index(p) for p in prompts], dtype=torch.long)

    def mean_for(self, cond: torch.Tensor) -> torch.Tensor:
        """Prompt ids (N,) -> mean images (N, C, h, w)."""
        return self.mu[cond.long()]

    def predict_noise(self, x_t, t, cond, c2w=None):
        a, s = self.schedule.alpha_sigma(t.to(x_t.device), like=x_t)
        mu = self.mean_for(cond).to(x_t)
        return s * (x_t - a * mu) / (a**2 * self.std**2 + s**2)

    def expected_sds_grad(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                          weight: torch.Tensor | float = 1.0) -> torch.Tensor:
        """Closed-form ``E_eps[w (eps_hat - eps)]`` for clean images x (N, C, h, w) (no CFG)."""
        a, s = self.schedule.alpha_sigma(t.to(x.device), like=x)
        return weight * s * a * (x - self.mean_for(cond).to(x)) / (a**2 * self.std**2 + s**2)


class ConditionedGuidance(Guidance):
    """A prior with one render kind and a per-view condition fixed (:meth:`Guidance.conditioned`): the five members of
    the interface, forwarded to ``base`` with ``kind=`` (where it has several kinds) and ``view=`` (where it reads a
    view condition; ``view`` (N, 4) is tiled to the 2N images of a CFG batch). Holds no parameters of its own."""

    def __init__(self, base: Guidance, kind: str, view: torch.Tensor | None) -> None:
        super().__init__(base.schedule)
        object.__setattr__(self, "base", base)  # a plain reference, not a submodule: .to()/.eval() stay the base's
        self.kind, self.view = kind, view
        self.num_views, self.image_size = base.num_views, base.image_size
        self.render_kinds, self.view_condition = base.render_kinds, base.view_condition

    def encode_images(self, rgb):
        return self.base.encode_images(rgb)

    def decode_images(self, x):
        return self.base.decode_images(x)

    def encode_prompt(self, prompts):
        return self.base.encode_prompt(prompts)

    def null_cond(self, device=None):
        return self.base.null_cond(device)

    def predict_noise(self, x_t, t, cond, c2w=None):
        extra = {"kind": self.kind} if len(self.render_kinds) > 1 else {}
        if self.view is not None:
            reps = x_t.shape[0] // self.view.shape[0]
            if reps * self.view.shape[0] != x_t.shape[0]:
                raise ValueError(f"view has {self.view.shape[0]} rows for {x_t.shape[0]} images")
            extra["view"] = self.view.to(x_t).repeat(reps, 1)
        return self.base.predict_noise(x_t, t, cond, c2w, **extra)
