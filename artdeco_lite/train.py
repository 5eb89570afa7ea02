"""Training a detailizer with SDS + the mask loss and the two-stage curriculum (paper §3.2-3.4).

One training step (:func:`render_losses` does steps 2-5; the per-shape baseline reuses it)::

    1. pick a coarse shape v: stage 1 -> the category's one simple shape; stage 2 -> a random training shape
    2. v_d, v_a = Detailizer(v)                            (§3.1, density masked by v_m)
    3. sample one group of 4 MVDream cameras; background = random colour (p = 0.5) else white
    4. x_i, m_i = R(v_d, v_a; c_i);  m_hat_i = R(coarse voxels at density 100; c_i)
    5. L = L_SDS(x; prompt, c, t) + lambda_reg(step) * mean((m - m_hat)^2)      Eq. (1)-(3)
    6. AdamW step

Deliberate departures from the official code, for a laptop CPU (see also :class:`TrainConfig`):
a fixed 64^2 render (official: 64^2 -> 128^2 -> 256^2), one camera group per step (official: batch 8 = 2 groups),
a white background instead of the official view-direction MLP (the random-colour half is the same), both stages
in one call with one optimiser (the official code runs two jobs; its stage 2 cannot run as published because
``voxel_grid.py`` sets ``training = False`` before loading the training shapes), no normal-smoothness loss.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from .cameras import sample_camera_groups
from .checkpointing import atomic_torch_save, capture_rng_state, load_checkpoint, restore_rng_state
from .guidance import Guidance
from .losses import SDS_FORMS, WEIGHTINGS, mask_loss, sds_loss, total_loss
from .networks import Detailizer, DetailizerConfig
from .render import render, render_coarse_opacity
from .schedules import CurriculumSchedules
from .shapes import simple_shape
from .voxels import DILATE_MODES, upsample_nearest_t, validate_voxels

__all__ = ["TrainConfig", "TrainResult", "train_detailizer", "render_losses", "coarse_target", "save_preview"]

MASK_TARGETS = ("coarse", "structure_mask")


@dataclass
class TrainConfig:
    """Everything a training run depends on (the checkpoint stores it; resuming checks it)."""

    prompt: str = "a wooden chair"  # text prompt y (the toy prior knows a small vocabulary)
    category: str = "chair"  # shape category of the coarse training set (paper §3.3)
    categories: tuple[str, ...] | None = None  # several categories, one style (paper Fig. 1 "furniture"); overrides
    k: int = 16  # coarse resolution (paper: 32)
    factor: int = 4  # K / k (paper: 128 / 32); fixed by the network
    width: int = 8  # detailizer width w (paper: 64)
    mask_dilate: str = "coarse"  # structure mask v_m: paper "coarse"; official "fine" (stage 1) / "none" (stage 2)
    steps: int = 300  # total steps of both stages (official 50k); 300 ~ 8-9 min on a 2-core CPU (toy config)
    stage1_fraction: float = 0.3  # stage-1 share of the steps (official 15k of 50k)
    one_stage: bool = False  # ablation (paper Fig. 9): train on the whole set from step 0
    render_size: int = 64  # H = W of the renders (official 64 -> 128 -> 256); encode_images resizes to the prior's
    n_samples: int = 64  # samples per ray through the [-1,1]^3 box (~1 per fine voxel at K=64)
    n_groups: int = 1  # camera groups of num_views views per step (official batch 8 = 2 groups of 4)
    lr: float = 1e-3  # AdamW lr. DEPARTURE: official 1e-4 (50k steps); 1e-3 for a ~300-step toy run
    betas: tuple[float, float] = (0.9, 0.99)  # AdamW betas (official)
    eps: float = 1e-15  # AdamW eps (official)
    weight_decay: float = 0.01  # AdamW weight decay (torch default, as threestudio leaves it)
    guidance_scale: float = 50.0  # CFG scale s (official MVDream: 50)
    sds_form: str = "x0"  # "x0" (Eq. (1), official) or "eps" (classic SDS)
    weighting: str = "sds"  # w(t) of the eps form: "sds", "uniform", "fantasia3d", "sigma_over_alpha"
    recon_std_rescale: float = 0.5  # x0 form: blend of the std-rescaled x0_hat (official 0.5)
    mask_target: str = "coarse"  # m_hat from the coarse voxels (paper) or the dilated structure mask (official)
    random_background_p: float = 0.5  # probability of one random background colour per step, else white
    seed: int = 0  # seeds the run's generator (cameras, shapes, jitter, t, noise) and the network init
    device: str = "cpu"  # "cpu" or "cuda[:i]"
    bf16: bool = False  # bf16 autocast for the CNN forward/backward (fp32 render and losses)
    preview_every: int = 0  # write out_dir/preview_XXXXXX.png every N steps (0: only at the end)
    checkpoint_every: int = 50  # write out_dir/checkpoint.pt every N steps (0: only at the end)
    out_dir: str | None = None  # previews, checkpoint.pt, detailizer.pt; None: write nothing (no resume)

    def __post_init__(self) -> None:
        def bad(name, why):
            raise ValueError(f"TrainConfig.{name} {why}; got {getattr(self, name)!r}")

        for name in ("k", "steps", "render_size", "n_samples", "n_groups", "width"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                bad(name, "must be a positive integer")
        if self.k < 4:
            bad("k", "must be >= 4")
        if self.factor != 4:
            bad("factor", "is fixed to 4 by the network (two x2 transposed convs)")
        if self.render_size < 8:
            bad("render_size", "must be >= 8 pixels")
        if not 0.0 <= self.stage1_fraction <= 1.0:
            bad("stage1_fraction", "must lie in [0, 1]")
        if not self.lr > 0 or not self.eps > 0 or not self.weight_decay >= 0:
            raise ValueError(f"lr and eps must be > 0 and weight_decay >= 0; got {self.lr}, {self.eps}, "
                             f"{self.weight_decay}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            bad("betas", "must be two numbers in [0, 1)")
        if not self.guidance_scale >= 0:
            bad("guidance_scale", "must be >= 0")
        for name, allowed in (("sds_form", SDS_FORMS), ("weighting", WEIGHTINGS), ("mask_target", MASK_TARGETS),
                              ("mask_dilate", DILATE_MODES)):
            if getattr(self, name) not in allowed:
                bad(name, f"must be one of {allowed}")
        if not 0.0 <= self.recon_std_rescale <= 1.0:
            bad("recon_std_rescale", "must lie in [0, 1]")
        if not 0.0 <= self.random_background_p <= 1.0:
            bad("random_background_p", "must lie in [0, 1]")
        if not (self.device == "cpu" or str(self.device).startswith("cuda")):
            bad("device", 'must be "cpu" or "cuda[:i]"')
        if str(self.device).startswith("cuda") and not torch.cuda.is_available():
            bad("device", "asks for CUDA but torch.cuda.is_available() is False")
        for name in ("preview_every", "checkpoint_every"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                bad(name, "must be a non-negative integer")
        if not isinstance(self.prompt, str):
            bad("prompt", "must be a string")
        if self.categories is not None:
            self.categories = tuple(self.categories)
            if not self.categories:
                bad("categories", "must name at least one category (or be None)")

    @property
    def stage1_steps(self) -> int:
        """Steps of stage 1 (0 with ``one_stage``)."""
        return 0 if self.one_stage else int(round(self.stage1_fraction * self.steps))

    @property
    def category_list(self) -> tuple[str, ...]:
        return self.categories if self.categories is not None else (self.category,)


class TrainResult(NamedTuple):
    """``detailizer, history = train_detailizer(...)``; also ``result.detailizer``."""

    detailizer: Detailizer
    history: list


# ----------------------------------------------------------------------------------------- one step
def coarse_target(v: torch.Tensor, mask: torch.Tensor, cfg: TrainConfig) -> torch.Tensor:
    """The (B, 1, K, K, K) binary grid whose render is m_hat of Eq. (2): the coarse voxels, nearest-upsampled
    (paper: "the rendered mask from the input coarse voxels"), or the structure mask v_m (official code)."""
    return upsample_nearest_t(v, cfg.factor) if cfg.mask_target == "coarse" else mask


def render_losses(density, albedo, occupancy, target, guidance: Guidance, cond, cfg: TrainConfig,
                  sched: CurriculumSchedules, step: int, gen: torch.Generator):
    """Steps 3-5 of a training step for one shape's fields.

    density (1,1,K,K,K), albedo (1,3,K,K,K), occupancy (1,1,K,K,K) = where density may be non-zero (v_m),
    target (1,1,K,K,K) binary coarse grid. Returns (loss, info dict, rgb (N,3,H,W), opacity, coarse opacity).
    """
    cams = sample_camera_groups(gen, cfg.n_groups, n_views=guidance.num_views)
    white = torch.ones(3)
    bg = torch.rand(3, generator=gen) if float(torch.rand((), generator=gen)) < cfg.random_background_p else white
    H = W = cfg.render_size
    out = render(density, albedo, cams, H, W, n_samples=cfg.n_samples, stratified=True, generator=gen,
                 background=bg, occupancy=occupancy)
    with torch.no_grad():
        m_hat = render_coarse_opacity(target, cams, H, W, n_samples=cfg.n_samples)
    t_min, t_max = sched.t_range(step)
    lam = sched.lambda_reg(step)
    sds = sds_loss(cfg.sds_form, guidance, out.rgb, cond, cams.c2w.to(out.rgb.device), t_range=(t_min, t_max),
                   guidance_scale=cfg.guidance_scale, generator=gen, weighting=cfg.weighting,
                   recon_std_rescale=cfg.recon_std_rescale)
    reg = mask_loss(out.opacity, m_hat)
    loss = total_loss(sds.loss, reg, lam)
    info = {"step": step, "stage": sched.stage(step), "loss": float(loss), "sds": float(sds.loss),
            "reg": float(reg), "lambda_reg": lam, "t_min": t_min, "t_max": t_max, "t": sds.t.tolist(),
            "grad_norm": sds.grad_norm}
    return loss, info, out.rgb.detach(), out.opacity.detach(), m_hat


def save_preview(path, rgb: torch.Tensor, opacity: torch.Tensor, coarse_opacity: torch.Tensor, title: str = ""):
    """PNG of the training views: rgb (V,3,H,W) on top, rendered mask vs coarse mask below."""
    from matplotlib.figure import Figure  # no pyplot: safe in threads and headless

    v = rgb.shape[0]
    fig = Figure(figsize=(1.6 * v, 3.4))
    axes = fig.subplots(2, v, squeeze=False)
    for i in range(v):
        axes[0, i].imshow(rgb[i].permute(1, 2, 0).clamp(0, 1).cpu().numpy())
        both = torch.stack([opacity[i, 0], coarse_opacity[i, 0], torch.zeros_like(opacity[i, 0])], -1)
        axes[1, i].imshow(both.clamp(0, 1).cpu().numpy())  # red = rendered, green = coarse, yellow = both
        for a in axes[:, i]:
            a.set_xticks([]), a.set_yticks([])
    axes[1, 0].set_ylabel("mask: R ours, G coarse", fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


# ----------------------------------------------------------------------------------------- the run
def _load_shapes(cfg: TrainConfig, shapes) -> torch.Tensor:
    """Stage-2 training set as (S, 1, k, k, k) float: ``shapes`` if given, else load_coarse_dataset per category."""
    if shapes is None:
        from .datasets import load_coarse_dataset

        shapes = np.concatenate([np.asarray(load_coarse_dataset(c, k=cfg.k, split="train"))
                                 for c in cfg.category_list])
    arr = [validate_voxels(s, name=f"shapes[{i}]") for i, s in enumerate(shapes)]
    if not arr:
        raise ValueError("shapes is empty; stage 2 needs at least one coarse training shape")
    if any(a.shape != (cfg.k,) * 3 for a in arr):
        raise ValueError(f"every training shape must be ({cfg.k},)*3 to match TrainConfig.k; got "
                         f"{sorted({a.shape for a in arr})}")
    return torch.from_numpy(np.stack(arr).astype(np.float32))[:, None]


def _run_state(cfg, model, opt, gen, step, history) -> dict:
    return {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
            "rng": capture_rng_state(gen), "history": history, "config": dataclasses.asdict(cfg)}


RESUME_MAY_DIFFER = ("preview_every", "checkpoint_every", "out_dir")


def _check_resumable(saved: dict, cfg: TrainConfig, path) -> None:
    now = dataclasses.asdict(cfg)
    diff = [k for k in now if k not in RESUME_MAY_DIFFER and _norm(saved.get(k)) != _norm(now[k])]
    if diff:
        raise ValueError(f"cannot resume from {path}: the config differs in {diff} "
                         f"(saved {[saved.get(k) for k in diff]}, now {[now[k] for k in diff]})")


def _norm(v):
    return list(v) if isinstance(v, (tuple, list)) else v


def train_detailizer(config: TrainConfig, guidance: Guidance, shapes=None, resume: bool | str = False,
                     progress: bool = True, stop_at: int | None = None) -> TrainResult:
    """Train a detailizer for ``config.prompt`` (paper §3.4: stage 1 on one simple shape, then stage 2 on all).

    Parameters
    ----------
    config : TrainConfig
    guidance : Guidance
        The frozen 2D prior (toy MVDream, GaussianGuidance, ...). It is moved to ``config.device``, put in eval
        mode and its parameters get ``requires_grad = False``.
    shapes : sequence of (k, k, k) bool arrays, optional
        Stage-2 training set; default ``load_coarse_dataset(category, k, "train")``.
    resume : bool or path
        True: continue from ``out_dir/checkpoint.pt`` (bit-identical at a fixed thread count); a path: from there.
    progress : bool
        Show a tqdm bar with the losses.
    stop_at : int, optional
        Stop after this global step (as if killed; the checkpoint of that step is written). For tests and
        time-boxed sessions.

    Returns
    -------
    TrainResult(detailizer, history): history is one dict per step (losses, lambda_reg, t range, time).
    """
    from tqdm.auto import tqdm

    cfg = config
    device = torch.device(cfg.device)
    out_dir = Path(cfg.out_dir) if cfg.out_dir is not None else None
    sched = CurriculumSchedules(cfg.steps, cfg.stage1_steps)
    simple = torch.from_numpy(validate_voxels(simple_shape(cfg.category_list[0], cfg.k)).astype(np.float32))
    simple = simple[None, None]
    train_set = _load_shapes(cfg, shapes) if sched.stage1_steps < cfg.steps else None

    guidance.to(device).eval().requires_grad_(False)
    cond = guidance.encode_prompt([cfg.prompt]).to(device)
    torch.manual_seed(cfg.seed)  # network init
    model = Detailizer(DetailizerConfig(width=cfg.width, factor=cfg.factor, mask_dilate=cfg.mask_dilate)).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps,
                            weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    step, history = 0, []
    if resume:
        if out_dir is None and resume is True:
            raise ValueError("resume=True needs TrainConfig.out_dir (where checkpoint.pt lives) or a path")
        path = Path(resume) if not isinstance(resume, bool) else out_dir / "checkpoint.pt"
        ck = load_checkpoint(path)
        _check_resumable(ck["config"], cfg, path)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step, history = int(ck["step"]), list(ck["history"])
        restore_rng_state(ck["rng"], gen)

    def write_checkpoint(s):
        if out_dir is not None:
            atomic_torch_save(_run_state(cfg, model, opt, gen, s, history), out_dir / "checkpoint.pt")

    last = min(cfg.steps, stop_at) if stop_at is not None else cfg.steps
    bar = tqdm(range(step, last), initial=step, total=cfg.steps, disable=not progress, desc="SDS", leave=True)
    model.train()
    preview = None
    for s in bar:
        t0 = time.perf_counter()
        if sched.stage(s) == 1:
            v, idx = simple, -1
        else:
            idx = int(torch.randint(train_set.shape[0], (), generator=gen))
            v = train_set[idx:idx + 1]
        v = v.to(device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            fields = model(v)
        loss, info, rgb, op, m_hat = render_losses(fields.density.float(), fields.albedo.float(), fields.mask,
                                                   coarse_target(v, fields.mask, cfg), guidance, cond, cfg, sched,
                                                   s, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        info.update(shape=idx, time_s=time.perf_counter() - t0)
        history.append(info)
        bar.set_postfix(stage=info["stage"], sds=f"{info['sds']:.3g}", reg=f"{info['reg']:.3g}",
                        lam=f"{info['lambda_reg']:.3g}", refresh=False)
        preview = (rgb, op, m_hat, f"step {s + 1}/{cfg.steps} stage {info['stage']}  {cfg.prompt!r}")
        if out_dir is not None and cfg.preview_every and (s + 1) % cfg.preview_every == 0:
            save_preview(out_dir / f"preview_{s + 1:06d}.png", *preview)
        if cfg.checkpoint_every and (s + 1) % cfg.checkpoint_every == 0 and s + 1 < last:
            write_checkpoint(s + 1)
    bar.close()
    write_checkpoint(last)
    model.eval()
    model.metadata.update(prompt=cfg.prompt, category=cfg.category_list[0], categories=list(cfg.category_list),
                          k=cfg.k, steps=last, seed=cfg.seed)
    if out_dir is not None:
        if preview is not None:
            save_preview(out_dir / f"preview_{last:06d}.png", *preview)
        if last == cfg.steps:
            model.save(out_dir / "detailizer.pt")
    return TrainResult(model.cpu() if device.type != "cpu" else model, history)
