"""Training the toy multi-view prior: the DDPM objective, one optimiser step, and a short in-memory run.

``scripts/train_toy_prior.py`` (the shipped run: checkpoints, resume, export) and notebook 04 (a few dozen
live steps) share these functions. Objective (DDPM, Ho et al. 2020, Eq. (14) "L_simple"; MVDream §3)::

    L = || eps - eps_theta(alpha_t x0 + sigma_t eps, t, y, c) ||^2

with **one t per group** of views (MVDream denoises the views of a group jointly at one noise level) and the
prompt ``y`` replaced by the null prompt with probability ``p_uncond`` (classifier-free guidance training,
Ho & Salimans 2022).
"""
from __future__ import annotations

import torch

from .text import Tokenizer
from .toy_prior import ToyMVDiffusion, ToyPriorConfig

__all__ = ["world_tensors", "train_step", "quick_train"]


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


def train_step(model: ToyMVDiffusion, ema: dict | None, opt: torch.optim.Optimizer, batch, gen: torch.Generator,
               p_uncond: float, ema_decay: float) -> float:
    """One DDPM step on a batch of groups: x0 (b, V, 3, S, S), c2w (b, V, 4, 4), ids (b, L). Returns the loss.

    ``ema`` (parameter name -> tensor) is updated in place with ``ema_decay`` (None: no EMA).
    """
    x0, c2w, ids = batch
    b, v = x0.shape[:2]
    t = torch.randint(0, model.schedule.num_steps, (b,), generator=gen).repeat_interleave(v)  # one t per group
    drop = torch.rand(b, generator=gen) < p_uncond
    ids = torch.where(drop[:, None], torch.zeros_like(ids), ids).repeat_interleave(v, 0)  # (N, L); 0s = null
    x0, c2w = x0.flatten(0, 1), c2w.flatten(0, 1)  # group-major (N, ...)
    eps = torch.randn(x0.shape, generator=gen)
    pred = model.predict_noise(model.schedule.add_noise(x0, eps, t), t, ids, c2w)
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
                seed: int = 0) -> list[float]:
    """A short in-memory training run (AdamW, linear warm-up then constant lr, no EMA, no checkpoints).

    For demonstrations: the shipped prior is trained by ``scripts/train_toy_prior.py`` with the same
    :func:`train_step`. x0, c2w, ids as returned by :func:`world_tensors`. Returns the per-step losses.
    """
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
        losses.append(train_step(model, None, opt, (x0[idx], c2w[idx], ids[idx]), gen, p_uncond, 0.0))
    model.eval()
    return losses
