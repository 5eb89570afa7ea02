"""Mesh export: marching cubes on the detailed density, coloured by the albedo grid.

The export threshold (a common question: "which threshold?")
------------------------------------------------------------
The surface is the iso-surface ``density = 30`` (:data:`EXPORT_THRESHOLD`), in the same 1/length units as
the renderer (grid spans [-1, 1]^3). Why 30:

* it is the paper's occupancy threshold (supplementary, Strict-IoU), so the exported mesh encloses exactly
  the voxels the structure metrics count as occupied;
* optically, a ray crossing one fine voxel (length 2/K) of density 30 is ``1 - exp(-30 * 2/64) ~ 61 %``
  opaque at K = 64 (``~ 37 %`` at the paper's K = 128): the iso-surface sits where the rendered shape turns
  from see-through to solid. Lower thresholds keep faint "fog"; higher ones erode thin parts.
* it is fixed, never automatic: the same density always gives the same mesh.

ShaDDR's GUI uses 0.4 because its output is an occupancy in [0, 1]; ART-DECO's is an unbounded density.

Conventions: the grid is padded by one zero voxel on every side so that surfaces touching the border
close; vertices are mapped from voxel indices to world ``x, y, z`` (z up) with the voxel-centre convention
of :mod:`artdeco_lite.voxels` (index i -> ``-1 + (i + 0.5) * 2 / K``) and clamped to the cube [-1, 1]^3
(a border voxel's outer face is at +-1; the padding's centre lies beyond it).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .checkpointing import atomic_write
from .metrics import OCCUPANCY_THRESHOLD, _check_density

__all__ = ["EXPORT_THRESHOLD", "MESH_FORMATS", "density_to_mesh", "export_mesh", "check_mesh_suffix"]

EXPORT_THRESHOLD = OCCUPANCY_THRESHOLD  # iso-level of the exported surface, 1/length units (see module docstring)
MESH_FORMATS = {".glb": "glb", ".ply": "ply", ".obj": "obj"}  # suffix -> trimesh file_type


def _check_albedo(albedo, K: int) -> np.ndarray:
    if albedo is None:
        return np.full((K, K, K, 3), 0.7, dtype=np.float32)  # no albedo: light grey
    a = np.asarray(albedo, dtype=np.float32)
    if a.shape != (K, K, K, 3):
        raise ValueError(f"albedo must have shape (K, K, K, 3) = {(K, K, K, 3)} to match the density; got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("albedo contains NaN or inf")
    return np.clip(a, 0.0, 1.0)


def _trilinear_weights(p: np.ndarray, K: int):
    """Corner indices (8, V, 3) and weights (8, V) of trilinear interpolation at index-space points p (V, 3)."""
    p = np.clip(p, 0.0, K - 1.0)
    i0 = np.minimum(np.floor(p).astype(np.int64), K - 2) if K > 1 else np.zeros_like(p, dtype=np.int64)
    f = p - i0
    idx, w = [], []
    for c in range(8):
        o = np.array([(c >> 2) & 1, (c >> 1) & 1, c & 1])
        idx.append(np.minimum(i0 + o, K - 1))
        w.append(np.prod(np.where(o == 1, f, 1.0 - f), axis=1))
    return np.stack(idx), np.stack(w)


def sample_vertex_colors(density: np.ndarray, albedo: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Albedo at index-space points p (V, 3) by trilinear interpolation weighted by density -> (V, 3) in [0, 1].

    Density weighting: voxels with (near) zero density are never seen by the renderer, so their albedo is
    untrained noise; weighting the 8 corners by density gives the colour the renderer shows. Where all
    corners are empty the plain trilinear value is used.
    """
    K = density.shape[0]
    idx, w = _trilinear_weights(p, K)
    a = albedo[idx[..., 0], idx[..., 1], idx[..., 2]]  # (8, V, 3)
    d = density[idx[..., 0], idx[..., 1], idx[..., 2]].astype(np.float64)  # (8, V)
    wd = w * d
    s = wd.sum(0, keepdims=True)
    wd = np.where(s > 0, wd / np.where(s > 0, s, 1.0), w)
    return np.clip((wd[..., None] * a).sum(0), 0.0, 1.0)


def density_to_mesh(density, albedo=None, threshold: float = EXPORT_THRESHOLD, smooth: bool = False):
    """Triangle mesh of the iso-surface ``density = threshold``, with vertex colours from ``albedo``.

    Parameters
    ----------
    density : array_like float, (K, K, K) indexed [x, y, z]
        Detailed density (1/length units), e.g. from ``Detailizer.detailize``.
    albedo : array_like float, (K, K, K, 3) in [0, 1], or None (grey)
    threshold : float
        Iso-level (default 30, see the module docstring).
    smooth : bool
        Apply Taubin smoothing (volume-preserving; 10 iterations) to hide the voxel staircase.

    Returns
    -------
    trimesh.Trimesh with vertices in world coordinates inside [-1, 1]^3 and RGBA uint8 vertex colours.

    Raises
    ------
    ValueError
        Bad shapes / NaN, or nothing above the threshold (the message gives the maximum density).
    """
    import trimesh
    from skimage.measure import marching_cubes

    d = _check_density(density).astype(np.float32)
    K = d.shape[0]
    a = _check_albedo(albedo, K)
    threshold = float(threshold)
    if not np.isfinite(threshold):
        raise ValueError(f"threshold must be finite; got {threshold}")
    if not (d > threshold).any():
        raise ValueError(f"nothing to export: no voxel has density above the threshold {threshold:g} "
                         f"(max density {float(d.max()):.3g}); lower the threshold")
    padded = np.pad(d, 1)  # one zero voxel on every side closes surfaces at the border
    verts, faces, _, _ = marching_cubes(padded, level=threshold, allow_degenerate=False)
    p = verts.astype(np.float64) - 1.0  # index space of the un-padded grid
    world = np.clip(-1.0 + (p + 0.5) * (2.0 / K), -1.0, 1.0)  # voxel-centre convention, clamped to the cube
    rgb = sample_vertex_colors(d, a, p)
    colors = np.concatenate([np.round(rgb * 255), np.full((len(rgb), 1), 255)], axis=1).astype(np.uint8)
    # skimage orients faces by the gradient (pointing to increasing density = inward); flip them outward.
    mesh = trimesh.Trimesh(vertices=world, faces=faces[:, ::-1], vertex_colors=colors, process=False)
    if smooth:
        trimesh.smoothing.filter_taubin(mesh, iterations=10)
        np.clip(mesh.vertices, -1.0, 1.0, out=mesh.vertices)
    return mesh


def check_mesh_suffix(path) -> str:
    """The trimesh file type for ``path``'s suffix (.glb, .ply, .obj); ValueError for anything else."""
    suffix = Path(path).suffix.lower()
    if suffix not in MESH_FORMATS:
        raise ValueError(f"unknown mesh format {suffix or '(no suffix)'!r} for {os.fspath(path)}; "
                         f"use one of {', '.join(MESH_FORMATS)}")
    return MESH_FORMATS[suffix]


def write_atomic(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`artdeco_lite.checkpointing.atomic_write`: never a partial file)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def export_mesh(density, albedo, path, threshold: float = EXPORT_THRESHOLD, smooth: bool = False):
    """Marching-cubes mesh of ``density`` written to ``path`` (GLB, PLY or OBJ by suffix), atomically.

    The suffix is checked and the mesh built before anything touches the disk, so on any error no file
    (partial or empty) is left behind. Returns the ``trimesh.Trimesh`` that was written.
    """
    file_type = check_mesh_suffix(path)
    mesh = density_to_mesh(density, albedo, threshold=threshold, smooth=smooth)
    data = mesh.export(file_type=file_type)  # str for OBJ, bytes otherwise
    write_atomic(path, data.encode() if isinstance(data, str) else data)
    return mesh
