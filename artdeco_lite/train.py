"""Training a detailizer with SDS + the mask loss and the two-stage curriculum (paper §3.2-3.4).

One training step (:func:`render_losses` does steps 3-5; the per-shape baseline reuses it)::

    1. pick a coarse shape v: stage 1 -> the category's one simple shape; stage 2 -> a random training shape
    2. v_d, v_a = Detailizer(v)                            (§3.1, density masked by v_m)
    3. sample one group of 4 MVDream cameras; background = random colour (p = 0.5) else white
    4. x_i, m_i = R(v_d, v_a; c_i);  m_hat_i = R(coarse voxels at density 100; c_i)
    5. L = L_SDS(x; prompt, c, t) + lambda_reg(step) * mean((m - m_hat)^2)      Eq. (1)-(3)
    6. AdamW step

Deliberate departures from the official code, for a laptop CPU (see also :class:`TrainConfig`, in
:mod:`artdeco_lite.train_config`):
a fixed 64^2 render (official: 64^2 -> 128^2 -> 256^2), one camera group per step (official: batch 8 = 2 groups),
a white background instead of the official view-direction MLP (the random-colour half is the same), both stages
in one call with one optimiser (the official code runs two jobs; its stage 2 cannot run as published because
``voxel_grid.py`` sets ``training = False`` before loading the training shapes), no normal-smoothness loss.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import signal
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from .cameras import sample_camera_groups
from . import distributed
from .checkpointing import (atomic_torch_save, capture_rng_state, check_resumable, load_checkpoint,
                            restore_rng_state, training_state)
from .guidance import Guidance
from .losses import albedo_bound_loss, mask_loss, sds_loss, total_loss
from .networks import Detailizer, DetailizerConfig
from .render import render, render_coarse_opacity
from .runlog import RunLog, TrainingInterrupted, stop_on_signals
from .schedules import CurriculumSchedules, Ramp
from .train_config import TrainConfig
from .voxels import upsample_nearest_t, validate_voxels

__all__ = ["TrainConfig", "TrainResult", "TrainingInterrupted", "train_detailizer", "render_losses", "coarse_target",
           "save_preview", "use_bf16_for", "detailizer_config", "make_optimizer"]
logger = logging.getLogger(__name__)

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
    t_min, t_max = sched.t_range(step) if cfg.t_fixed is None else tuple(cfg.t_fixed)
    lam = cfg.lambda_reg_scale * sched.lambda_reg(step)  # scale: the lambda_reg ablation (Table 2)
    form = cfg.stage1_sds_form if cfg.stage1_sds_form and sched.stage(step) == 1 else cfg.sds_form
    sds = sds_loss(form, guidance, out.rgb, cond, cams.c2w.to(out.rgb.device), t_range=(t_min, t_max),
                   guidance_scale=cfg.guidance_scale, generator=gen, weighting=cfg.weighting,
                   recon_std_rescale=cfg.recon_std_rescale, ism_interval=cfg.ism_interval,
                   ism_inversion_steps=cfg.ism_inversion_steps, target_clip=cfg.target_clip)
    reg = mask_loss(out.opacity, m_hat, cfg.mask_outside_weight)
    loss = total_loss(sds.loss, reg, lam)
    info = {"step": step, "stage": sched.stage(step), "loss": float(loss.detach()), "sds": float(sds.loss.detach()),
            "reg": float(reg.detach()), "lambda_reg": lam, "t_min": t_min, "t_max": t_max, "t": sds.t.tolist(),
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


# ----------------------------------------------------------------------------------------- the model and optimiser
def detailizer_config(cfg: TrainConfig) -> DetailizerConfig:
    """The detailizer a run trains (§3.1, with the config's named departures: position planes, coordinate
    features, bounded density, solid interior, shell bias)."""
    return DetailizerConfig(width=cfg.width, factor=cfg.factor, mask_dilate=cfg.mask_dilate,
                            coord_features=cfg.coord_features, density_bias=cfg.density_bias,
                            density_scale=cfg.density_scale, density_activation=cfg.density_activation,
                            pos_grid=cfg.pos_grid, pos_grid_mode=cfg.pos_grid_mode, pos_grid_cell=cfg.pos_grid_cell,
                            solid_interior=cfg.solid_interior, shell_bias=cfg.shell_bias)


def plane_lr(cfg: TrainConfig, step: int) -> float:
    """The position planes' lr at ``step``: ``pos_grid_lr`` through stage 1, then linear to
    ``pos_grid_lr * pos_grid_lr_end`` at the last step (an experiment; the default 1 = constant, as shipped)."""
    last = max(cfg.steps - 1, cfg.stage1_steps)
    return cfg.pos_grid_lr * Ramp(cfg.stage1_steps, 1.0, cfg.pos_grid_lr_end, last)(step)


def make_optimizer(model: Detailizer, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over G_d (lr), G_a (lr * albedo_lr_mult) and the position planes (pos_grid_lr, no weight decay)."""
    groups = [{"params": list(model.G_d.parameters()), "lr": cfg.lr},
              {"params": list(model.G_a.parameters()), "lr": cfg.lr * cfg.albedo_lr_mult}]
    if cfg.pos_grid:
        groups.append({"params": [model.pos_density, model.pos_albedo], "lr": cfg.pos_grid_lr, "weight_decay": 0.0})
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps, weight_decay=cfg.weight_decay)


# ----------------------------------------------------------------------------------------- the run
def use_bf16_for(cfg: TrainConfig, device: torch.device) -> bool:
    """Resolve ``cfg.bf16`` (None = auto: native bf16 on this CPU, or CUDA with bf16 support)."""
    if cfg.bf16 is not None:
        return bool(cfg.bf16)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    from .fast.fastpath import choose_path, BF16_PATH

    return choose_path(None) == BF16_PATH


def cnn_layout(device: torch.device) -> torch.memory_format:
    """The CNNs' memory format in training: channels_last_3d on the CPU, where oneDNN's fast 3D kernels want it
    (bf16, and fp32 too: both CNNs' forward + backward ~1.2x faster on an AVX2 CPU), else the default."""
    return torch.channels_last_3d if device.type == "cpu" else torch.contiguous_format


def _load_shapes(cfg: TrainConfig, shapes) -> torch.Tensor:
    """Stage-2 training set ``shapes`` as (S, 1, k, k, k) float."""
    if shapes is None:
        raise ValueError("stage 2 needs coarse training shapes: pass shapes=[...] (k, k, k) bool arrays, or call "
                         "artdeco_lite.train_detailizer, which loads the toy world's shipped training set")
    arr = [validate_voxels(s, name=f"shapes[{i}]") for i, s in enumerate(shapes)]
    if not arr:
        raise ValueError("shapes is empty; stage 2 needs at least one coarse training shape")
    if any(a.shape != (cfg.k,) * 3 for a in arr):
        raise ValueError(f"every training shape must be ({cfg.k},)*3 to match TrainConfig.k; got "
                         f"{sorted({a.shape for a in arr})}")
    return torch.from_numpy(np.stack(arr).astype(np.float32))[:, None]


RESUME_MAY_DIFFER = ("preview_every", "checkpoint_every", "out_dir", "num_threads", "tensorboard")  # not the maths


def train_detailizer(config: TrainConfig, guidance: Guidance, shapes=None, resume: bool | str = False,
                     progress: bool = True, stop_at: int | None = None, stage1_shape=None) -> TrainResult:
    """Train a detailizer for ``config.prompt`` (paper §3.4: stage 1 on one simple shape, then stage 2 on all).

    Parameters
    ----------
    config : TrainConfig
    guidance : Guidance
        The frozen 2D prior (toy MVDream, GaussianGuidance, ...). It is moved to ``config.device``, put in eval
        mode and its parameters get ``requires_grad = False``.
    shapes : sequence of (k, k, k) bool arrays
        Stage-2 training set (needed when stage 2 runs). :func:`artdeco_lite.train_detailizer`
        (:mod:`artdeco_lite.toy.training`) fills it with the toy world's shipped training split.
    stage1_shape : (k, k, k) bool array
        The one simple shape of stage 1 (needed when stage 1 runs); the toy version uses ``simple_shape(category)``.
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

    Raises
    ------
    TrainingInterrupted (a KeyboardInterrupt)
        With ``out_dir`` set, SIGINT (Ctrl-C) or SIGTERM stops the run after the current step, writes
        ``out_dir/checkpoint.pt`` first, and raises this (``.step``, ``.checkpoint``); ``resume=True`` continues.

    With ``out_dir`` set the run folder also gets ``config.json`` (the resolved config) and ``metrics.jsonl`` (one
    line per step), see :mod:`artdeco_lite.runlog`.
    """
    if config.num_threads is None:
        return _train(config, guidance, shapes, resume, progress, stop_at, stage1_shape)
    before = torch.get_num_threads()
    torch.set_num_threads(int(config.num_threads))
    try:
        return _train(config, guidance, shapes, resume, progress, stop_at, stage1_shape)
    finally:
        torch.set_num_threads(before)


def _train(config, guidance, shapes, resume, progress, stop_at, stage1_shape) -> TrainResult:
    from tqdm.auto import tqdm

    cfg = config
    device = cfg.torch_device  # "auto": CUDA where there is one
    ctx = distributed.setup(device)  # several processes (torchrun): rank / world size; else a one-process no-op
    out_dir = Path(cfg.out_dir) if cfg.out_dir is not None else None
    sched = CurriculumSchedules(cfg.steps, cfg.stage1_steps)
    simple = None
    if sched.stage1_steps > 0 and not cfg.one_stage:
        if stage1_shape is None:
            raise ValueError("stage 1 needs its one simple coarse shape: pass stage1_shape=(k, k, k) bool array, or "
                             "call artdeco_lite.train_detailizer, which uses the toy world's simple_shape(category)")
        simple = torch.from_numpy(validate_voxels(stage1_shape, name="stage1_shape").astype(np.float32))[None, None]
        if simple.shape[-3:] != (cfg.k,) * 3:
            raise ValueError(f"stage1_shape must be ({cfg.k},)*3 to match TrainConfig.k; got {tuple(simple.shape[-3:])}")
    train_set = _load_shapes(cfg, shapes) if cfg.one_stage or sched.stage1_steps < cfg.steps else None

    guidance.to(device).eval().requires_grad_(False)
    cond = guidance.encode_prompt([cfg.prompt]).to(device)
    torch.manual_seed(cfg.seed)  # network init
    model = Detailizer(detailizer_config(cfg)).to(device)
    use_bf16 = use_bf16_for(cfg, device)
    layout = cnn_layout(device)
    model.to(memory_format=layout)
    distributed.broadcast_parameters(model, ctx)  # every rank starts from rank 0's weights
    opt = make_optimizer(model, cfg)
    gen = torch.Generator().manual_seed(distributed.rank_seed(cfg.seed, ctx))  # each rank its own shapes/cameras
    step, history = 0, []
    if resume:
        if out_dir is None and resume is True:
            raise ValueError("resume=True needs TrainConfig.out_dir (where checkpoint.pt lives) or a path")
        path = Path(resume) if not isinstance(resume, bool) else out_dir / "checkpoint.pt"
        ck = load_checkpoint(path)
        saved = {**dataclasses.asdict(TrainConfig()), **ck["config"]}  # fields newer than the file: defaults
        check_resumable(saved, dataclasses.asdict(cfg), path, RESUME_MAY_DIFFER)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step, history = int(ck["step"]), list(ck["history"])
        restore_rng_state(distributed.rank_rng_state(ck, ctx, path), gen)

    def write_checkpoint(s):
        if out_dir is not None:
            ranks = distributed.gather_rng_states(capture_rng_state(gen), ctx)  # collective: every rank's RNG
            if ctx.is_main:  # one writer
                atomic_torch_save({**training_state(dataclasses.asdict(cfg), model, opt, gen, s, history), **ranks},
                                  out_dir / "checkpoint.pt")

    last = min(cfg.steps, stop_at) if stop_at is not None else cfg.steps
    logger.info("training %r: steps %d-%d of %d%s", cfg.prompt, step + 1, last, cfg.steps,
                f", run folder {out_dir}" if out_dir is not None else "")
    bar = tqdm(range(step, last), initial=step, total=cfg.steps, disable=not progress or not ctx.is_main, desc="SDS",
               leave=True)
    model.train()
    preview, done = None, step
    with contextlib.ExitStack() as stack:
        # out_dir/config.json + metrics.jsonl (+ TensorBoard), from rank 0: artdeco_lite.runlog
        log = RunLog(out_dir, dataclasses.asdict(cfg), history, cfg.tensorboard) \
            if out_dir is not None and ctx.is_main else None
        if log is not None:
            stack.callback(log.close)
        stop = stack.enter_context(stop_on_signals(enabled=out_dir is not None))  # Ctrl-C/SIGTERM: finish the step
        for s in bar:
            t0 = time.perf_counter()
            if sched.stage(s) == 1 and not cfg.one_stage:  # stage 1: the one simple shape
                v, idx = simple, -1
            else:
                idx = int(torch.randint(train_set.shape[0], (), generator=gen))
                v = train_set[idx:idx + 1]
            v = v.to(device).contiguous(memory_format=layout)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
                fields = model(v)
            loss, info, rgb, op, m_hat = render_losses(fields.density.float(), fields.albedo.float(), fields.mask,
                                                       coarse_target(v, fields.mask, cfg), guidance, cond, cfg,
                                                       sched, s, gen)
            if cfg.albedo_logit_bound:  # experiment: a restoring force on saturating albedo logits
                pen = albedo_bound_loss(fields.albedo, fields.mask, cfg.albedo_logit_bound)
                loss = loss + cfg.albedo_bound_weight * pen
                info["albedo_bound"] = float(pen.detach())
            if cfg.pos_grid:  # group 2: the planes (make_optimizer)
                opt.param_groups[2]["lr"] = plane_lr(cfg, s)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            distributed.average_gradients(model, ctx)  # several processes: mean gradient over the ranks
            opt.step()
            distributed.average_scalars(info, ("loss", "sds", "reg", "grad_norm"), ctx)  # logged: mean over ranks
            info.update(shape=idx, time_s=time.perf_counter() - t0)
            history.append(info)
            done = s + 1
            if log is not None:
                log.log(info)
            bar.set_postfix(stage=info["stage"], sds=f"{info['sds']:.3g}", reg=f"{info['reg']:.3g}",
                            lam=f"{info['lambda_reg']:.3g}", refresh=False)
            preview = (rgb, op, m_hat, f"step {s + 1}/{cfg.steps} stage {info['stage']}  {cfg.prompt!r}")
            if out_dir is not None and ctx.is_main and cfg.preview_every and (s + 1) % cfg.preview_every == 0:
                save_preview(out_dir / f"preview_{s + 1:06d}.png", *preview)
            if ctx.active and out_dir is not None:  # a signal that reached one rank stops them all at this step
                flag = {"stop": float(stop.requested)}
                distributed.average_scalars(flag, ("stop",), ctx)
                stop.signum = stop.signum or (signal.SIGTERM if flag["stop"] > 0 else None)
            if stop.requested:
                break
            if cfg.checkpoint_every and (s + 1) % cfg.checkpoint_every == 0 and s + 1 < last:
                write_checkpoint(s + 1)
        bar.close()
    write_checkpoint(done)
    if stop.requested:  # after a whole step and its checkpoint: resume continues bit-identically
        raise TrainingInterrupted(done, out_dir / "checkpoint.pt" if out_dir is not None else None, stop.signum)
    model.eval().to(memory_format=torch.contiguous_format)
    model.metadata.update(prompt=cfg.prompt, category=cfg.category_list[0], categories=list(cfg.category_list),
                          k=cfg.k, steps=last, seed=cfg.seed)
    if out_dir is not None and ctx.is_main:
        if preview is not None:
            save_preview(out_dir / f"preview_{last:06d}.png", *preview)
        if last == cfg.steps:
            model.save(out_dir / "detailizer.pt")
    return TrainResult(model.cpu() if device.type != "cpu" else model, history)
