"""Sparse evaluation of the detailizer's four fine layers: only where the masked outputs depend on them.

Used by :mod:`artdeco_lite.fast.fastpath` (inference only). The density is ``G_d(v) * v_m`` (§3.1) and the albedo only
matters where there is density, so only outputs inside the structure mask are needed. Each fine layer reaches
one voxel of its own grid, so walking the layers backwards from the mask (:func:`sparse_plan`) gives the few
voxels each layer must compute -- 15-30 % of the 64^3 / 128^3 grids for the shipped categories at 32^3.
:func:`sparse_forward` computes them as gather + GEMM:

* 3^3 conv: gather the 27 input rows of each wanted output ("im2col" on the wanted rows only), one GEMM;
* 4^3 stride-2 transposed conv (padding 1): output ``o = 2 i - 1 + j`` reads input ``i`` through kernel index
  ``j``, so each output phase reads just 2 inputs per axis. A *dual cell* n reads the inputs {n-1, n}^3 and
  yields the 2^3 outputs {2n-1, 2n}^3 with one (8 C) x (8 C') GEMM -- no multiplications by zero taps;
* last 3^3 conv (1 or 3 channels, too narrow for a GEMM over 27 taps): per-tap contributions ``W_tap x`` of each
  computed row, then a sum of 27 gathered scalars per output.

Every layer's activations are a (rows + 1, C) matrix whose last row is zero, standing for the convs' zero padding
and for voxels outside the grid. The result equals the dense forward at the wanted outputs (fp32: to rounding).
Departure from the paper: none in the maths (an inference implementation detail).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from ..heads import fourier_features_at
from ..voxels import dilate_t

__all__ = ["SparsePlan", "sparse_plan", "sparse_forward", "split_layers", "as_kernel_input", "coarse_features",
           "coarse_layer", "fine_forward", "layer_macs"]

_TAPS2 = torch.tensor([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])  # {0,1}^3, x outermost
_TAPS3 = torch.tensor([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)])  # 3^3 offsets


class SparsePlan(NamedTuple):
    """Which rows the four fine layers compute and read, for a set of wanted outputs (crop-local indices).

    Each layer's activations are a (rows + 1, C) matrix whose last row is zero (the convs' zero padding).
    ``idx5``/``idx7``: (N, 8) input rows of each *dual cell* n of a transposed conv (inputs n - 1 + t,
    t in {0,1}^3); its GEMM row holds the 2^3 output block {2n-1, 2n}^3 (phase p = output row 8 n + p).
    ``idx6``: (N, 27) input rows of each wanted output of the 3^3 conv; ``idx8``: the same for the last conv, as
    rows 27 r + tap of its per-tap contributions (see :func:`sparse_forward`). ``out``: (N8, 3) coordinates.
    ``fine7``: (8 N7, 3) the voxel of each row of layer 7's output (row 8 n + p), for the coordinate features.
    """

    idx5: torch.Tensor
    idx6: torch.Tensor
    idx7: torch.Tensor
    idx8: torch.Tensor
    out: torch.Tensor
    fine7: torch.Tensor


def _dual(s: torch.Tensor) -> torch.Tensor:
    """(1,1,D,D,D) wanted outputs of a 4^3 stride-2 transposed conv -> (1,1,D/2+1,..) dual cells that meet them."""
    return F.max_pool3d(F.pad(s, (1,) * 6), 2)


def _table(coords: torch.Tensor, rows: torch.Tensor, dims, zero: int) -> torch.Tensor:
    """Grid of ``dims`` + 2 (padded by one voxel) holding the row of each computed voxel; ``zero`` elsewhere."""
    table = torch.full(tuple(int(d) + 2 for d in dims), zero, dtype=torch.long)
    table[tuple((coords + 1).T)] = rows
    return table


def _children(dual: torch.Tensor, dims) -> torch.Tensor:
    """Row table of a transposed conv's outputs: row 8 n + p holds voxel 2 dual[n] - taps[p] (kept inside dims)."""
    fine = (2 * dual[:, None] - _TAPS2[None]).reshape(-1, 3)
    keep = ((fine >= 0) & (fine < torch.tensor(dims))).all(1)
    return _table(fine[keep], keep.nonzero()[:, 0], dims, 8 * len(dual))


def _gather(table: torch.Tensor, coords: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """Rows at ``coords + taps`` (each within one voxel of the grid): (N, 3), (T, 3) -> (N, T) long."""
    _, Py, Pz = table.shape
    flat = lambda c: (c[..., 0] * Py + c[..., 1]) * Pz + c[..., 2]  # noqa: E731
    return table.view(-1)[flat(coords + 1)[:, None] + flat(taps)[None]]


def sparse_plan(need: torch.Tensor) -> SparsePlan:
    """The index plan for outputs wanted at ``need`` (bool (4a, 4b, 4c): a crop of a (4k)^3 grid), walking back.

    The last 3^3 conv reads layer 7 at dilate(need); layer 7 (x2 transposed conv) computes the dual cells whose
    block meets that and reads layer 6 at their 2^3 neighbourhoods; layer 6 (3^3 conv) reads layer 5 at the
    dilation of that; layer 5 computes dual cells again and reads the (dense) coarse features.
    """
    if need.dim() != 3 or any(d % 4 for d in need.shape):
        raise ValueError(f"need must be a 3D bool grid with sizes divisible by 4; got shape {tuple(need.shape)}")
    m = need[None, None].float()
    coarse = tuple(d // 4 for d in need.shape)  # (a, b, c) coarse voxels
    half = tuple(2 * d for d in coarse)
    d7 = _dual(dilate_t(m))  # (2a+1, 2b+1, 2c+1)
    s6 = F.max_pool3d(d7, 2, stride=1)  # (2a, 2b, 2c): dual cell n reads {n-1, n}^3
    d5 = _dual(dilate_t(s6))  # (a+1, b+1, c+1)
    c5, c6, c7, c8 = (t[0, 0].nonzero() for t in (d5, s6, d7, m))
    n4 = coarse[0] * coarse[1] * coarse[2]  # the coarse features are computed everywhere (x-major rows)
    idx5 = _gather(_table(torch.ones(coarse, dtype=torch.bool).nonzero(), torch.arange(n4), coarse, n4),
                   c5 - 1, _TAPS2)
    idx6 = _gather(_children(c5, half), c6, _TAPS3)
    idx7 = _gather(_table(c6, torch.arange(len(c6)), half, len(c6)), c7 - 1, _TAPS2)
    idx8 = _gather(_children(c7, need.shape), c8, _TAPS3) * 27 + torch.arange(27)  # rows of the contributions
    fine7 = (2 * c7[:, None] - _TAPS2[None]).reshape(-1, 3)  # as _children: row 8 n + p
    return SparsePlan(idx5, idx6, idx7, idx8, c8, fine7)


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
          chunk_bytes: int = 8 << 20) -> torch.Tensor:
    """LeakyReLU(rows[idx] @ weight + bias), gathering in chunks: (N, T) -> (N + 1, C_out), last row zero."""
    n, t = idx.shape
    out = rows.new_empty(n + 1, weight.shape[1])
    out[n] = 0
    step = max(1, chunk_bytes // (t * rows.shape[1] * rows.element_size()))
    # one gather buffer reused by every chunk: a fresh tensor per chunk costs its page faults each time (3x slower)
    buf = rows.new_empty(min(step, n) * t, rows.shape[1])
    for s in range(0, n, step):
        e = min(s + step, n)
        cols = torch.index_select(rows, 0, idx[s:e].reshape(-1), out=buf[:(e - s) * t]).view(e - s, t * rows.shape[1])
        F.leaky_relu_(torch.addmm(bias, cols, weight, out=out[s:e]), slope)
    return out


def split_layers(net) -> tuple[list, list]:
    """``net.layers`` as (coarse convs, fine layers): the coarse ones are those before the first transposed conv
    (five in the official layout); the fine ones must be the two x2 stages (ConvT 4^3 s2, Conv 3^3) x 2 this
    module's plan is written for."""
    layers = list(net.layers)
    n = next(i for i, m in enumerate(layers) if isinstance(m, torch.nn.ConvTranspose3d))
    kinds = [type(m).__name__ for m in layers[n:]]
    if kinds != ["ConvTranspose3d", "Conv3d"] * 2:
        raise ValueError(f"the sparse path evaluates two x2 stages (ConvTranspose3d, Conv3d) x 2; got {kinds}")
    return layers[:n], layers[n:]


class _Prepared(NamedTuple):
    """The weights in the sparse forward's dtype and layouts (:func:`_prepared`)."""

    coarse: list  # (weight, bias) per coarse conv, channels_last_3d for bf16
    fine: list  # (matrix, bias) of the three GEMM layers: convT, conv 3^3, convT (rows (tap, C_in))
    last: tuple  # the last conv as (C_in, 27 C_out) per-tap matrix, float32 bias
    mix: tuple | None  # the coordinate features' 1^3 mix after the last convT (a GEMM), or None


def _prepared(net, dtype: torch.dtype) -> _Prepared:
    """The weights in the dtype and layouts the sparse forward uses, cached on ``net`` until a parameter changes."""
    key = (dtype, tuple((p.data_ptr(), p._version) for p in net.parameters()))
    cached = net.__dict__.get("_fastpath_weights")
    if cached is not None and cached[0] == key:
        return cached[1]
    fmt = torch.channels_last_3d if dtype == torch.bfloat16 else torch.contiguous_format
    coarse, (convT_a, conv, convT_b, last) = split_layers(net)
    with torch.no_grad():
        fine = [_convT_matrix(convT_a), (conv.weight.permute(2, 3, 4, 1, 0).reshape(-1, conv.out_channels), conv.bias),
                _convT_matrix(convT_b)]
        prep = _Prepared(
            coarse=[(m.weight.to(dtype).contiguous(memory_format=fmt), m.bias.to(dtype)) for m in coarse],
            fine=[(w.to(dtype).contiguous(), b.to(dtype)) for w, b in fine],
            last=(last.weight.permute(1, 2, 3, 4, 0).reshape(last.in_channels, -1).to(dtype).contiguous(),
                  last.bias.float()),
            mix=None if net.mix is None else  # the coordinate features (toy preset), see UpsampleCNN.forward
            (net.mix.weight[:, :, 0, 0, 0].T.to(dtype).contiguous(), net.mix.bias.to(dtype)))
    net.__dict__["_fastpath_weights"] = (key, prep)
    return prep


def layer_macs(net, coarse_shape, plan: SparsePlan | None = None) -> list[int]:
    """Multiply-accumulates of each layer of ``net`` (nine in the official layout) on a coarse grid of ``coarse_shape`` (a, b, c).

    ``plan=None``: the dense forward (every output voxel; a 4^3 stride-2 transposed conv counts the 8 taps that
    reach each output, a 3^3 conv 27). With a plan: what :func:`sparse_forward` computes (the coarse convs dense,
    then its GEMM rows: dual cells x (8 C) x (8 C'), wanted outputs x 27 C x C', and the last conv's per-tap
    contributions of every layer-7 row)."""
    n = 1
    for d in coarse_shape:
        n *= int(d)
    coarse, fine = split_layers(net)
    macs = [n * 27 * m.in_channels * m.out_channels for m in coarse]
    (c5i, c5o), (c6, _), (c7i, c7o), (c8i, c8o) = ((m.in_channels, m.out_channels) for m in fine)
    if plan is None:
        return macs + [8 * n * 8 * c5i * c5o, 8 * n * 27 * c6 * c6, 64 * n * 8 * c7i * c7o, 64 * n * 27 * c8i * c8o]
    return macs + [len(plan.idx5) * 64 * c5i * c5o, len(plan.idx6) * 27 * c6 * c6, len(plan.idx7) * 64 * c7i * c7o,
                   (8 * len(plan.idx7) + 1) * 27 * c8i * c8o]


def sparse_forward(net, v: torch.Tensor, plan: SparsePlan, dtype: torch.dtype, lap=None,
                   offset=(0, 0, 0)) -> torch.Tensor:
    """An :class:`~artdeco_lite.networks.UpsampleCNN` evaluated only at ``plan.out`` (equal to the dense forward there).

    The five coarse convs run densely on ``v``; layers 5-8 as gather + GEMM over the plan's rows.

    Args:
        net: the network; v: (1, 1, a, b, c) occupancy (the crop); plan: :func:`sparse_plan` of the wanted
            outputs; dtype: torch.bfloat16 (channels_last_3d, oneDNN bf16 kernels) or torch.float32.
    Returns:
        (N8, C_out) float32 pre-activation outputs at ``plan.out``.
        ``lap``: optional callable, called with the layer index (0..8) after each layer (for per-layer timing).
        ``offset``: fine-voxel index of the crop's corner in the whole grid (the coordinate features are absolute).
    """
    return fine_forward(net, coarse_features(net, v, dtype, lap)[-1], plan, dtype, lap, offset)


def coarse_features(net, v: torch.Tensor, dtype: torch.dtype, lap=None, keep: bool = False) -> list:
    """The coarse convs (official: five, dilations 1,2,2,1,1) on ``v`` (1, 1, a, b, c): [the last one's output
    (1, 8w, a, b, c)], or with ``keep`` all their outputs (the incremental editor caches them). ``lap`` as in :func:`sparse_forward`."""
    lap = lap or (lambda i: None)
    h, kept = as_kernel_input(v, dtype), []
    for i in range(len(_prepared(net, dtype).coarse)):
        h = coarse_layer(net, i, h, dtype)
        if keep:
            kept.append(h)
        lap(i)
    return kept if keep else [h]


def as_kernel_input(v: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(1, 1, a, b, c) occupancy in the dtype and memory layout the coarse convs take."""
    return v.to(dtype).contiguous(memory_format=torch.channels_last_3d if dtype == torch.bfloat16 else
                                  torch.contiguous_format)


def coarse_layer(net, i: int, h: torch.Tensor, dtype: torch.dtype, padding: bool = True) -> torch.Tensor:
    """Coarse conv ``i`` (0..4 in the official layout) + LeakyReLU on ``h`` (1, C, a, b, c). ``padding=False``: a "valid" conv, the output
    shrinks by the dilation on each side (the incremental editor pads the whole grid itself, then takes slices)."""
    layer, (w, b) = net.layers[i], _prepared(net, dtype).coarse[i]
    return F.leaky_relu_(F.conv3d(h, w, b, padding=layer.padding if padding else 0, dilation=layer.dilation),
                         net.slope)


def fine_forward(net, h: torch.Tensor, plan: SparsePlan, dtype: torch.dtype, lap=None,
                 offset=(0, 0, 0)) -> torch.Tensor:
    """The fine layers of :func:`sparse_forward` from the coarse features ``h`` (1, 8w, a, b, c) (the last coarse
    conv's output on the crop the plan was built for) -> (N8, C_out) float32 pre-activation outputs at ``plan.out``.
    Layers are numbered as in ``net.layers`` (5..8 in the official layout) for ``lap``."""
    lap = lap or (lambda i: None)
    prep = _prepared(net, dtype)
    first = len(prep.coarse)  # index of the first fine layer in net.layers
    rows = h[0].permute(1, 2, 3, 0).reshape(-1, h.shape[1])  # (k^3, 8w): a view for channels_last
    rows = torch.cat([rows, rows.new_zeros(1, rows.shape[1])])
    for i, (idx, (w, b)) in enumerate(zip((plan.idx5, plan.idx6, plan.idx7), prep.fine), first):
        rows = _gemm(rows, idx, w, b, net.slope)
        if idx.shape[1] == 8:  # transposed conv: a dual cell's row holds its 8 output voxels
            rows = rows.view(-1, w.shape[1] // 8)
        if idx is plan.idx7 and prep.mix is not None:  # after the last x2 stage, as UpsampleCNN.forward:
            rows = _mix_coords(rows, plan, prep.mix, net, dtype, offset)  # cat(x, fourier) -> 1^3 mix -> LeakyReLU
        lap(i)
    # last conv (C_out = 1 or 3) in scatter form: contrib[r, tap] = W_tap x_r, out[p] = sum_tap contrib[row(p+tap), tap]
    w, b = prep.last
    c_out = w.shape[1] // 27
    contrib = (rows @ w).view(-1, c_out).T.contiguous()  # (C_out, rows * 27): 1-D gathers, not rows of 1-3
    idx8 = plan.idx8.view(-1)
    out = torch.stack([c.index_select(0, idx8).view(-1, 27).float().sum(1) for c in contrib], 1) + b
    lap(first + 3)
    return out


def _mix_coords(rows: torch.Tensor, plan: SparsePlan, mix: tuple, net, dtype: torch.dtype, offset) -> torch.Tensor:
    """The coordinate features' 1^3 mix on the last transposed conv's rows (8 N7 + padding, 2w): the features at the
    rows' absolute voxels (``plan.fine7`` + ``offset``), one GEMM, LeakyReLU; the padding rows stay zero."""
    n7 = len(plan.fine7)
    ff = fourier_features_at(plan.fine7 + plan.fine7.new_tensor(offset), net.coord_features).to(dtype)
    mixed = _gemm(torch.cat([rows[:n7], ff], 1), torch.arange(n7, device=rows.device)[:, None], *mix, net.slope)
    return torch.cat([mixed[:n7], rows.new_zeros(len(rows) - n7, mixed.shape[1])])
