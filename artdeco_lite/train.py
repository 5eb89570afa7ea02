"""Training a detailizer with SDS + the mask loss and the two-stage curriculum (paper §3.2-3.4).

One training step (:func:`render_losses` does steps 3-5; the per-shape baseline reuses it)::

    1. pick a coarse shape v: stage 1 -> the category's one simple shape; stage 2 -> a random training shape
    2. v_d, v_a = Detailizer(v)                            (§3.1, density masked by v_m)
    3. sample one group of 4 MVDream cameras; background = random colour (p = 0.5) else white
    4. x_i, m_i = R(v_d, v_a; c_i);  m_hat_i = R(coarse voxels at density 100; c_i)
    5. L = L_SDS(x; prompt, c, t) + lambda_reg(step) * mean((m - m_hat)^2)      Eq. (1)-(3)
    6. AdamW step

:func:`train_step` is one such step; :func:`train_detailizer` loops it with the run folder
(:class:`artdeco_lite.runlog.RunFolder`: checkpoint, log, previews, signals, resume). Its config,
:class:`TrainConfig` (:mod:`artdeco_lite.train_config`), defaults to the paper's method at a CPU scale; the shipped
detailizers were trained with ``TrainConfig.preset("toy")``.

Deliberate departures from the official code, for a laptop CPU:
a fixed 64^2 render (official: 64^2 -> 128^2 -> 256^2), one camera group per step (official: batch 8 = 2 groups),
a white background instead of the official view-direction MLP (the random-colour half is the same), both stages
in one call with one optimiser (the official code runs two jobs; its stage 2 cannot run as published because
``voxel_grid.py`` sets ``training = False`` before loading the training shapes), no normal-smoothness loss.

Geometry v2, off by default, on in ``configs/toy_v2.json``: ``sds.normal_weight > 0`` also renders the
camera-space normal map (``render(normals=True)``) and adds ``normal_weight * L_SDS(normal map)`` with the prior's
"normal" kind (DEPARTURE: the paper distils albedo renders only; the gradient of that term reaches G_d alone);
``zoom_p > 0`` makes some camera groups zoom-in groups (:func:`artdeco_lite.cameras.sample_zoom_group`), whose fovy and
look-at the prior reads through its view condition. Both need a prior that has learned them (the toy prior v2).
"""
from __future__ import annotations

import logging
import time
from typing import NamedTuple

import numpy as np
import torch

from . import distributed
from .cameras import (Cameras, sample_camera_group, sample_camera_groups, sample_zoom_group, surface_points,
                      view_condition)
from .checkpointing import check_resumable
from .guidance import Guidance
from .losses import MaskLossConfig, mask_loss, sds_loss, total_loss
from .networks import Detailizer
from .render import render, render_coarse_opacity
from .runlog import RunFolder, TrainingInterrupted, save_preview
from .schedules import CurriculumSchedules
from .train_config import TrainConfig, dotted
from .voxels import upsample_nearest_t, validate_voxels

__all__ = ["TrainConfig", "TrainResult", "StepOutput", "TrainingShapes", "TrainingInterrupted", "train_detailizer",
           "train_step", "render_losses", "coarse_target", "save_preview", "use_bf16_for", "make_optimizer",
           "sample_cameras", "check_guidance"]
logger = logging.getLogger(__name__)


class TrainResult(NamedTuple):
    """``detailizer, history = train_detailizer(...)``; also ``result.detailizer``."""

    detailizer: Detailizer
    history: list


# ----------------------------------------------------------------------------------------- one step
def coarse_target(v: torch.Tensor, mask: torch.Tensor, cfg: MaskLossConfig) -> torch.Tensor:
    """The (B, 1, K, K, K) binary grid whose render is m_hat of Eq. (2): the structure mask v_m ``mask`` (official
    code, ``cfg.target = "structure_mask"``) or the coarse voxels ``v`` (B, 1, k, k, k), nearest-upsampled (paper
    text: "the rendered mask from the input coarse voxels", ``"coarse"``)."""
    return upsample_nearest_t(v, mask.shape[-1] // v.shape[-1]) if cfg.target == "coarse" else mask


def check_guidance(cfg: TrainConfig, guidance: Guidance) -> None:
    """The geometry-v2 fields need a prior that has learned them: normal SDS its "normal" render kind, zoom-in groups
    its view condition (a real MVDream has neither). A one-line ValueError otherwise."""
    if cfg.sds.normal_weight > 0 and "normal" not in guidance.render_kinds:
        raise ValueError(f"sds.normal_weight = {cfg.sds.normal_weight} needs a prior that has learned normal maps; "
                         f"this one ({type(guidance).__name__}) has the render kinds {guidance.render_kinds} "
                         "(train the toy prior v2: scripts/train_toy_prior.py --kinds albedo,normal)")
    if cfg.zoom_p > 0 and not guidance.view_condition:
        raise ValueError(f"zoom_p = {cfg.zoom_p} needs a prior with a view condition (fovy, look-at); this one "
                         f"({type(guidance).__name__}) has none (the toy prior v2: --view-condition)")


def sample_cameras(cfg: TrainConfig, num_views: int, target: torch.Tensor, gen: torch.Generator) -> Cameras:
    """Step 3's ``cfg.n_groups`` camera groups: official MVDream groups, each a zoom-in group with probability
    ``cfg.zoom_p`` around a random surface voxel of ``target`` (1, 1, K, K, K) (``zoom_p = 0``: exactly
    :func:`~artdeco_lite.cameras.sample_camera_groups`, the same draws)."""
    if cfg.zoom_p == 0:
        return sample_camera_groups(gen, cfg.n_groups, n_views=num_views)
    groups, pts = [], None
    for _ in range(cfg.n_groups):
        if float(torch.rand((), generator=gen)) < cfg.zoom_p:
            pts = surface_points(target[0, 0].detach().cpu() > 0.5) if pts is None else pts
            look_at = pts[int(torch.randint(len(pts), (), generator=gen))]
            groups.append(sample_zoom_group(gen, look_at, num_views, cfg.zoom_range))
        else:
            groups.append(sample_camera_group(gen, num_views))
    return Cameras.cat(groups)


def render_losses(density, albedo, occupancy, target, guidance: Guidance, cond, cfg: TrainConfig,
                  sched: CurriculumSchedules, step: int, gen: torch.Generator):
    """Steps 3-5 of a training step for one shape's fields.

    density (1,1,K,K,K), albedo (1,3,K,K,K), occupancy (1,1,K,K,K) = where density may be non-zero (v_m),
    target (1,1,K,K,K) binary coarse grid. Returns (loss, info dict, rgb (N,3,H,W), opacity, coarse opacity).
    With ``cfg.sds.normal_weight > 0`` (on this step: ``step % normal_every == 0``) the loss has the normal-map SDS
    term too and ``info`` its ``sds_normal`` and ``t_normal``.
    """
    check_guidance(cfg, guidance)
    cams = sample_cameras(cfg, guidance.num_views, target, gen)
    white = torch.ones(3)
    bg = torch.rand(3, generator=gen) if float(torch.rand((), generator=gen)) < cfg.random_background_p else white
    H = W = cfg.render_size
    normal_step = cfg.sds.normal_weight > 0 and step % cfg.sds.normal_every == 0
    out = render(density, albedo, cams, H, W, n_samples=cfg.n_samples, stratified=True, generator=gen,
                 background=bg, occupancy=occupancy, normals=normal_step)  # normal map on white
    with torch.no_grad():
        m_hat = render_coarse_opacity(target, cams, H, W, n_samples=cfg.n_samples)
    t_min, t_max = cfg.sds.t_range if cfg.sds.t_range is not None else sched.t_range(step)
    lam = cfg.mask_loss.lambda_reg_scale * sched.lambda_reg(step)  # scale: the lambda_reg ablation (Table 2)
    view = view_condition(cams).to(out.rgb.device) if guidance.view_condition else None  # (N, 4) fovy, look-at
    c2w = cams.c2w.to(out.rgb.device)
    sds = sds_loss(guidance.conditioned("albedo", view), out.rgb, cond, c2w, cfg.sds, (t_min, t_max), gen)  # Eq. (1)
    reg = mask_loss(out.opacity, m_hat, cfg.mask_loss.outside_weight)  # Eq. (2)
    loss = total_loss(sds.loss, reg, lam)  # Eq. (3)
    info = {"step": step, "stage": sched.stage(step), "loss": None, "sds": float(sds.loss.detach()),
            "reg": float(reg.detach()), "lambda_reg": lam, "t_min": t_min, "t_max": t_max, "t": sds.t.tolist(),
            "grad_norm": sds.grad_norm}
    if normal_step:  # DEPARTURE: the same SDS form on the normal map too, same t range, the prior's normal kind
        sds_n = sds_loss(guidance.conditioned("normal", view), out.normal, cond, c2w, cfg.sds, (t_min, t_max), gen)
        loss = loss + cfg.sds.normal_weight * sds_n.loss
        info.update(sds_normal=float(sds_n.loss.detach()), t_normal=sds_n.t.tolist())
    info["loss"] = float(loss.detach())
    return loss, info, out.rgb.detach(), out.opacity.detach(), m_hat


class TrainingShapes(NamedTuple):
    """The coarse shapes of the curriculum (§3.4): stage 1's one simple shape (1, 1, k, k, k) and stage 2's training
    set (S, 1, k, k, k); either is None where the run has no such stage."""

    simple: torch.Tensor | None
    train_set: torch.Tensor | None

    def pick(self, cfg: TrainConfig, sched: CurriculumSchedules, step: int, gen: torch.Generator):
        """Step 1: stage 1 -> (the simple shape, -1); stage 2 (or ``one_stage``) -> (a random training shape, index)."""
        if sched.stage(step) == 1 and not cfg.one_stage:
            return self.simple, -1
        idx = int(torch.randint(self.train_set.shape[0], (), generator=gen))
        return self.train_set[idx:idx + 1], idx


class StepOutput(NamedTuple):
    """What :func:`train_step` returns: the step's log dict and the views for a preview."""

    info: dict  # step, stage, loss, sds, reg, lambda_reg, t_min, t_max, t, grad_norm, shape, time_s
    rgb: torch.Tensor  # (N, 3, H, W) the rendered views x_i
    opacity: torch.Tensor  # (N, 1, H, W) their opacity m_i
    m_hat: torch.Tensor  # (N, 1, H, W) the coarse target's opacity


def train_step(model: Detailizer, opt: torch.optim.Optimizer, shapes: TrainingShapes, guidance: Guidance, cond,
               cfg: TrainConfig, sched: CurriculumSchedules, step: int, gen: torch.Generator, bf16: bool = False,
               ctx: distributed.DistContext | None = None) -> StepOutput:
    """One training step, steps 1-6 of the module docstring (the step notebook 06 writes out).

    ``cond`` is ``guidance.encode_prompt([cfg.prompt])``; ``gen`` draws the shape, cameras, background, jitter,
    t and noise; ``bf16``: autocast the CNNs; ``ctx``: several processes average their gradients and logged losses.
    """
    t0 = time.perf_counter()
    device = next(model.parameters()).device
    v, idx = shapes.pick(cfg, sched, step, gen)  # 1. the coarse shape v
    v = v.to(device).contiguous(memory_format=cnn_layout(device))
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        fields = model(v)  # 2. v_d, v_a, v_m (§3.1)
    loss, info, rgb, op, m_hat = render_losses(fields.density.float(), fields.albedo.float(), fields.mask,
                                               coarse_target(v, fields.mask, cfg.mask_loss), guidance, cond, cfg,
                                               sched, step, gen)  # 3.-5. cameras, render, Eq. (1)-(3)
    opt.zero_grad(set_to_none=True)  # 6. AdamW
    loss.backward()
    if ctx is not None:
        distributed.average_gradients(model, ctx)  # several processes: mean gradient over the ranks
    opt.step()
    if ctx is not None:
        distributed.average_scalars(info, ("loss", "sds", "reg", "grad_norm"), ctx)  # logged: mean over ranks
    info.update(shape=idx, time_s=time.perf_counter() - t0)
    return StepOutput(info, rgb, op, m_hat)


# ----------------------------------------------------------------------------------------- the model and optimiser
def make_optimizer(model: Detailizer, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW (``cfg.optim``) over G_d and G_a (lr) and the position planes (pos_grid_lr, no weight decay)."""
    o = cfg.optim
    groups = [{"params": list(model.G_d.parameters()), "lr": o.lr}, {"params": list(model.G_a.parameters()), "lr": o.lr}]
    if cfg.detailizer.pos_grid:
        groups.append({"params": [model.pos_density, model.pos_albedo], "lr": o.pos_grid_lr, "weight_decay": 0.0})
    return torch.optim.AdamW(groups, lr=o.lr, betas=tuple(o.betas), eps=o.eps, weight_decay=o.weight_decay)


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


def _grid(cfg: TrainConfig, shape, name: str) -> torch.Tensor:
    arr = validate_voxels(shape, name=name)
    if arr.shape != (cfg.k,) * 3:
        raise ValueError(f"{name} must be ({cfg.k},)*3 to match TrainConfig.k; got {arr.shape}")
    return torch.from_numpy(arr.astype(np.float32))[None]


def training_shapes(cfg: TrainConfig, sched: CurriculumSchedules, shapes, stage1_shape) -> TrainingShapes:
    """Check and stack the run's coarse shapes: the stage-1 ``stage1_shape`` (k, k, k) where stage 1 runs, the
    stage-2 ``shapes`` [(k, k, k), ...] where stage 2 (or ``one_stage``) runs."""
    simple = train_set = None
    if sched.stage1_steps > 0 and not cfg.one_stage:
        if stage1_shape is None:
            raise ValueError("stage 1 needs its one simple coarse shape: pass stage1_shape=(k, k, k) bool array, or "
                             "call artdeco_lite.train_detailizer, which uses the toy world's simple_shape(category)")
        simple = _grid(cfg, stage1_shape, "stage1_shape")[None]
    if cfg.one_stage or sched.stage1_steps < cfg.steps:
        if shapes is None or len(shapes) == 0:
            raise ValueError("stage 2 needs coarse training shapes: pass shapes=[...] (k, k, k) bool arrays, or call "
                             "artdeco_lite.train_detailizer, which loads the toy world's shipped training set")
        train_set = torch.stack([_grid(cfg, s, f"shapes[{i}]") for i, s in enumerate(shapes)])
    return TrainingShapes(simple, train_set)


# ----------------------------------------------------------------------------------------- the run
RESUME_MAY_DIFFER = ("preview_every", "checkpoint_every", "out_dir", "num_threads", "tensorboard")  # not the maths


def train_detailizer(config: TrainConfig, guidance: Guidance, shapes=None, resume: bool | str = False,
                     progress: bool = True, stop_at: int | None = None, stage1_shape=None) -> TrainResult:
    """Train a detailizer for ``config.prompt`` (paper §3.4: stage 1 on one simple shape, then stage 2 on all).

    Parameters
    ----------
    config : TrainConfig
        ``TrainConfig()`` is the paper's method at a CPU scale; ``TrainConfig.preset("toy")`` the shipped recipe.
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
        A checkpoint of an older version (flat config names) resumes too.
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

    With ``out_dir`` set the run folder also gets ``config.json`` (``config.to_dict()``) and ``metrics.jsonl`` (one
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


def _resume(run: RunFolder, resume, cfg: TrainConfig, model, opt, gen) -> tuple[int, list]:
    """(step, history) of the checkpoint ``resume`` names, after checking it was written with the same maths."""
    ck, path = run.load(resume)
    saved = dotted(TrainConfig.from_dict(ck["config"]).to_dict())  # older (flat) configs through the key map
    check_resumable(saved, dotted(cfg.to_dict()), path, RESUME_MAY_DIFFER)
    return run.restore(ck, path, model, opt, gen)


def _train(cfg: TrainConfig, guidance, shapes, resume, progress, stop_at, stage1_shape) -> TrainResult:
    from tqdm.auto import tqdm

    device = cfg.torch_device  # "auto": CUDA where there is one
    ctx = distributed.setup(device)  # several processes (torchrun): rank / world size; else a one-process no-op
    sched = CurriculumSchedules(cfg.steps, cfg.stage1_steps)
    data = training_shapes(cfg, sched, shapes, stage1_shape)
    guidance.to(device).eval().requires_grad_(False)
    cond = guidance.encode_prompt([cfg.prompt]).to(device)
    torch.manual_seed(cfg.seed)  # network init
    model = Detailizer(cfg.detailizer).to(device).to(memory_format=cnn_layout(device))
    distributed.broadcast_parameters(model, ctx)  # every rank starts from rank 0's weights
    opt, bf16 = make_optimizer(model, cfg), use_bf16_for(cfg, device)
    gen = torch.Generator().manual_seed(distributed.rank_seed(cfg.seed, ctx))  # each rank its own shapes/cameras
    run = RunFolder(cfg.out_dir, cfg.to_dict(), ctx, cfg.tensorboard)
    step, history = _resume(run, resume, cfg, model, opt, gen) if resume else (0, [])
    last = min(cfg.steps, stop_at) if stop_at is not None else cfg.steps
    logger.info("training %r: steps %d-%d of %d%s", cfg.prompt, step + 1, last, cfg.steps,
                f", run folder {run.dir}" if run.dir is not None else "")
    bar = tqdm(range(step, last), initial=step, total=cfg.steps, disable=not progress or not ctx.is_main, desc="SDS",
               leave=True)
    model.train()
    views, done = None, step
    with run.open(history):
        for s in bar:
            out = train_step(model, opt, data, guidance, cond, cfg, sched, s, gen, bf16, ctx)
            history.append(out.info)
            done = s + 1
            run.log(out.info)
            bar.set_postfix(stage=out.info["stage"], sds=f"{out.info['sds']:.3g}", reg=f"{out.info['reg']:.3g}",
                            lam=f"{out.info['lambda_reg']:.3g}", refresh=False)
            views = (out.rgb, out.opacity, out.m_hat, f"step {done}/{cfg.steps} stage {out.info['stage']}  "
                                                      f"{cfg.prompt!r}")
            run.preview(done, views, cfg.preview_every)
            if run.agree_to_stop():
                break
            if cfg.checkpoint_every and done % cfg.checkpoint_every == 0 and done < last:
                run.save_checkpoint(done, model, opt, gen, history)
        bar.close()
    run.save_checkpoint(done, model, opt, gen, history)
    if run.stopped:  # after a whole step and its checkpoint: resume continues bit-identically
        raise run.interrupted(done)
    model.eval().to(memory_format=torch.contiguous_format)
    model.metadata.update(prompt=cfg.prompt, category=cfg.category_list[0], categories=list(cfg.category_list),
                          k=cfg.k, steps=last, seed=cfg.seed)
    run.preview(last, views)
    if last == cfg.steps:
        run.save_detailizer(model)
    return TrainResult(model.cpu() if device.type != "cpu" else model, history)
