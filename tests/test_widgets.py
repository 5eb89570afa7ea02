"""Tests of the interactive-modeling editor (artdeco_lite.ui.widgets): box edits, the paper's procedural
editing sequence, and the VoxelEditor driven from Python through its controls (no browser)."""
import numpy as np
import pytest
import torch

from artdeco_lite.networks import Detailizer
from artdeco_lite.ui.widgets import (CHAIR_EDITS, UNTRAINED, VoxelEditor, add_box, box_from_ranges,
                                  chair_editing_sequence, detailizer_choices, office_chair, remove_box)


# ----------------------------------------------------------------------------- pure functions
def test_add_box_sets_exactly_the_box_and_copies():
    v = np.zeros((8, 8, 8), bool)
    w = add_box(v, (1, 2, 3), (3, 5, 7))
    assert w.sum() == 2 * 3 * 4 and not v.any()  # input untouched
    assert w[1:3, 2:5, 3:7].all() and w[2, 4, 6] and not w[3, 4, 6] and not w[0, 2, 3]
    # union with an overlapping box: |A u B| = |A| + |B| - |A n B|
    u = add_box(w, (2, 2, 3), (4, 5, 7))
    assert u.sum() == 24 + 24 - 12


def test_remove_box_clears_exactly_the_box():
    v = np.ones((6, 6, 6), bool)
    w = remove_box(v, (0, 0, 0), (2, 3, 6))
    assert w.sum() == 216 - 2 * 3 * 6 and v.all()
    assert not w[:2, :3].any() and w[2:].all()


@pytest.mark.parametrize("lo, hi", [((0, 0, 0), (0, 1, 1)), ((-1, 0, 0), (2, 2, 2)), ((0, 0, 0), (9, 2, 2)),
                                    ((0, 0), (1, 1)), ((3, 3, 3), (2, 4, 4))])
def test_bad_box_raises(lo, hi):
    with pytest.raises(ValueError, match="lo"):
        add_box(np.zeros((8, 8, 8), bool), lo, hi)


def test_box_from_ranges_is_inclusive_to_exclusive():
    assert box_from_ranges((1, 1), (0, 3), (2, 5)) == ((1, 0, 2), (2, 4, 6))


@pytest.mark.parametrize("k", [16, 32])
def test_chair_editing_sequence_edits_what_it_says(k):
    seq = chair_editing_sequence(k)
    names = [n for n, _ in seq]
    assert names[0] == "start" and names[1:] == [n for n, _ in CHAIR_EDITS] and len(seq) == 9
    for (_, a), (name, b) in zip(seq, seq[1:]):
        assert a.shape == b.shape == (k, k, k) and b.dtype == bool
        assert (a != b).any(), f"edit {name!r} changed nothing"
    s = k // 16  # boxes are written for k = 16
    grid = dict(seq)
    zs = lambda a, b: np.nonzero((a != b).any(axis=(0, 1)))[0]  # z indices that an edit touched
    assert zs(grid["start"], grid["lengthen the leg"]).max() < 2 * s  # legs and wheels only
    assert zs(grid["lengthen the leg"], grid["add one more leg"]).max() < 2 * s
    thick = zs(grid["add one more leg"], grid["thicken the seat padding"])
    assert thick.min() == 7 * s and thick.max() < 8 * s  # one layer on top of the seat
    assert zs(grid["expand the seat, add legs"], grid["add a small backrest"]).min() >= 8 * s  # above the seat
    assert (grid["add two armrests"] >= grid["expand the backrest"]).all()  # additions only
    assert grid["lengthen the armrests"].sum() > grid["add two armrests"].sum()
    assert np.array_equal(seq[0][1], office_chair(k))


def test_detailizer_choices_end_with_untrained():
    ch = detailizer_choices()
    assert ch[-1] == UNTRAINED and len(set(ch)) == len(ch)


# ----------------------------------------------------------------------------- the editor
@pytest.fixture(scope="module")
def editor(tmp_path_factory):
    torch.manual_seed(0)
    return VoxelEditor(detailizer=Detailizer(width=2).eval(), category="chair", seed=0, k=16,
                       out_dir=tmp_path_factory.mktemp("editor_out"), view_size=(160, 128))


def test_editor_starts_with_one_detailization(editor):
    assert editor.n_detailizations == 1 and editor.voxels.shape == (16, 16, 16)
    assert editor.density.shape == (64, 64, 64) and editor.albedo.shape == (64, 64, 64, 3)
    assert editor.coarse_image.value[:4] == b"\x89PNG" and editor.detail_image.value[:4] == b"\x89PNG"
    assert editor.time_label.value.startswith("detailization #1")


def test_sliders_only_redraw_the_preview(editor):
    n, img, det = editor.n_detailizations, editor.coarse_image.value, editor.detail_image.value
    editor.x_range.value = (0, 2)
    assert editor.n_detailizations == n and editor.coarse_image.value != img and editor.detail_image.value == det


def test_add_and_remove_buttons_edit_the_box_once_each(editor):
    editor.x_range.value, editor.y_range.value, editor.z_range.value = (0, 2), (0, 1), (14, 15)  # 3x2x2, empty
    v0, n = editor.voxels.copy(), editor.n_detailizations
    assert not v0[0:3, 0:2, 14:16].any()
    editor.add_button.click()
    assert editor.n_detailizations == n + 1 and editor.voxels.sum() == v0.sum() + 12
    assert editor.voxels[0:3, 0:2, 14:16].all() and editor.time_label.value.startswith(f"detailization #{n + 1}")
    editor.remove_button.click()
    assert editor.n_detailizations == n + 2 and np.array_equal(editor.voxels, v0)
    editor.undo_button.click()  # back to the state with the box
    assert editor.n_detailizations == n + 3 and editor.voxels.sum() == v0.sum() + 12
    editor.undo_button.click()
    assert np.array_equal(editor.voxels, v0)


def test_removing_everything_is_refused_in_the_status(editor):
    n, v = editor.n_detailizations, editor.voxels.copy()
    editor.x_range.value = editor.y_range.value = editor.z_range.value = (0, 15)
    editor.remove_button.click()
    assert "ValueError" in editor.status.value and editor.n_detailizations == n and np.array_equal(editor.voxels, v)


def test_start_controls_reload_with_one_detailization(editor):
    from artdeco_lite.toy.shapes import make_shape

    n = editor.n_detailizations
    editor.seed_box.value = 3
    assert editor.n_detailizations == n + 1 and np.array_equal(editor.voxels, make_shape("chair", 16, 3))
    editor.category_dd.value = "table"
    assert editor.n_detailizations == n + 2 and np.array_equal(editor.voxels, make_shape("table", 16, 3))
    editor.start_dd.value = "office chair (paper edits)"
    assert editor.n_detailizations == n + 3 and np.array_equal(editor.voxels, office_chair(16))
    assert not editor.history  # a new start clears the undo history


def test_export_writes_a_glb_mesh(editor):
    import trimesh

    editor.export_button.click()
    path = editor.last_export
    assert path is not None and path.suffix == ".glb" and path.stat().st_size > 1000
    mesh = trimesh.load(path, force="mesh")
    assert len(mesh.faces) > 100 and "exported" in editor.status.value
    assert np.all(np.abs(mesh.vertices) <= 1.0 + 1e-6)


def test_export_errors_show_and_sessions_never_overwrite(tmp_path):
    """An unwritable folder is shown in the status (not only ValueErrors); a new editor session continues the
    file numbers of an earlier one instead of overwriting editor_<cat>_k<k>_001.glb."""
    torch.manual_seed(0)
    make = lambda out: VoxelEditor(detailizer=Detailizer(width=2, density_bias=40.0).eval(), category="chair",  # noqa: E731
                                   k=16, out_dir=out, view_size=(96, 80))
    first = make(tmp_path)
    first.export_button.click()
    second = make(tmp_path)  # a new session, same folder
    second.export_button.click()
    assert first.last_export.name == "editor_chair_k16_001.glb" and second.last_export.name == "editor_chair_k16_002.glb"
    assert first.last_export.stat().st_size > 0
    (tmp_path / "a_file").write_text("x")
    blocked = make(tmp_path / "a_file" / "sub")  # its folder cannot be created
    blocked.export_button.click()
    assert blocked.last_export is None and "color:#b00" in blocked.status.value and "Error" in blocked.status.value


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="k must be 16 or 32"):
        VoxelEditor(k=20)
    with pytest.raises(ValueError, match="unknown detailizer"):
        VoxelEditor(detailizer="no_such_detailizer")


def test_editor_times_at_k16_and_k32(tmp_path, capsys):
    """The default editor (first shipped detailizer, else untrained w=8) at k=16 and k=32: times are reported,
    not asserted (no timing asserts in tests; see benchmarks/)."""
    ed = VoxelEditor(out_dir=tmp_path, view_size=(160, 128))
    ed.k_buttons.value = 32  # a new start at k=32: one detailization
    assert ed.n_detailizations == 2 and ed.density.shape == (128, 128, 128) and ed.x_range.max == 31
    assert [t["k"] for t in ed.timings] == [16, 32]
    with capsys.disabled():
        print("\neditor detailization times: " + ", ".join(
            f"k={t['k']}: {t['seconds']:.2f} s ({t['path']})" for t in ed.timings) + f" [{ed.detailizer_dd.value}]")


def test_d14_an_unreadable_checkpoint_in_the_dropdown_shows_an_error_and_goes_back(tmp_path, monkeypatch):
    """Issue 30 D14: choosing a corrupt checkpoint reports it in ``status`` (not the browser console), and the
    dropdown and the detailizer stay as they were."""
    from artdeco_lite import api

    torch.manual_seed(0)
    Detailizer(width=2).save(tmp_path / "good.pt", prompt="a wooden chair", category="chair")
    (tmp_path / "broken.pt").write_bytes((tmp_path / "good.pt").read_bytes()[:200])
    monkeypatch.setattr(api, "CHECKPOINT_DIR", tmp_path)
    ed = VoxelEditor(detailizer="good", out_dir=tmp_path / "out", view_size=(96, 80))
    before, n = ed.detailizer, ed.n_detailizations
    assert "broken" in ed.detailizer_dd.options
    ed.detailizer_dd.value = "broken"
    assert "not a readable Detailizer checkpoint" in ed.status.value
    assert ed.detailizer_dd.value == "good" and ed.detailizer is before and ed.n_detailizations == n
