"""The masked per-shape baseline of the paper ("Masked MVDream baseline", Fig. "baseline_comp"): no network.

Instead of training a detailizer that generalises over coarse shapes, optimise the fields of *one* shape
directly with the same losses (SDS + mask loss, Eq. (3)), masked by the same structure mask v_m::

    v_d = softplus(raw_density) * v_m,    v_a = sigmoid(raw_albedo)

Departure from the paper: the paper's baseline optimises an MVDream neural field (hash grid + MLP); here the
field is the dense K^3 grid itself, which is what our detailizer outputs, so the two differ only in whether a
CNN produces the grid.
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from .guidance import Guidance
from .schedules import CurriculumSchedules
from .train import TrainConfig, coarse_target, render_losses
from .voxels import structure_mask_t, validate_voxels

__all__ = ["PerShapeResult", "optimize_per_shape"]


class PerShapeResult(NamedTuple):
    density: np.ndarray  # (K, K, K) float32 >= 0, zero outside v_m
    albedo: np.ndarray  # (K, K, K, 3) float32 in [0, 1]
    history: list  # one dict per step, as train_detailizer's


def optimize_per_shape(coarse, guidance: Guidance, prompt: str | None = None, steps: int = 200, lr: float = 1e-2,
                       config: TrainConfig | None = None, progress: bool = False, **overrides) -> PerShapeResult:
    """Optimise one density/albedo grid for one coarse shape with SDS + the mask loss (no network).

    Parameters
    ----------
    coarse : (k, k, k) bool array
        The coarse shape (k must match ``config.k``; default config: inferred from ``coarse``).
    guidance : Guidance
        The frozen prior (moved to the device, eval mode, requires_grad False).
    prompt : str, optional
        Overrides ``config.prompt``.
    steps : int
        Optimisation steps; the schedules of a one-stage run of this length are used.
    lr : float
        Adam learning rate of the raw grids (a grid needs a far larger lr than network weights).
    config : TrainConfig, optional
        Render size, samples, the SDS and mask-loss sections, background, seed, device, ... (the detailizer's heads
        but its ``mask_dilate``, the optimiser section and the stage fields are ignored); default
        ``TrainConfig(k=k of coarse)``, the paper's method. ``overrides`` replace its fields (keys as in
        :meth:`TrainConfig.replace`).

    Returns
    -------
    PerShapeResult(density, albedo, history)
    """
    v_np = validate_voxels(coarse, name="coarse")
    cfg = config if config is not None else TrainConfig(k=v_np.shape[0])
    changes = dict(overrides, steps=steps)
    if prompt is not None:
        changes["prompt"] = prompt
    cfg = cfg.replace(**changes)
    if v_np.shape[0] != cfg.k:
        raise ValueError(f"coarse has k = {v_np.shape[0]} but config.k = {cfg.k}")
    if not lr > 0:
        raise ValueError(f"lr must be > 0; got {lr!r}")
    device = cfg.torch_device  # "auto": CUDA where there is one
    guidance.to(device).eval().requires_grad_(False)
    cond = guidance.encode_prompt([cfg.prompt]).to(device)
    v = torch.from_numpy(v_np.astype(np.float32))[None, None].to(device)
    factor = cfg.detailizer.factor
    mask = structure_mask_t(v, factor, cfg.detailizer.mask_dilate)
    target = coarse_target(v, mask, cfg.mask_loss)
    K = v.shape[-1] * factor
    # raw parameters start where an untrained detailizer does: zero logits (density softplus(0), grey albedo)
    raw_density = torch.zeros(1, 1, K, K, K, device=device, requires_grad=True)
    raw_albedo = torch.zeros(1, 3, K, K, K, device=device, requires_grad=True)
    opt = torch.optim.AdamW([raw_density, raw_albedo], lr=lr, betas=tuple(cfg.optim.betas), eps=cfg.optim.eps,
                            weight_decay=0.0)
    sched = CurriculumSchedules(steps, steps)  # one stage: the stage-1 ramps over the whole run
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    from tqdm.auto import tqdm

    for s in tqdm(range(steps), disable=not progress, desc="per-shape SDS"):
        t0 = time.perf_counter()
        density = F.softplus(raw_density) * mask
        albedo = torch.sigmoid(raw_albedo)
        loss, info, *_ = render_losses(density, albedo, mask, target, guidance, cond, cfg, sched, s, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        info.update(shape=0, time_s=time.perf_counter() - t0)
        history.append(info)
    with torch.no_grad():
        density = (F.softplus(raw_density) * mask)[0, 0].cpu().numpy()
        albedo = torch.sigmoid(raw_albedo)[0].permute(1, 2, 3, 0).cpu().numpy()
    return PerShapeResult(density, np.ascontiguousarray(albedo), history)
