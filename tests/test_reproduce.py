"""``reproduce``: the claims table on a tiny config with Gaussian priors (fast, deterministic), the preset as the
one source of every row's recipe, the claims' verdicts on hand-made payloads, progress output, and its CLI."""
import json

import numpy as np
import pytest
import torch

from artdeco_lite.apps import reproduce
from artdeco_lite.apps.claims import VERDICTS, claims
from artdeco_lite.apps.cli import main
from artdeco_lite.apps.reproduce import (FORMAT, RUNS, ReproduceConfig, evaluation_sets, format_markdown, row_config,
                                         run_reproduce, tuning_shape)
from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.toy.datasets import load_coarse_dataset
from artdeco_lite.train import TrainConfig
from artdeco_lite.train_config import dotted, load_config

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
    return out, run_reproduce(tiny(out), gaussian(4), gaussian(1), command="test", progress=False)


# ------------------------------------------------------------------ the quick table end to end
def test_table_has_every_row_both_seeds_and_sane_values(result):
    out, payload = result
    assert payload["format"] == FORMAT and list(payload["runs"]) == [*RUNS, "toy_world_gt"]
    assert payload["skipped"] == {} and payload["wall_s"] > 0
    for name, e in payload["runs"].items():
        sets = {"ood"} if name == "baseline" else {"test", "ood"}
        assert set(e["summary"]) == sets, name
        if name != "toy_world_gt":
            assert e["seeds"] == [0, 1] and list(e["per_seed"]) == ["0", "1"], name
        for s in e["summary"].values():
            for key in ("strict_iou", "loose_iou", "style", "texture", "carved", "texture_view_cv", "density_p99",
                        "render_fid"):
                assert set(s[key]) == {"mean", "std", "n"}, key
            assert 0 <= s["strict_iou"]["mean"] <= s["loose_iou"]["mean"] <= 1 and 0 <= s["style"]["mean"] <= 100
        if e["kind"] == "train":
            assert e["train_s"]["mean"] > 0 and e["summary"]["ood"]["ms"]["mean"] > 0
    gt = payload["runs"]["toy_world_gt"]["summary"]
    assert gt["test"]["strict_iou"]["mean"] == gt["ood"]["strict_iou"]["mean"] == 1.0  # fills every coarse voxel
    assert gt["test"]["style"]["mean"] > 50 and 0.5 < gt["test"]["texture"]["mean"] < 2  # ~ as the truth
    # the ablation knobs reached the trainer: lambda_reg scaled, one stage, 4x the groups, the baseline's lr sweep
    final = {n: e["per_seed"]["0"]["curves"]["lambda_reg"][-1] for n, e in payload["runs"].items()
             if e["kind"] == "train"}
    assert final["lambda_0"] == 0 and final["lambda_1e2"] == pytest.approx(final["ours"] * 0.01)
    runs = payload["runs"]
    assert runs["one_stage"]["config"]["one_stage"] and runs["single_view"]["config"]["n_groups"] == 4
    lr = payload["baseline_lr"]
    assert lr["grid"] == list(reproduce.BASELINE_LR_GRID) and lr["chosen"] in lr["grid"] and runs["baseline"]["lr"] == lr["chosen"]
    assert [c["name"] for c in payload["claims"]] == ["C1", "C2", "C3", "C4a", "C4b", "C5"]
    assert all(c["verdict"] in VERDICTS and c["paper_ref"] and c["reason"] for c in payload["claims"])


def test_every_row_records_the_preset_resolved(result):
    _, payload = result
    preset = load_config("toy")
    assert payload["preset"]["values"] == preset
    sized = {"steps", "detailizer.width", "render_size", "n_samples"}  # the tiny run's sizes (quick) replace these
    for name, e in payload["runs"].items():
        if name == "toy_world_gt":
            continue
        changed = set(dotted(RUNS[name][1])) | set(RUNS[name][2])
        got = dotted(e["config"])
        for key, value in dotted(preset).items():
            if key not in changed | sized:
                assert (list(got[key]) if isinstance(got[key], (list, tuple)) else got[key]) == value, (name, key)
        TrainConfig.from_dict(e["config"])  # a complete, valid config
    lam = lambda n: payload["runs"][n]["config"]["mask_loss"]["lambda_reg_scale"]  # noqa: E731
    assert lam("lambda_1e3") == pytest.approx(lam("ours") * 0.1)  # the preset's value (or the default) x 0.1


def test_files_written(result):
    out, payload = result
    saved = json.loads((out / "reproduce.json").read_text())  # strict JSON: nan is null
    assert saved["runs"].keys() == payload["runs"].keys() and saved["command"] == "test"
    md = (out / "reproduce.md").read_text()
    assert all(n in md for n in payload["runs"]) and md == format_markdown(saved)
    assert "## Claims" in md and all(f"| {c['name']} |" in md for c in payload["claims"])
    assert [c["verdict"] for c in claims(saved)] == [c["verdict"] for c in payload["claims"]]  # same from the file
    with np.load(out / "reproduce_views.npz") as f:
        assert f["ours/ood"].shape == (4, 16, 16, 3) and f["ours/ood"].dtype == np.uint8


def test_only_reruns_one_row_identically_and_keeps_the_rest(result, tmp_path):
    out, payload = result
    for f in ("reproduce.json", "reproduce_views.npz"):
        (tmp_path / f).write_bytes((out / f).read_bytes())
    again = run_reproduce(tiny(tmp_path, only=("lambda_0",)), gaussian(4), gaussian(1), progress=False)
    assert list(again["runs"]) == list(payload["runs"])  # merged into the existing table, same order
    for s in ("test", "ood"):  # same seeds: the same numbers (all but the timing)
        a, b = (dict(p["runs"]["lambda_0"]["per_seed"]["1"]["summary"][s]) for p in (again, payload))
        assert a.pop("ms") > 0 and b.pop("ms") > 0 and a == pytest.approx(b, nan_ok=True)


def test_only_refuses_an_old_format_file(tmp_path):
    (tmp_path / "reproduce.json").write_text(json.dumps({"runs": {"ours": {}}}))  # format 1: no "format"
    with pytest.raises(ValueError, match="older result format"):
        run_reproduce(tiny(tmp_path, only=("ours",)), gaussian(4), gaussian(1), progress=False)


def test_missing_single_view_prior_skips_its_row(tmp_path):
    payload = run_reproduce(tiny(tmp_path, only=("single_view",), seeds=(0,)), gaussian(4), None, write=False,
                            progress=False)
    assert "single_view" in payload["skipped"] and "single_view" not in payload["runs"]
    c4 = [c for c in payload["claims"] if c["name"] == "C4a"][0]
    assert c4["verdict"] == "inconclusive" and "not in the table" in c4["reason"]


def test_progress_one_line_per_run_eta_and_run_time(tmp_path, capsys):
    run_reproduce(tiny(tmp_path, only=("ours",)), gaussian(4), gaussian(1), write=False)
    err = capsys.readouterr().err
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip().startswith("ours")]
    assert len(lines) == 2 and "seed 0" in lines[0] + lines[1] and "seed 1" in lines[0] + lines[1]
    assert "2/2" in err and "<" in err  # tqdm's count and its remaining-time estimate
    assert "reproduce: 2 runs in" in err


# ------------------------------------------------------------------ the preset is the only source
def test_changing_the_preset_file_changes_every_rows_config(tmp_path, monkeypatch):
    from artdeco_lite import train_config

    data = json.loads((train_config.PRESETS_DIR / "toy.json").read_text())
    data.update(lr=0.002, mask_dilate="coarse", lambda_reg_scale=5.0, n_groups=2, guidance_scale=12.0)
    presets = tmp_path / "configs"
    presets.mkdir()
    (presets / "toy.json").write_text(json.dumps(data))
    monkeypatch.setattr(train_config, "PRESETS_DIR", presets)
    cfg = ReproduceConfig()  # the full run's config: no size overrides
    for name in RUNS:
        c = dotted(row_config(cfg, name, 1))
        assert c["optim.lr"] == 0.002 and c["detailizer.mask_dilate"] == "coarse" and c["seed"] == 1
        assert c["sds.guidance_scale"] == 12.0
        assert c["steps"] == data["steps"] and c["detailizer.width"] == data["detailizer"]["width"]
    assert row_config(cfg, "ours", 0)["mask_loss"]["lambda_reg_scale"] == 5.0
    assert row_config(cfg, "lambda_1e2", 0)["mask_loss"]["lambda_reg_scale"] == pytest.approx(0.05)
    assert row_config(cfg, "single_view", 0)["n_groups"] == 8  # 4x the preset's groups of 4 -> 1 view
    ours = row_config(ReproduceConfig(preset=str(presets / "toy.json")), "ours", 0)
    assert ours["optim"]["lr"] == 0.002  # a file works


# ------------------------------------------------------------------ claims on hand-made payloads
def payload_of(rows: dict, baseline_lr=None) -> dict:
    """rows: {run: {set: {key: [value per seed]}}} -> the parts of a payload that claims() reads."""
    runs = {}
    for name, sets in rows.items():
        n = len(next(iter(next(iter(sets.values())).values())))
        per_seed = {str(i): {"summary": {s: {k: v[i] for k, v in keys.items()} for s, keys in sets.items()}}
                    for i in range(n)}
        runs[name] = {"per_seed": per_seed, "train_s": {"mean": 300.0}}
    return {"runs": runs, "skipped": {}, "baseline_lr": {"chosen": baseline_lr or 3.0}}


def iou(s, p99=(500.0, 500.0)):
    return {"test": {"strict_iou": list(s), "loose_iou": list(s), "density_p99": list(p99)},
            "ood": {"strict_iou": list(s), "loose_iou": list(s), "density_p99": list(p99)}}


def verdicts(payload):
    return {c["name"]: c for c in claims(payload)}


def test_claims_reproduced_beyond_twice_the_pooled_seed_std():
    c = verdicts(payload_of({"ours": iou([0.80, 0.82]), "lambda_0": iou([0.60, 0.61]),
                             "one_stage": iou([0.50, 0.55])}))
    assert c["C1"]["verdict"] == c["C2"]["verdict"] == "reproduced"
    comp = c["C1"]["numbers"][0]
    assert comp["diff"] == pytest.approx(0.205) and comp["outcome"] == "a better" and comp["threshold"] < 0.205


def test_claims_not_reproduced_within_noise_or_the_other_way():
    c = verdicts(payload_of({"ours": iou([0.80, 0.90]), "lambda_0": iou([0.79, 0.88]),  # within 2x pooled std
                             "one_stage": iou([0.95, 0.96])}))  # one stage better: the opposite
    assert c["C1"]["verdict"] == "not reproduced" and "within" in c["C1"]["reason"]
    assert c["C2"]["verdict"] == "not reproduced" and "other way" in c["C2"]["reason"]


def test_claims_inconclusive_empty_grid_one_seed_ceiling_and_missing_rows():
    c = verdicts(payload_of({"ours": iou([0.8, 0.82]), "one_stage": iou([0.0, 0.0], p99=(0.0, 12.0)),
                             "lambda_0": iou([1.0, 1.0])}))
    assert c["C2"]["verdict"] == "inconclusive" and "optimisation failure" in c["C2"]["reason"]  # not a win
    assert c["C3"]["verdict"] == c["C4a"]["verdict"] == c["C5"]["verdict"] == "inconclusive"  # rows not run
    ceiling = verdicts(payload_of({"ours": iou([1.0, 1.0]), "lambda_0": iou([1.0, 1.0])}))["C1"]
    assert ceiling["verdict"] == "inconclusive" and "ceiling" in ceiling["reason"]  # IoU 1 by construction
    one = verdicts(payload_of({"ours": iou([0.9]), "lambda_0": iou([0.5])}))["C1"]
    assert one["verdict"] == "inconclusive" and "seeds" in one["reason"]


def test_claim_c4_texture_consistency_and_c5_speed():
    tex = lambda gap, cv: {"test": {"view_cv_gap": cv, "texture_gap": gap, "density_p99": [500.0] * 2},  # noqa: E731
                           "ood": {"view_cv_gap": cv, "texture_gap": gap, "density_p99": [500.0] * 2,
                                   "ms": [120.0, 130.0]}}
    p = payload_of({"ours": tex([0.1, 0.12], [0.05, 0.06]), "single_view": tex([0.1, 0.13], [0.40, 0.45])})
    p["runs"]["baseline"] = payload_of({"baseline": {"ood": {"ms": [2.0e5, 2.1e5]}}})["runs"]["baseline"]
    c = verdicts(p)
    assert c["C4a"]["verdict"] == "reproduced" and c["C4b"]["verdict"] == "not reproduced"
    assert c["C5"]["verdict"] == "reproduced" and c["C5"]["numbers"]["speedup"] > 1000
    slow = payload_of({"ours": {"ood": {"ms": [5e3, 5e3]}}, "baseline": {"ood": {"ms": [1e4, 1e4]}}})
    assert verdicts(slow)["C5"]["verdict"] == "not reproduced"


# ------------------------------------------------------------------ shapes, config, CLI
def test_evaluation_sets_complex_test_and_unseen_ood_and_a_separate_tuning_shape():
    sets = evaluation_sets(ReproduceConfig(n_test=3, n_ood=3))
    assert len(sets["test"]) == 3 and len(sets["ood"]) == 3
    train = load_coarse_dataset("chair", 16, "train")
    for _, v in sets["ood"]:  # never in the training set
        assert not (train == v[None]).all(axis=(1, 2, 3)).any()
    assert [lab.split("legs")[0] for lab, _ in sets["ood"]] == ["6", "8", "3"]
    _, tune = tuning_shape(ReproduceConfig())
    assert not any((tune == v).all() for s in sets.values() for _, v in s)  # tuned off the evaluation shapes


def test_config_validation():
    with pytest.raises(ValueError, match="unknown run"):
        ReproduceConfig(only=("nope",))
    with pytest.raises(ValueError, match="steps"):
        ReproduceConfig(steps=0)
    with pytest.raises(ValueError, match="seeds"):
        ReproduceConfig(seeds=(0, 0))
    with pytest.raises(ValueError, match="lambda_reg_scale"):
        ReproduceConfig(overrides={"lambda_reg_scale": -1.0})
    with pytest.raises(FileNotFoundError, match="not found"):
        ReproduceConfig(preset="no_such_preset")


@pytest.mark.parametrize("argv, needle", [
    (["--only", "nope"], "--only"),
    (["--jobs", "0"], "--jobs"),
    (["--steps", "0"], "steps"),
    (["--seeds", "a,b"], "--seeds"),
    (["--config", "{tmp}/missing.json"], "not found"),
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
