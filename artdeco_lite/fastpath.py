"""Fast CPU inference for the detailizer: bf16 kernels, channels_last_3d and cropping to the mask.

Used by :meth:`artdeco_lite.networks.Detailizer.detailize` (the editor and the demo); training
(:meth:`Detailizer.forward`) never goes through here. Three independent tricks:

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

Departure from the paper: none in the maths; this is an implementation detail of inference only.
"""
from __future__ import annotations

import contextlib
import functools
import os
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from .voxels import dilate_t, downsample_max_t

__all__ = ["BF16_PATH", "FP32_PATH", "bf16_disabled", "bf16_is_fast", "choose_path", "describe", "crop_box",
           "SparsePlan", "sparse_plan", "sparse_upsample", "run_detailizer"]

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


def crop_box(mask: torch.Tensor, factor: int, margin: int) -> tuple[tuple[int, int], ...] | None:
    """Coarse-voxel crop ``((x0, x1), (y0, y1), (z0, z1))`` covering the mask's support plus ``margin``.

    Args:
        mask: (1, 1, K, K, K) structure mask.
        factor: K / k.
        margin: receptive-field radius in coarse voxels.
    Returns:
        The box clamped to [0, k), or None where the mask is empty.
    """
    coarse = downsample_max_t(mask, factor)[0, 0] > 0  # (k, k, k) coarse cells touched by the mask
    if not bool(coarse.any()):
        return None
    idx = np.argwhere(coarse.numpy())
    k = coarse.shape[0]
    lo, hi = idx.min(0) - margin, idx.max(0) + 1 + margin
    return tuple((max(0, int(a)), min(k, int(b))) for a, b in zip(lo, hi))


# ----------------------------------------------------------------------------------------- sparse fine layers
_TAPS2 = torch.tensor([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])  # {0,1}^3, x outermost
_TAPS3 = torch.tensor([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)])  # 3^3 offsets


class SparsePlan(NamedTuple):
    """Which rows the four fine layers compute and read, for a set of wanted outputs (crop-local indices).

    Each layer's activations are a (rows + 1, C) matrix whose last row is zero (the convs' zero padding).
    ``idx5``/``idx7``: (N, 8) input rows of each *dual cell* n of a transposed conv (inputs n - 1 + t,
    t in {0,1}^3); its GEMM row holds the 2^3 output block {2n-1, 2n}^3 (phase p = output row 8 n + p).
    ``idx6``/``idx8``: (N, 27) input rows of each wanted output of a 3^3 conv. ``out``: (N8, 3) coordinates.
    """

    idx5: torch.Tensor
    idx6: torch.Tensor
    idx7: torch.Tensor
    idx8: torch.Tensor
    out: torch.Tensor


def _dual(s: torch.Tensor) -> torch.Tensor:
    """(1,1,D,D,D) wanted outputs of a 4^3 stride-2 transposed conv -> (1,1,D/2+1,..) dual cells that meet them."""
    return F.max_pool3d(F.pad(s, (1,) * 6), 2)


def _table(coords: torch.Tensor, rows: torch.Tensor, D: int, zero: int) -> torch.Tensor:
    """(D+2)^3 grid (padded by one voxel) holding the row of each computed voxel; ``zero`` elsewhere."""
    table = torch.full((D + 2,) * 3, zero, dtype=torch.long)
    table[tuple((coords + 1).T)] = rows
    return table


def _children(dual: torch.Tensor, D: int) -> torch.Tensor:
    """Row table of a transposed conv's outputs: row 8 n + p holds voxel 2 dual[n] - taps[p] (kept inside D^3)."""
    fine = (2 * dual[:, None] - _TAPS2[None]).reshape(-1, 3)
    keep = ((fine >= 0) & (fine < D)).all(1)
    return _table(fine[keep], keep.nonzero()[:, 0], D, 8 * len(dual))


def _gather(table: torch.Tensor, coords: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """Rows at ``coords + taps`` (each within one voxel of the grid): (N, 3), (T, 3) -> (N, T) long."""
    P = table.shape[0]
    flat = lambda c: (c[..., 0] * P + c[..., 1]) * P + c[..., 2]  # noqa: E731
    return table.view(-1)[flat(coords + 1)[:, None] + flat(taps)[None]]


def sparse_plan(need: torch.Tensor) -> SparsePlan:
    """The index plan for outputs wanted at ``need`` (bool (K, K, K), K = 4k), found by walking the layers back.

    The last 3^3 conv reads layer 7 at dilate(need); layer 7 (x2 transposed conv) computes the dual cells whose
    block meets that and reads layer 6 at their 2^3 neighbourhoods; layer 6 (3^3 conv) reads layer 5 at the
    dilation of that; layer 5 computes dual cells again and reads the (dense) coarse features.
    """
    m = need[None, None].float()
    k = need.shape[-1] // 4
    d7 = _dual(dilate_t(m))  # (2k+1)^3
    s6 = F.max_pool3d(d7, 2, stride=1)  # (2k)^3: dual cell n reads {n-1, n}^3
    d5 = _dual(dilate_t(s6))  # (k+1)^3
    c5, c6, c7, c8 = (t[0, 0].nonzero() for t in (d5, s6, d7, m))
    dense = torch.ones(k, k, k, dtype=torch.bool).nonzero()  # coarse features: computed everywhere
    idx5 = _gather(_table(dense, torch.arange(k ** 3), k, k ** 3), c5 - 1, _TAPS2)
    idx6 = _gather(_children(c5, 2 * k), c6, _TAPS3)
    idx7 = _gather(_table(c6, torch.arange(len(c6)), 2 * k, len(c6)), c7 - 1, _TAPS2)
    idx8 = _gather(_children(c7, 4 * k), c8, _TAPS3)
    return SparsePlan(idx5, idx6, idx7, idx8, c8)


def _convT_matrix(layer: torch.nn.ConvTranspose3d) -> tuple[torch.Tensor, torch.Tensor]:
    """ConvTranspose3d(C, C', 4, stride 2, padding 1) as a (8 C, 8 C') matrix acting on a dual cell's inputs.

    Output o = 2i - 1 + j reads input i through kernel index j, so output 2n - a (phase a) reads inputs
    n - 1 + t (t = 0, 1) through j = 3 - a - 2t. Rows are (tap, C), columns (phase, C'), both in _TAPS2 order.
    """
    j = torch.tensor([[3, 1], [2, 0]])  # j[a, t]
    w = layer.weight[:, :, j[:, :, None, None, None, None], j[None, None, :, :, None, None],
                     j[None, None, None, None]]  # (C, C', a, tx, b, ty, c, tz)
    c_in, c_out = layer.weight.shape[:2]
    return w.permute(3, 5, 7, 0, 2, 4, 6, 1).reshape(8 * c_in, 8 * c_out), layer.bias.repeat(8)


def _gemm(rows: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, slope: float,
          chunk_bytes: int = 64 << 20) -> torch.Tensor:
    """LeakyReLU(rows[idx] @ weight + bias), gathering in chunks: (N, T) -> (N + 1, C_out), last row zero."""
    n, t = idx.shape
    out = rows.new_zeros(n + 1, weight.shape[1])
    step = max(1, chunk_bytes // (t * rows.shape[1] * rows.element_size()))
    for s in range(0, n, step):
        e = min(s + step, n)
        cols = rows.index_select(0, idx[s:e].reshape(-1)).view(e - s, t * rows.shape[1])
        F.leaky_relu_(torch.addmm(bias, cols, weight, out=out[s:e]), slope)
    return out


def sparse_upsample(net, h: torch.Tensor, plan: SparsePlan, dtype: torch.dtype) -> torch.Tensor:
    """Layers 5-8 of an :class:`~artdeco_lite.networks.UpsampleCNN` at ``plan.out`` only (gather + GEMM).

    Args:
        net: the network; h: (1, C, k, k, k) activations after its five coarse convs; dtype: GEMM dtype.
    Returns:
        (N8, C_out) float32 pre-activation outputs at ``plan.out`` (equal to the dense forward there).
    """
    convT5, conv6, convT7, conv8 = net.layers[5:]
    rows = h[0].permute(1, 2, 3, 0).reshape(-1, h.shape[1]).to(dtype)
    rows = torch.cat([rows, rows.new_zeros(1, rows.shape[1])])
    w, b = _convT_matrix(convT5)
    rows = _gemm(rows, plan.idx5, w.to(dtype), b.to(dtype), net.slope).view(-1, convT5.out_channels)
    w = conv6.weight.permute(2, 3, 4, 1, 0).reshape(-1, conv6.out_channels)  # rows (tap, C_in), _TAPS3 order
    rows = _gemm(rows, plan.idx6, w.to(dtype), conv6.bias.to(dtype), net.slope)
    w, b = _convT_matrix(convT7)
    rows = _gemm(rows, plan.idx7, w.to(dtype), b.to(dtype), net.slope).view(-1, convT7.out_channels)
    # last conv, C_out = 1 or 3: scatter form. contrib[r, tap] = W_tap x_r, out[p] = sum_tap contrib[row(p+tap), tap]
    c_out = conv8.out_channels
    contrib = rows @ conv8.weight.permute(1, 2, 3, 4, 0).reshape(rows.shape[1], 27 * c_out).to(dtype)
    flat = plan.idx8 * 27 + torch.arange(27)
    return contrib.view(-1, c_out).index_select(0, flat.view(-1)).view(-1, 27, c_out).float().sum(1) \
        + conv8.bias.float()


# ----------------------------------------------------------------------------------------- the inference forward
@contextlib.contextmanager
def _kernels(model: torch.nn.Module, path: str):
    """Autocast + channels_last weights for the bf16 path; restores the weights' layout afterwards."""
    if path != BF16_PATH:
        yield
        return
    model.to(memory_format=torch.channels_last_3d)
    try:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            yield
    finally:
        model.to(memory_format=torch.contiguous_format)


def _coarse(net, v: torch.Tensor) -> torch.Tensor:
    """The five coarse convs (dense, on the crop): (1, 1, k, k, k) -> (1, 8w, k, k, k)."""
    for layer in net.layers[:5]:
        v = F.leaky_relu(layer(v), net.slope)
    return v


def run_detailizer(model, v: torch.Tensor, fast: bool | None = None, crop: bool = True):
    """Inference forward of a :class:`~artdeco_lite.networks.Detailizer` on one grid.

    Args:
        model: the detailizer (already in eval mode; call under ``torch.inference_mode``).
        v: (1, 1, k, k, k) float occupancy.
        fast: see :func:`choose_path`.
        crop: compute only what the mask needs (exact inside the mask): the coarse convs on the mask's
            bounding box + receptive field, the four fine layers only where the mask's outputs depend on them.
            ``False``: the dense forward of :meth:`Detailizer.heads` on the whole grid.
    Returns:
        density (1, 1, K, K, K) float32, albedo (1, 3, K, K, K) float32 (with ``crop``: 0 outside the mask,
        where the density is 0 anyway), path str. Also sets ``model.last_crop`` (None = the whole grid).
    """
    path = choose_path(fast) if v.device.type == "cpu" else FP32_PATH  # the bf16 autocast here is CPU-only
    f = model.config.factor
    mask = model.mask(v)  # (1, 1, K, K, K)
    box = crop_box(mask, f, model.receptive_field()) if crop else None
    k = v.shape[-1]
    model.last_crop = None if box is not None and all(b == (0, k) for b in box) else box
    layout = torch.channels_last_3d if path == BF16_PATH else torch.contiguous_format
    if not crop:
        with _kernels(model, path):
            d, a = model.heads(v.contiguous(memory_format=layout), mask)  # heads casts the logits to float
        return d.contiguous(), a.contiguous(), path
    density = torch.zeros_like(mask)
    albedo = mask.new_zeros((1, model.config.albedo_channels) + mask.shape[2:])
    if box is None:
        return density, albedo, path
    (x0, x1), (y0, y1), (z0, z1) = box
    v_in = v[..., x0:x1, y0:y1, z0:z1].contiguous(memory_format=layout)
    plan = sparse_plan(mask[0, 0, f * x0:f * x1, f * y0:f * y1, f * z0:f * z1] > 0)
    dtype = torch.bfloat16 if path == BF16_PATH else torch.float32
    with _kernels(model, path):
        d, a = [sparse_upsample(net, _coarse(net, v_in), plan, dtype) for net in (model.G_d, model.G_a)]
    p = tuple((plan.out + plan.out.new_tensor([f * x0, f * y0, f * z0])).T)
    density[0, 0][p] = F.softplus(d[:, 0] + model.config.density_bias)  # Eq.: v_d = softplus(G_d(v)) * v_m
    albedo[0].permute(1, 2, 3, 0)[p] = torch.sigmoid(a)
    return density, albedo, path
