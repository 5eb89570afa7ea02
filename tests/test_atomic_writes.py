"""Writes that are atomic, durable and early (issue 13.7): nothing partial, nothing left behind, fail before work."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from artdeco_lite import checkpointing
from artdeco_lite.checkpointing import atomic_write, atomic_write_text

REPO = Path(__file__).resolve().parent.parent


def test_a_killed_writer_leaves_no_temporary_file_behind(tmp_path):
    """SIGKILL during an atomic write leaves its .tmp_* file; the next atomic write into that folder removes it."""
    target = tmp_path / "result.json"
    atomic_write_text(target, "old\n")
    code = ("import sys, time; from artdeco_lite.checkpointing import atomic_write;"
            "atomic_write(sys.argv[1], lambda tmp: (open(tmp, 'w').write('partial'), print('writing', flush=True),"
            " time.sleep(60)))")
    p = subprocess.Popen([sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert p.stdout.readline().strip() == "writing"
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    left = list(tmp_path.glob(".tmp_*"))
    assert len(left) == 1 and target.read_text() == "old\n"  # the old file is whole
    alive = tmp_path / f".tmp_{os.getppid()}_someone_else.json"  # a live process's file is not touched
    alive.write_text("busy")
    atomic_write_text(target, "new\n")
    assert target.read_text() == "new\n" and sorted(tmp_path.glob(".tmp_*")) == [alive]


def test_atomic_write_fsyncs_file_and_folder(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(checkpointing.os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    atomic_write_text(tmp_path / "a.txt", "x")
    assert len(synced) == 2  # the data before the rename, the folder entry after it


def _fail_half_way(first, *a, **kw):
    """Stands in for torch.save(obj, f) / np.savez_compressed(f, **arrays): half a file, then a full disk."""
    f = a[0] if isinstance(first, dict) else first
    Path(f).write_bytes(b"half a file")
    raise OSError(28, "No space left on device")


def test_save_judge_and_save_toy_world_are_atomic(tmp_path, monkeypatch):
    from artdeco_lite.toy.judge import JudgeConfig, JudgeNet, save_judge
    from artdeco_lite.toy.toyworld import ToyWorldConfig, make_toy_world, save_toy_world

    judge = JudgeNet(JudgeConfig())
    save_judge(judge, tmp_path / "judge.pt")
    before = (tmp_path / "judge.pt").read_bytes()
    monkeypatch.setattr(torch, "save", _fail_half_way)
    with pytest.raises(OSError, match="No space"):
        save_judge(judge, tmp_path / "judge.pt")
    assert (tmp_path / "judge.pt").read_bytes() == before and not list(tmp_path.glob(".tmp_*"))
    monkeypatch.undo()

    world = make_toy_world(ToyWorldConfig(groups_per_prompt=2, render_res=16, size=16, n_samples=16,
                                          categories=("chair",), styles=("wooden",)))
    path = save_toy_world(world, tmp_path / "world.npz")
    before = path.read_bytes()
    monkeypatch.setattr(np, "savez_compressed", _fail_half_way)
    with pytest.raises(OSError, match="No space"):
        save_toy_world(world, path)
    assert path.read_bytes() == before and not list(tmp_path.glob(".tmp_*"))


def test_reproduce_reads_a_corrupt_old_result_before_any_job(tmp_path, monkeypatch):
    from artdeco_lite.apps import reproduce

    out = tmp_path / "res"
    out.mkdir()
    (out / "reproduce.json").write_text('{"runs": {"ours": ')  # cut off by an earlier crash
    monkeypatch.setattr(reproduce, "_execute", lambda *a: pytest.fail("ran jobs before reading the old result"))
    cfg = reproduce.ReproduceConfig.quick(only=("ours",), out=str(out))
    with pytest.raises(ValueError, match=r"cannot merge --only into .*reproduce\.json"):
        reproduce.run_reproduce(cfg, guidance=object(), guidance_1view=object())
