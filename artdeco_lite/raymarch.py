"""Packed-sample ray marching: the renderer's empty-space-skipping path (``render(..., skip_empty=True)``, §3.2).

Same samples and the same sums as the dense reference marcher in :mod:`artdeco_lite.render` (every sample of
every ray), so the same picture and gradients up to float rounding (tests: 1e-5):

* :func:`sample_grid` -- the one trilinear lookup both marchers use (``F.grid_sample``, ``align_corners=False``:
  voxel centres at -1 + (i + 1/2) 2 / K, the convention of :mod:`artdeco_lite.voxels`), at world points (x, y, z).
* :func:`density_normals` -- outward normals n = -grad sigma / |grad sigma| of the trilinearly read density, by
  central differences over one voxel, read in one go from :func:`density_gradient_grid`; :func:`sample_features`
  -- the per-sample (sigma, colour [+ normal]) both marchers composite, so normals get the albedo's weights w_i.
* :func:`cell_occupancy` -- a sample at voxel coordinates u = (p + 1) K / 2 reads the 2^3 voxels
  floor(u - 1/2) + {0, 1}^3 (its trilinear *cell*). A cell none of whose voxels is occupied gives sigma = 0
  exactly, so its samples are dropped (an exact test; tighter than "nearest voxel in the dilated occupancy").
* :class:`CompositePacked` -- alpha compositing over the kept samples of all rays at once (packed ray-major),
  with the backward written out analytically (no autograd graph of cumsum/exp/index_add nodes):
  w_i = T_i a_i, T_i = exp(-sum_{j<i} s_j), a_i = 1 - exp(-s_i), s_i = sigma_i delta;
  dL/ds_i = g_i (T_i - w_i) - sum_{j>i} g_j w_j, with g_i = dL/dw_i.

Departures: none in the maths. Points are clamped to the [-1, 1]^3 box before sampling (they lie on it up to
rounding: the samples run between the ray's box entry and exit), and the per-ray sums run in float64 over the
packed samples (long rays stay exact).
"""
from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F

__all__ = ["ray_box_intersect", "sample_grid", "density_gradient_grid", "density_normals",
           "sample_features", "cell_occupancy", "CompositePacked", "march_packed", "NORMAL_EPS"]

NORMAL_EPS = 1e-3  # |grad sigma| regulariser (density / length units; a surface's gradient is ~ sigma K / 4 >> 1)
_CORNERS = list(itertools.product((0, 1), repeat=3))  # (dx, dy, dz), x outermost


def ray_box_intersect(origins, dirs, lo=-1.0, hi=1.0):
    """Slab-method ray/box intersection.

    Parameters
    ----------
    origins, dirs : (R, 3) ray origins and directions.
    lo, hi : float or (3,) box corners.

    Returns
    -------
    near, far : (R,) entry/exit distances (``near`` clamped at 0, for cameras inside the box).
    hit : (R,) bool, the ray crosses the box in front of its origin.
    """
    safe = torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    t1, t2 = (lo - origins) / safe, (hi - origins) / safe
    near = torch.minimum(t1, t2).amax(-1).clamp(min=0.0)
    far = torch.maximum(t1, t2).amin(-1)
    return near, far, far > near


def sample_grid(grid: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Trilinear sample of one shape's grid at world points, zero outside the [-1, 1]^3 box.

    grid : (C, K, K, K) indexed [c, x, y, z]; pts : (N, 3) world points in (x, y, z) order. Returns (N, C).
    ``grid_sample`` reads coordinates[..., 0] along the last array axis (W = our z) and [..., 2] along D (our x),
    so the points go in flipped to (z, y, x); ``align_corners=False`` puts voxel centres at -1 + (i + 0.5) 2 / K.
    """
    out = F.grid_sample(grid[None], pts.flip(-1).reshape(1, 1, 1, -1, 3), mode="bilinear", padding_mode="zeros",
                        align_corners=False)
    return out.reshape(grid.shape[0], -1).T


def density_gradient_grid(grid: torch.Tensor) -> torch.Tensor:
    """Central differences of the density over one fine voxel, on the voxels around the grid.

    grid : (C, K, K, K) [c, x, y, z], channel 0 = density sigma (zero outside the grid, as :func:`sample_grid`).
    Returns (3, K + 2, K + 2, K + 2): entry i holds (sigma[c + e] - sigma[c - e]) / (2 h) for voxel c = i - 1 and
    each axis e, h = 2 / K, so it covers [-1 - h, 1 + h]^3 (one voxel more on each side than the grid).

    Why: trilinear interpolation is linear and shifts by whole voxels, so reading this grid trilinearly at p equals
    (sigma(p + h e) - sigma(p - h e)) / (2 h) of the trilinearly read density, exactly (for p in [-1, 1]^3, whose
    trilinear corners are voxels -1..K) -- the 6 extra reads per sample become one 3-channel read.
    """
    K = grid.shape[-1]
    v = F.pad(grid[0], (2,) * 6)  # (K + 4)^3, voxel c at c + 2
    mid = slice(1, K + 3)  # voxel c = i - 1 of the output is v[c + 2] = v[i + 1]
    gx = v[2:, mid, mid] - v[:-2, mid, mid]
    gy = v[mid, 2:, mid] - v[mid, :-2, mid]
    gz = v[mid, mid, 2:] - v[mid, mid, :-2]
    return torch.stack([gx, gy, gz]) * (K / 4.0)  # 1 / (2 h) = K / 4


def density_normals(grad_grid: torch.Tensor, pts: torch.Tensor, eps: float = NORMAL_EPS) -> torch.Tensor:
    """Outward unit normals of the density field, n = -grad sigma / sqrt(|grad sigma|^2 + eps^2), at world points.

    grad_grid : (3, K + 2, K + 2, K + 2) from :func:`density_gradient_grid`; pts : (N, 3) world (x, y, z) in
    [-1, 1]^3. Returns (N, 3) in the world frame. grad sigma is the central difference of the trilinearly read
    density over one fine voxel, h = 2 / K: d sigma / dx ~ (sigma(p + h e_x) - sigma(p - h e_x)) / (2 h), etc.
    (at voxel centres: ``np.gradient`` of the grid).
    Sign: the official ART-DECO forward difference points inward (+grad sigma); here n = -grad sigma, outward
    (DreamFusion §3.1; threestudio's fix e9880d8). Where the field is flat (|grad sigma| << eps) n -> 0.
    """
    h = 2.0 / (grad_grid.shape[-1] - 2)
    g = sample_grid(grad_grid, pts * (1.0 / (1.0 + h)))  # the (K + 2)-grid spans [-1 - h, 1 + h]^3
    return -g / (g.square().sum(-1, keepdim=True) + eps * eps).sqrt()


def sample_features(grid: torch.Tensor, pts: torch.Tensor, grad_grid: torch.Tensor | None = None):
    """What both marchers composite at each sample: grid (C, K, K, K), pts (N, 3) -> sigma (N,) and colour
    (N, C - 1 [+ 3]): the grid's channels 1: (albedo), then, given ``grad_grid`` (:func:`density_gradient_grid`),
    the world normal. (The albedo read is the one of ``normals=False``, bit for bit.)"""
    vals = sample_grid(grid, pts)
    color = vals[:, 1:]
    if grad_grid is not None:
        color = torch.cat([color, density_normals(grad_grid, pts)], 1)
    return vals[:, 0], color


def cell_occupancy(occ: torch.Tensor) -> torch.Tensor:
    """(K, K, K) bool occupancy -> (K+2, K+2, K+2) bool: entry c (c in [0, K]^3) is True where any of the voxels
    c - 1 + {0, 1}^3 inside the grid is occupied, i.e. where a sample whose trilinear cell is c can be non-zero.

    Indexed like the zero-padded grid (voxel v at v + 1), so a cell's entry sits at the index of its first corner
    floor(u - 1/2) + 1; the last index of each axis is always False."""
    K = occ.shape[-1]
    p = F.pad(occ[None, None].to(torch.uint8), (1,) * 6)[0, 0].bool()  # (K+2)^3, voxel v at v + 1
    cell = torch.zeros_like(p)
    core = cell[:K + 1, :K + 1, :K + 1]
    for dx, dy, dz in _CORNERS:
        core |= p[dx:dx + K + 1, dy:dy + K + 1, dz:dz + K + 1]
    return cell


class CompositePacked(torch.autograd.Function):
    """Alpha compositing of packed samples: s (N,) = sigma delta, color (N, Cc) or (N, 0), t (N,), ray (N,)
    ray index (ray-major, non-decreasing), R rays. Returns opacity (R,), rgb (R, Cc), depth (R,).
    Differentiable wrt s and color (see the module docstring for the backward)."""

    @staticmethod
    def forward(ctx, s, color, t, ray, R):
        s64 = s.double()
        cs = s64.cumsum(0)
        counts = torch.bincount(ray, minlength=R)
        ends = counts.cumsum(0)  # one past each ray's last sample
        start_cs = torch.cat([cs.new_zeros(1), cs]).index_select(0, ends - counts)  # before each ray's first sample
        T = torch.exp_(start_cs.index_select(0, ray).add_(s64).sub_(cs)).to(s.dtype)  # exp(-exclusive per-ray sum)
        w = T * -torch.expm1(-s)
        op = s.new_zeros(R).index_add_(0, ray, w)
        dep = s.new_zeros(R).index_add_(0, ray, w * t)
        rgb = color.new_zeros(R, color.shape[1]).index_add_(0, ray, w[:, None] * color)
        ctx.save_for_backward(color, t, ray, ends, T, w)
        return op, rgb, dep

    @staticmethod
    def backward(ctx, g_op, g_rgb, g_dep):
        color, t, ray, ends, T, w = ctx.saved_tensors
        gw = torch.addcmul(g_op.index_select(0, ray), g_dep.index_select(0, ray), t)  # dL/dw_i
        g_rgb_r = g_rgb.index_select(0, ray)
        if color.shape[1]:
            gw += (g_rgb_r * color).sum(1)
        cw = (gw * w).double().cumsum_(0)
        end_cw = torch.cat([cw.new_zeros(1), cw]).index_select(0, ends)
        after = end_cw.index_select(0, ray).sub_(cw).to(w.dtype)  # sum_{j > i, same ray} g_j w_j
        g_s = (T - w).mul_(gw).sub_(after)
        return g_s, g_rgb_r.mul_(w[:, None]), None, None, None


def _candidates(occ_cell, o, d, jitter, n_samples, near, far, near_o, far_o, chunk):
    """Kept (ray, sample index) pairs: ray-major, inside the occupied box, trilinear cell occupied."""
    K = occ_cell.shape[-1] - 2
    P = K + 2
    flat = occ_cell.reshape(-1)
    lin_w = torch.tensor([P * P, P, 1], dtype=o.dtype, device=o.device)
    delta = (far - near) / n_samples
    # only the sample indices whose t lies in the occupied box (one extra on each side)
    i_lo = (((near_o - near) / delta - jitter).floor() - 1).clamp(0, n_samples)
    i_hi = (((far_o - near) / delta - jitter).ceil() + 1).clamp(0, n_samples)
    rays, steps = [], []
    for s in range(0, o.shape[0], chunk):
        sl = slice(s, s + chunk)
        n_c = (i_hi[sl] - i_lo[sl])
        width = int(n_c.max()) if n_c.numel() else 0
        if width <= 0:
            continue
        j = torch.arange(width, device=o.device, dtype=o.dtype)
        t0 = near[sl] + (i_lo[sl] + jitter[sl]) * delta[sl]
        a = (o[sl] + t0[:, None] * d[sl] + 1.0) * (K / 2) + 0.5  # u + 1/2: first corner + 1
        b = (delta[sl, None] * d[sl]) * (K / 2)
        u = torch.addcmul(a[:, None, :], j[None, :, None], b[:, None, :])  # (Rc, width, 3)
        lin = u.floor_().clamp_(0, K) @ lin_w  # cell row (u up to rounding; see march_packed)
        keep = flat[lin.long()] & (j[None, :] < n_c[:, None])
        r, jj = keep.nonzero().unbind(1)
        rays.append(r + s), steps.append(jj)
    if not rays:
        e = torch.zeros(0, dtype=torch.long, device=o.device)
        return e, e.to(o.dtype), delta, i_lo
    return torch.cat(rays), torch.cat(steps).to(o.dtype), delta, i_lo


def march_packed(grid, o, d, jitter, n_samples, occ, chunk, normals=False):
    """Empty-space-skipping marcher for one shape; same samples and result as the dense marcher.

    grid (C, K, K, K) [c, x, y, z]; o, d (R, 3) rays in (x, y, z); jitter (R,); occ (K, K, K) bool [x, y, z],
    the voxels that may be non-zero. Returns opacity (R,), features (R, C - 1 + 3 normals) or None (the composited
    :func:`sample_features`: albedo, then the world normal if ``normals``), depth (R,)."""
    R, C, K = o.shape[0], grid.shape[0], grid.shape[-1]
    Cc = C - 1 + 3 * bool(normals)
    empty = (grid.new_zeros(R), grid.new_zeros(R, Cc) if Cc else None, grid.new_zeros(R))
    nz = occ.nonzero()
    if nz.shape[0] == 0:
        return empty
    near, far, hit = ray_box_intersect(o, d)
    h = 2.0 / K  # cull rays that miss the box of the occupied cells (one voxel margin)
    lo, hi = -1.0 + nz.amin(0) * h - h / 2 - 1e-4, -1.0 + (nz.amax(0) + 1) * h + h / 2 + 1e-4
    near_o, far_o, hit_o = ray_box_intersect(o, d, lo.to(o), hi.to(o))
    idx = (hit & hit_o).nonzero().squeeze(1)
    if idx.shape[0] == 0:
        return empty
    ray, step, delta, i_lo = _candidates(cell_occupancy(occ), o[idx], d[idx], jitter[idx], n_samples, near[idx],
                                         far[idx], near_o[idx], far_o[idx], chunk)
    if ray.shape[0] == 0:
        return empty
    # the kept samples, with exactly the dense path's arithmetic: t = near + (i + jitter) delta, p = o + t d
    per_ray = torch.stack([near[idx], jitter[idx], i_lo, delta], 1).index_select(0, ray)  # one gather
    n_r, jit_r, lo_r, delta_r = per_ray.unbind(1)
    t = n_r + ((lo_r + step) + jit_r) * delta_r
    pts = torch.addcmul(o[idx].index_select(0, ray), t[:, None], d[idx].index_select(0, ray))
    sigma, color = sample_features(grid, pts, density_gradient_grid(grid) if normals else None)  # (N,), (N, Cc)
    op, rgb, dep = CompositePacked.apply(sigma * delta_r, color, t, ray, idx.shape[0])
    out_op = grid.new_zeros(R).index_copy(0, idx, op)
    out_dep = grid.new_zeros(R).index_copy(0, idx, dep)
    out_rgb = grid.new_zeros(R, Cc).index_copy(0, idx, rgb) if Cc else None
    return out_op, out_rgb, out_dep
