"""scripts/train_toy_prior.py on a tiny toy world: --init starts from an exported prior; a wrong one is refused."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from artdeco_lite.toy.toy_prior import ToyMVDiffusion
from artdeco_lite.toy.toyworld import ToyWorldConfig, make_toy_world, save_toy_world

ROOT = Path(__file__).resolve().parent.parent


def _script():
    spec = importlib.util.spec_from_file_location("train_toy_prior", ROOT / "scripts" / "train_toy_prior.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    cfg = ToyWorldConfig(groups_per_prompt=2, size=32, render_res=32, n_samples=16, styles=("brick",),
                         categories=("chair",), seed=3)
    return save_toy_world(make_toy_world(cfg), tmp_path_factory.mktemp("tw") / "train.npz")


def _train(world, out: Path, *extra):
    _script().main(["--data", str(world), "--out", str(out), "--ckpt", str(out.with_suffix(".ckpt")),
                    "--no-progress", "--no-samples", "--warmup", "1", *map(str, extra)])
    return ToyMVDiffusion.load(out)


def test_init_starts_from_the_exported_prior(world, tmp_path):
    a = _train(world, tmp_path / "a.pt", "--steps", 2)
    same = _train(world, tmp_path / "b.pt", "--steps", 0, "--init", tmp_path / "a.pt")
    assert same.meta["init"] == str(tmp_path / "a.pt") and same.meta["steps"] == 0
    for (name, p), q in zip(a.net.state_dict().items(), same.net.state_dict().values()):
        torch.testing.assert_close(p, q, rtol=0, atol=0, msg=name)  # 0 new steps: the same weights
    moved = _train(world, tmp_path / "c.pt", "--steps", 2, "--init", tmp_path / "a.pt")
    fresh = _train(world, tmp_path / "d.pt", "--steps", 2)  # = a (same seed, from scratch)
    diff = lambda m: max((p - q).abs().max().item()  # noqa: E731
                         for p, q in zip(m.net.state_dict().values(), a.net.state_dict().values()))
    assert diff(fresh) == 0 and diff(moved) > 0  # training on from a moves it; from scratch repeats a


def test_init_with_another_architecture_is_refused(world, tmp_path):
    _train(world, tmp_path / "a.pt", "--steps", 1)
    with pytest.raises(SystemExit, match="--init .*config"):
        _train(world, tmp_path / "b.pt", "--steps", 1, "--num-views", 1, "--init", tmp_path / "a.pt")


def test_init_and_resume_together_are_refused(world, tmp_path):
    with pytest.raises(SystemExit, match="one of them"):
        _train(world, tmp_path / "a.pt", "--steps", 1, "--resume", "--init", tmp_path / "nothing.pt")
