"""Data-parallel training (artdeco_lite.distributed): two CPU processes with the gloo backend, launched by torchrun.

This file is also the worker: ``torchrun --standalone --nproc_per_node 2 tests/test_distributed.py OUT`` makes each
rank train a tiny run straight through, then the same run stopped at step 2 and resumed, and save what it ended
with. The test checks: both ranks end with identical weights, the loss curve is finite and has the one-process
run's shape (steps, stages, schedules), each rank drew its own samples (rank 0 the one-process stream), rank 0 alone
wrote a checkpoint holding both ranks' RNG states, and the resumed run is bit-identical. ~20-30 s on 2 cores.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from artdeco_lite import distributed
from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.toy.shapes import make_shape, simple_shape
from artdeco_lite.train import TrainConfig, train_detailizer

ROOT = Path(__file__).resolve().parent.parent
PROMPT = "a red chair"
SHAPES = [make_shape("chair", 8, seed=i) for i in range(4)]


def _cfg(out_dir) -> TrainConfig:
    return TrainConfig.preset("toy", prompt=PROMPT, k=8, width=4, render_size=16, n_samples=16, steps=4,
                              stage1_fraction=0.5, guidance_scale=7.5, checkpoint_every=2, seed=0, bf16=False,
                              num_threads=1, out_dir=str(out_dir))


def _prior() -> GaussianGuidance:
    mu = torch.stack([torch.full((16, 16), 0.6), torch.full((16, 16), -0.4), torch.full((16, 16), -0.6)])
    return GaussianGuidance({PROMPT: mu}, std=0.2, num_views=4)


def _train(out_dir, **kw):
    return train_detailizer(_cfg(out_dir), _prior(), shapes=SHAPES, stage1_shape=simple_shape("chair", 8),
                            progress=False, **kw)


def _worker(out: Path) -> None:
    rank = int(os.environ["RANK"])
    full, hist = _train(out / "full")
    _train(out / "part", stop_at=2)
    resumed, hist_resumed = _train(out / "part", resume=True)
    torch.save({"full": full.state_dict(), "resumed": resumed.state_dict()}, out / f"weights{rank}.pt")
    (out / f"history{rank}.json").write_text(json.dumps({"full": hist, "resumed": hist_resumed}))
    distributed.shutdown()


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        __file__, str(out)], capture_output=True, text=True, timeout=300, cwd=out, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    weights = [torch.load(out / f"weights{i}.pt", weights_only=True) for i in range(2)]
    hists = [json.loads((out / f"history{i}.json").read_text()) for i in range(2)]
    return out, weights, hists


def test_both_ranks_end_with_identical_weights(two_ranks):
    _, weights, _ = two_ranks
    assert weights[0]["full"].keys() == weights[1]["full"].keys()
    assert all(torch.equal(weights[0]["full"][k], weights[1]["full"][k]) for k in weights[0]["full"])


def test_loss_curve_is_finite_and_shaped_like_the_one_process_run(two_ranks, tmp_path, one_thread):
    _, _, hists = two_ranks
    _, single = _train(tmp_path / "single")
    h0, h1 = hists[0]["full"], hists[1]["full"]
    assert len(h0) == len(h1) == len(single) == 4
    for key in ("step", "stage", "lambda_reg", "t_min", "t_max"):  # the same schedules, step by step
        assert [h[key] for h in h0] == [h[key] for h in single], key
    assert all(np.isfinite([h["loss"], h["sds"], h["reg"]]).all() for h in h0)
    assert [h["loss"] for h in h0] == [h["loss"] for h in h1]  # logged: the mean over the ranks
    assert [h["t"] for h in h0] == [h["t"] for h in single]  # rank 0 draws the one-process run's stream ...
    assert [h["t"] for h in h0] != [h["t"] for h in h1]  # ... rank 1 its own (t, cameras, shapes)


def test_rank0_writes_a_checkpoint_that_resumes_bit_identically(two_ranks, tmp_path):
    out, weights, hists = two_ranks
    ck = torch.load(out / "full" / "checkpoint.pt", weights_only=True)
    assert ck["world_size"] == 2 and len(ck["rng_ranks"]) == 2 and (out / "full" / "detailizer.pt").is_file()
    for w, h in zip(weights, hists):
        assert all(torch.equal(w["full"][k], w["resumed"][k]) for k in w["full"])
        assert [x["loss"] for x in h["full"]] == [x["loss"] for x in h["resumed"]]
    with pytest.raises(ValueError, match="2 process"):  # one process cannot continue a two-process run
        _train(out / "part", resume=True)


if __name__ == "__main__":
    _worker(Path(sys.argv[1]))
