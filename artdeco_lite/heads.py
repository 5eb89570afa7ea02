"""The detailizer's heads: what comes after the two CNNs G_d and G_a (paper §3.1), in one place.

The paper's heads (§3.1)::

    v_d = softplus(G_d(v)) * v_m        density in [0, inf), zero outside the structure mask v_m
    v_a = sigmoid(G_a(v))               albedo in [0, 1]^3, not masked

:func:`compose` writes them once ("activate -> times the mask -> max with the solid floor"). The three paths that
produce fields all call it: the differentiable forward (:meth:`artdeco_lite.networks.Detailizer.heads`, on a grid),
the sparse inference path (:func:`artdeco_lite.fast.fastpath.paste_heads`, at N points) and the editor's
incremental update (:mod:`artdeco_lite.fast.incremental`, through ``paste_heads``).

Departures of the toy preset (``artdeco_lite/configs/toy.json`` gives each one's reason; every one is off at the
paper's defaults of :class:`~artdeco_lite.networks.DetailizerConfig`):

1. **Bounded density** (``density_activation="sigmoid"``, ``density_scale``, ``density_bias``):
   v_d = density_scale * act(G_d + density_bias) * v_m, act in :data:`DENSITY_ACTIVATIONS`.
2. **Position planes** (``pos_grid``, ``pos_grid_cell``): a learned triplane of logits, three (G/c)^2 planes
   (x, y), (x, z), (y, z) (as in EG3D), read linearly upsampled to G = ``pos_grid`` fine voxels, periodically,
   and added to G_d's and G_a's logits (:func:`read_planes`). Zero init: training starts as the plain CNN.
3. **Coordinate features** (``coord_features``): Fourier features of the absolute fine-voxel coordinates
   (:func:`fourier_axis`, :func:`fourier_features_at`). They enter *inside* the CNNs, mixed in after the last x2
   upsampling (:meth:`artdeco_lite.networks.UpsampleCNN.mix_coords`, the sparse path); they live here with the
   planes because both are functions of the absolute position.
4. **Shell bias** (``shell_bias``): subtracted from G_d's logits on the dilation shell of v_m (fine voxels whose
   coarse voxel is empty), so training starts from the coarse shape.
5. **Solid interior** (``solid_interior``): fine voxels deeper than r inside the upsampled coarse shape get a
   density floor (:func:`solid_floor`); renders never see them, so nothing else would pin them.

Shapes: S is the field's index shape, a grid (X, Y, Z) or N points (N,); fine-voxel indices are absolute (in the
whole K^3 grid), so a crop passes its offset and gives the same values as the whole grid.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .voxels import dilate_t, upsample_nearest_t

__all__ = ["DENSITY_ACTIVATIONS", "PLANE_AXES", "SOFTPLUS_FULL", "fourier_periods", "fourier_axis",
           "fourier_features_at", "fourier_coords", "axis_view", "grid_index", "coarse_inside", "texels_to_voxels",
           "read_planes", "activate", "solid_floor", "compose"]

_ACTIVATIONS = {"softplus": F.softplus, "sigmoid": torch.sigmoid}  # the paper's softplus; departure 1's sigmoid
DENSITY_ACTIVATIONS = tuple(_ACTIVATIONS)  # the values of DetailizerConfig.density_activation
PLANE_AXES = ((0, 1), (0, 2), (1, 2))  # the triplane's planes, in the stored order: (x, y), (x, z), (y, z)
SOFTPLUS_FULL = 50.0  # the solid floor's density under softplus (unbounded; sigmoid: density_scale)


# ----------------------------------------------------------------------------------- coordinate features (3.)
def fourier_periods(n: int) -> list[float]:
    """The periods P_j = 4 * 2^(j/2) fine voxels, j < n, of the coordinate features."""
    return [4.0 * 2 ** (j / 2) for j in range(n)]


def _sin_cos(i: torch.Tensor, n: int) -> torch.Tensor:
    """(M,) float32 positions (voxel centres, i + 0.5) -> (2n, M): rows sin, cos of 2 pi i / P_j for each period."""
    feats = []
    for p in fourier_periods(n):
        a = (2 * torch.pi / p) * i
        feats += [torch.sin(a), torch.cos(a)]
    return torch.stack(feats)


def fourier_axis(size: int, n: int, offset: int = 0, device=None) -> torch.Tensor:
    """One axis of :func:`fourier_coords`: (2n, size) float32, rows sin, cos of 2 pi (i + offset + 0.5) / P_j."""
    return _sin_cos(torch.arange(size, dtype=torch.float32, device=device) + offset + 0.5, n)


def fourier_features_at(coords: torch.Tensor, n: int) -> torch.Tensor:
    """:func:`fourier_coords` at N points: fine-voxel indices (N, 3) (absolute) -> (N, 6n) float32, same order."""
    i = coords.float() + 0.5
    return torch.cat([_sin_cos(i[:, axis], n) for axis in range(3)]).T


def fourier_coords(shape, n: int, offset=(0, 0, 0), device=None) -> torch.Tensor:
    """(1, 6n, X, Y, Z) sin/cos of 2 pi (i + 0.5) / P_j per axis (axis x first, then y, z; the channel order
    :meth:`~artdeco_lite.networks.UpsampleCNN.mix_coords` and the sparse path assume)."""
    feats = [fourier_axis(size, n, off, device).view(2 * n, *axis_view(axis, size)).expand(-1, *shape)
             for axis, (size, off) in enumerate(zip(shape, offset))]
    return torch.cat(feats)[None]


def axis_view(axis: int, size: int) -> tuple[int, int, int]:
    """(size, 1, 1), (1, size, 1) or (1, 1, size): a per-axis vector broadcast over a 3D grid."""
    return tuple(size if a == axis else 1 for a in range(3))


# ----------------------------------------------------------------------------------- where the heads are read
def grid_index(offset, shape, device=None) -> tuple[torch.Tensor, ...]:
    """Absolute fine indices of a grid of ``shape`` (X, Y, Z) whose corner is ``offset``: (ix, iy, iz) of shapes
    (X, 1, 1), (1, Y, 1), (1, 1, Z), broadcasting to the grid (the point form is three aligned (N,) vectors)."""
    return tuple((torch.arange(n, device=device) + int(o)).view(axis_view(a, n))
                 for a, (o, n) in enumerate(zip(offset, shape)))


def coarse_inside(v: torch.Tensor, factor: int) -> torch.Tensor:
    """Coarse occupancy (B, 1, k, k, k) -> (B, 1, fk, fk, fk) float: 1 where the fine voxel's coarse voxel is
    occupied (the nearest upsampling; the shell bias reads its complement, the solid floor erodes it)."""
    return upsample_nearest_t(v.float(), factor)


# ----------------------------------------------------------------------------------- position planes (2.)
def texels_to_voxels(p: torch.Tensor, cell: int) -> torch.Tensor:
    """Stored planes (1, C, 3, g, g) -> (1, C, 3, cg, cg): periodic bilinear upsampling by the texel size
    c = ``cell`` (pad one texel by wrapping, interpolate, crop); c = 1 returns ``p``."""
    c = int(cell)
    if c == 1:
        return p
    q = F.pad(p.flatten(1, 2), (1,) * 4, mode="circular")  # (1, 3C, g + 2, g + 2)
    q = F.interpolate(q, scale_factor=c, mode="bilinear", align_corners=False)[..., c:-c, c:-c]
    return q.unflatten(1, (p.shape[1], p.shape[2]))


def read_planes(p: torch.Tensor, idx, cell: int) -> torch.Tensor:
    """The triplane ``p`` (1, C, 3, g, g) read at ``idx`` = (ix, iy, iz), absolute fine indices that broadcast to S:
    (1, C, *S), the sum of the three planes (:data:`PLANE_AXES`). Indices wrap modulo G = c g: planes smaller
    than the grid (k = 32 at pos_grid 64) tile space periodically."""
    q = texels_to_voxels(p, cell)
    idx = tuple(i % q.shape[-1] for i in idx)
    out = None
    for plane, (a, b) in enumerate(PLANE_AXES):
        term = q[:, :, plane][:, :, idx[a], idx[b]]
        out = term if out is None else out + term
    return out


# ----------------------------------------------------------------------------------- the heads
def activate(cfg, d_logit: torch.Tensor, a_logit: torch.Tensor, idx, inside: torch.Tensor | None = None,
             planes=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Logits -> (density, albedo) before the mask: planes (2.), shell bias (4.), activations (§3.1, 1.).

    ``cfg``: a :class:`~artdeco_lite.networks.DetailizerConfig`; ``d_logit`` (B, 1, *S), ``a_logit`` (B, C, *S)
    float; ``idx`` their absolute fine indices (:func:`grid_index` or three (N,) vectors); ``inside`` (B, 1, *S) the
    :func:`coarse_inside` of the occupancy there (read only with ``shell_bias``); ``planes`` = (pos_density,
    pos_albedo) or None. -> density (B, 1, *S) >= 0, albedo (B, C, *S) in [0, 1].
    """
    if planes is not None:
        d_logit = d_logit + read_planes(planes[0], idx, cfg.pos_grid_cell)
        a_logit = a_logit + read_planes(planes[1], idx, cfg.pos_grid_cell)
    if cfg.shell_bias:  # the dilation shell of v_m: fine voxels whose coarse voxel is empty
        d_logit = d_logit - cfg.shell_bias * (1.0 - inside)
    act = _ACTIVATIONS[cfg.density_activation]  # (DetailizerConfig validates the name)
    return act(d_logit + cfg.density_bias) * cfg.density_scale, torch.sigmoid(a_logit)


def solid_floor(cfg, v: torch.Tensor) -> torch.Tensor | None:
    """The density floor of ``solid_interior`` = r (5.): (B, 1, k, k, k) -> (B, 1, K, K, K), "full" on the fine
    voxels deeper than r inside the upsampled coarse shape (an erosion by r, outside = empty), 0 elsewhere;
    None when r = 0 (no floor)."""
    r = int(cfg.solid_interior)
    if not r:
        return None
    inner = F.pad(coarse_inside(v, cfg.factor), (r,) * 6)
    inner = -dilate_t(-inner, r)[..., r:-r, r:-r, r:-r]  # min = -max(-x): r erosions by 3^3, separable
    full = cfg.density_scale if cfg.density_activation == "sigmoid" else SOFTPLUS_FULL
    return full * inner


def compose(cfg, d_logit: torch.Tensor, a_logit: torch.Tensor, idx, mask: torch.Tensor,
            inside: torch.Tensor | None = None, floor: torch.Tensor | None = None,
            planes=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The heads: :func:`activate`, times the structure mask v_m, max with the solid floor.

    v_d = max(density_scale * act(G_d + planes + b - shell) * v_m, floor),  v_a = sigmoid(G_a + planes);
    at the paper's defaults v_d = softplus(G_d) * v_m and v_a = sigmoid(G_a) (§3.1).
    ``mask`` (B, 1, *S) and ``floor`` (B, 1, *S) or None (:func:`solid_floor`, read at the same voxels); the other
    arguments as :func:`activate`. -> density (B, 1, *S), albedo (B, C, *S).
    """
    density, albedo = activate(cfg, d_logit, a_logit, idx, inside, planes)
    density = density * mask
    if floor is not None:  # inside the upsampled coarse shape only, so inside v_m
        density = torch.maximum(density, floor)
    return density, albedo
