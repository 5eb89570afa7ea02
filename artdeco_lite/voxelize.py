"""Voxelize your own triangle mesh into a coarse input grid (paper §3.3: "we simply voxelize the
existing shapes into coarse voxel grids").

A voxel is occupied when its centre is inside the mesh *or* the surface passes through its open
interior, so thin parts (a sheet thinner than a voxel) are kept. "Inside" is the winding number
of the centre, computed exactly by casting a ray up (+z) from every voxel centre and summing the
signed crossings (+1 through an up-facing triangle, -1 through a down-facing one). This is
correct for any closed mesh, including several overlapping closed parts (a union built with
``trimesh.util.concatenate`` without a boolean operation): their winding numbers add.
Open (non-watertight) meshes get an unreliable inside; use ``fill=False`` for them.

The official code voxelizes to binvox 512^3 and max-pools to 32^3 (reference.md); here the mesh
is voxelized directly at k, which is the same "any part of the voxel is occupied" rule up to
sampling of the surface.
"""
from __future__ import annotations

import numpy as np

from .voxels import voxel_centers

__all__ = ["normalize_vertices", "voxelize_mesh"]

_FACE_TOL = 1e-6   # points this close (in voxel units) to a voxel face belong to no voxel's interior


def normalize_vertices(vertices, up: str = "z", ground: bool = True) -> np.ndarray:
    """Map vertices into [-1, 1]^3 with z up: centre the bounding box, scale its longest side to 2.

    Parameters
    ----------
    vertices : (N, 3) float.
    up : the input's up axis, ``"z"`` (kept) or ``"y"`` (glTF/OBJ/ShapeNet style; rotated +90 deg
        about x so that +y becomes +z and +z becomes -y).
    ground : move the lowest point to z = -1 (the shape stands on the ground like the generated data).
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be a non-empty (N, 3) array; got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("vertices contain NaN or inf")
    if up == "y":
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    elif up != "z":
        raise ValueError(f"up must be 'z' or 'y'; got {up!r}")
    lo, hi = v.min(0), v.max(0)
    extent = (hi - lo).max()
    if extent <= 0:
        raise ValueError("the mesh has zero extent (all vertices coincide)")
    v = (v - (lo + hi) / 2) * (2.0 / extent)
    if ground:
        v[:, 2] -= v[:, 2].min() + 1.0
    return v


def _surface_points(tri: np.ndarray, step: float) -> np.ndarray:
    """Points on every triangle (T, 3, 3) on a barycentric lattice finer than ``step``. Returns (P, 3)."""
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
    n = np.maximum(1, np.ceil(edges / step)).astype(int)
    pts = [tri.reshape(-1, 3)]
    for m in np.unique(n):
        i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        keep = i + j <= m
        w = np.stack([i[keep], j[keep], m - i[keep] - j[keep]], 1) / m          # (L, 3) barycentrics
        pts.append(np.einsum("lc,tcd->tld", w, tri[n == m]).reshape(-1, 3))
    return np.concatenate(pts)


def _surface_voxels(tri: np.ndarray, k: int) -> np.ndarray:
    h = 2.0 / k
    f = (_surface_points(tri, 0.5 * h) + 1.0) / h                               # in voxel units
    on_face = (np.abs(f - np.round(f)) < _FACE_TOL).any(1)
    idx = np.floor(f[~on_face]).astype(int)
    idx = idx[((idx >= 0) & (idx < k)).all(1)]
    out = np.zeros((k, k, k), bool)
    out[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return out


def _winding_inside(tri: np.ndarray, k: int, chunk: int = 200_000) -> np.ndarray:
    """|winding number| >= 1 at every voxel centre, from signed crossings of upward rays."""
    c = voxel_centers(k).astype(np.float64)
    h = 2.0 / k
    # A tiny irrational offset of the ray columns so no ray passes exactly through a mesh edge.
    cx, cy = c + 0.6180339887e-4 * h, c + 0.4142135623e-4 * h
    a, b, d = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (d[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (d[:, 0] - a[:, 0])
    ok = np.abs(area) > 1e-15                                                    # skip vertical triangles
    a, b, d, area = a[ok], b[ok], d[ok], area[ok]
    xy = tri[ok][:, :, :2]
    i0 = np.searchsorted(cx, xy[:, :, 0].min(1)); i1 = np.searchsorted(cx, xy[:, :, 0].max(1))
    j0 = np.searchsorted(cy, xy[:, :, 1].min(1)); j1 = np.searchsorted(cy, xy[:, :, 1].max(1))
    ni, nj = np.maximum(i1 - i0, 0), np.maximum(j1 - j0, 0)
    counts = ni * nj
    delta = np.zeros((k, k, k + 1), np.int64)      # delta[i, j, l]: crossings above centres 0..l-1
    t_all = np.repeat(np.arange(len(a)), counts)
    r_all = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    for s in range(0, len(t_all), chunk):
        t, r = t_all[s:s + chunk], r_all[s:s + chunk]
        ii, jj = i0[t] + r // nj[t], j0[t] + r % nj[t]
        px, py = cx[ii], cy[jj]
        # Barycentric coordinates of the ray column in the triangle's xy projection.
        wb = ((px - a[t, 0]) * (d[t, 1] - a[t, 1]) - (py - a[t, 1]) * (d[t, 0] - a[t, 0])) / area[t]
        wd = ((b[t, 0] - a[t, 0]) * (py - a[t, 1]) - (b[t, 1] - a[t, 1]) * (px - a[t, 0])) / area[t]
        wa = 1.0 - wb - wd
        hit = (wa >= 0) & (wb >= 0) & (wd >= 0)
        z = wa * a[t, 2] + wb * b[t, 2] + wd * d[t, 2]
        sign = np.sign(area[t]).astype(np.int64)   # +1 where the face normal points up (ray exits)
        l = np.searchsorted(c, z)                  # the crossing is above centres 0..l-1
        np.add.at(delta, (ii[hit], jj[hit], l[hit]), sign[hit])
    winding = np.cumsum(delta[:, :, ::-1], axis=2)[:, :, ::-1][:, :, 1:]       # sum over crossings above
    return np.abs(winding) >= 1


def voxelize_mesh(mesh, k: int, fill: bool = True, normalize: bool = True, up: str = "z",
                  ground: bool = True) -> np.ndarray:
    """Voxelize a triangle mesh into a bool (k, k, k) grid indexed [x, y, z], z up.

    Parameters
    ----------
    mesh : ``trimesh.Trimesh`` (or anything with ``vertices`` (N, 3) and ``faces`` (F, 3)).
    k : grid resolution.
    fill : also set voxels whose centre is inside (needs a closed mesh); False = surface only.
    normalize : fit the mesh into [-1, 1]^3 first (:func:`normalize_vertices`); False = the mesh
        is already in grid coordinates and parts outside [-1, 1]^3 are dropped.
    up : the input's up axis, "z" or "y" (see :func:`normalize_vertices`; used when normalize=True).
    ground : with normalize, stand the shape on the ground (lowest point at z = -1).

    Returns
    -------
    np.ndarray bool (k, k, k): surface voxels | inside voxels.
    """
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer; got {k!r}")
    faces = np.asarray(getattr(mesh, "faces", None))
    verts = np.asarray(getattr(mesh, "vertices", None), dtype=np.float64)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"mesh must have a non-empty (F, 3) faces array; got {faces.shape}")
    verts = normalize_vertices(verts, up, ground) if normalize else verts
    tri = verts[faces]                                                           # (F, 3, 3)
    out = _surface_voxels(tri, int(k))
    if fill:
        out |= _winding_inside(tri, int(k))
    return out
