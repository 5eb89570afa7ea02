"""Voxel grids: the one convention every module of artdeco-lite shares.

Convention (keep it everywhere)
-------------------------------
* Arrays are indexed ``[x, y, z]``; **z is up**.
* A grid of resolution ``k`` spans the cube ``[-1, 1]^3``; voxel ``i`` along an axis has
  centre ``-1 + (i + 0.5) * 2 / k`` and edge length ``2 / k``.
* Public functions take and return **numpy** arrays; the work is done in **torch**
  (the ``*_t`` functions take ``(B, 1, k, k, k)`` float tensors and are what the networks
  and the trainer call).

The structure mask of paper §3.1 ("we dilate the input voxel grid by one voxel and then
upsample it to K^3 via nearest neighbour") is :func:`structure_mask`.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

DilateMode = Literal["coarse", "fine", "none"]
DILATE_MODES = ("coarse", "fine", "none")

__all__ = [
    "MAX_K",
    "check_grid_size",
    "load_voxels",
    "validate_voxels",
    "voxel_centers",
    "dilate",
    "upsample_nearest",
    "downsample_max",
    "bounding_box",
    "structure_mask",
    "dilate_t",
    "upsample_nearest_t",
    "downsample_max_t",
    "structure_mask_t",
]


# --------------------------------------------------------------------------- validation
def validate_voxels(v, name: str = "voxels", allow_empty: bool = False) -> np.ndarray:
    """Check that ``v`` is a cubic, binary, finite 3D occupancy grid and return it as bool.

    Parameters
    ----------
    v : array_like, shape (k, k, k)
        Occupancy grid; bool, or numbers that are all 0 or 1.
    name : str
        Used in error messages.
    allow_empty : bool
        Accept a grid with no occupied voxel.

    Returns
    -------
    np.ndarray of bool, shape (k, k, k)

    Raises
    ------
    ValueError
        Saying what is wrong: not 3D, not cubic, NaN/inf, values other than 0/1, or empty.
    """
    if isinstance(v, torch.Tensor):
        v = v.detach().cpu().numpy()
    a = np.asarray(v)
    if a.ndim != 3:
        raise ValueError(f"{name} must be a 3D array (k, k, k) indexed [x, y, z]; got shape {a.shape}")
    if not (a.shape[0] == a.shape[1] == a.shape[2]):
        raise ValueError(f"{name} must be cubic (k, k, k); got shape {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"{name} has size 0; expected (k, k, k) with k >= 1")
    if a.dtype != bool:
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"{name} must be bool or numeric; got dtype {a.dtype}")
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            raise ValueError(f"{name} contains NaN or inf; expected a binary 0/1 grid")
        bad = (a != 0) & (a != 1)
        if bad.any():
            vals = np.unique(a[bad])[:5]
            raise ValueError(f"{name} must be binary (0/1 or bool); found other values, e.g. {vals.tolist()}")
        a = a.astype(bool)
    if not allow_empty and not a.any():
        raise ValueError(f"{name} is empty (no occupied voxel); nothing to detailize")
    return a


MAX_K = 64  # largest coarse grid load_voxels / Detailizer.detailize accept by default: output (4k)^3 = 256^3 at
# k = 64 (~67 M voxels, ~1 GB of float32 fields); the paper uses k = 32


def check_grid_size(shape, name: str = "voxels", max_k: int | None = MAX_K) -> None:
    """Refuse a grid larger than ``max_k``^3 from its shape alone (before any data is read or copied)."""
    if max_k is None:
        return
    shape = tuple(int(n) for n in shape)
    if (len(shape) == 3 and max(shape) > max_k) or int(np.prod(shape, dtype=np.float64)) > max_k ** 3:
        k = max(shape) if shape else 0
        raise ValueError(f"{name} is {'x'.join(map(str, shape))} ({k}^3 grid); the output would be {4 * k}^3 (too "
                         f"large for a CPU): use k <= {max_k} (e.g. artdeco_lite.voxels.downsample_max)")


# .npy header readers by format version. Version 3.0 differs from 2.0 only in encoding the header as utf-8 rather
# than latin-1, which gives the same dict for every numeric dtype, so 2.0's reader reads its shape.
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0,
                   (3, 0): np.lib.format.read_array_header_2_0}


def load_voxels(path, max_k: int | None = MAX_K) -> np.ndarray:
    """Read a (k, k, k) 0/1 or bool grid from a ``.npy`` file (no pickles) and validate it -> bool (k, k, k).

    The size is checked from the file's header before the data is read, so a 1024^3 file is refused without
    reading its 1 GB. Every failure is a one-line ValueError / FileNotFoundError naming the file.
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"input file not found: {path}")
    try:
        with open(path, "rb") as f:
            if f.read(2) == b"PK":
                raise ValueError(f"{path} holds several arrays (.npz); save one (k, k, k) grid with np.save")
            f.seek(0)
            version = np.lib.format.read_magic(f)
            read_header = _HEADER_READERS.get(version)
            if read_header is None:
                raise ValueError(f"unsupported .npy format version {version[0]}.{version[1]}")
            shape = read_header(f)[0]  # header only: no data read yet
        check_grid_size(shape, str(path), max_k)
        a = np.load(path, allow_pickle=False)
    except ValueError as e:
        if str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path} is not a readable .npy array ({type(e).__name__}: {e})") from None
    except Exception as e:  # pickled object arrays, corrupt headers, truncated data, ...
        raise ValueError(f"{path} is not a readable .npy array ({type(e).__name__}: {e})") from None
    return validate_voxels(a, name=str(path))


def _check_factor(factor: int) -> int:
    if int(factor) != factor or factor < 1:
        raise ValueError(f"factor must be a positive integer; got {factor!r}")
    return int(factor)


def _to_t(v: np.ndarray) -> torch.Tensor:
    """(k, k, k) numpy -> (1, 1, k, k, k) float32 torch."""
    return torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))[None, None]


# --------------------------------------------------------------------------- torch core
def dilate_t(v: torch.Tensor, r: int = 1) -> torch.Tensor:
    """Binary dilation by ``r`` voxels in the 26-neighbourhood (a (2r+1)^3 cube).

    Args:
        v: (B, 1, k, k, k) occupancy in {0, 1}.
        r: radius in voxels (0 = identity).
    Returns:
        (B, 1, k, k, k) dilated occupancy, same dtype.
    """
    if r == 0:
        return v
    # = F.max_pool3d(v, 2r+1, stride=1, padding=r), as a max over shifted views one axis at a time (separable):
    # ~9x faster on CPU at 128^3 than the 3D max-pool kernel
    p = F.pad(v, (r,) * 6, value=float("-inf"))
    for axis in (2, 3, 4):
        n = p.shape[axis] - 2 * r
        out = p.narrow(axis, 0, n)
        for s in range(1, 2 * r + 1):
            out = torch.maximum(out, p.narrow(axis, s, n))
        p = out
    return p.contiguous()


def upsample_nearest_t(v: torch.Tensor, factor: int) -> torch.Tensor:
    """Nearest upsampling: (B, C, k, k, k) -> (B, C, k*f, k*f, k*f). Each voxel becomes an f^3 block."""
    f = _check_factor(factor)
    if f == 1:
        return v
    return v.repeat_interleave(f, dim=-3).repeat_interleave(f, dim=-2).repeat_interleave(f, dim=-1)


def downsample_max_t(v: torch.Tensor, factor: int) -> torch.Tensor:
    """Max-pool downsampling: (B, C, K, K, K) -> (B, C, K/f, K/f, K/f); K must be divisible by f."""
    f = _check_factor(factor)
    if v.shape[-1] % f:
        raise ValueError(f"grid size {v.shape[-1]} is not divisible by factor {f}")
    return F.max_pool3d(v, kernel_size=f, stride=f) if f > 1 else v


def structure_mask_t(v: torch.Tensor, factor: int = 4, dilate: DilateMode = "coarse") -> torch.Tensor:
    """The structure mask ``v_m`` of paper §3.1, in torch.

    Args:
        v: (B, 1, k, k, k) coarse occupancy in {0, 1}.
        factor: upsampling factor K / k (paper: 128 / 32 = 4).
        dilate: ``"coarse"`` (paper §3.1 and DECOR-GAN/ShaDDR: dilate by one *coarse* voxel,
            then nearest-upsample), ``"fine"`` (official code, stage 1: upsample, then dilate
            by one *fine* voxel), or ``"none"`` (official code, stage 2: upsample only).
    Returns:
        (B, 1, K, K, K) binary mask, same dtype as ``v``.
    """
    if dilate == "coarse":
        return upsample_nearest_t(dilate_t(v, 1), factor)
    if dilate == "fine":
        return dilate_t(upsample_nearest_t(v, factor), 1)
    if dilate == "none":
        return upsample_nearest_t(v, factor)
    raise ValueError(f"dilate must be one of {DILATE_MODES}; got {dilate!r}")


# --------------------------------------------------------------------------- numpy surface
def voxel_centers(k: int) -> np.ndarray:
    """Voxel-centre coordinates along one axis: ``-1 + (i + 0.5) * 2 / k`` for i in 0..k-1. Shape (k,)."""
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer; got {k!r}")
    return (-1.0 + (np.arange(k) + 0.5) * 2.0 / k).astype(np.float32)


def dilate(v, r: int = 1) -> np.ndarray:
    """Binary dilation of a (k, k, k) grid by ``r`` voxels (26-neighbourhood). Returns bool (k, k, k)."""
    a = validate_voxels(v, allow_empty=True)
    if int(r) != r or r < 0:
        raise ValueError(f"r must be a non-negative integer; got {r!r}")
    return dilate_t(_to_t(a), int(r))[0, 0].numpy() > 0.5


def upsample_nearest(v, factor: int) -> np.ndarray:
    """Nearest upsampling of a (k, k, k) grid to (k*f, k*f, k*f), keeping dtype (bool stays bool)."""
    a = np.asarray(v)
    if a.ndim != 3:
        raise ValueError(f"expected a 3D array; got shape {a.shape}")
    f = _check_factor(factor)
    return a.repeat(f, 0).repeat(f, 1).repeat(f, 2)


def downsample_max(v, factor: int) -> np.ndarray:
    """Max-pool a (K, K, K) grid down to (K/f, K/f, K/f) (an output voxel is set if any of its f^3 children is)."""
    a = np.asarray(v)
    if a.ndim != 3 or len(set(a.shape)) != 1:
        raise ValueError(f"expected a cubic 3D array; got shape {a.shape}")
    f = _check_factor(factor)
    k = a.shape[0]
    if k % f:
        raise ValueError(f"grid size {k} is not divisible by factor {f}")
    return a.reshape(k // f, f, k // f, f, k // f, f).max(axis=(1, 3, 5))


def bounding_box(v) -> tuple[np.ndarray, np.ndarray]:
    """Index bounding box of the occupied voxels: ``(lo, hi)`` int arrays of shape (3,), ``hi`` exclusive."""
    a = validate_voxels(v)
    idx = np.argwhere(a)
    return idx.min(0), idx.max(0) + 1


def structure_mask(v, factor: int = 4, dilate: DilateMode = "coarse") -> np.ndarray:
    """The structure mask ``v_m`` (paper §3.1) of a coarse grid: bool array (k*f, k*f, k*f).

    See :func:`structure_mask_t` for the three ``dilate`` variants. The default is the paper's.
    """
    a = validate_voxels(v)
    if dilate not in DILATE_MODES:
        raise ValueError(f"dilate must be one of {DILATE_MODES}; got {dilate!r}")
    return structure_mask_t(_to_t(a), factor, dilate)[0, 0].numpy() > 0.5
