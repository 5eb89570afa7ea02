"""scripts/train_detailizers.py: the shipped set is consistent, the table reads its records, shipped files are sane."""
import importlib.util
import json
from dataclasses import asdict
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


RUN_FIELDS = {"prompt", "category", "categories", "seed", "out_dir"}  # set per detailizer by the script


@pytest.mark.parametrize("name", api.list_detailizers())
def test_shipped_checkpoints_were_trained_with_the_defaults(name):
    """Issue 11: `TrainConfig()` (+ the toy preset's pinned fields) is the recipe of every shipped detailizer."""
    from artdeco_lite.train_config import ADDED_WHEN_OFF, NOT_READ, TrainConfig, load_config

    expected = {**asdict(TrainConfig()), **{k: v for k, v in load_config("toy").items() if not k.startswith("_")}}
    got = dict(api.detailizer_info(name)["config"])
    for k, off in ADDED_WHEN_OFF.items():  # added after the run: absent = off, which must be today's default
        if k not in got and (off == NOT_READ or expected[k] == off):
            got[k] = expected[k]
    missing = object()  # a field added after the run: not trained with today's default (its recipe had no such knob)
    diff = {k: (got.get(k, "<not recorded>"), v) for k, v in expected.items()
            if k not in RUN_FIELDS and _norm(got.get(k, missing)) != _norm(v)}
    assert not diff, f"{name} was trained with non-default fields (got, default): {diff}"


def _norm(v):
    return list(v) if isinstance(v, (tuple, list)) else v
