"""Training the toy multi-view prior: the DDPM objective, one optimiser step, and a short in-memory run.

``scripts/train_toy_prior.py`` (the shipped run: checkpoints, resume, export) and notebook 04 (a few dozen
live steps) share these functions. Objective (DDPM, Ho et al. 2020, Eq. (14) "L_simple"; MVDream §3)::

    L = || eps - eps_theta(alpha_t x0 + sigma_t eps, t, y, c) ||^2

with **one t per group** of views (MVDream denoises the views of a group jointly at one noise level) and the
prompt ``y`` replaced by the null prompt with probability ``p_uncond`` (classifier-free guidance training,
Ho & Salimans 2022).

**v2**: :func:`world_data` turns a version-2 toy world into groups of both render kinds (each group's
albedo views and, as a group of its own, its normal maps, with the kind as a condition) and each view's
(fovy, look-at) condition; :func:`train_step` takes either batch. A v1 batch trains exactly as before.
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from .text import Tokenizer
from .toy_prior import ToyMVDiffusion, ToyPriorConfig

__all__ = ["world_tensors", "world_data", "PriorData", "train_step", "quick_train", "init_from"]


class PriorData(NamedTuple):
    """Training groups: x0 (G, V, 3, S, S) in [-1, 1], c2w (G, V, 4, 4), ids (G, L); v2 only (else None): kind (G,)
    long indices into the prior's ``kinds``, view (G, V, 4) = (fovy, look-at) per view."""

    x0: torch.Tensor
    c2w: torch.Tensor
    ids: torch.Tensor
    kind: torch.Tensor | None = None
    view: torch.Tensor | None = None

    def take(self, idx) -> "PriorData":
        """The groups ``idx`` (a (b,) index tensor)."""
        return PriorData(*(None if a is None else a[idx] for a in self))


def world_tensors(world, num_views: int = 4):
    """A :class:`~artdeco_lite.toy.toyworld.ToyWorld` -> training tensors.

    Returns x0 (G, V, 3, S, S) in [-1, 1], c2w (G, V, 4, 4), token ids (G, L). ``num_views = 1`` turns every
    view into its own group (the single-view ablation prior).
    """
    x0 = world.images_float() * 2 - 1  # (G, 4, 3, S, S)
    c2w = torch.from_numpy(world.c2w).float()  # (G, 4, 4, 4)
    ids = Tokenizer().encode(list(world.prompts), max_len=ToyPriorConfig.max_tokens)  # (G, L)
    if num_views == 1:
        v = x0.shape[1]
        x0, c2w, ids = x0.flatten(0, 1)[:, None], c2w.flatten(0, 1)[:, None], ids.repeat_interleave(v, 0)
    elif x0.shape[1] != num_views:
        raise ValueError(f"the toy world has {x0.shape[1]} views per group; num_views must be that or 1")
    return x0, c2w, ids


def world_data(world, num_views: int = 4, kinds: tuple[str, ...] = ("albedo",),
               view_condition: bool = False) -> PriorData:
    """A toy world -> :class:`PriorData` for a prior with ``kinds`` and ``view_condition`` (its config's).

    v1 (``("albedo",)``, no view condition): :func:`world_tensors`, kind and view None. Otherwise the G groups once
    per kind (kind-major: G albedo groups, then G normal-map groups, which need a version-2 world), each with its
    kind index and the views' (fovy, look-at) (look-at 0 where the world has none). ``num_views = 1``: every view its
    own group."""
    if tuple(kinds) == ("albedo",) and not view_condition:
        return PriorData(*world_tensors(world, num_views))
    if num_views not in (1, 4):
        raise ValueError("the toy world has 4 views per group; num_views must be that or 1")
    x0, c2w, ids = world_tensors(world, 4)
    look_at = torch.zeros(*world.fovy.shape, 3) if world.look_at is None else torch.from_numpy(world.look_at).float()
    view = torch.cat([torch.from_numpy(world.fovy).float()[..., None], look_at], dim=-1)  # (G, V, 4)
    images = {"albedo": lambda: x0, "normal": lambda: world.normals_float() * 2 - 1}
    parts = [images[k]() for k in kinds]
    n = len(kinds)
    data = PriorData(torch.cat(parts), c2w.repeat(n, 1, 1, 1), ids.repeat(n, 1),
                     torch.arange(n).repeat_interleave(len(x0)), view.repeat(n, 1, 1))
    if num_views == 1:
        v = data.x0.shape[1]
        data = PriorData(data.x0.flatten(0, 1)[:, None], data.c2w.flatten(0, 1)[:, None],
                         data.ids.repeat_interleave(v, 0), data.kind.repeat_interleave(v),
                         data.view.flatten(0, 1)[:, None])
    return data


def init_from(model: ToyMVDiffusion, path) -> list[str]:
    """Load the weights of the exported prior ``path`` into ``model``, whose config may add the v2 conditions (kinds,
    view_condition) to the file's: those zero-initialised modules keep their init, so the model predicts exactly
    what the file's prior does. Returns the names of the parameters not in the file. Any other difference of config
    is a ValueError."""
    start = ToyMVDiffusion.load(path)
    extra = ("kinds", "view_condition")
    strip = lambda c: {k: v for k, v in vars(c).items() if k not in extra}  # noqa: E731
    if strip(start.config) != strip(model.config):
        raise ValueError(f"{path}: its config {start.config} differs from this model's {model.config} beyond "
                         f"{extra}")
    if set(start.config.kinds) - set(model.config.kinds) or (start.config.view_condition and
                                                             not model.config.view_condition):
        raise ValueError(f"{path} has conditions ({start.config.kinds}, view {start.config.view_condition}) this "
                         "model lacks")
    missing, unexpected = model.net.load_state_dict({k: v.float() for k, v in start.net.state_dict().items()},
                                                    strict=False)
    if unexpected or any(not k.startswith(("kind_embed.", "view_mlp.")) for k in missing):
        raise ValueError(f"{path}: unexpected weights {unexpected} / missing {missing}")
    if start.config.kinds != model.config.kinds and len(start.config.kinds) > 1:
        raise ValueError(f"{path}: kinds {start.config.kinds} -> {model.config.kinds} would reorder the embedding")
    return list(missing)


def train_step(model: ToyMVDiffusion, ema: dict | None, opt: torch.optim.Optimizer, batch, gen: torch.Generator,
               p_uncond: float, ema_decay: float) -> float:
    """One DDPM step on a batch of groups: x0 (b, V, 3, S, S), c2w (b, V, 4, 4), ids (b, L) [, kind (b,), view
    (b, V, 4)] (a tuple or :class:`PriorData`; v2's kind and view may be None). Returns the loss.

    ``ema`` (parameter name -> tensor) is updated in place with ``ema_decay`` (None: no EMA).
    """
    x0, c2w, ids, kind, view = (tuple(batch) + (None, None))[:5]
    b, v = x0.shape[:2]
    t = torch.randint(0, model.schedule.num_steps, (b,), generator=gen).repeat_interleave(v)  # one t per group
    drop = torch.rand(b, generator=gen) < p_uncond
    ids = torch.where(drop[:, None], torch.zeros_like(ids), ids).repeat_interleave(v, 0)  # (N, L); 0s = null
    x0, c2w = x0.flatten(0, 1), c2w.flatten(0, 1)  # group-major (N, ...)
    eps = torch.randn(x0.shape, generator=gen)
    extra = {} if kind is None else {"kind": kind.repeat_interleave(v)}  # v2: the render kind of each image
    if view is not None:
        extra["view"] = view.flatten(0, 1)  # v2: (N, 4) fovy and look-at
    pred = model.predict_noise(model.schedule.add_noise(x0, eps, t), t, ids, c2w, **extra)
    loss = (pred - eps).pow(2).mean()  # L_simple
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()
    if ema is not None:
        with torch.no_grad():
            for (name, p) in model.net.named_parameters():
                ema[name].lerp_(p.detach(), 1.0 - ema_decay)
    return loss.item()


def quick_train(model: ToyMVDiffusion, x0: torch.Tensor, c2w: torch.Tensor, ids: torch.Tensor, steps: int = 40,
                batch_groups: int = 4, lr: float = 2e-3, warmup: int = 5, p_uncond: float = 0.1,
                seed: int = 0, kind: torch.Tensor | None = None, view: torch.Tensor | None = None) -> list[float]:
    """A short in-memory training run (AdamW, linear warm-up then constant lr, no EMA, no checkpoints).

    For demonstrations: the shipped prior is trained by ``scripts/train_toy_prior.py`` with the same
    :func:`train_step`. x0, c2w, ids as returned by :func:`world_tensors` (or the fields of :func:`world_data`'s
    :class:`PriorData`, with its v2 ``kind`` and ``view``). Returns the per-step losses.
    """
    data = PriorData(x0, c2w, ids, kind, view)
    if steps < 1 or batch_groups < 1:
        raise ValueError(f"steps and batch_groups must be >= 1; got {steps}, {batch_groups}")
    gen = torch.Generator().manual_seed(seed)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=lr, betas=(0.9, 0.99), weight_decay=0.01)
    losses = []
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr * min(1.0, (step + 1) / max(1, warmup))
        idx = torch.randint(0, len(x0), (batch_groups,), generator=gen)
        losses.append(train_step(model, None, opt, data.take(idx), gen, p_uncond, 0.0))
    model.eval()
    return losses
