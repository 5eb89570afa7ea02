"""scripts/train_detailizers.py: the shipped set is consistent, the table reads its records, shipped files are sane."""
import importlib.util
import json
from pathlib import Path

import pytest

from artdeco_lite import api
from artdeco_lite.apps import cli
from artdeco_lite.apps.args import config_overrides
from artdeco_lite.toy.text import parse_prompt, prompt_categories

REPO = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("train_detailizers", REPO / "scripts" / "train_detailizers.py")
td = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(td)


def test_shipped_names_match_their_prompts():
    for name, prompt in td.ALL.items():
        style, _ = parse_prompt(prompt)
        group = "furniture" if len(prompt_categories(prompt)) > 1 else prompt_categories(prompt)[0]
        assert name == f"{group}_{style}"
    assert prompt_categories(td.SHIPPED["furniture_wooden"]) == ("chair", "table")  # the cross-category one
    assert len({prompt_categories(p) for p in td.SHIPPED.values()}) >= 4  # different categories


def test_summary_table_reads_the_json_records(tmp_path):
    rec = {"prompt": "a wooden chair", "categories": ["chair"], "k": 16, "steps": 400, "seed": 0,
           "wall_time_s": 301.2, "bytes": 2_358_259,
           "eval": {"strict_iou": 0.61234, "loose_iou": 0.9, "style": 55.55, "ms": 80.4}}
    (tmp_path / "chair_wooden.json").write_text(json.dumps(rec))
    table = td.summary_table(tmp_path, ["chair_wooden", "missing_one"])
    lines = table.splitlines()
    assert len(lines) == 3  # header, rule, one row (missing records are skipped)
    assert lines[2] == ("| chair_wooden | a wooden chair | chair (k=16) | 400 | 301 | 0.612 | 0.900 | 55.5 | n/a | n/a "
                        "| n/a | n/a | n/a | nan / nan | 80 | 2358 kB |")  # records without detail figures: n/a


def test_cli_train_with_a_missing_prior_fails_cleanly(tmp_path, capsys):
    out = tmp_path / "x.pt"
    rc = cli.main(["train", "--prompt", "a wooden chair", "--steps", "2", "--out", str(out),
                   "--prior", str(tmp_path / "nope.pt")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: no toy prior at") and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("name", api.list_detailizers())
def test_shipped_checkpoints_record_their_run(name):
    path = api.CHECKPOINT_DIR / f"{name}.pt"
    assert path.stat().st_size < 10_000_000
    info = api.detailizer_info(name)
    for key in ("prompt", "categories", "k", "steps", "seed", "wall_time_s", "config", "eval", "command"):
        assert key in info, key
    assert info["config"]["prompt"] == info["prompt"] and info["config"]["seed"] == info["seed"]
    rec = json.loads((api.CHECKPOINT_DIR / f"{name}.json").read_text())
    assert rec["eval"]["strict_iou"] == info["eval"]["strict_iou"] and rec["steps"] == info["steps"]
    assert 0 <= rec["eval"]["strict_iou"] <= rec["eval"]["loose_iou"] <= 1


def test_cli_train_set_overrides_are_parsed_and_checked(tmp_path, capsys):
    from artdeco_lite.train import TrainConfig

    got = config_overrides(["guidance_scale=7.5", "mask_dilate=fine", "one_stage=true", "steps=3"], TrainConfig)
    assert got == {"guidance_scale": 7.5, "mask_dilate": "fine", "one_stage": True, "steps": 3}
    out = tmp_path / "x.pt"
    for bad in ("nope=1", "guidance_scale"):
        rc = cli.main(["train", "--prompt", "a wooden chair", "--out", str(out), "--set", bad])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error: --set wants FIELD=VALUE") and not out.exists()
    assert td.set_args(type("A", (), {"set": ["lr=0.002"]})())[-2:] == ["--set", "lr=0.002"]


@pytest.mark.parametrize("name", api.list_detailizers())
def test_shipped_checkpoints_were_trained_with_the_toy_preset(name):
    """Every shipped detailizer's recorded config (the older flat form), read through the key map, is the `toy`
    preset with the run's own prompt, categories and seed; its network is the preset's detailizer section."""
    import torch

    from artdeco_lite.networks import DetailizerConfig
    from artdeco_lite.train_config import TrainConfig

    got = dict(api.detailizer_info(name)["config"])
    run = {k: got[k] for k in ("prompt", "category", "categories", "seed", "out_dir")}
    toy = TrainConfig.preset("toy", **run)
    assert TrainConfig.from_dict(got) == toy, name
    saved = torch.load(api.CHECKPOINT_DIR / f"{name}.pt", weights_only=True)["config"]
    assert DetailizerConfig.from_dict(saved) == toy.detailizer
