"""DECOLLAGE-style data augmentation of coarse voxel grids (paper §3.3).

"We randomly scale the existing shapes in x, y, and z directions, and apply random rotations and
merge multiple shapes into a single shape" (§3.3, after DECOLLAGE). DECOLLAGE's recipe: per-axis
scale U(0.7, 2.0) with a trilinear resize thresholded at 0.3, the largest side clamped to 0.7 of
the grid and the shape centred; optional rot90 about the vertical axis; "combination" = the union
of two augmented copies, the second offset by U(0.3, 0.7) of the first's extent, on the same ground.

Departures (named in :class:`AugmentConfig`): the clamp is drawn in U(0.7, 0.9) instead of fixed
0.7, and the trilinear resize runs on a ``supersample``-times finer grid followed by max-pooling,
so that one-voxel legs survive a strong shrink at k = 16 (DECOLLAGE works at 256^3 where this
does not matter). ``supersample=1`` is DECOLLAGE's plain resize.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .voxels import upsample_nearest_t, validate_voxels

__all__ = ["AugmentConfig", "resize_voxels", "place_on_ground", "augment", "merge"]


@dataclass(frozen=True)
class AugmentConfig:
    scale_range: tuple = (0.7, 2.0)     # per-axis scale factor range (DECOLLAGE)
    threshold: float = 0.3              # occupancy threshold after the trilinear resize (DECOLLAGE)
    max_side_range: tuple = (0.7, 0.9)  # largest side clamped to this fraction of k (DECOLLAGE: 0.7)
    rotate: bool = True                 # random rot90 about z (DECOLLAGE: optional)
    supersample: int = 4                # departure: resize at 4x then max-pool (1 = plain DECOLLAGE)
    offset_range: tuple = (0.3, 0.7)    # merge: second copy offset by this fraction of the first's extent


def resize_voxels(v, size, threshold: float = 0.3, supersample: int = 4) -> np.ndarray:
    """Resize a 3D bool array (any box shape) to ``size`` by trilinear interpolation + threshold.

    Parameters
    ----------
    v : bool array (a, b, c), non-empty.
    size : three positive ints, the output shape.
    threshold : a voxel is occupied where the interpolated occupancy exceeds it.
    supersample : run the resize on a grid this many times finer (nearest-upsampled input,
        trilinear to ``supersample * size``) then max-pool back; keeps thin parts.

    Returns
    -------
    bool array of shape ``size``; never empty (falls back to any positive coverage).
    """
    a = np.asarray(v, dtype=bool)
    size = tuple(int(s) for s in size)
    if a.ndim != 3 or len(size) != 3 or min(size) < 1:
        raise ValueError(f"need a 3D array and a 3-int positive size; got shape {a.shape}, size {size}")
    if not a.any():
        raise ValueError("cannot resize an empty grid")
    s = int(supersample)
    x = upsample_nearest_t(torch.from_numpy(a.astype(np.float32))[None, None], s)   # (1, 1, s*a, s*b, s*c)
    x = F.interpolate(x, size=tuple(s * n for n in size), mode="trilinear", align_corners=False)
    for thr in (threshold, 0.0):
        out = F.max_pool3d((x > thr).float(), kernel_size=s, stride=s) if s > 1 else (x > thr).float()
        if out.any():
            return out[0, 0].numpy() > 0.5
    out = np.zeros(size, bool)                                    # unreachable in practice: keep one voxel
    out[tuple(n // 2 for n in size)] = True
    return out


def _bbox(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index bounding box (lo, hi exclusive) of a non-empty bool array of any box shape."""
    idx = np.argwhere(a)
    return idx.min(0), idx.max(0) + 1


def place_on_ground(part: np.ndarray, k: int) -> np.ndarray:
    """Put a cropped part into a (k, k, k) grid: centred in x and y, lowest voxel on z index 0.
    Parts larger than the grid are clipped (centred in x, y; the top is cut in z)."""
    part = np.asarray(part, dtype=bool)
    lo, hi = _bbox(part)
    part = part[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    out = np.zeros((k, k, k), bool)
    src, dst = [], []
    for axis, n in enumerate(part.shape):
        start = (k - n) // 2 if axis < 2 else 0                  # negative when the part is too big
        s0, d0 = max(0, -start), max(0, start)
        m = min(n - s0, k - d0)
        src.append(slice(s0, s0 + m)); dst.append(slice(d0, d0 + m))
    out[tuple(dst)] = part[tuple(src)]
    return out


def _augment_one(a: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    k = a.shape[0]
    lo, hi = _bbox(a)
    crop = a[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    size = np.array(crop.shape, float) * rng.uniform(*cfg.scale_range, size=3)   # per-axis scale
    max_side = rng.uniform(*cfg.max_side_range) * k
    if size.max() > max_side:                                    # clamp the largest side
        size *= max_side / size.max()
    out = resize_voxels(crop, np.maximum(1, np.round(size)), cfg.threshold, cfg.supersample)
    quarter_turns = int(rng.integers(4)) if cfg.rotate else 0
    return place_on_ground(np.rot90(out, quarter_turns, axes=(0, 1)), k)


def merge(a, b, rng: np.random.Generator, config: AugmentConfig | None = None) -> np.ndarray:
    """DECOLLAGE "combination": the union of augmented copies of ``a`` and ``b`` side by side.

    Both copies stand on the ground; along a random horizontal axis the second starts
    U(0.3, 0.7) of the first's extent after the first's start. The union is re-centred in x, y
    and clipped to the (k, k, k) grid. Returns bool (k, k, k), never empty.
    """
    cfg = config or AugmentConfig()
    a = validate_voxels(a, "a")
    b = validate_voxels(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"a and b must have the same shape; got {a.shape} and {b.shape}")
    k = a.shape[0]
    A, B = _augment_one(a, rng, cfg), _augment_one(b, rng, cfg)
    axis = int(rng.integers(2))
    loA, hiA = _bbox(A)
    loB, _ = _bbox(B)
    shift = int(loA[axis] + round(rng.uniform(*cfg.offset_range) * (hiA[axis] - loA[axis])) - loB[axis])
    canvas = np.zeros((3 * k, 3 * k, k), bool)                   # room for both before clipping
    canvas[k:2 * k, k:2 * k] = A
    sl = [slice(k, 2 * k), slice(k, 2 * k)]
    sl[axis] = slice(k + shift, 2 * k + shift)
    canvas[tuple(sl)] |= B
    out = place_on_ground(canvas, k)
    return out if out.any() else A


def augment(v, rng: np.random.Generator, merge_with=None, config: AugmentConfig | None = None) -> np.ndarray:
    """Random per-axis scale + rot90 about z (and, with ``merge_with``, a DECOLLAGE merge).

    Parameters
    ----------
    v : bool (k, k, k) coarse grid.
    rng : ``np.random.default_rng(seed)``; the result is a deterministic function of its state.
    merge_with : optional second (k, k, k) grid: return :func:`merge` ``(v, merge_with, rng)``.

    Returns
    -------
    bool (k, k, k): non-empty, centred in x and y, standing on z index 0.
    """
    cfg = config or AugmentConfig()
    if merge_with is not None:
        return merge(v, merge_with, rng, cfg)
    return _augment_one(validate_voxels(v), rng, cfg)
