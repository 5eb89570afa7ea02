"""lab/scripts/judge_prior_samples.py: the judge tells a trained prior's samples from a random prior's."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from artdeco_lite.toy.toy_prior import DEFAULT_PRIOR_PATH, ToyMVDiffusion, load_toy_prior

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("judge_prior_samples", ROOT / "lab" / "scripts" / "judge_prior_samples.py")
jps = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(jps)


def test_random_prior_scores_at_the_floor_and_the_shipped_prior_high():
    torch.manual_seed(0)
    untrained = ToyMVDiffusion().eval()
    prompts = ("a brick building", "a striped cake")
    low = jps.judged_samples(untrained, prompts, seeds=1, steps=10)
    assert set(low) == set(prompts) and max(low.values()) <= 20
    if not DEFAULT_PRIOR_PATH.is_file():
        pytest.skip("no shipped toy prior")
    high = jps.judged_samples(load_toy_prior(), prompts, seeds=1, steps=10)
    assert min(high.values()) >= 90
