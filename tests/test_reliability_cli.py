"""Reliability probes D1-D7 and D13 (the writer), plus the "Also" list (issue 30): hostile or unlucky inputs to
``detailize`` / ``list`` / ``info`` and the atomic writer. Every case ends in one ``error:`` line (exit 2) or one
``warning:`` line, with no output file and nothing earlier lost.
"""
import io
import os
import pickle
import stat
import struct
import sys
import warnings

import numpy as np
import pytest
import torch

from artdeco_lite import api, checkpointing
from artdeco_lite.apps.cli import main
from artdeco_lite.networks import Detailizer
from artdeco_lite.voxels import load_voxels


@pytest.fixture()
def work(tmp_path):
    torch.manual_seed(0)
    Detailizer(width=2, density_bias=40.0).save(tmp_path / "solid.pt", prompt="a wooden chair", category="chair")
    v = np.zeros((8, 8, 8), np.uint8)
    v[2:6, 2:6, 0:5] = 1
    np.save(tmp_path / "ok.npy", v)
    return tmp_path


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_error(rc, err) -> str:
    assert rc == 2 and err.count("\n") == 1 and err.startswith("error: "), (rc, err)
    return err


def npy_v3(path, shape, body=b""):
    """An ``.npy`` file of format version 3.0 (utf-8 header) holding ``body`` as its data."""
    header = repr({"descr": "|b1", "fortran_order": False, "shape": tuple(shape)}).encode()
    header += b" " * (-(12 + len(header) + 1) % 64) + b"\n"
    path.write_bytes(b"\x93NUMPY\x03\x00" + struct.pack("<I", len(header)) + header + body)
    return path


# ------------------------------------------------------------------ D1: every header version is size-checked
def test_d1_npy_v3_header_is_size_checked_before_reading(tmp_path, monkeypatch):
    big = npy_v3(tmp_path / "huge_v3.npy", (1024,) * 3, b"\x00" * 64)
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("read the data of a 1024^3 file"))
    with pytest.raises(ValueError, match=r"1024\^3 grid.*k <= 64"):
        load_voxels(big)
    monkeypatch.undo()
    small = np.zeros((4, 4, 4), bool)
    small[1, 2, 3] = True
    assert np.array_equal(load_voxels(npy_v3(tmp_path / "v3.npy", (4, 4, 4), small.tobytes())), small)
    (tmp_path / "v9.npy").write_bytes(b"\x93NUMPY\x09\x00" + b"\x00" * 64)
    with pytest.raises(ValueError, match="not a readable .npy array"):
        load_voxels(tmp_path / "v9.npy")


# ------------------------------------------------------------------ D2: --out checked before the forward pass
def test_d2_unwritable_out_fails_before_the_forward_pass(work, capsys, monkeypatch):
    monkeypatch.setattr(Detailizer, "detailize", lambda *a, **k: pytest.fail("ran the network before checking --out"))
    rc, _, err = run(capsys, "detailize", work / "ok.npy", "--detailizer", work / "solid.pt", "--out", "/proc/x.glb")
    line = one_error(rc, err)
    assert "--out" in line and "x.glb" in line and ".tmp_" not in line


# ------------------------------------------------------------------ D3: a console that cannot print the name
def test_d3_unencodable_out_name_is_still_a_success(work, capsys, monkeypatch):
    out = work / "chair \u2713.glb"
    monkeypatch.setattr(sys, "stdout", io.TextIOWrapper(io.BytesIO(), encoding="ascii"))
    rc = main(["detailize", str(work / "ok.npy"), "--detailizer", str(work / "solid.pt"), "--out", str(out)])
    assert rc == 0 and out.is_file()
    sys.stdout.seek(0)
    assert b"chair \\u2713.glb" in sys.stdout.buffer.getvalue()


# ------------------------------------------------------------------ D4: torch's warnings stay out of stderr
def test_d4_raw_pickle_gives_one_line_and_no_warning(work, capsys, monkeypatch):
    raw = work / "p.pt"
    raw.write_bytes(pickle.dumps(object(), protocol=4))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rc, _, err = run(capsys, "detailize", work / "ok.npy", "--detailizer", raw, "--out", work / "x.glb")
        assert "not a readable Detailizer checkpoint" in one_error(rc, err) and not (work / "x.glb").exists()
        (work / "ck").mkdir()
        os.replace(raw, work / "ck" / "p.pt")
        monkeypatch.setattr(api, "CHECKPOINT_DIR", work / "ck")
        rc, _, err = run(capsys, "list")
        assert rc == 0 and err.count("\n") == 1 and err.startswith("warning: skipped p:")
    assert not [w for w in caught if issubclass(w.category, UserWarning)], [str(w.message) for w in caught]


# ------------------------------------------------------------------ D5 / D6: hostile metadata in `list`
def test_d5_d6_list_survives_odd_metadata_and_prints_no_control_characters(work, capsys, monkeypatch):
    d = work / "ck"
    for name, category in (("a_good", "chair"), ("b_int", 5), ("c_forge", "chair\nerror: fake\x1b[31mRED"),
                           ("d_good", "table")):
        Detailizer(width=2).save(d / f"{name}.pt", prompt="a wooden chair", category=category, steps=3)
    monkeypatch.setattr(api, "CHECKPOINT_DIR", d)
    rc, out, err = run(capsys, "list")
    assert rc == 0 and err == "", err
    lines = out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["a_good", "b_int", "c_forge", "d_good"], out
    assert "category=5" in lines[1] and "\x1b" not in out and not any(ln.startswith("error") for ln in lines)


# ------------------------------------------------------------------ D7: the config is checked against the weights
def test_d7_no_model_is_built_larger_than_the_weights(work, monkeypatch):
    weights = Detailizer(width=2).state_dict()
    bomb = work / "bomb.pt"
    torch.save({"config": {"width": 64, "pos_grid": 512, "pos_grid_cell": 1}, "state_dict": weights,
                "metadata": {}}, bomb)
    built, init = [], Detailizer.__init__

    def record(self, *a, **k):
        init(self, *a, **k)
        built.append(self)

    monkeypatch.setattr(Detailizer, "__init__", record)
    with pytest.raises(ValueError, match="the weights do not match its config"):
        api.load_detailizer(bomb)
    real = sum(p.numel() for m in built for p in m.parameters() if not p.is_meta)
    assert real <= sum(t.numel() for t in weights.values())
    torch.save({"config": {"width": 2}, "state_dict": [], "metadata": {}}, bomb)
    with pytest.raises(ValueError, match="state_dict is a list"):
        api.load_detailizer(bomb)
    good = api.load_detailizer(work / "solid.pt")  # a real checkpoint still loads, on the CPU, with its weights
    assert not any(p.is_meta for p in good.parameters()) and good.config.density_bias == 40.0


# ------------------------------------------------------------------ D13: torch.save failing (disk full)
ENOSPC_MESSAGE = "[enforce fail at inline_container.cc:672] . unexpected pos 1472320 vs 1472212"


def test_d13_a_failing_torch_save_is_an_oserror_naming_the_target(tmp_path, monkeypatch):
    target = tmp_path / "ck.pt"
    checkpointing.atomic_torch_save({"a": torch.ones(2)}, target)
    before = target.read_bytes()

    def full_disk(obj, f, *a, **k):
        open(f, "wb").write(b"partial")
        raise RuntimeError(ENOSPC_MESSAGE)

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError, match="disk full") as e:
        checkpointing.atomic_torch_save({"a": torch.zeros(2)}, target)
    assert str(target) in str(e.value) and ".tmp_" not in str(e.value)
    assert target.read_bytes() == before and sorted(tmp_path.iterdir()) == [target]


# ------------------------------------------------------------------ Also: mode kept, --out named, lines capped
def test_out_over_an_existing_file_keeps_its_mode(work, capsys):
    out = work / "keep.glb"
    out.write_bytes(b"old")
    out.chmod(0o600)
    rc, _, err = run(capsys, "detailize", work / "ok.npy", "--detailizer", work / "solid.pt", "--out", out)
    assert rc == 0, err
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and out.read_bytes() != b"old"


def test_write_errors_name_the_target_not_the_temporary_file(tmp_path):
    with pytest.raises(OSError) as e:
        checkpointing.atomic_write_text("/proc/x.txt", "x")
    assert "/proc/x.txt" in str(e.value) and ".tmp_" not in str(e.value)


def test_error_lines_are_capped(work, capsys):
    rc, _, err = run(capsys, "train", "--prompt", "a wooden chair " * 20000, "--run-dir", work / "r")
    line = one_error(rc, err)
    assert len(line) <= 320 and line.rstrip().endswith("...") and not (work / "r").exists()
