"""Tests of artdeco_lite.ui.explore: the 3D field scene follows its controls (iso-level, slice, layers), each update
is fast, the static and html views re-render, and the editor's explorer follows its edits. No browser here
(tests/test_browser.py turns the view with the mouse in headless Chromium)."""
import importlib.util

import numpy as np
import pytest
import torch

from artdeco_lite.ui.explore import LAYERS, FieldExplorer, FieldScene

from fields import sphere  # tests/fields.py

K = 32


def _sphere(K=K, r0=0.6, slope=100.0):
    return sphere(K, r0, slope)


def test_iso_level_moves_the_surface():
    d, a, coarse = _sphere()
    s = FieldScene(d, a, coarse, level=30.0)  # analytic radius r0 - level / slope = 0.3
    r30 = np.linalg.norm(s._meshes["detailed"].points, axis=1).mean()
    s.update(level=50.0)  # radius 0.1
    r50 = np.linalg.norm(s._meshes["detailed"].points, axis=1).mean()
    assert abs(r30 - 0.3) < 2 / K and abs(r50 - 0.1) < 2 / K
    s.update(level=1e3)  # above the maximum: empty, hidden, not an error
    assert s.n_iso_points == 0 and "detailed" not in s._actors  # nothing drawn
    s.update(level=30.0)
    assert s.n_iso_points > 0 and s._actors["detailed"].visibility


def test_slice_follows_axis_and_position():
    d, a, coarse = _sphere()
    s = FieldScene(d, a, coarse, axis="z", position=0.25)
    b = s._meshes["slice_density"].bounds
    assert b[4] == pytest.approx(0.25, abs=1e-6) and b[5] == pytest.approx(0.25, abs=1e-6)
    s.update(axis="x", position=-0.5)
    for name in ("slice_density", "slice_albedo"):
        b = s._meshes[name].bounds
        assert b[0] == pytest.approx(-0.5, abs=1e-6) and b[1] == pytest.approx(-0.5, abs=1e-6)


def test_layers_switch_actors_on_and_off():
    d, a, coarse = _sphere()
    s = FieldScene(d, a, coarse, layers=LAYERS)
    assert all(s._actors[n].visibility for n in ("coarse", "mask", "detailed", "slice_density"))
    assert not s._actors["slice_albedo"].visibility
    s.update(layers=["mask"], slice_color="albedo")
    assert s._actors["mask"].visibility and not s._actors["coarse"].visibility
    assert not s._actors["detailed"].visibility and not s._actors["slice_albedo"].visibility
    s.update(layers=["slice"])
    assert s._actors["slice_albedo"].visibility and not s._actors["slice_density"].visibility


@pytest.mark.parametrize("kw, match", [({"axis": "w"}, "axis"), ({"slice_color": "red"}, "slice_color"),
                                       ({"layers": ["walls"]}, "unknown layers"), ({"level": 0.0}, "iso-level")])
def test_bad_values_raise(kw, match):
    d, a, coarse = _sphere()
    with pytest.raises(ValueError, match=match):
        FieldScene(d, a, coarse).update(**kw)


def test_albedo_slice_needs_albedo_and_coarse_must_divide_K():
    d, _, coarse = _sphere()
    with pytest.raises(ValueError, match="needs an albedo"):
        FieldScene(d).update(slice_color="albedo")
    with pytest.raises(ValueError, match="divide"):
        FieldScene(d, coarse=np.ones((5, 5, 5), bool))


def test_static_explorer_controls_redraw_the_view_fast():
    d, a, coarse = _sphere(K=64)  # the K of a k = 16 detailization
    ex = FieldExplorer(d, a, coarse, backend="static", window_size=(200, 160))
    img0, n0 = ex.view.children[0].value, ex.n_updates
    times = []
    for ctl, value in ((ex.axis_buttons, "x"), (ex.position_slider, 0.3), (ex.level_slider, 50.0),
                       (ex.layer_boxes["mask"], True), (ex.color_buttons, "albedo")):
        before = ex.view.children[0].value
        ctl.value = value
        assert ex.view.children[0].value != before, f"{ctl.description} did not change the picture"
        times.append(ex.last_update_s)
    assert ex.n_updates == n0 + 5 and ex.view.children[0].value != img0
    assert min(times) < 1.0, f"one view update should take well under a second at K=64; took {times}"
    bundle = ex._repr_mimebundle_()
    assert "application/vnd.jupyter.widget-view+json" in bundle and "image/png" in bundle  # a PNG for static readers


def test_explorer_shows_a_bad_value_instead_of_raising():
    d, a, coarse = _sphere()
    ex = FieldExplorer(d, None, None, backend="static", window_size=(120, 100))
    assert ex.layer_boxes["coarse"].disabled and ex.color_buttons.options == ("density",)
    ex.scene.has_albedo = False
    ex.color_buttons.options = ["density", "albedo"]
    ex.color_buttons.value = "albedo"
    assert "needs an albedo" in ex.info.value


@pytest.mark.skipif(importlib.util.find_spec("trame_pyvista") is None and importlib.util.find_spec("trame") is None,
                    reason="the html backend needs the lab extra (pip install -e '.[lab]')")
def test_html_explorer_sends_a_new_scene_per_change():
    d, a, coarse = _sphere()
    ex = FieldExplorer(d, a, coarse, backend="html", window_size=(200, 160))
    first = ex.view.children[0]
    ex.axis_buttons.value = "y"
    second = ex.view.children[0]
    assert second is not first and first.comm is None  # the old scene widget is closed, a new one shown
    if hasattr(second, "scene"):  # trame-pyvista: the vtk.js scene as base64
        assert second.scene and second.scene != getattr(first, "scene", None)


def test_editor_explorer_follows_edits(tmp_path):
    from artdeco_lite.networks import Detailizer
    from artdeco_lite.ui.widgets import VoxelEditor

    torch.manual_seed(0)
    ed = VoxelEditor(detailizer=Detailizer(width=2).eval(), category="chair", seed=0, k=16, out_dir=tmp_path,
                     view_size=(120, 100))
    ex = ed.explore(backend="static", window_size=(120, 100))
    n0, img0 = ex.n_updates, ex.view.children[0].value
    ed.add((0, 0, 0), (2, 2, 2))
    assert ex.n_updates == n0 + 1 and ex.view.children[0].value != img0
    assert np.array_equal(ex.scene.coarse, ed.voxels) and ex.scene.K == ed.density.shape[0]


def test_interactive_backend_never_downloads_vtk_wasm(monkeypatch):
    """No network at run time: with an interactive backend, trame-vtklocal (installed with the lab extra) must
    not start its download of VTK's WebAssembly build; viz points it at an empty local folder."""
    import os
    import tempfile

    if importlib.util.find_spec("trame_vtklocal") is None:
        pytest.skip("trame-vtklocal not installed")
    import trame_vtklocal.module.wasm as wasm

    from artdeco_lite.ui import viz

    monkeypatch.delenv("VTK_WASM_DIR_OVERRIDE", raising=False)

    def no_download(*args, **kwargs):
        raise AssertionError("trame-vtklocal tried to download the VTK wasm build")

    monkeypatch.setattr(wasm, "setup_wasm_directory", no_download)
    try:
        viz.set_backend("html")
        assert os.path.isdir(os.environ["VTK_WASM_DIR_OVERRIDE"])
        wasm.register_wasm(tempfile.mkdtemp())
    finally:
        viz.set_backend("static")
