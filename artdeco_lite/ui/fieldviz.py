"""Views of the detailizer's fields: coarse voxels, structure mask, density, albedo, renders, meshes.

Every function *returns* a ``pyvista.Plotter`` (off-screen, nothing shown) or a matplotlib ``Figure``;
nothing needs a display. Show a plotter with ``pl.show()``: what that produces in a notebook is decided by
ONE setting, :func:`artdeco_lite.ui.viz.set_backend` (``"static"``: a PNG stored in the notebook, which
survives reopening and CI; ``"trame"`` / ``"html"``: interactive, needs the optional ``trame`` packages) or
the environment variable ``ARTDECO_PYVISTA_BACKEND``; the default is ``"static"``, never pyvista's own.

Grids follow :mod:`artdeco_lite.voxels`: ``[x, y, z]``, z up, spanning [-1, 1]^3, voxel centres at
``-1 + (i + 0.5) * 2 / K``. Density is in 1/length units; the paper's occupancy / export threshold is 30
(:data:`artdeco_lite.export.EXPORT_THRESHOLD`).

    >>> pl = isosurface_plotter(density, albedo)          # albedo on the surface density = 30
    >>> pl = isosurface_plotter(density, thresholds=(3, 30, 100))   # nested level sets
    >>> pl = slices_plotter(density); fig = density_slices_figure(density, axis="z")
    >>> fig = rendered_views_figure(density, albedo)       # the volume renderer of §3.2, 4 eval views
"""
from __future__ import annotations

import io
import os

import numpy as np

from ..export import EXPORT_THRESHOLD
from .viz import CAMERA, setup_headless, voxel_mesh, voxel_plotter
from ..voxels import structure_mask, validate_voxels

__all__ = ["density_grid", "voxel_surface", "isosurface", "display_threshold", "coarse_plotter", "mask_plotter",
           "isosurface_plotter", "slices_plotter", "mesh_plotter", "density_slices_figure",
           "rendered_views_figure", "screenshot", "png_bytes"]

WINDOW = (420, 340)  # default off-screen window (width, height) in pixels
COARSE_COLOR = "#c8c8c8"  # coarse voxels: light grey
SURFACE_COLOR = "#d9c7a7"  # iso-surface without albedo: warm grey


# --------------------------------------------------------------------------- data -> pyvista
def _check_field(density) -> np.ndarray:
    d = np.asarray(density, dtype=np.float32)
    if d.ndim != 3 or len(set(d.shape)) != 1:
        raise ValueError(f"density must be a cubic (K, K, K) array indexed [x, y, z]; got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError("density contains NaN or inf")
    return d


def density_grid(density, albedo=None):
    """``pyvista.ImageData`` with point arrays ``density`` (and ``albedo`` (N, 3)) at the voxel centres.

    density : (K, K, K); albedo : (K, K, K, 3) or None. Origin ``-1 + 1/K``, spacing ``2/K``.
    """
    import pyvista as pv

    d = _check_field(density)
    K = d.shape[0]
    g = pv.ImageData(dimensions=(K, K, K), spacing=(2.0 / K,) * 3, origin=(-1.0 + 1.0 / K,) * 3)
    g.point_data["density"] = d.ravel(order="F")  # pyvista / VTK order: x fastest
    if albedo is not None:
        a = np.asarray(albedo, dtype=np.float32)
        if a.shape != (K, K, K, 3):
            raise ValueError(f"albedo must have shape {(K, K, K, 3)} to match the density; got {a.shape}")
        g.point_data["albedo"] = np.clip(a, 0, 1).reshape(-1, 3, order="F")
    return g


def voxel_surface(v):
    """Outer surface (``pyvista.PolyData``) of the cubes of a bool grid (k, k, k) (:func:`viz.voxel_mesh`)."""
    return voxel_mesh(v).extract_surface(algorithm=None)


def display_threshold(density, threshold: float = EXPORT_THRESHOLD) -> tuple[float, str]:
    """The iso-level to *show*: ``threshold`` if some voxel exceeds it, else half the maximum density.

    An untrained detailizer outputs densities near softplus(0) ~ 0.7, far below 30, so its surface at 30 is
    empty; the fallback shows the mask-shaped blob instead and says so. Returns ``(level, note)``; the note
    is "" when ``threshold`` is used. (Export keeps the fixed threshold; see :mod:`artdeco_lite.export`.)
    """
    d = _check_field(density)
    dmax = float(d.max())
    if dmax <= 0:
        raise ValueError("density is zero everywhere; nothing to show")
    if dmax > threshold:
        return float(threshold), ""
    level = 0.5 * dmax
    return level, (f"no density above {threshold:g} (max {dmax:.3g}, e.g. an untrained detailizer): "
                   f"showing the iso-level {level:.3g} = max/2 instead")


def isosurface(density, albedo=None, threshold: float = EXPORT_THRESHOLD):
    """Iso-surface ``density = threshold`` (``pyvista.PolyData``); with ``albedo``, point array ``albedo`` (N, 3).

    Marching cubes of VTK on the voxel-centre grid; albedo is interpolated trilinearly at the vertices (after
    the contour, at the vertices only: the same values as VTK's interpolation along the cut edges, without copying
    the (K, K, K, 3) albedo into VTK; ~0.15 s less per editor edit at K = 128).
    Raises ValueError when nothing exceeds ``threshold`` (the message gives the maximum density).
    """
    g = density_grid(density)
    dmax = float(g.point_data["density"].max())
    if not dmax > threshold:
        raise ValueError(f"empty iso-surface: no density above {threshold:g} (max {dmax:.3g}); lower the threshold "
                         f"or use display_threshold()")
    surf = g.contour([float(threshold)], scalars="density")
    if albedo is not None:
        import torch

        from ..render import sample_grid

        a = torch.from_numpy(np.asarray(albedo, dtype=np.float32)).permute(3, 0, 1, 2)
        if a.shape[1:] != g.dimensions:
            raise ValueError(f"albedo must have shape {tuple(g.dimensions) + (3,)} to match the density; "
                             f"got {tuple(np.shape(albedo))}")
        pts = torch.from_numpy(np.asarray(surf.points, dtype=np.float32))
        surf.point_data["albedo"] = sample_grid(a, pts).clamp_(0, 1).numpy()
    return surf


# --------------------------------------------------------------------------- plotters
def _plotter(window_size=WINDOW, title: str | None = None):
    import pyvista as pv

    setup_headless()
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    pl.set_background("white")
    if title:
        pl.add_text(title, font_size=10, color="black")
    return pl


def _frame(pl, camera=None):
    """Fixed camera on the [-1, 1]^3 cube (:data:`viz.CAMERA`, the same for every shape, so views compare)."""
    pl.camera_position = camera or CAMERA
    pl.camera.view_angle = 30.0
    return pl


def coarse_plotter(v, color: str = COARSE_COLOR, highlight=None, window_size=WINDOW, title=None, camera=None):
    """Coarse voxels (:func:`viz.voxel_plotter`) on white; ``highlight=(lo, hi)`` (index box, hi exclusive) draws a red box outline."""
    import pyvista as pv

    pl = _plotter(window_size, title)
    a = validate_voxels(v)
    k = a.shape[0]
    voxel_plotter(a, color=color, plotter=pl)
    if highlight is not None:
        lo, hi = (np.asarray(b, dtype=float) for b in highlight)
        b = np.stack([-1 + lo * 2 / k, -1 + hi * 2 / k], 1).ravel()  # (xmin, xmax, ymin, ymax, zmin, zmax)
        pl.add_mesh(pv.Box(b), color="red", opacity=0.25)
        pl.add_mesh(pv.Box(b), style="wireframe", color="red", line_width=3)
    return _frame(pl, camera)


def mask_plotter(v, factor: int = 4, dilate: str = "coarse", window_size=WINDOW, camera=None):
    """The structure mask v_m of §3.1 (translucent blue) around the coarse voxels (grey)."""
    pl = coarse_plotter(v, window_size=window_size, title=f"coarse voxels + structure mask (dilate={dilate})",
                        camera=camera)
    m = structure_mask(v, factor=factor, dilate=dilate)
    pl.add_mesh(voxel_surface(m), color="#3070ff", opacity=0.25)
    return pl


def isosurface_plotter(density, albedo=None, thresholds=(EXPORT_THRESHOLD,), window_size=WINDOW, title=None,
                       camera=None, cmap: str = "viridis"):
    """Iso-surfaces of the density. One threshold: albedo as vertex colours (grey without albedo).
    Several: nested translucent surfaces, one colour per level (a legend lists the levels)."""
    levels = [float(t) for t in np.atleast_1d(thresholds)]
    if not levels:
        raise ValueError("thresholds is empty; give at least one iso-level")
    pl = _plotter(window_size, title)
    if len(levels) == 1:
        surf = isosurface(density, albedo, levels[0])
        if albedo is not None:
            pl.add_mesh(surf, scalars="albedo", rgb=True, smooth_shading=True, ambient=0.3)
        else:
            pl.add_mesh(surf, color=SURFACE_COLOR, smooth_shading=True, ambient=0.3)
    else:
        import matplotlib

        colors = matplotlib.colormaps[cmap](np.linspace(0.1, 0.9, len(levels)))
        g, entries = density_grid(density), []
        for lvl, c in zip(sorted(levels), colors):
            surf = g.contour([lvl], scalars="density")
            if surf.n_points:
                pl.add_mesh(surf, color=c[:3], opacity=0.35, smooth_shading=True)
            entries.append([f"density = {lvl:g}" + ("" if surf.n_points else " (empty)"), c[:3]])
        pl.add_legend(entries, bcolor="white", loc="upper left", size=(0.42, 0.07 * len(levels)), face=None)
    return _frame(pl, camera)


def slices_plotter(density, x: float = 0.0, y: float = 0.0, z: float = 0.0, log: bool = True, window_size=WINDOW,
                   camera=None, threshold: float | None = EXPORT_THRESHOLD):
    """Three orthogonal density slices through world point (x, y, z); ``log``: colour = log10(1 + density).
    With ``threshold``, the iso-surface at that level is drawn as a faint outline for reference."""
    g = density_grid(density)
    name = "log10(1 + density)" if log else "density"
    g.point_data[name] = np.log10(1.0 + g.point_data["density"]) if log else g.point_data["density"]
    pl = _plotter(window_size)
    pl.add_mesh(g.slice_orthogonal(x=x, y=y, z=z), scalars=name, cmap="magma", scalar_bar_args={"title": name, "color": "black", "position_x": 0.2, "width": 0.6, "fmt": "%.2g"})
    if threshold is not None and float(g.point_data["density"].max()) > threshold:
        pl.add_mesh(g.contour([float(threshold)], scalars="density"), color="white", opacity=0.15)
    return _frame(pl, camera)


def mesh_plotter(mesh, window_size=WINDOW, title=None, camera=None):
    """An exported mesh: a ``trimesh.Trimesh`` (e.g. from :func:`artdeco_lite.export.density_to_mesh`) or a
    mesh file (.glb/.ply/.obj); vertex colours are shown when present."""
    import pyvista as pv
    import trimesh

    if isinstance(mesh, (str, os.PathLike)):
        mesh = trimesh.load(os.fspath(mesh), force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"mesh must be a trimesh.Trimesh or a mesh file path; got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no faces; nothing to show")
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices, dtype=np.float32), faces)
    pl = _plotter(window_size, title)
    colors = getattr(mesh.visual, "vertex_colors", None)
    if colors is not None and len(colors) == len(mesh.vertices) and mesh.visual.kind == "vertex":
        poly.point_data["rgb"] = np.asarray(colors)[:, :3]
        pl.add_mesh(poly, scalars="rgb", rgb=True, smooth_shading=True)
    else:
        pl.add_mesh(poly, color=SURFACE_COLOR, smooth_shading=True)
    return _frame(pl, camera)


def screenshot(pl, close: bool = True) -> np.ndarray:
    """Render an off-screen plotter to an (H, W, 3) uint8 image (and close it)."""
    img = pl.screenshot(return_img=True)
    if close:
        pl.close()
    return np.asarray(img)


def png_bytes(img: np.ndarray) -> bytes:
    """PNG-encode an (H, W, 3|4) uint8 image (for ``ipywidgets.Image``)."""
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.ascontiguousarray(img), format="png")
    return buf.getvalue()


# --------------------------------------------------------------------------- matplotlib figures
def density_slices_figure(density, axis: str = "z", indices=None, threshold: float = EXPORT_THRESHOLD,
                          log: bool = True, n: int = 5):
    """A row of 2D density slices along ``axis`` with the ``threshold`` contour in cyan.

    indices : slice indices (default ``n`` evenly spaced through the occupied range). Image rows/cols are
    the two other axes in [x, y, z] order, shown with the first of them to the right.
    """
    import matplotlib.pyplot as plt

    d = _check_field(density)
    ax_i = {"x": 0, "y": 1, "z": 2}.get(axis)
    if ax_i is None:
        raise ValueError(f"axis must be 'x', 'y' or 'z'; got {axis!r}")
    K = d.shape[0]
    if indices is None:
        occ = np.nonzero(d.max(axis=tuple(i for i in range(3) if i != ax_i)) > 0)[0]
        lo, hi = (occ.min(), occ.max()) if occ.size else (0, K - 1)
        indices = np.linspace(lo, hi, n).round().astype(int)
    indices = [int(i) for i in indices]
    if any(not 0 <= i < K for i in indices):
        raise ValueError(f"slice indices must lie in [0, {K - 1}]; got {indices}")
    other = "xyz".replace(axis, "")
    vmax = np.log10(1 + d.max()) if log else d.max()
    fig, axes = plt.subplots(1, len(indices), figsize=(2.4 * len(indices), 2.6), squeeze=False)
    for a, i in zip(axes[0], indices):
        s = np.take(d, i, axis=ax_i)  # (K, K) indexed [first other axis, second other axis]
        im = a.imshow((np.log10(1 + s) if log else s).T, origin="lower", cmap="magma", vmin=0, vmax=vmax or 1)
        if s.max() > threshold > s.min():
            a.contour(s.T, levels=[threshold], colors="cyan", linewidths=0.8)
        a.set_title(f"{axis} = {i}", fontsize=9)
        a.set_xlabel(other[0], fontsize=8)
        a.set_ylabel(other[1], fontsize=8)
        a.set_xticks([])
        a.set_yticks([])
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="log10(1 + density)" if log else "density")
    return fig


def rendered_views_figure(density, albedo, cameras=None, H: int = 96, W: int = 96, n_samples: int = 64,
                          titles=None):
    """Volume renders x_i = R(v_d, v_a; c_i) (§3.2) from ``cameras`` (default: the 4 eval views) in a row."""
    import matplotlib.pyplot as plt

    from ..cameras import canonical_views
    from ..render import render

    cams = canonical_views() if cameras is None else cameras
    out = render(np.asarray(density, dtype=np.float32), np.asarray(albedo, dtype=np.float32), cams, H, W,
                 n_samples=n_samples)
    rgb = out.rgb.detach().clamp(0, 1).permute(0, 2, 3, 1).numpy()  # (V, H, W, 3)
    fig, axes = plt.subplots(1, len(rgb), figsize=(2.2 * len(rgb), 2.3), squeeze=False)
    for i, (a, im) in enumerate(zip(axes[0], rgb)):
        a.imshow(im)
        a.set_axis_off()
        a.set_title(titles[i] if titles else f"view {i}", fontsize=9)
    fig.tight_layout()
    return fig
