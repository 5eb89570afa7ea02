"""CLI: every bad input -> exactly one ``error:`` line on stderr, exit code 2, no output file.

Runs ``main(argv)`` in-process (fast); one subprocess checks the ``python -m artdeco_lite`` entry point.
"""
import subprocess
import sys

import numpy as np
import pytest
import torch

from artdeco_lite.apps.cli import main
from artdeco_lite.networks import Detailizer


@pytest.fixture()
def work(tmp_path):
    torch.manual_seed(0)
    # density_bias 40: softplus(logit + 40) > 30 everywhere in the mask, so even random weights give a surface.
    Detailizer(width=2, density_bias=40.0).save(tmp_path / "solid.pt", prompt="a wooden chair", category="chair")
    Detailizer(width=2).save(tmp_path / "faint.pt", prompt="a wooden chair", category="chair")  # density < 30
    v = np.zeros((8, 8, 8), np.uint8)
    v[2:6, 2:6, 0:5] = 1
    np.save(tmp_path / "ok.npy", v)
    np.save(tmp_path / "flat.npy", v[0])
    np.save(tmp_path / "half.npy", v * 0.5)
    np.save(tmp_path / "empty.npy", np.zeros((8, 8, 8), bool))
    np.save(tmp_path / "huge.npy", np.ones((65, 65, 65), bool))
    nan = v.astype(np.float32)
    nan[0, 0, 0] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (tmp_path / "out").mkdir()
    return tmp_path


def _run(capsys, argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_detailize_writes_a_mesh(work, capsys):
    out = work / "out" / "chair.glb"
    rc, stdout, err = _run(capsys, ["detailize", work / "ok.npy", "--detailizer", work / "solid.pt", "--out", out])
    assert rc == 0, err
    assert out.is_file() and out.stat().st_size > 0 and "vertices" in stdout
    import trimesh

    mesh = trimesh.load(out, force="mesh")
    assert np.abs(mesh.vertices).max() <= 1.0 and len(mesh.faces) > 0


BAD = {
    "wrong shape": (["detailize", "{w}/flat.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "3D array"),
    "non-binary": (["detailize", "{w}/half.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "binary"),
    "empty": (["detailize", "{w}/empty.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "empty"),
    "nan": (["detailize", "{w}/nan.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "NaN"),
    "pickle": (["detailize", "{w}/objects.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "readable .npy"),
    "too large": (["detailize", "{w}/huge.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "k <= 64"),
    "missing file": (["detailize", "{w}/nope.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}"], "not found"),
    "unknown detailizer": (["detailize", "{w}/ok.npy", "--detailizer", "no_such", "--out", "{o}"],
                           "unknown detailizer 'no_such'"),
    "missing checkpoint": (["detailize", "{w}/ok.npy", "--detailizer", "{w}/gone.pt", "--out", "{o}"], "not found"),
    "bad suffix": (["detailize", "{w}/ok.npy", "--detailizer", "{w}/solid.pt", "--out", "{w}/out/x.stl"],
                   "unknown mesh format"),
    "nothing above threshold": (["detailize", "{w}/ok.npy", "--detailizer", "{w}/faint.pt", "--out", "{o}"],
                                "nothing to export"),
    "bad threshold": (["detailize", "{w}/ok.npy", "--detailizer", "{w}/solid.pt", "--out", "{o}",
                       "--threshold", "abc"], "invalid float"),
    "missing option": (["detailize", "{w}/ok.npy", "--out", "{o}"], "--detailizer"),
    "unknown command": (["frobnicate"], "invalid choice"),
    "evaluate unknown": (["evaluate", "--detailizer", "no_such"], "unknown detailizer"),
    "evaluate n-shapes": (["evaluate", "--detailizer", "{w}/solid.pt", "--n-shapes", "0"], "n-shapes"),
    "info unknown": (["info", "no_such"], "unknown detailizer"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_one_error_line_exit_2_no_file(work, capsys, case):
    argv, match = BAD[case]
    argv = [a.format(w=work, o=work / "out" / "shape.glb") for a in argv]
    rc, out, err = _run(capsys, argv)
    lines = err.splitlines()
    assert rc == 2
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], err
    assert list((work / "out").iterdir()) == []  # nothing written, not even a temporary file


def test_train_rejects_unknown_prompt_word(work, capsys):
    pytest.importorskip("artdeco_lite.toy.toyworld")
    rc, out, err = _run(capsys, ["train", "--prompt", "a qwzxv chair", "--out", work / "out" / "x.pt"])
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("error: ") and "qwzxv" in err
    assert list((work / "out").iterdir()) == []


def test_module_entry_point_reports_errors_the_same_way(work):
    r = subprocess.run([sys.executable, "-m", "artdeco_lite", "detailize", str(work / "half.npy"),
                        "--detailizer", str(work / "solid.pt"), "--out", str(work / "out" / "s.glb")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error: ")
    assert list((work / "out").iterdir()) == []


def _summary_cells(out: str, name: str) -> dict:
    """The summary table's row starting with ``name``, as {header: cell} for the cells after the prompt."""
    lines = out.splitlines()
    names = next(line for line in lines if line.startswith("detailizer")).split()
    assert names[:5] == ["detailizer", "prompt", "shapes", "Strict-IoU", "Loose-IoU"]
    row = next(line for line in lines if line.startswith(name)).split()
    return dict(zip(names[2:], row[-(len(names) - 2):]))  # the prompt has spaces: read from the right


def test_list_info_and_evaluate(work, capsys, monkeypatch):
    from artdeco_lite import api

    monkeypatch.setattr(api, "CHECKPOINT_DIR", work)
    rc, out, err = _run(capsys, ["list"])
    assert rc == 0 and [line.split()[0] for line in out.splitlines()] == ["faint", "solid"]
    rc, out, err = _run(capsys, ["info", "solid"])
    assert rc == 0 and '"prompt": "a wooden chair"' in out
    rc, out, err = _run(capsys, ["evaluate", "--detailizer", "solid", "--n-shapes", "1", "--no-style"])
    assert rc == 0, err
    cells = _summary_cells(out, "solid")
    assert cells["style"] == cells["texture"] == cells["carved"] == "n/a"  # skipped
    # The filled structure mask covers every coarse voxel: Loose-IoU is exactly 1.
    assert float(cells["Loose-IoU"]) == 1.0 and 0.0 < float(cells["Strict-IoU"]) < 1.0


def test_demo_quick_falls_back_to_an_untrained_detailizer(work, capsys, monkeypatch):
    from artdeco_lite import api
    from artdeco_lite.apps import demo

    monkeypatch.setattr(api, "CHECKPOINT_DIR", work / "no_checkpoints")
    monkeypatch.setattr(demo, "live_training", lambda cfg: print("live run skipped in this test"))
    rc, out, err = _run(capsys, ["demo", "--quick", "--out", work / "demo"])
    assert rc == 0, err
    assert "UNTRAINED" in out and "Strict-IoU" in out and "live run skipped" in out
    cells = _summary_cells(out, "untrained")
    assert float(cells["Loose-IoU"]) == 1.0  # the filled structure mask covers every coarse voxel
    assert (work / "demo" / "sheet.png").stat().st_size > 0
    meshes = list((work / "demo" / "meshes").glob("*.glb"))
    assert len(meshes) == 1
