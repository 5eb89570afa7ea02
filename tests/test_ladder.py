"""scripts/make_ladder.py (issue 11's ladder, notebook 05 §10): the quick run writes every rung with its figures,
the truth rung scores ~1 against the truth, and the shipped ladder matches the rungs and the shipped detailizers."""
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from artdeco_lite.paths import data_path

REPO = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("make_ladder", REPO / "scripts" / "make_ladder.py")
ml = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ml)


def _check(result: dict, arrays) -> None:
    assert tuple(result["rungs"]) == ml.RUNGS and list(result["prompts"]) == list(ml.PROMPTS)
    for j, (prompt, info) in enumerate(result["prompts"].items()):
        assert info["detailizer"] == ml.PROMPTS[prompt]
        views = arrays[f"views_{j}"]
        assert views.shape == (len(ml.RUNGS), 4, 3, 64, 64) and views.dtype == np.uint8
        f = info["figures"]
        assert 0.5 < f["truth"]["texture"] < 2.0  # the truth at seed 0 against the truth's mean over seeds
        assert f["truth"]["strict_iou"] == 1.0 or f["truth"]["strict_iou"] > 0.5
        for rung in ml.RUNGS:
            assert math.isfinite(f[rung]["texture"]) and f[rung]["texture"] >= 0, (prompt, rung)
        for rung in ("truth", "per_shape", "detailizer"):
            assert {"speckle", "strict_iou", "loose_iou"} <= set(f[rung])
        assert views[ml.RUNGS.index("sds_2d")].std() > 0 and views[ml.RUNGS.index("ddim")].std() > 0


def test_quick_ladder_writes_every_rung(tmp_path):
    assert ml.main(["--quick", "--out-dir", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "ladder.json").read_text())
    _check(result, np.load(tmp_path / "ladder.npz"))
    assert result["steps"] == {"sds_2d": 10, "per_shape": 10}


def test_shipped_ladder_is_complete():
    path = data_path("results") / "ladder.json"
    if not path.is_file():
        pytest.skip("no shipped ladder (python scripts/make_ladder.py)")
    result = json.loads(path.read_text())
    _check(result, np.load(data_path("results") / "ladder.npz"))
    assert result["steps"] == {"sds_2d": ml.SDS_2D_STEPS, "per_shape": ml.PER_SHAPE_STEPS}
    assert result["command"] == "python scripts/make_ladder.py"
