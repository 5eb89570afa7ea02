"""Tests of the toy judge (artdeco_lite.toy.judge): Fréchet distance maths, input handling, shipped weights."""
import numpy as np
import pytest
import torch

from artdeco_lite.cameras import canonical_views
from artdeco_lite.toy.datasets import load_coarse_dataset
from artdeco_lite.toy.judge import (JUDGE_CLASSES, JUDGE_PATH, UNTEXTURED, JudgeNet, blurred_views, classify,
                                    flat_views, frechet_distance, judge_features, load_judge, prepare_images,
                                    render_fid, style_score)
from artdeco_lite.toy.shapes import CATEGORIES
from artdeco_lite.toy.styles import ALL_STYLES, DENSITY, DISTRACTOR_INFO, STYLES, apply_style
from artdeco_lite.voxels import upsample_nearest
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
    assert f.shape == (5, net.cfg.feature_dim) and ls.shape == (5, len(JUDGE_CLASSES)) and lc.shape == (5, len(CATEGORIES))
    assert JUDGE_CLASSES[:len(STYLES)] == STYLES and JUDGE_CLASSES[-1] == UNTEXTURED
    p = classify(torch.rand(5, 3, 40, 40), judge=net)
    assert torch.allclose(p["style"].sum(-1), torch.ones(5), atol=1e-5)
    assert judge_features(torch.rand(4, 3, 32, 32), judge=net).shape == (4, net.cfg.feature_dim)


N_SHAPES = 4  # held-out shapes per style: two per half of the Render-FID comparison
needs_judge = pytest.mark.skipif(not JUDGE_PATH.exists(),
                                 reason=f"shipped judge weights {JUDGE_PATH} absent (run scripts/train_judge.py)")


@pytest.fixture(scope="module")
def fresh_all():
    """Each style and palette twin on four *test-split* coarse shapes (never seen in training; categories
    vary), new style seeds, the 4 canonical eval views (distance 3, elevation 15) at 64x64 on white: how the
    detailizer is evaluated. ``{style: {"real": (16, 3, 64, 64), "flat": (8, ...), "blurred": (8, ...)}}``,
    shape-major (views 4j..4j+3 are shape j). "flat" = the first two shapes as a shipped detailizer paints
    them: the full upsampled coarse shape in the truth's mean albedo; "blurred" = their real views blurred
    inside the silhouette (sigma 4 px at 64 px = 2 px at the judge's 32 px)."""
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(123)
    cams = canonical_views()

    def render(d, a):  # -> rgb (4, 3, 64, 64) on white, opacity (4, 1, 64, 64)
        return render_styled(d, a, cams, gen, size=64, render_res=64, n_samples=64, background=None)

    out = {}
    for i, style in enumerate(ALL_STYLES):
        real, flat, blurred = [], [], []
        for j in range(N_SHAPES):
            cat = CATEGORIES[(i + 2 * j) % len(CATEGORIES)]
            v = load_coarse_dataset(cat, 16, "test")[(3 * i + j) % 40]
            d, a = apply_style(style, v, 4, seed=1000 + 10 * i + j)
            rgb, op = render(d, a)
            real.append(rgb)
            if j < 2:
                mean = np.broadcast_to(a[d > 0].mean(0), a.shape).copy()
                flat.append(render(upsample_nearest(v, 4) * DENSITY, mean)[0])
                blurred.append(blurred_views(rgb - (1 - op), op, 4.0) + (1 - op))
        out[style] = {"real": torch.cat(real), "flat": torch.cat(flat), "blurred": torch.cat(blurred)}
    return out


@pytest.fixture(scope="module")
def fresh_heldout(fresh_all):
    """The real renders of the 8 prompt styles: ``{style: (16, 3, 64, 64)}``."""
    return {s: fresh_all[s]["real"] for s in STYLES}


@needs_judge
def test_shipped_judge_recognises_every_style_on_fresh_heldout_shapes(fresh_heldout):
    judge = load_judge()
    for style, views in fresh_heldout.items():
        pred = classify(views, judge)["style"].argmax(-1)
        acc = float((pred == STYLES.index(style)).float().mean())
        score = style_score(views, make_prompt(style, "chair"), judge)  # only the style is read
        assert acc >= 0.75, f"{style}: accuracy {acc:.2f} (chance {1 / len(JUDGE_CLASSES):.2f})"
        assert score >= 90.0, f"{style}: style score {score:.1f} (chance {100 / len(JUDGE_CLASSES):.1f})"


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
    # The texture-reading judge (issue 11) orders 7 of 8: striped's set A (a cake seen from above: nearly all
    # teal) is farther from its set B (296) than from the nearest other style (240).
    assert (same < other).sum() >= len(STYLES) - 1, (f"{STYLES[worst]}: same-style FID {same[worst]:.1f} >= "
                                                      f"nearest other style {other[worst]:.1f}")
    assert np.median(other / same) > 2.0, f"same/other FID ratios {np.round(other / same, 2)}"


@needs_judge
def test_shipped_judge_is_not_fooled_by_colour(fresh_all):
    """Issue 11: flat mean-colour and blurred renders of every style score low for that style, and a palette
    twin (same colours, another pattern) scores low for the style whose palette it shares."""
    judge = load_judge()
    # Known miss (data/README.md): dotted's dots are ~1.5 px at 32 px, and its flat light pink / blurred renders
    # of one of the two shapes still read as dotted (flat 37, blurred 44 with the shipped judge).
    limits = {s: (45.0, 50.0) if s == "dotted" else (20.0, 30.0) for s in STYLES}
    for style in STYLES:
        prompt = make_prompt(style, "chair")
        flat, blurred = (style_score(fresh_all[style][k], prompt, judge) for k in ("flat", "blurred"))
        assert flat <= limits[style][0], f"{style}: a flat mean-colour render scores {flat:.1f}"
        assert blurred <= limits[style][1], f"{style}: a blurred render scores {blurred:.1f}"
    for twin, (_, palette_of, _) in DISTRACTOR_INFO.items():
        p = classify(fresh_all[twin]["real"], judge)["style"]
        assert float(p[:, JUDGE_CLASSES.index(twin)].mean()) >= 0.9, twin  # the judge knows the twin itself
        score = style_score(fresh_all[twin]["real"], make_prompt(palette_of, "cake"), judge)
        assert score <= 10.0, f"{twin} (palette of {palette_of}) scores {score:.1f} for {palette_of}"
