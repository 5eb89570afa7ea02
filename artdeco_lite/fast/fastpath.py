"""Fast CPU inference for the detailizer: bf16 kernels, channels_last_3d, cropping and sparse fine layers.

Used by :meth:`artdeco_lite.networks.Detailizer.detailize` (the editor and the demo); training
(:meth:`Detailizer.forward`) never goes through here (it uses trick 1 and 2 through ``TrainConfig.bf16``).
Four independent tricks:

1. **bf16 autocast** (``torch.autocast("cpu", dtype=torch.bfloat16)``): on CPUs with AVX512-BF16 / AMX the
   oneDNN 3D convolutions run several times faster than fp32. Chosen automatically where the CPU has such
   instructions; ``ARTDECO_DISABLE_BF16=1`` forces fp32 everywhere. Outputs differ from fp32 by bf16 rounding
   (about 3 significant digits), which is far below what changes a thresholded shape.
2. **channels_last_3d** memory format, the layout oneDNN's fast kernels want (no reorders per layer).
3. **Cropping** (exact): the CNNs are fully convolutional with a receptive field of ``r`` coarse voxels
   (r = 9 for the official layout). Outputs inside the mask depend only on inputs within r coarse voxels of the
   mask's support, so running the networks on that bounding box plus an r-voxel margin (clamped to the grid, where
   the crop border *is* the grid border and the zero padding is the same) gives the same values inside the mask.
   The crop is in whole coarse voxels, so the two x2 transposed convolutions stay aligned (a shift by one
   coarse voxel shifts the output by exactly 4 fine voxels).
4. **Sparse fine layers** (exact): only the voxels inside the mask are ever used (density = G_d * v_m; albedo
   only matters where there is density), and the four fine layers have small receptive fields, so walking the
   layers backwards gives, per layer, the few voxels the masked outputs depend on (15-30 % of the 64^3 / 128^3
   grids for the shipped categories). They run as gather + GEMM (``sparse_plan`` / ``sparse_forward`` in
   :mod:`artdeco_lite.fast.sparse_cnn`). Pays at widths >= 16 (the paper's w = 64: ~3x over the dense bf16 convs);
   at the toy w = 8 the GEMMs are too narrow and the dense convs win.

Departure from the paper: none in the maths; this is an implementation detail of inference only.
"""
from __future__ import annotations

import contextlib
import functools
import os
import threading
import time
from typing import NamedTuple

import torch
import torch.nn.functional as F

from .sparse_cnn import SparsePlan, sparse_forward, sparse_plan
from ..heads import compose, solid_floor
from ..voxels import dilate_t, downsample_max_t

__all__ = ["BF16_PATH", "FP32_PATH", "bf16_disabled", "bf16_is_fast", "choose_path", "describe", "measured_peak",
           "crop_box", "SparsePlan", "sparse_plan", "sparse_forward", "SPARSE_MIN_WIDTH", "SPARSE_MAX_FILL", "FastOutput",
           "wanted_outputs", "plan_on", "paste_heads", "run_detailizer"]

BF16_PATH = "bf16+channels_last"
FP32_PATH = "fp32"
ENV_DISABLE = "ARTDECO_DISABLE_BF16"


def bf16_disabled() -> bool:
    """True when the environment variable ``ARTDECO_DISABLE_BF16`` is set to 1/true/yes (read on every call)."""
    return os.environ.get(ENV_DISABLE, "").strip().lower() in ("1", "true", "yes", "on")


@functools.lru_cache(maxsize=1)
def _cpu_bf16_flags() -> tuple[str, ...]:
    """The bf16-related CPU flags from /proc/cpuinfo (Linux); () where that file does not exist."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return tuple(sorted(flags & {"avx512_bf16", "amx_bf16", "amx_tile"}))
    except OSError:
        pass
    return ()


@functools.lru_cache(maxsize=1)
def bf16_is_fast() -> bool:
    """Whether this CPU has native bf16 matrix instructions that oneDNN uses (AVX512-BF16 or AMX).

    ``torch.ops.mkldnn._is_mkldnn_bf16_supported()`` only says bf16 *works* (it may be emulated and slow on plain
    AVX512), so we also ask for the instruction flags. Not cached against the environment switch (see
    :func:`choose_path`).
    """
    try:
        supported = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        supported = False
    return supported and bool({"avx512_bf16", "amx_bf16"} & set(_cpu_bf16_flags()))


def choose_path(fast: bool | None = None) -> str:
    """Which kernels to use: ``fast=True`` -> bf16, ``False`` -> fp32, ``None`` -> bf16 where it is fast.

    ``ARTDECO_DISABLE_BF16=1`` forces :data:`FP32_PATH` whatever ``fast`` says.
    """
    if fast not in (True, False, None):
        raise ValueError(f"fast must be True, False or None (auto); got {fast!r}")
    if bf16_disabled() or fast is False:
        return FP32_PATH
    if fast is None and not bf16_is_fast():
        return FP32_PATH
    return BF16_PATH


def describe() -> str:
    """One line: torch version, threads, CPU capability, bf16 flags, environment switch, and the auto path."""
    try:
        cap = torch.backends.cpu.get_cpu_capability()
    except AttributeError:  # older torch
        cap = "unknown"
    flags = ",".join(_cpu_bf16_flags()) or "none"
    env = os.environ.get(ENV_DISABLE, "unset")
    return (f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU capability {cap}, "
            f"bf16 flags {flags}, bf16 fast: {'yes' if bf16_is_fast() else 'no'}, {ENV_DISABLE}={env} "
            f"-> auto path: {choose_path(None)}")


def measured_peak(repeats: int = 3) -> dict:
    """This CPU's measured throughput on the current torch thread count, in the dtype the fast path runs here
    (bf16 where :func:`choose_path` picks it, else fp32): GMAC per CPU second (best of ``repeats``; with one thread
    robust to other jobs) of a 2048^3 GEMM and a 3^3 conv 256 -> 256 at 16^3 (channels_last_3d) -- the kernels
    the fast path runs. For rooflines (benchmarks/): ``{"dtype", "gemm", "conv", "peak"}``, peak = the larger."""
    dtype = torch.bfloat16 if choose_path(None) == BF16_PATH else torch.float32
    a, b = torch.randn(2048, 2048).to(dtype), torch.randn(2048, 2048).to(dtype)
    x = torch.randn(1, 256, 16, 16, 16).to(dtype).contiguous(memory_format=torch.channels_last_3d)
    w = torch.randn(256, 256, 3, 3, 3).to(dtype).contiguous(memory_format=torch.channels_last_3d)

    def best(fn, macs):
        fn()  # warm-up: oneDNN primitive creation
        ts = []
        for _ in range(repeats):
            t0 = time.process_time()
            fn()
            ts.append(time.process_time() - t0)
        return macs / max(min(ts), 1e-9) / 1e9

    with torch.inference_mode():
        gemm = best(lambda: a @ b, 2048 ** 3)
        conv = best(lambda: F.conv3d(x, w, padding=1), 16 ** 3 * 27 * 256 * 256)
    return dict(dtype=str(dtype).replace("torch.", ""), gemm=gemm, conv=conv, peak=max(gemm, conv))


def crop_box(mask: torch.Tensor, factor: int, margin: int) -> tuple[tuple[int, int], ...] | None:
    """Coarse-voxel crop ``((x0, x1), (y0, y1), (z0, z1))`` covering the mask's support plus ``margin``.

    Args:
        mask: (1, 1, K, K, K) structure mask, on any device.
        factor: K / k.
        margin: receptive-field radius in coarse voxels.
    Returns:
        The box clamped to [0, k), or None where the mask is empty.
    """
    coarse = downsample_max_t(mask, factor)[0, 0] > 0  # (k, k, k) coarse cells touched by the mask
    idx = coarse.nonzero()  # (n, 3), on the mask's device (no .numpy(): CUDA tensors work too)
    if idx.shape[0] == 0:
        return None
    k = coarse.shape[0]
    lo, hi = (idx.amin(0) - margin).tolist(), (idx.amax(0) + 1 + margin).tolist()
    return tuple((max(0, int(a)), min(k, int(b))) for a, b in zip(lo, hi))


# ----------------------------------------------------------------------------------------- the inference forward
SPARSE_MIN_WIDTH = 16  # auto: from this width on the sparse fine layers always win (measured, 2 cores)
SPARSE_MAX_FILL = 0.1  # auto, narrower nets: sparse while the mask fills < 10 % of the crop (w=8: 2x at k=32 chairs)


_LAYOUT_LOCK = threading.Lock()
_LAYOUT_USERS: dict[int, int] = {}  # id(model) -> calls inside _kernels now (several threads may share a model)


@contextlib.contextmanager
def _kernels(model: torch.nn.Module, path: str):
    """Autocast + channels_last weights for the dense bf16 forward; restores the weights' layout afterwards.

    Reentrant: the first of several concurrent calls on one model switches the layout, the last switches it back
    (the layout changes no value, only which kernels run).
    """
    if path != BF16_PATH:
        yield
        return
    with _LAYOUT_LOCK:
        if _LAYOUT_USERS.get(id(model), 0) == 0:
            model.to(memory_format=torch.channels_last_3d)
        _LAYOUT_USERS[id(model)] = _LAYOUT_USERS.get(id(model), 0) + 1
    try:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            yield
    finally:
        with _LAYOUT_LOCK:
            _LAYOUT_USERS[id(model)] -= 1
            if _LAYOUT_USERS[id(model)] == 0:
                del _LAYOUT_USERS[id(model)]
                model.to(memory_format=torch.contiguous_format)


class FastOutput(NamedTuple):
    """What :func:`run_detailizer` returns: the fields and how they were computed (per call, nothing on the model)."""

    density: torch.Tensor  # (1, 1, K, K, K) float32
    albedo: torch.Tensor  # (1, 3, K, K, K) float32, 0 outside what was computed
    path: str  # BF16_PATH or FP32_PATH
    crop: tuple | None  # the coarse box ((x0, x1), (y0, y1), (z0, z1)) the CNNs ran on; None = the whole grid
    sparse: bool  # whether the fine layers ran only where the mask's outputs depend on them


def wanted_outputs(m: torch.Tensor) -> torch.Tensor:
    """The fine voxels the sparse path computes: (1, 1, X, Y, Z) mask -> (X, Y, Z) bool, the mask and one fine voxel
    around it. The renderer interpolates trilinearly, so a sample at the mask's edge reads the albedo of its
    neighbours outside; 0 there would darken every edge."""
    return dilate_t((m > 0).float())[0, 0] > 0


def plan_on(need: torch.Tensor, device) -> SparsePlan:
    """:func:`sparse_plan` of ``need`` (X, Y, Z) bool, built on the CPU and moved to ``device``."""
    return SparsePlan(*(t.to(device) for t in sparse_plan(need.cpu())))


def paste_heads(model, density: torch.Tensor, albedo: torch.Tensor, plan: SparsePlan, d: torch.Tensor,
                a: torch.Tensor, v_in: torch.Tensor, m_in: torch.Tensor, offset) -> None:
    """The heads (:func:`artdeco_lite.heads.compose`) at the plan's outputs, written into the whole-grid fields.

    ``density`` (1, 1, K, K, K), ``albedo`` (1, C, K, K, K), both zero at the plan's outputs so far, written in
    place; ``d`` (N, 1), ``a`` (N, C) pre-activation outputs at ``plan.out`` (crop-local fine indices); ``v_in``
    (1, 1, a, b, c) / ``m_in`` (1, 1, 4a, 4b, 4c) the crop's occupancy and mask; ``offset`` the crop's corner in
    fine voxels. The solid floor is computed on the crop and read at the same points: it is non-zero only inside
    the upsampled coarse shape, which the plan's outputs (the mask and one voxel around it) cover."""
    cfg = model.config
    local = tuple(plan.out.T)  # crop-local fine indices of the N outputs
    p = tuple((plan.out + plan.out.new_tensor(offset)).T)  # absolute fine indices
    inside = v_in[0, 0][tuple((plan.out // cfg.factor).T)].float()[None, None]  # (1, 1, N): coarse occupied
    floor = solid_floor(cfg, v_in)
    dens, alb = compose(cfg, d.T[None], a.T[None], p, m_in[0, 0][local][None, None], inside,
                        None if floor is None else floor[0, 0][local][None, None], model.planes())  # (1, C, N)
    density[0, 0][p] = dens[0, 0]
    albedo[0].permute(1, 2, 3, 0)[p] = alb[0].T


def run_detailizer(model, v: torch.Tensor, fast: bool | None = None, crop: bool = True,
                   sparse: bool | None = None) -> FastOutput:
    """Inference forward of a :class:`~artdeco_lite.networks.Detailizer` on one grid.

    Reentrant: every per-call value is a local (one model may serve several threads). Any device: on CUDA the
    kernels are fp32 (the bf16 autocast here is oneDNN's, CPU-only), the crop is computed on the device, and the
    sparse index plan on the CPU, then moved.

    Args:
        model: the detailizer (already in eval mode; call under ``torch.inference_mode``).
        v: (1, 1, k, k, k) float occupancy, on the model's device.
        fast: kernels, see :func:`choose_path`.
        crop: run on the mask's bounding box + receptive field only (exact inside the mask).
        sparse: evaluate the four fine layers only where the mask's outputs depend on them (exact inside the
            mask and one fine voxel around it, which the renderer's trilinear reads see; albedo is 0 beyond). None: with ``crop`` where
            it pays (CPU, and width >= SPARSE_MIN_WIDTH, or the recipe's position planes / coordinate features, or
            the mask fills < SPARSE_MAX_FILL of the crop);
            ``crop=False`` alone is the dense whole-grid forward.
    Returns:
        :class:`FastOutput` (density, albedo, path, crop, sparse).
    """
    on_cpu = v.device.type == "cpu"
    path = choose_path(fast) if on_cpu else FP32_PATH  # the bf16 autocast here is CPU-only
    auto = sparse is None
    if auto:  # auto: only together with crop (crop=False is the dense whole-grid reference)
        recipe = bool(model.config.pos_grid or model.config.coord_features)  # per-voxel extra work when dense:
        # the shipped w=8 chair_wooden, office chair: k=32 1.9x, k=16 1.1x faster sparse (loaded 2-core CPU)
        sparse = crop and on_cpu and (model.config.width >= SPARSE_MIN_WIDTH or recipe)
    sparse = bool(sparse)
    f, k = model.config.factor, v.shape[-1]
    mask = model.mask(v)  # (1, 1, K, K, K)
    box = crop_box(mask, f, model.receptive_field()) if crop else None
    used = None if box is None or all(b == (0, k) for b in box) else box  # None: the whole grid
    density = torch.zeros_like(mask)
    albedo = mask.new_zeros((1, model.config.albedo_channels) + mask.shape[2:])
    if crop and box is None:
        return FastOutput(density, albedo, path, None, sparse)  # empty mask: nothing to compute
    (x0, x1), (y0, y1), (z0, z1) = used or ((0, k),) * 3
    window = (..., slice(f * x0, f * x1), slice(f * y0, f * y1), slice(f * z0, f * z1))
    v_in, m_in = v[..., x0:x1, y0:y1, z0:z1], mask[window]
    if auto and crop and on_cpu and not sparse:  # narrower nets: sparse where the mask fills little of the crop
        sparse = float(m_in.mean()) < SPARSE_MAX_FILL
    if sparse:
        plan = plan_on(wanted_outputs(m_in), v.device)
        dtype = torch.bfloat16 if path == BF16_PATH else torch.float32
        offset = (f * x0, f * y0, f * z0)
        d, a = [sparse_forward(net, v_in, plan, dtype, offset=offset) for net in (model.G_d, model.G_a)]
        paste_heads(model, density, albedo, plan, d, a, v_in, m_in, offset)
        return FastOutput(density, albedo, path, used, sparse)
    with _kernels(model, path):  # dense forward (on the crop): heads casts the logits to float
        d, a = model.heads(v_in.contiguous(memory_format=torch.channels_last_3d if path == BF16_PATH
                                           else torch.contiguous_format), m_in, (f * x0, f * y0, f * z0))
    if used is None:
        return FastOutput(d.contiguous(), a.contiguous(), path, None, sparse)
    density[window], albedo[window] = d, a
    return FastOutput(density, albedo, path, used, sparse)
