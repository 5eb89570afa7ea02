"""``train`` as a new user meets it: nothing lost, nothing overwritten, every bad input one line.

In-process ``main(argv)`` with a Gaussian prior in place of the toy prior (fast, deterministic) and a tiny config
on the shipped k = 16 training shapes.
"""
import json
import signal

import numpy as np
import pytest
import torch

from artdeco_lite.apps.cli import main
from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.networks import Detailizer
from artdeco_lite.runlog import read_metrics

PROMPT = "a wooden chair"
TINY = ["--set", "width=2", "--set", "render_size=16", "--set", "n_samples=12", "--set", "checkpoint_every=0",
        "--set", "num_threads=1"]


class Gaussian(GaussianGuidance):
    """The toy prior's stand-in; sends this process ``signum`` at its ``at``-th noise prediction (0: never)."""

    at, signum, calls = 0, signal.SIGTERM, 0

    def predict_noise(self, x_t, t, cond, c2w=None):
        type(self).calls += 1
        if type(self).calls == self.at:
            import os

            os.kill(os.getpid(), self.signum)
        return super().predict_noise(x_t, t, cond, c2w)


from artdeco_lite.toy.toy_prior import load_toy_prior as real_load_toy_prior  # noqa: E402


def gaussian(path=None):
    if path is not None:
        return real_load_toy_prior(path)  # the real loader's checks (missing / corrupt file)
    mu = torch.stack([torch.full((16, 16), v) for v in (0.4, 0.0, -0.5)])
    return Gaussian({PROMPT: mu}, std=0.2, num_views=4)


@pytest.fixture()
def work(tmp_path, monkeypatch):
    from artdeco_lite.toy import toy_prior

    monkeypatch.setattr(toy_prior, "load_toy_prior", gaussian)
    monkeypatch.setenv("ARTDECO_OUTPUT_DIR", str(tmp_path / "outputs"))
    Gaussian.at, Gaussian.calls = 0, 0
    return tmp_path


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def train(capsys, work, *extra, steps=4, name="run"):
    return run(capsys, "train", "--prompt", PROMPT, "--steps", steps, "--out", work / f"{name}.pt",
               "--run-dir", work / name, *TINY, *extra)


def error_line(err):
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]


pytestmark = pytest.mark.usefixtures("one_thread")


# ------------------------------------------------------------------ 1. --out checked before training, rescued after
@pytest.mark.parametrize("out", ["/proc/nope/x.pt", "{w}/existing_dir.pt"])
def test_unwritable_out_fails_before_training(work, capsys, monkeypatch, out):
    (work / "existing_dir.pt").mkdir()
    from artdeco_lite.toy import training

    monkeypatch.setattr(training, "train_detailizer", lambda *a, **k: pytest.fail("trained before checking --out"))
    rc, _, err = run(capsys, "train", "--prompt", PROMPT, "--out", out.format(w=work))
    assert rc == 2 and err.count("\n") == 1 and "cannot write" in error_line(err)


def test_save_failing_at_the_end_keeps_the_weights(work, capsys, monkeypatch):
    out = work / "run.pt"
    save = Detailizer.save

    def flaky(self, path, **meta):
        if str(path) == str(out):
            raise PermissionError(13, "Permission denied")
        save(self, path, **meta)

    monkeypatch.setattr(Detailizer, "save", flaky)
    rc, _, err = train(capsys, work, steps=2)
    line = error_line(err)
    assert rc == 2 and f"safe in {work / 'run' / 'detailizer.pt'}" in line
    kept = Detailizer.load(work / "run" / "detailizer.pt")
    assert kept.metadata["steps"] == 2 and "wall_time_s" in kept.metadata  # the full record, not just weights


# ------------------------------------------------------------------ 2. run folders: default, refuse, resume, signals
def test_signal_checkpoints_and_resume_is_bit_identical(work, capsys):
    rc, _, err = train(capsys, work, steps=6, name="straight")
    assert rc == 0, err
    Gaussian.at, Gaussian.calls, Gaussian.signum = 3, 0, signal.SIGTERM  # during step 2 or 3 (1-2 calls a step)
    rc, _, err = train(capsys, work, steps=6)
    assert rc == 128 + signal.SIGTERM and f"--resume {work / 'run'}" in err
    ck = torch.load(work / "run" / "checkpoint.pt", weights_only=True)
    assert 1 <= ck["step"] < 6 and len(read_metrics(work / "run")) == ck["step"]
    assert not (work / "run.pt").exists()
    # the same command again must not start over on top of the checkpoint
    rc, _, err = train(capsys, work, steps=6)
    assert rc == 2 and "--resume" in error_line(err) and "--overwrite" in err
    assert torch.load(work / "run" / "checkpoint.pt", weights_only=True)["step"] == ck["step"]
    rc, _, err = run(capsys, "train", "--resume", work / "run")
    assert rc == 0, err
    a, b = Detailizer.load(work / "straight.pt").state_dict(), Detailizer.load(work / "run.pt").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "time_s"} for r in rows]  # noqa: E731
    assert strip(read_metrics(work / "run")) == strip(read_metrics(work / "straight"))
    rc, _, err = train(capsys, work, "--overwrite", steps=2)  # asked for: starts again
    assert rc == 0 and torch.load(work / "run" / "checkpoint.pt", weights_only=True)["step"] == 2


def test_default_run_folder_and_resume_rejects_other_options(work, capsys):
    rc, _, err = run(capsys, "train", "--prompt", PROMPT, "--steps", 1, *TINY)
    assert rc == 0, err
    run_dir = work / "outputs" / "runs" / "a_wooden_chair"
    assert (run_dir / "checkpoint.pt").is_file() and (run_dir / "config.json").is_file()
    assert (work / "outputs" / "checkpoints" / "a_wooden_chair.pt").is_file()
    rc, _, err = run(capsys, "train", "--resume", run_dir, "--steps", 9)
    assert rc == 2 and "--steps" in error_line(err)
    rc, _, err = run(capsys, "train", "--resume", work / "nothing_here")
    assert rc == 2 and "nothing to resume" in error_line(err)


def test_config_file_and_presets(work, capsys):
    """--config PRESET|FILE, flags and --set on top; the run's config.json is itself a --config file."""
    rc, _, err = train(capsys, work, "--config", "toy", steps=1)
    assert rc == 0, err
    saved = json.loads((work / "run" / "config.json").read_text())
    from artdeco_lite.train_config import TrainConfig

    toy = TrainConfig.preset("toy")  # the preset over the defaults
    assert saved["optim"]["lr"] == toy.optim.lr and saved["sds"]["guidance_scale"] == toy.sds.guidance_scale == 7.5
    assert saved["detailizer"]["pos_grid"] == toy.detailizer.pos_grid and saved["detailizer"]["width"] == 2
    assert saved["steps"] == 1
    rc, _, err = run(capsys, "train", "--config", work / "run" / "config.json", "--out", work / "again.pt",
                     "--run-dir", work / "again")
    assert rc == 0, err  # prompt, steps and the rest from the file
    again = json.loads((work / "again" / "config.json").read_text())
    assert {k: v for k, v in again.items() if k != "out_dir"} == {k: v for k, v in saved.items() if k != "out_dir"}
    from artdeco_lite.train_config import load_config

    TrainConfig.from_dict({**load_config("paper"), "device": "cpu"})  # the paper preset is a valid config


# ------------------------------------------------------------------ 4./5. one clear line for every bad value
BAD = {
    "lr=abc": "lr must be a finite number", "k=[16]": "k must be an integer", "betas=5": "betas",
    "lr=Infinity": "lr must be a finite number", "guidance_scale=Infinity": "guidance_scale must be a finite",
    "lr=NaN": "lr must be a finite number",
}


@pytest.mark.parametrize("command", ["train", "reproduce"])
@pytest.mark.parametrize("pair", sorted(BAD))
def test_bad_set_values_are_one_line(work, capsys, command, pair):
    argv = ["train", "--prompt", PROMPT] if command == "train" else ["reproduce", "--quick", "--out", work / "res"]
    rc, _, err = run(capsys, *argv, "--set", pair)
    assert rc == 2 and err.count("\n") == 1 and BAD[pair] in error_line(err)
    assert not (work / "res").exists() and not (work / "outputs").exists()


@pytest.mark.parametrize("command", ["train", "reproduce"])
def test_corrupt_prior_is_one_line(work, capsys, command):
    bad = work / "corrupt.pt"
    bad.write_bytes(b"PK\x03\x04 not really a torch file")
    argv = ["train", "--prompt", PROMPT] if command == "train" else ["reproduce", "--quick", "--out", work / "res"]
    rc, _, err = run(capsys, *argv, "--prior", bad)
    assert rc == 2 and err.count("\n") == 1 and "not a readable toy prior" in error_line(err)


def test_bad_config_file_is_one_line(work, capsys):
    (work / "c.json").write_text('{"lr": 1e-3, "nope": 1}')
    (work / "broken.json").write_text('{"lr": ')
    for cfg, needle in (("c.json", "unknown TrainConfig field(s) ['nope']"), ("broken.json", "not a readable JSON"),
                        ("missing.json", "not found")):
        rc, _, err = run(capsys, "train", "--prompt", PROMPT, "--config", work / cfg)
        assert rc == 2 and err.count("\n") == 1 and needle in error_line(err), err


# ------------------------------------------------------------------ 8./9. list and the size guard
def test_list_shows_the_good_checkpoints_beside_a_corrupt_one(work, capsys, monkeypatch):
    from artdeco_lite import api

    Detailizer(width=2).save(work / "good.pt", prompt=PROMPT, category="chair", steps=3)
    (work / "bad.pt").write_bytes(b"garbage")
    monkeypatch.setattr(api, "CHECKPOINT_DIR", work)
    rc, out, err = run(capsys, "list")
    assert rc == 0 and "good" in out and "bad" not in out
    assert err.count("\n") == 1 and err.startswith("warning: skipped bad:")


def test_huge_npy_is_refused_from_its_header(work, capsys):
    """A header claiming 1024^3 (1 GB) with no data behind it: refused by size, so the data is never read."""
    path = work / "huge.npy"
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "|b1", "fortran_order": False, "shape": (1024,) * 3})
    rc, _, err = run(capsys, "detailize", path, "--detailizer", work / "nope.pt", "--out", work / "x.glb")
    assert rc == 2 and "1024^3" in error_line(err) and "k <= 64" in err
    with pytest.raises(ValueError, match="k <= 64"):  # the API guards too, before copying the array
        Detailizer(width=2).detailize(np.ones((65, 65, 65), bool))
