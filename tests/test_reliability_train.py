"""Reliability probes D8-D13 of ``train`` (issue 30): two runs in one folder, corrupt or foreign run folders on
``--resume``, ``--overwrite`` with a late error, a full disk, absurd ``--steps`` / ``--seed``. Each ends in one
``error:`` line (exit 2), with nothing earlier lost and no stray run folder.

Same set-up as ``test_cli_train``: in-process ``main`` with a Gaussian prior and a tiny config.
"""
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from artdeco_lite.paths import data_dir
from test_cli_train import PROMPT, TINY, error_line, run, train, work  # noqa: F401  (work: the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")
ENOSPC_MESSAGE = "[enforce fail at inline_container.cc:672] . unexpected pos 1472320 vs 1472212"


def files(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


# ------------------------------------------------------------------ D8: one train per run folder
def test_d8_a_run_folder_in_use_is_refused(work, capsys):
    (work / "run").mkdir()
    (work / "run" / ".lock").write_text(f"{os.getppid()}\n")  # a live process holds it
    rc, _, err = train(capsys, work, steps=1)
    line = error_line(err)
    assert rc == 2 and "in use by process" in line and str(os.getppid()) in line, line
    assert sorted(p.name for p in (work / "run").iterdir()) == [".lock"]


def test_d8_a_stale_lock_is_taken_over_held_while_training_and_released(work, capsys, monkeypatch):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (work / "run").mkdir()
    (work / "run" / ".lock").write_text(f"{dead.pid}\n")
    from artdeco_lite.toy import training

    real, seen = training.train_detailizer, []

    def spy(*a, **k):
        seen.append((work / "run" / ".lock").read_text().strip())
        return real(*a, **k)

    monkeypatch.setattr(training, "train_detailizer", spy)
    rc, _, err = train(capsys, work, steps=1)
    assert rc == 0, err
    assert seen == [str(os.getpid())] and not (work / "run" / ".lock").exists()


def test_d8_the_lock_holds_across_processes_and_a_killed_holder_leaves_it_stale(tmp_path):
    from artdeco_lite.checkpointing import RunLock

    code = ("import sys, time\nfrom artdeco_lite.checkpointing import RunLock\n"
            "with RunLock(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(60)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FileExistsError, match=f"in use by process {holder.pid}"):
            with RunLock(tmp_path / "run"):
                pass
    finally:
        holder.kill()
        holder.wait()
    with RunLock(tmp_path / "run"):  # SIGKILL could not remove its lock: stale, taken over
        assert (tmp_path / "run" / ".lock").read_text().strip() == str(os.getpid())
    assert not (tmp_path / "run" / ".lock").exists()


# ------------------------------------------------------------------ D9 / D10: --resume on a damaged run folder
def test_d9_d10_resume_from_a_damaged_run_folder_is_one_line(work, capsys):
    rc, _, err = train(capsys, work, steps=1)
    assert rc == 0, err
    run_dir, good = work / "run", files(work / "run")
    for name, content, needle in (
            ("checkpoint.pt", b"", "not a readable training checkpoint"),
            ("checkpoint.pt", b"hello", "not a readable training checkpoint"),
            ("checkpoint.pt", good["checkpoint.pt"][:300], "not a readable training checkpoint"),
            ("checkpoint.pt", pickle.dumps(object(), protocol=4), "not a readable training checkpoint"),
            ("config.json", good["config.json"].replace(b"{", b'{"bogus": 1,', 1), "bogus"),
            ("config.json", b"[1]", "cannot resume"),
            ("cli.json", b"[1]", "cannot resume")):
        (run_dir / name).write_bytes(content)
        rc, _, err = run(capsys, "train", "--resume", run_dir)
        assert rc == 2 and err.count("\n") == 1 and needle in error_line(err), (name, content[:20], err)
        (run_dir / name).write_bytes(good[name])
    assert files(run_dir) == good


# ------------------------------------------------------------------ D11 / D12: late checks come first
LATE = [(["--set", "k=8"], "chair_k8"),
        (["--prompt", "a a a a a a a a a wooden chair", "--prior", data_dir() / "toy_prior" / "toy_prior.pt"],
         "max_len"),
        (["--seed", "99999999999999999999"], "--seed")]


def test_d11_overwrite_keeps_the_earlier_run_when_a_late_check_fails(work, capsys):
    rc, _, err = train(capsys, work, steps=1)
    assert rc == 0, err
    before = files(work / "run")
    assert {"checkpoint.pt", "detailizer.pt", "cli.json"} <= before.keys()
    for extra, needle in LATE:
        rc, _, err = train(capsys, work, "--overwrite", *extra, steps=1)
        assert rc == 2 and needle in error_line(err), err
        assert files(work / "run") == before, extra


def test_d12_late_checks_leave_no_run_folder(work, capsys):
    for extra, needle in LATE:
        rc, _, err = train(capsys, work, *extra, steps=1, name="fresh")
        assert rc == 2 and needle in error_line(err), err
        assert not (work / "fresh").exists() and not (work / "fresh.pt").exists(), extra


def test_steps_have_an_upper_bound(work, capsys, monkeypatch):
    from artdeco_lite.toy import training

    monkeypatch.setattr(training, "train_detailizer", lambda *a, **k: pytest.fail("started 10^8 steps"))
    rc, _, err = train(capsys, work, steps=10**8)
    line = error_line(err)
    assert rc == 2 and "--steps" in line and "10,000,000" in line and not (work / "run").exists()


# ------------------------------------------------------------------ D13: a full disk while saving
def full_disk_in(folder: Path, monkeypatch):
    """torch.save raises what torch raises on a full disk, for files in ``folder`` only."""
    real = torch.save

    def save(obj, f, *a, **k):
        if isinstance(f, (str, os.PathLike)) and Path(f).parent == folder:
            raise RuntimeError(ENOSPC_MESSAGE)
        return real(obj, f, *a, **k)

    monkeypatch.setattr(torch, "save", save)


def test_d13_full_disk_for_out_keeps_the_weights_in_the_run_folder(work, capsys, monkeypatch):
    (work / "small").mkdir()
    full_disk_in(work / "small", monkeypatch)
    rc, _, err = run(capsys, "train", "--prompt", PROMPT, "--steps", 1, "--out", work / "small" / "final.pt",
                     "--run-dir", work / "run", *TINY)
    line = error_line(err)
    assert rc == 2 and f"safe in {work / 'run' / 'detailizer.pt'}" in line and "final.pt" in line, line
    assert list((work / "small").iterdir()) == [] and (work / "run" / "detailizer.pt").is_file()


def test_d13_full_disk_for_the_run_checkpoint_is_one_line(work, capsys, monkeypatch):
    full_disk_in(work / "run", monkeypatch)
    rc, _, err = train(capsys, work, steps=1)
    line = error_line(err)
    assert rc == 2 and "checkpoint.pt" in line and "disk full" in line, line
    assert not list((work / "run").glob(".tmp_*")) and not (work / "run" / ".lock").exists()
