"""A 2D SDS playground (notebook 05): optimise images directly under a :class:`~artdeco_lite.guidance.Guidance`.

No renderer and no network: the learnable tensor *is* the image set, ``rgb = sigmoid(logits)`` with logits of
shape (V, 3, H, W), V a multiple of ``guidance.num_views`` (one 4-view group for the toy MVDream, or a single
image for a ``num_views = 1`` guidance). Each step calls :func:`artdeco_lite.losses.sds_loss` (either form of
paper Eq. (1), CFG, one t per view group) and takes an Adam step, so whatever the playground shows is what the
detailizer's training loop gets through the renderer (§3.2). The t range follows a schedule: by default the
official stage-1 annealing (t_min 0.98 -> 0.02, t_max 0.98 -> 0.50 over the first 8/15 of the run,
:class:`artdeco_lite.schedules.CurriculumSchedules`).

:func:`mc_sds_grad` averages the SDS gradient over noise draws at fixed t (the Monte-Carlo estimate that
:meth:`GaussianGuidance.expected_sds_grad` gives in closed form); :func:`gaussian_demo_guidance` builds a
Gaussian prior whose mean images are easy to recognise.

Departure from DreamFusion's 2D experiments: Adam on sigmoid logits (not SGD on pixels), as a rendered
image's parameters are bounded in [0, 1] too.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import torch

from ..guidance import GaussianGuidance, Guidance
from ..losses import SDSConfig, sds_loss
from ..schedules import CurriculumSchedules

__all__ = ["PlaygroundResult", "t_schedule_fn", "optimize_images", "mc_sds_grad", "gaussian_demo_guidance",
           "image_grid"]

TSchedule = Callable[[int], tuple[float, float]]


class PlaygroundResult(NamedTuple):
    """What :func:`optimize_images` returns.

    Attributes
    ----------
    images : Tensor (S, V, 3, H, W) in [0, 1]
        Snapshots of the image set (the first is the initial state, the last the final one).
    snapshot_steps : list of int
        The step each snapshot was taken *before* (0 = initial; ``steps`` = final).
    history : list of dict
        One per step: ``step, loss, grad_norm, t_min, t_max, t`` (list, one per view group) and, when a
        ``reference`` was given, ``rmse`` (model space, before the step).
    x0_hat : Tensor (V, 3, h, w) in [0, 1]
        The prior's last CFG reconstruction (decoded), what the iterate was pulled toward.
    """

    images: torch.Tensor
    snapshot_steps: list
    history: list
    x0_hat: torch.Tensor

    @property
    def final(self) -> torch.Tensor:
        """The final images (V, 3, H, W) in [0, 1]."""
        return self.images[-1]

    def series(self, key: str) -> list:
        """One history column, e.g. ``result.series("loss")``."""
        return [h[key] for h in self.history]


def t_schedule_fn(t_schedule, steps: int) -> TSchedule:
    """Normalise a t-range schedule to ``step -> (t_min, t_max)``.

    ``None``: the official stage-1 annealing scaled to ``steps`` (``CurriculumSchedules(steps, steps).t_range``);
    a pair ``(t_min, t_max)``: constant; a :class:`CurriculumSchedules`: its ``t_range``; a callable: itself.
    """
    if t_schedule is None:
        return CurriculumSchedules(steps, steps).t_range
    if isinstance(t_schedule, CurriculumSchedules):
        return t_schedule.t_range
    if callable(t_schedule):
        return t_schedule
    lo, hi = (float(v) for v in t_schedule)
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"a constant t range must satisfy 0 <= t_min <= t_max <= 1; got {t_schedule!r}")
    return lambda step: (lo, hi)


def _snapshot_steps(steps: int, snapshots: int | Sequence[int]) -> list:
    if isinstance(snapshots, int):
        if snapshots < 2:
            raise ValueError(f"snapshots must be >= 2 (initial and final); got {snapshots}")
        return sorted({round(i * steps / (snapshots - 1)) for i in range(snapshots)})
    out = sorted({int(s) for s in snapshots} | {0, steps})
    if out[0] < 0 or out[-1] > steps:
        raise ValueError(f"snapshot steps must lie in [0, {steps}]; got {snapshots!r}")
    return out


def optimize_images(guidance: Guidance, prompt: str, *, n_views: int | None = None, c2w: torch.Tensor | None = None,
                    size: int | None = None, steps: int = 50, lr: float = 0.05, form: str = "x0",
                    guidance_scale: float = 50.0, t_schedule=None, weighting: str = "sds",
                    recon_std_rescale: float = 0.5, seed: int = 0, init: torch.Tensor | None = None,
                    snapshots: int | Sequence[int] = 5, reference: torch.Tensor | None = None,
                    silhouette: torch.Tensor | None = None) -> PlaygroundResult:
    """Optimise one image set ``rgb = sigmoid(logits)`` (V, 3, H, W) with SDS under ``guidance`` for ``prompt``.

    Parameters
    ----------
    guidance : Guidance
        Frozen prior (put in eval mode, ``requires_grad_(False)``).
    prompt : str
    n_views : int, optional
        V, a multiple of ``guidance.num_views`` (default: one group, ``guidance.num_views``).
    c2w : Tensor (V, 4, 4), optional
        Cameras of the views (needed by a camera-conditioned prior such as the toy MVDream).
    size : int, optional
        H = W of the learnable images (default ``guidance.image_size``; ``encode_images`` resizes).
    steps, lr : int, float
        Adam steps and learning rate on the logits.
    form, guidance_scale, weighting, recon_std_rescale
        Passed to :func:`artdeco_lite.losses.sds_loss` (``"x0"``: Eq. (1), official; ``"eps"``: classic SDS).
    t_schedule : None, (t_min, t_max), CurriculumSchedules or callable step -> (t_min, t_max)
        See :func:`t_schedule_fn` (default: the official annealing scaled to ``steps``).
    seed : int
        Seeds the initial image (uniform noise in [0.25, 0.75], unless ``init``) and the SDS draws (t, eps).
    init : Tensor (V, 3, H, W) in (0, 1), optional
        Initial images.
    snapshots : int or list of int
        How many evenly spaced snapshots (incl. initial and final), or the steps to take them at.
    reference : Tensor (V, 3, h, w) or (3, h, w), model space, optional
        Logged as ``rmse`` = RMS distance of ``encode_images(rgb)`` to it (e.g. a Gaussian prior's mean).
    silhouette : Tensor (V, 1, H, W) in [0, 1], optional
        A fixed alpha mask: the optimised images are ``silhouette * sigmoid(logits) + (1 - silhouette)``, an object
        composited on white, so SDS can only paint the object ("2D SDS on a fixed silhouette": can the prior
        paint the style on a known shape at all, before any 3D question).
    """
    if steps < 0 or int(steps) != steps:
        raise ValueError(f"steps must be a non-negative integer; got {steps!r}")
    if not lr > 0:
        raise ValueError(f"lr must be > 0; got {lr!r}")
    guidance.eval().requires_grad_(False)
    gen = torch.Generator().manual_seed(seed)
    logits = _initial_logits(guidance, n_views, size, init, silhouette, gen)
    opt = torch.optim.Adam([logits], lr=lr)
    cond = guidance.encode_prompt([prompt])
    t_range = t_schedule_fn(t_schedule, steps)
    sds_cfg = SDSConfig(form=form, guidance_scale=guidance_scale, weighting=weighting,
                        recon_std_rescale=recon_std_rescale)
    when = _snapshot_steps(steps, snapshots)
    images, history, x0_hat = [], [], None
    for step in range(steps + 1):
        rgb = _composite(logits, silhouette)
        if step in when:
            images.append(rgb.detach().clone())
        if step == steps:
            break
        t_min, t_max = t_range(step)
        out = sds_loss(guidance, rgb, cond, c2w, sds_cfg, (t_min, t_max), gen)
        history.append(_step_record(step, out, t_min, t_max, guidance, rgb, reference))
        x0_hat = out.x0_hat
        opt.zero_grad(set_to_none=True)
        out.loss.backward()
        opt.step()
    if x0_hat is None:  # steps = 0: no SDS step ran, so there is no reconstruction; report the initial images
        x0_hat = guidance.encode_images(images[-1])
    return PlaygroundResult(torch.stack(images), when, history, guidance.decode_images(x0_hat))


def _initial_logits(guidance: Guidance, n_views: int | None, size: int | None, init: torch.Tensor | None,
                    silhouette: torch.Tensor | None, gen: torch.Generator) -> torch.Tensor:
    """The learnable logits (V, 3, H, W) of :func:`optimize_images`: ``logit(init)``, or of uniform noise in
    [0.25, 0.75] drawn from ``gen``; checks V against ``guidance.num_views`` and the shapes of init and silhouette."""
    v = int(n_views) if n_views is not None else int(guidance.num_views)
    if v < 1 or v % guidance.num_views:
        raise ValueError(f"n_views = {v} is not a positive multiple of guidance.num_views = {guidance.num_views}")
    hw = int(size) if size is not None else int(guidance.image_size)
    if init is None:
        init = 0.25 + 0.5 * torch.rand(v, 3, hw, hw, generator=gen)
    if tuple(init.shape) != (v, 3, hw, hw):
        raise ValueError(f"init must have shape {(v, 3, hw, hw)}; got {tuple(init.shape)}")
    if silhouette is not None and tuple(silhouette.shape) != (v, 1, hw, hw):
        raise ValueError(f"silhouette must have shape {(v, 1, hw, hw)}; got {tuple(silhouette.shape)}")
    return torch.logit(init.detach().float().clamp(1e-4, 1 - 1e-4)).clone().requires_grad_(True)


def _composite(logits: torch.Tensor, silhouette: torch.Tensor | None) -> torch.Tensor:
    """The images ``sigmoid(logits)``, with a silhouette composited on white (the background is not optimised)."""
    rgb = torch.sigmoid(logits)
    return rgb if silhouette is None else silhouette * rgb + (1.0 - silhouette)


def _step_record(step: int, out, t_min: float, t_max: float, guidance: Guidance, rgb: torch.Tensor,
                 reference: torch.Tensor | None) -> dict:
    """One :attr:`PlaygroundResult.history` entry from the step's :class:`~artdeco_lite.losses.SDSOutput`; with a
    ``reference``, the RMS distance of the images (model space, before the step) to it."""
    info = {"step": step, "loss": float(out.loss.detach()), "grad_norm": out.grad_norm, "t_min": t_min,
            "t_max": t_max, "t": out.t.tolist()}
    if reference is not None:
        with torch.no_grad():
            info["rmse"] = float((guidance.encode_images(rgb) - reference).pow(2).mean().sqrt())
    return info


def mc_sds_grad(guidance: Guidance, rgb: torch.Tensor, prompt: str, t: int, n_samples: int = 64, *,
                c2w: torch.Tensor | None = None, form: str = "eps", guidance_scale: float = 1.0,
                weighting: str = "sds", recon_std_rescale: float = 0.0, seed: int = 0
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Monte-Carlo estimate of the SDS gradient at a fixed diffusion time t (every view group).

    Averages ``SDSOutput.grad`` (model space, per image, before the 1/N normalisation) of ``n_samples`` noise
    draws. Returns ``(mean, std_error)``, both (N, C, h, w); ``std_error`` is the per-element standard error
    of the mean. Compare with :meth:`GaussianGuidance.expected_sds_grad` (eps form, ``weight = w(t)``).
    """
    if n_samples < 2:
        raise ValueError(f"n_samples must be >= 2; got {n_samples}")
    cond = guidance.encode_prompt([prompt])
    b = rgb.shape[0] // guidance.num_views
    t_b = torch.full((b,), int(t), dtype=torch.long)
    gen = torch.Generator().manual_seed(seed)
    sds_cfg = SDSConfig(form=form, guidance_scale=guidance_scale, weighting=weighting,
                        recon_std_rescale=recon_std_rescale)
    grads = torch.stack([sds_loss(guidance, rgb.detach(), cond, c2w, sds_cfg, (0.0, 1.0), gen, t=t_b).grad
                         for _ in range(n_samples)])
    return grads.mean(0), grads.std(0) / math.sqrt(n_samples)


def gaussian_demo_guidance(size: int = 16, std: float = 0.1, num_views: int = 1,
                           null_mean: float = 0.0) -> GaussianGuidance:
    """A :class:`GaussianGuidance` with recognisable mean images (model space [-1, 1], (3, size, size)).

    ``"a red disc"``: a red disc on a blue background; ``"a green square"``: a green square on grey; the null
    prompt ``""`` has the constant mean ``null_mean``. All means lie within [-0.8, 0.8], so they are reachable
    by a sigmoid image.
    """
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    disc = (xx**2 + yy**2 < 0.45).float()
    square = ((xx.abs() < 0.5) & (yy.abs() < 0.5)).float()

    def paint(inside, fg, bg):
        fg, bg = torch.tensor(fg).view(3, 1, 1), torch.tensor(bg).view(3, 1, 1)
        return inside * fg + (1 - inside) * bg

    means = {"a red disc": paint(disc, (0.8, -0.6, -0.6), (-0.6, -0.4, 0.6)),
             "a green square": paint(square, (-0.6, 0.7, -0.5), (0.0, 0.0, 0.0)),
             "": torch.full((3, size, size), float(null_mean))}
    return GaussianGuidance(means, std=std, num_views=num_views)


def image_grid(images: torch.Tensor, nrow: int | None = None, pad: int = 1) -> torch.Tensor:
    """(N, 3, H, W) in [0, 1] -> one (H', W', 3) picture, ``nrow`` images per row (default: all in one row),
    white padding. For ``plt.imshow``."""
    n, c, h, w = images.shape
    nrow = n if nrow is None else int(nrow)
    rows = math.ceil(n / nrow)
    canvas = torch.ones(c, rows * (h + pad) - pad, nrow * (w + pad) - pad)
    for i in range(n):
        r, q = divmod(i, nrow)
        canvas[:, r * (h + pad): r * (h + pad) + h, q * (w + pad): q * (w + pad) + w] = images[i].clamp(0, 1)
    return canvas.permute(1, 2, 0)
