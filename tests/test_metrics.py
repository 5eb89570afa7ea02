"""Strict-IoU / Loose-IoU (supplementary "Evaluation metrics") against hand-counted cases and a torch oracle."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from artdeco_lite.metrics import (OCCUPANCY_THRESHOLD, binarize, loose_iou, strict_iou, structure_scores,
                                  voxelize_density)


def _case():
    """k = 2, K = 4 (max-pool factor 2). Coarse v = {(0,0,0), (1,0,0)}: |v| = 2."""
    v = np.zeros((2, 2, 2), bool)
    v[0, 0, 0] = v[1, 0, 0] = True
    d = np.zeros((4, 4, 4), np.float32)
    d[1, 1, 1] = 31.0  # fine (1,1,1) -> coarse (0,0,0): above 30, occupied       -> in v and v'
    d[2, 0, 0] = 30.0  # fine (2,0,0) -> coarse (1,0,0): exactly 30, NOT occupied  -> in v only
    d[3, 3, 3] = 100.0  # fine (3,3,3) -> coarse (1,1,1): occupied, outside v       -> in v' only
    return d, v


def test_threshold_is_strict_at_30():
    assert OCCUPANCY_THRESHOLD == 30.0
    b = binarize(np.array([[[29.9, 30.0], [30.0001, 1e9]]] * 2, np.float32))
    assert b[0].tolist() == [[False, False], [True, True]]


def test_hand_counted_case():
    d, v = _case()
    # v' = {(0,0,0), (1,1,1)}; v & v' = {(0,0,0)} (1), v | v' = {(0,0,0), (1,0,0), (1,1,1)} (3)
    expected = np.zeros((2, 2, 2), bool)
    expected[0, 0, 0] = expected[1, 1, 1] = True
    np.testing.assert_array_equal(voxelize_density(d, 2), expected)
    assert strict_iou(d, v) == pytest.approx(1 / 3)
    assert loose_iou(d, v) == pytest.approx(1 / 2)
    # Lowering the threshold below 30 turns the exactly-30 voxel on: v' gains (1,0,0).
    s = structure_scores(d, v, threshold=29.5)
    assert (s.strict_iou, s.loose_iou) == (pytest.approx(2 / 3), pytest.approx(1.0))


def test_max_pool_cell_boundaries():
    """Fine index i belongs to coarse cell i // f: index 1 -> cell 0, index 2 -> cell 1 (f = 2)."""
    v = np.zeros((2, 2, 2), bool)
    v[0, 0, 0] = True
    d = np.zeros((4, 4, 4), np.float32)
    d[1, 0, 1] = 50.0  # corner of cell (0,0,0) farthest from the origin still inside it
    assert strict_iou(d, v) == 1.0
    d[2, 0, 0] = 50.0  # first fine voxel of cell (1,0,0)
    assert (strict_iou(d, v), loose_iou(d, v)) == (0.5, 1.0)


def test_perfect_and_empty_outputs():
    v = np.zeros((4, 4, 4), bool)
    v[1:3, 1:3, 0:3] = True
    full = v.repeat(4, 0).repeat(4, 1).repeat(4, 2) * 100.0  # the structure itself at density 100
    assert strict_iou(full, v) == loose_iou(full, v) == 1.0
    empty = np.zeros((16, 16, 16), np.float32)
    assert strict_iou(empty, v) == loose_iou(empty, v) == 0.0
    # Filling everything keeps Loose-IoU at 1 but Strict-IoU drops to |v| / k^3.
    everything = np.full((16, 16, 16), 100.0, np.float32)
    assert loose_iou(everything, v) == 1.0
    assert strict_iou(everything, v) == pytest.approx(v.sum() / 64)


def test_matches_torch_oracle_on_random_grids():
    rng = np.random.default_rng(0)
    for _ in range(5):
        v = rng.random((8, 8, 8)) < 0.3
        d = rng.exponential(25.0, (32, 32, 32)).astype(np.float32)
        occ = F.max_pool3d(torch.from_numpy((d > 30).astype(np.float32))[None, None], 4)[0, 0].numpy() > 0.5
        inter, union = (v & occ).sum(), (v | occ).sum()
        s = structure_scores(d, v)
        assert s.strict_iou == pytest.approx(inter / union)
        assert s.loose_iou == pytest.approx(inter / v.sum())
        assert 0.0 <= s.strict_iou <= s.loose_iou <= 1.0


@pytest.mark.parametrize("density, coarse, match", [
    (np.zeros((10, 10, 10)), np.ones((4, 4, 4)), "multiple"),
    (np.full((8, 8, 8), np.nan), np.ones((2, 2, 2)), "NaN"),
    (np.zeros((8, 8, 4)), np.ones((2, 2, 2)), "cubic"),
    (np.zeros((8, 8, 8)), np.zeros((2, 2, 2)), "empty"),
    (np.zeros((8, 8, 8)), np.full((2, 2, 2), 0.5), "binary"),
])
def test_bad_input_raises_clear_error(density, coarse, match):
    with pytest.raises(ValueError, match=match):
        structure_scores(density, coarse)


def test_style_score_wrapper_delegates_to_judge():
    judge = pytest.importorskip("artdeco_lite.toy.judge")
    from artdeco_lite.toy.evaluation import render_fid, style_score

    torch.manual_seed(0)
    net = judge.JudgeNet().eval()  # random weights: the wrapper must pass everything through unchanged
    imgs, other = torch.rand(4, 3, 32, 32), torch.rand(4, 3, 32, 32)
    s = style_score(imgs, "a wooden chair", judge=net)
    assert s == judge.style_score(imgs, "a wooden chair", judge=net) and 0.0 <= s <= 100.0
    assert render_fid(imgs, other, judge=net) == judge.render_fid(imgs, other, judge=net)
    with pytest.raises(ValueError, match="unknown word"):
        style_score(imgs, "a qwzxv chair", judge=net)
