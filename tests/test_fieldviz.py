"""Tests of artdeco_lite.ui.fieldviz: every view returns a plotter / figure without a display, and the
geometry it shows is right (voxel cubes, iso-surface radius, albedo on the surface, grid ordering)."""
import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
import pyvista as pv
from matplotlib.figure import Figure

from artdeco_lite.ui import fieldviz as fv

from fields import sphere  # tests/fields.py

K = 32


def _sphere(K=K, r0=0.6, slope=100.0):
    """density and albedo of tests/fields.sphere (no coarse grid)."""
    return sphere(K, r0, slope)[:2]


def test_density_grid_puts_voxel_ijk_at_its_centre():
    d = np.zeros((4, 4, 4), np.float32)
    d[3, 1, 0] = 7.0
    g = fv.density_grid(d)
    i = int(np.argmax(g.point_data["density"]))
    assert np.allclose(g.points[i], [-1 + 3.5 / 2, -1 + 1.5 / 2, -1 + 0.5 / 2])


def test_voxel_mesh_bounds_one_cube():
    v = np.zeros((4, 4, 4), bool)
    v[0, 0, 0] = True
    m = fv.voxel_surface(v)
    assert np.allclose(m.bounds, [-1, -0.5, -1, -0.5, -1, -0.5]) and m.n_cells == 6


def test_isosurface_radius_and_albedo():
    d, a = _sphere()
    t = 30.0  # analytic iso-surface radius r0 - t / slope = 0.3
    s = fv.isosurface(d, a, threshold=t)
    r = np.linalg.norm(s.points, axis=1)
    assert abs(r.mean() - 0.3) < 0.5 * 2 / K and r.std() < 0.02
    col = s.point_data["albedo"]
    x = s.points[:, 0]
    assert np.all(col[x > 0.1, 0] > 0.99) and np.all(col[x < -0.1, 2] > 0.99)  # red right, blue left


def test_empty_isosurface_and_display_threshold():
    d, _ = _sphere(slope=10.0)  # max density 10 * 0.6 ~ 5.6 < 30
    with pytest.raises(ValueError, match="empty iso-surface"):
        fv.isosurface(d, threshold=30)
    level, note = fv.display_threshold(d, 30)
    assert level == pytest.approx(0.5 * d.max()) and "max/2" in note
    assert fv.display_threshold(d, 1.0) == (1.0, "")
    with pytest.raises(ValueError, match="zero everywhere"):
        fv.display_threshold(np.zeros((4, 4, 4)))


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="cubic"):
        fv.density_grid(np.zeros((4, 4, 5)))
    with pytest.raises(ValueError, match="albedo must have shape"):
        fv.density_grid(np.zeros((4, 4, 4)), np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="axis"):
        fv.density_slices_figure(np.zeros((4, 4, 4)), axis="w")
    with pytest.raises(ValueError, match="thresholds is empty"):
        fv.isosurface_plotter(np.ones((4, 4, 4)), thresholds=[])


def _is_drawn(img):
    """A screenshot with more than a plain background."""
    return img.dtype == np.uint8 and img.ndim == 3 and (img != img[0, 0]).any(axis=-1).mean() > 0.01


def test_plotters_render_without_a_display(tmp_path):
    from artdeco_lite.export import density_to_mesh, export_mesh

    d, a = _sphere()
    v = np.zeros((8, 8, 8), bool)
    v[2:6, 2:6, 0:5] = True
    export_mesh(d, a, tmp_path / "s.glb")
    plotters = {
        "voxels": fv.coarse_plotter(v, highlight=((0, 0, 0), (2, 2, 2)), window_size=(96, 80)),
        "mask": fv.mask_plotter(v, window_size=(96, 80)),
        "albedo": fv.isosurface_plotter(d, a, window_size=(96, 80)),
        "levels": fv.isosurface_plotter(d, thresholds=(3, 30, 1000), window_size=(96, 80)),
        "slices": fv.slices_plotter(d, window_size=(96, 80)),
        "mesh": fv.mesh_plotter(density_to_mesh(d, a), window_size=(96, 80)),
        "glb": fv.mesh_plotter(tmp_path / "s.glb", window_size=(96, 80)),
    }
    for name, pl in plotters.items():
        assert isinstance(pl, pv.Plotter) and pl.off_screen, name
        img = fv.screenshot(pl)
        assert img.shape == (80, 96, 3) and _is_drawn(img), name
    assert fv.png_bytes(img)[:8] == b"\x89PNG\r\n\x1a\n"


def test_albedo_view_shows_the_albedo_colours():
    d, a = _sphere()
    img = fv.screenshot(fv.isosurface_plotter(d, a, window_size=(128, 128))).astype(int)
    reddish = (img[..., 0] > img[..., 2] + 40).sum()
    bluish = (img[..., 2] > img[..., 0] + 40).sum()
    assert reddish > 100 and bluish > 100  # both halves of the sphere are seen in their colours


def test_matplotlib_figures():
    d, a = _sphere(K=16)
    fig = fv.density_slices_figure(d, axis="z", n=3)
    assert isinstance(fig, Figure) and len(fig.axes) == 4  # 3 slices + colour bar
    fig2 = fv.rendered_views_figure(d, a, H=16, W=16, n_samples=16)
    assert isinstance(fig2, Figure) and len(fig2.axes) == 4  # the 4 canonical views
    import matplotlib.pyplot as plt

    plt.close("all")


def test_backend_is_static_or_trame_is_absent():
    """pyvista's notebook backend must never be left to its silent default (trame when installed)."""
    import importlib.util

    from artdeco_lite.ui import viz

    viz.set_backend("static")
    assert pv.global_theme.jupyter_backend == "static"
    if importlib.util.find_spec("trame") is None:
        with pytest.raises((ValueError, ImportError)):
            viz.set_backend("trame")
