"""``reproduce``: the ablation table on a tiny config with Gaussian priors (fast, deterministic), and its CLI."""
import json

import numpy as np
import pytest
import torch

from artdeco_lite.apps.cli import main
from artdeco_lite.toy.datasets import load_coarse_dataset
from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.apps.reproduce import RUNS, ReproduceConfig, evaluation_sets, format_markdown, run_reproduce
from artdeco_lite.train import TrainConfig

PROMPT = "a wooden chair"


def gaussian(num_views):
    mu = torch.stack([torch.full((16, 16), v) for v in (0.4, 0.0, -0.5)])  # a brownish mean image
    return GaussianGuidance({PROMPT: mu}, std=0.2, num_views=num_views)


def tiny(out, **kw):
    base = dict(steps=2, baseline_steps=2, n_test=2, n_ood=1, width=2, render_size=16, n_samples=16, eval_size=16,
                eval_samples=16, out=str(out))
    return ReproduceConfig.quick(**{**base, **kw})


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("reproduce")
    return out, run_reproduce(tiny(out), gaussian(4), gaussian(1), command="test")


def test_table_has_every_row_with_sane_values(result):
    out, payload = result
    assert list(payload["runs"]) == [*RUNS, "toy_world_gt"] and payload["skipped"] == {}
    for name, e in payload["runs"].items():
        sets = {"ood"} if name == "baseline" else {"test", "ood"}
        assert set(e["summary"]) == sets, name
        for s in e["summary"].values():
            assert 0 <= s["strict_iou"] <= s["loose_iou"] <= 1 and 0 <= s["style"] <= 100
            assert np.isfinite(s["render_fid"]) and s["render_fid"] >= 0
        if e["kind"] == "train":
            assert e["train_s"] > 0 and e["s_per_step"] > 0 and e["summary"]["ood"]["ms"] > 0
    gt = payload["runs"]["toy_world_gt"]["summary"]
    assert gt["test"]["strict_iou"] == gt["ood"]["strict_iou"] == 1.0  # the ground truth fills every coarse voxel
    assert gt["test"]["style"] > 50  # and the judge recognises its style
    # the ablation knobs reached the trainer: lambda_reg scaled, one stage, 4 groups of 1 view
    final = {n: e["curves"]["lambda_reg"][-1] for n, e in payload["runs"].items() if e["kind"] == "train"}
    assert final["lambda_0"] == 0 and final["lambda_1e2"] == pytest.approx(final["ours"] * 0.01)
    assert payload["runs"]["ours"]["config"]["guidance_scale"] == 7.5  # the shipped detailizers' training set
    assert payload["runs"]["one_stage"]["config"]["one_stage"] and payload["runs"]["single_view"]["config"]["n_groups"] == 4


def test_files_written(result):
    out, payload = result
    saved = json.loads((out / "reproduce.json").read_text())
    assert saved["runs"].keys() == payload["runs"].keys() and saved["command"] == "test"
    md = (out / "reproduce.md").read_text()
    assert all(n in md for n in payload["runs"]) and md == format_markdown(saved)
    with np.load(out / "reproduce_views.npz") as f:
        assert f["ours/ood"].shape == (4, 16, 16, 3) and f["ours/ood"].dtype == np.uint8


def test_only_reruns_one_row_identically_and_keeps_the_rest(result, tmp_path):
    out, payload = result
    for f in ("reproduce.json", "reproduce_views.npz"):
        (tmp_path / f).write_bytes((out / f).read_bytes())
    again = run_reproduce(tiny(tmp_path, only=("lambda_0",)), gaussian(4), gaussian(1))
    assert list(again["runs"]) == list(payload["runs"])  # merged into the existing table, same order
    for s in ("test", "ood"):  # same seed: the same numbers (all but the timing)
        a, b = (dict(p["runs"]["lambda_0"]["summary"][s]) for p in (again, payload))
        assert a.pop("ms") > 0 and b.pop("ms") > 0 and a == b


def test_missing_single_view_prior_skips_its_row(tmp_path):
    payload = run_reproduce(tiny(tmp_path, only=("single_view",)), gaussian(4), None, write=False)
    assert "single_view" in payload["skipped"] and "single_view" not in payload["runs"]


def test_evaluation_sets_complex_test_and_unseen_ood():
    sets = evaluation_sets(ReproduceConfig(n_test=3, n_ood=3))
    assert len(sets["test"]) == 3 and len(sets["ood"]) == 3
    train = load_coarse_dataset("chair", 16, "train")
    for _, v in sets["ood"]:  # never in the training set
        assert not (train == v[None]).all(axis=(1, 2, 3)).any()
    assert [lab.split("legs")[0] for lab, _ in sets["ood"]] == ["6", "8", "3"]


def test_config_validation():
    with pytest.raises(ValueError, match="unknown run"):
        ReproduceConfig(only=("nope",))
    with pytest.raises(ValueError, match="steps"):
        ReproduceConfig(steps=0)
    with pytest.raises(ValueError, match="lambda_reg_scale"):
        TrainConfig(lambda_reg_scale=-1.0)


@pytest.mark.parametrize("argv, needle", [
    (["--only", "nope"], "--only"),
    (["--jobs", "0"], "--jobs"),
    (["--steps", "0"], "steps"),
    (["--prior", "{tmp}/missing.pt"], "prior not found"),
    (["--jobs", "two"], "invalid int"),
    (["--set", "nope=1"], "--set"),
    (["--set", "mask_dilate=wide"], "mask_dilate"),
])
def test_cli_bad_input_one_line_exit_2_nothing_written(argv, needle, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc = main(["reproduce", "--quick", "--out", str(tmp_path / "res"), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error:") and err.count("\n") == 1 and needle in err
    assert not (tmp_path / "res").exists()
