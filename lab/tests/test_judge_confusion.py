"""lab/scripts/judge_confusion.py: the judge's class probabilities on a detailizer's renders (issue 11, style score)."""
import importlib.util
from pathlib import Path

import pytest
import torch

from artdeco_lite.networks import Detailizer
from artdeco_lite.paths import data_path
from artdeco_lite.toy import evaluation
from artdeco_lite.toy.judge import JUDGE_CLASSES

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("judge_confusion", REPO / "lab" / "scripts" / "judge_confusion.py")
jc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(jc)


def _shipped(name):
    path = data_path("checkpoints") / f"{name}.pt"
    if not path.is_file() or evaluation.judge_missing():
        pytest.skip(f"needs the shipped {name}.pt and the toy judge")
    return Detailizer.load(path).eval()


def test_confusion_agrees_with_the_style_score():
    """The prompt class's probability is the evaluation's style score (same renders), and each row sums to 1."""
    det = _shipped("cake_striped")
    labels, probs = jc.confusion(det, ["cake"], 2)
    assert len(labels) == 2 and probs.shape == (2, len(JUDGE_CLASSES))
    assert torch.allclose(probs.sum(1), torch.ones(2), atol=1e-5)
    (label, v), = evaluation.test_shapes("cake", 1)
    assert label == labels[0]
    d, a = det.detailize(v)
    score = evaluation.style_score(evaluation.render_views(d, a, 64, 96), "a striped cake")
    assert abs(100 * float(probs[0, JUDGE_CLASSES.index("striped")]) - score) < 1e-3
    lines = jc.report(labels, probs)
    assert lines[0].startswith("mean over shapes: ") and len(lines) == 3 and "striped" in lines[0]


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no detailizer file"):
        jc.main([str(tmp_path / "nope.pt")])
