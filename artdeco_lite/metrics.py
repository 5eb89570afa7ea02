"""Evaluation metrics of the ART-DECO supplementary ("Evaluation metrics").

Structure consistency (Strict-IoU, Loose-IoU; DECOR-GAN ``evalAE.py``)::

    v'  = maxpool_{K/k}( v_d > 30 )                 # voxelize the density at 30, pool down to k^3
    Strict-IoU = |v & v'|_1 / |v | v'|_1            # supplementary, Strict-IoU equation
    Loose-IoU  = |v & v'|_1 / |v|_1                 # supplementary, Loose-IoU equation

``v`` is the coarse input (k, k, k), ``v_d`` the detailizer's density (K, K, K) in units of 1/length
in the [-1, 1]^3 frame (see :mod:`artdeco_lite.voxels`). A fine voxel is occupied iff its density is
**strictly greater** than the threshold (density exactly 30 is empty), as in ``density > threshold``
of threestudio's isosurface code.

Rendering metrics: the paper uses CLIP score and Render-FID with real CLIP / Stable Diffusion; this
project replaces them by the toy judge's analogues (:mod:`artdeco_lite.toy.judge`), exposed as
:func:`artdeco_lite.toy.evaluation.style_score` and ``render_fid`` (the method's modules never import the toy world).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .voxels import downsample_max, validate_voxels

__all__ = ["OCCUPANCY_THRESHOLD", "StructureScores", "binarize", "voxelize_density", "strict_iou", "loose_iou",
           "structure_scores"]

OCCUPANCY_THRESHOLD = 30.0  # supplementary, Strict-IoU: "voxelize the density field using a threshold value of 30"


class StructureScores(NamedTuple):
    strict_iou: float  # |v & v'| / |v | v'|
    loose_iou: float  # |v & v'| / |v|


def _check_density(density, name: str = "density") -> np.ndarray:
    d = np.asarray(density)
    if d.ndim != 3 or len(set(d.shape)) != 1 or d.shape[0] == 0:
        raise ValueError(f"{name} must be a cubic 3D array (K, K, K) indexed [x, y, z]; got shape {d.shape}")
    if not np.issubdtype(d.dtype, np.number) and d.dtype != bool:
        raise ValueError(f"{name} must be numeric; got dtype {d.dtype}")
    if np.issubdtype(d.dtype, np.floating) and not np.isfinite(d).all():
        raise ValueError(f"{name} contains NaN or inf")
    return d


def binarize(density, threshold: float = OCCUPANCY_THRESHOLD) -> np.ndarray:
    """Occupancy of a density grid: ``density > threshold`` (strict). (K, K, K) -> bool (K, K, K)."""
    return _check_density(density) > float(threshold)


def voxelize_density(density, k: int, threshold: float = OCCUPANCY_THRESHOLD) -> np.ndarray:
    """``v'`` of the supplementary: binarize at ``threshold``, then max-pool (K, K, K) down to (k, k, k)."""
    occ = binarize(density, threshold)
    K = occ.shape[0]
    if int(k) != k or k < 1 or K % k:
        raise ValueError(f"density resolution K={K} is not a multiple of the coarse resolution k={k}")
    return downsample_max(occ, K // int(k))


def structure_scores(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> StructureScores:
    """Strict-IoU and Loose-IoU of a detailed density against its coarse input.

    Parameters
    ----------
    density : array_like float, (K, K, K), K a multiple of k
        Detailed density v_d (1/length units).
    coarse : array_like bool or 0/1, (k, k, k), not empty
        The coarse input v.
    threshold : float
        Occupancy threshold (paper: 30); a fine voxel is occupied iff ``density > threshold``.

    Returns
    -------
    StructureScores(strict_iou, loose_iou), floats in [0, 1].
    """
    v = validate_voxels(coarse, name="coarse")  # non-empty, so |v| >= 1 and |v | v'| >= 1
    v_prime = voxelize_density(density, v.shape[0], threshold)
    inter = np.count_nonzero(v & v_prime)
    union = np.count_nonzero(v | v_prime)
    return StructureScores(inter / union, inter / np.count_nonzero(v))


def strict_iou(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Strict-IoU = |v & v'| / |v | v'| (see :func:`structure_scores`)."""
    return structure_scores(density, coarse, threshold).strict_iou


def loose_iou(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Loose-IoU = |v & v'| / |v|: the share of coarse voxels that the detailed shape fills (see structure_scores)."""
    return structure_scores(density, coarse, threshold).loose_iou
