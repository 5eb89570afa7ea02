"""Tests of the toy judge (artdeco_lite.toy.judge): Fréchet distance maths, input handling, shipped weights."""
import numpy as np
import pytest
import torch

from artdeco_lite.cameras import canonical_views
from artdeco_lite.toy.datasets import load_coarse_dataset
from artdeco_lite.toy.judge import (JUDGE_PATH, JudgeNet, classify, frechet_distance, judge_features, load_judge,
                                prepare_images, render_fid, style_score)
from artdeco_lite.toy.shapes import CATEGORIES
from artdeco_lite.toy.styles import STYLES, apply_style
from artdeco_lite.toy.text import make_prompt
from artdeco_lite.toy.toyworld import render_styled


def test_frechet_distance_analytic():
    rng = np.random.default_rng(0)
    fa = rng.normal(size=(500, 6)) @ rng.normal(size=(6, 6))
    assert frechet_distance(fa, fa) == pytest.approx(0.0, abs=1e-6)
    shift = rng.normal(size=6)
    assert frechet_distance(fa, fa + shift) == pytest.approx(float((shift**2).sum()), rel=1e-6)
    # b = 2 a + 1: S_b = 4 S_a, so FD = |mu_a - mu_b|^2 + tr(S_a + 4 S_a - 2 * 2 S_a) = |mu_a + 1|^2 + tr(S_a)
    expected = float(((fa.mean(0) + 1) ** 2).sum() + np.trace(np.cov(fa, rowvar=False)))
    assert frechet_distance(fa, 2 * fa + 1) == pytest.approx(expected, rel=1e-6)
    assert frechet_distance(fa, 2 * fa + 1) == pytest.approx(frechet_distance(2 * fa + 1, fa), rel=1e-6)


def test_frechet_distance_bad_input():
    with pytest.raises(ValueError, match="same D"):
        frechet_distance(np.zeros((5, 3)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="N >= 2"):
        frechet_distance(np.zeros((1, 3)), np.zeros((5, 3)))


def test_prepare_images_layouts_and_errors():
    x = torch.rand(2, 3, 64, 64)
    y = prepare_images(x)
    assert y.shape == (2, 3, 32, 32)
    assert torch.allclose(y[0, :, 0, 0], x[0, :, :2, :2].mean((1, 2)), atol=1e-6)  # area resize
    u8 = (np.random.default_rng(0).random((3, 32, 32, 3)) * 255).astype(np.uint8)
    assert torch.allclose(prepare_images(u8), torch.from_numpy(u8).permute(0, 3, 1, 2).float() / 255)
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        prepare_images(torch.rand(3, 32, 32))


def test_untrained_net_shapes():
    net = JudgeNet().eval()
    f, ls, lc = net(torch.rand(5, 3, 32, 32))
    assert f.shape == (5, net.cfg.feature_dim) and ls.shape == (5, len(STYLES)) and lc.shape == (5, len(CATEGORIES))
    p = classify(torch.rand(5, 3, 40, 40), judge=net)
    assert torch.allclose(p["style"].sum(-1), torch.ones(5), atol=1e-5)
    assert judge_features(torch.rand(4, 3, 32, 32), judge=net).shape == (4, net.cfg.feature_dim)


N_SHAPES = 4  # held-out shapes per style: two per half of the Render-FID comparison
needs_judge = pytest.mark.skipif(not JUDGE_PATH.exists(),
                                 reason=f"shipped judge weights {JUDGE_PATH} absent (run scripts/train_judge.py)")


@pytest.fixture(scope="module")
def fresh_heldout():
    """Each style on four *test-split* coarse shapes (never seen in training; categories vary), new style
    seeds, the 4 canonical eval views (distance 3, elevation 15) at 64x64 on white: how the detailizer is
    evaluated. ``{style: (16, 3, 64, 64)}``, shape-major (views 4j..4j+3 are shape j)."""
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(123)
    cams = canonical_views()
    out = {}
    for i, style in enumerate(STYLES):
        views = []
        for j in range(N_SHAPES):
            cat = CATEGORIES[(i + 2 * j) % len(CATEGORIES)]
            v = load_coarse_dataset(cat, 16, "test")[(3 * i + j) % 40]
            d, a = apply_style(style, v, 4, seed=1000 + 10 * i + j)
            views.append(render_styled(d, a, cams, gen, size=64, render_res=64, n_samples=64, background=None)[0])
        out[style] = torch.cat(views)  # (4 * N_SHAPES, 3, 64, 64)
    return out


@needs_judge
def test_shipped_judge_recognises_every_style_on_fresh_heldout_shapes(fresh_heldout):
    judge = load_judge()
    for style, views in fresh_heldout.items():
        pred = classify(views, judge)["style"].argmax(-1)
        acc = float((pred == STYLES.index(style)).float().mean())
        score = style_score(views, make_prompt(style, "chair"), judge)  # only the style is read
        assert acc >= 0.5, f"{style}: accuracy {acc:.2f} (chance {1 / len(STYLES):.2f})"
        assert score > 40.0, f"{style}: style score {score:.1f} (chance {100 / len(STYLES):.1f})"


@needs_judge
def test_shipped_judge_style_score_prefers_the_right_prompt_and_fid_orders_sets(fresh_heldout):
    judge = load_judge()
    right = [style_score(v, f"a {s} table", judge) for s, v in fresh_heldout.items()]
    wrong = [style_score(v, f"a {STYLES[(i + 1) % len(STYLES)]} table", judge)
             for i, v in enumerate(fresh_heldout.values())]
    assert np.mean(right) > 4 * np.mean(wrong)
    # Render-FID: every style's set A (shapes 0-1, 8 views) is closer to the same style's set B (shapes 2-3,
    # other shapes and categories) than to any other style's set B. Each half spans >= 2 shapes: with one
    # shape per set (4 views) the shape, not the style, dominates the judge features, and FID over 4 samples
    # in D = 128 is mostly noise (brick vs brick came out above brick vs wooden).
    half = 2 * 4
    fid = np.array([[render_fid(a[:half], b[half:], judge) for b in fresh_heldout.values()]
                    for a in fresh_heldout.values()])  # (styles of A, styles of B)
    same = np.diag(fid)
    other = np.where(np.eye(len(STYLES), dtype=bool), np.inf, fid).min(1)
    worst = int(np.argmin(other / same))
    assert (same < other).all(), (f"{STYLES[worst]}: same-style FID {same[worst]:.1f} >= nearest other style "
                                  f"{other[worst]:.1f}")
    assert np.median(other / same) > 2.0, f"same/other FID ratios {np.round(other / same, 2)}"
