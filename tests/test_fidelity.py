"""Fidelity figures colour noise cannot meet (issue 28): colour fidelity both ways and the geometry figure, shown to
separate the toy world's truth from flat colour, coloured noise, the uncarved coarse shape and density noise.

All on one unseen test chair (``load_coarse_dataset("chair", 16, "test")[5]``), 4 canonical views at 32 px; the truth
reference is :func:`artdeco_lite.toy.evaluation.truth_renders` (seeds 0 and 1), the "other truth" seed 2. Measured
here (precision / recall; geometry)::

    style     truth s2     flat mean    pixel noise   |  geometry: truth s2  uncarved  density noise
    wooden    1.00/1.00    1.00/0.64    0.92/1.00     |            0.92      0.75      0.35
    brick     1.00/1.00    1.00/0.21    0.43/0.94     |            0.92      0.33      0.76
    striped   1.00/1.00    1.00/0.11    0.41/1.00     |            0.88      0.47      0.60
    mossy     1.00/1.00    1.00/0.30    0.74/1.00     |            0.95      0.39      0.66
    golden    1.00/1.00    1.00/0.71    0.94/1.00     |            1.00      0.44      0.53
"""
import functools

import numpy as np
import pytest
import torch

from artdeco_lite import fidelity
from artdeco_lite.fidelity import (colour_fidelity, histogram_overlap, normal_deviation_histogram, share_within,
                                   surface_normals)
from artdeco_lite.metrics import surface_colours

SIZE = 32


# ------------------------------------------------------------------ colour fidelity: hand-counted cases
def _pixels_as_views(colours):
    """(P, 3) colours -> views (1, 3, 1, P) and an all-true mask (1, 1, 1, P)."""
    c = torch.as_tensor(colours, dtype=torch.float32).T[None, :, None, :]
    return c, torch.ones(1, 1, 1, c.shape[-1], dtype=torch.bool)


def test_colour_fidelity_hand_counted_both_ways():
    truth = _pixels_as_views([[0.6, 0.2, 0.1], [0.9, 0.8, 0.7]])  # two palette colours
    out = _pixels_as_views([[0.6, 0.2, 0.2], [0.0, 1.0, 0.0], [0.2, 0.9, 0.1], [0.6, 0.3, 0.1]])
    # output: 2 of 4 within 0.12 of the first colour (0.1 away each); the truth: 1 of 2 colours covered
    assert colour_fidelity(*out, *truth) == (0.5, 0.5)
    assert colour_fidelity(*truth, *truth) == (1.0, 1.0)
    exact = _pixels_as_views([[0.5, 0.25, 0.125], [1.0, 1.0, 1.0]])  # values exact in float32
    on_tol = _pixels_as_views([[0.5, 0.25, 0.25]])  # 0.125 from the first: the tolerance is inclusive
    assert colour_fidelity(*on_tol, *exact, tol=0.125) == (1.0, 0.5)
    assert colour_fidelity(*on_tol, *exact, tol=0.12) == (0.0, 0.0)


def test_colour_fidelity_masks_conventions_and_errors():
    truth, t_mask = _pixels_as_views([[0.6, 0.2, 0.1], [0.9, 0.8, 0.7]])
    out, o_mask = _pixels_as_views([[0.6, 0.2, 0.1], [0.0, 1.0, 0.0]])
    half = o_mask.clone()
    half[..., 1] = False  # the off-palette pixel is background
    assert colour_fidelity(out, half, truth, t_mask) == (1.0, 0.5)
    assert colour_fidelity(out.numpy(), half.float().numpy()[:, 0], truth, t_mask) == (1.0, 0.5)  # numpy, (N, H, W)
    # an empty output: no colour in the palette, none covered (a documented convention, not an error)
    assert colour_fidelity(out, torch.zeros_like(o_mask), truth, t_mask) == (0.0, 0.0)
    with pytest.raises(ValueError, match="no object pixel"):
        colour_fidelity(out, o_mask, truth, torch.zeros_like(t_mask))
    with pytest.raises(ValueError, match="mask"):
        colour_fidelity(out, o_mask[..., :1], truth, t_mask)
    with pytest.raises(ValueError, match="3 channels"):
        colour_fidelity(out[:, :2], o_mask, truth[:, :2], t_mask)


def test_share_within_blocks_give_the_unblocked_answer(monkeypatch):
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(500, 3, generator=g), torch.rand(300, 3, generator=g)
    brute = float(((a[:, None] - b[None]).norm(dim=-1).amin(1) <= 0.1).float().mean())
    assert share_within(a, b, 0.1) == brute
    monkeypatch.setattr(fidelity, "_CDIST_BLOCK", 7 * 300)  # 7 rows a block, the last one short
    assert share_within(a, b, 0.1) == brute
    assert share_within(a[:0], b, 0.1) == 0.0


# ------------------------------------------------------------------ on the toy world's truth
@functools.lru_cache(maxsize=None)
def _world(style):
    """(coarse v, truth reference renders (seeds 0, 1), uncarved render, truth at seed 2 (density, albedo))."""
    from artdeco_lite.toy import evaluation, styles
    from artdeco_lite.toy.datasets import load_coarse_dataset

    v = load_coarse_dataset("chair", 16, "test")[5].astype(bool)
    truths = [r for _, r in evaluation.truth_renders(style, v, image_size=SIZE)]
    return v, truths, evaluation.render_uncarved(v, SIZE), styles.apply_style(style, v, seed=2)


def _truth_colours(truths):
    """The truth reference's surface colours (2 * 4, 3, S, S) and mask, all seeds pooled."""
    cols = [surface_colours(r.rgb, r.opacity) for r in truths]
    return torch.cat([c for c, _ in cols]), torch.cat([m for _, m in cols])


def _other_truth_colours(style):
    """Surface colours (4, 3, S, S) and mask of the truth at seed 2 (another texture phase and colour jitter)."""
    from artdeco_lite.toy.evaluation import render_eval

    d, a = _world(style)[3]
    out = render_eval(d, a, SIZE)
    return surface_colours(out.rgb, out.opacity)


@pytest.mark.parametrize("style", ["wooden", "brick", "striped", "mossy"])
def test_colour_fidelity_separates_the_truth_from_its_flat_mean_colour(style):
    """The truth at another seed: 1.00 / 1.00. The truth's mean colour, flat, on the same surface: precision 1.00
    (the mean lies among the blends a render of the truth holds: pixels across a mortar line, a grain ring, a band
    edge), recall low: 0.64 wooden, 0.21 brick, 0.11 striped, 0.30 mossy (it covers few of the truth's colours)."""
    truth = _truth_colours(_world(style)[1])
    colours, mask = _other_truth_colours(style)
    precision, recall = colour_fidelity(colours, mask, *truth)
    assert precision >= 0.9 and recall >= 0.9, (precision, recall)
    mean = colours.permute(0, 2, 3, 1)[mask[:, 0]].mean(0).view(1, 3, 1, 1)
    flat_p, flat_r = colour_fidelity(mean.expand_as(colours), mask, *truth)
    assert flat_p >= 0.9, flat_p  # precision alone cannot see a flat mean colour: recall is the figure that does
    assert flat_r < 0.7 and flat_r < recall - 0.3, flat_r


def _pixel_noise(colours, mask, seed=0):
    """Coloured noise: each object pixel drawn from N(mean, std) per channel of the object pixels, clipped."""
    px = colours.permute(0, 2, 3, 1)[mask[:, 0]]
    g = torch.Generator().manual_seed(seed)
    noise = px.mean(0).view(1, 3, 1, 1) + px.std(0).view(1, 3, 1, 1) * torch.randn(colours.shape, generator=g)
    return noise.clamp(0, 1)


@pytest.mark.parametrize("style, at_most", [("brick", 0.5), ("striped", 0.5), ("mossy", 0.8), ("wooden", 1.0)])
def test_colour_fidelity_precision_sees_coloured_noise_with_the_truths_mean_and_std(style, at_most):
    """Per-pixel noise with the truth's mean and std per channel, on the truth's silhouette: precision 0.43 brick,
    0.41 striped (two distant palette colours: noise between them and off their line is off-palette); mossy 0.74;
    wooden 0.92 -- a palette whose std (0.03-0.06 per channel) is below the 0.12 tolerance keeps its noise within
    tolerance of the mean, which the truth holds: colour fidelity cannot see it, the speckle/texture ratios do.
    Recall stays high (0.94-1.00): noise covers the palette."""
    truth = _truth_colours(_world(style)[1])
    colours, mask = _other_truth_colours(style)
    precision, recall = colour_fidelity(_pixel_noise(colours, mask), mask, *truth)
    assert precision < at_most and recall > 0.9, (precision, recall)


# ------------------------------------------------------------------ the geometry figure
def _normals(density, albedo):
    from artdeco_lite.toy.evaluation import render_eval

    out = render_eval(density, albedo, SIZE)
    return surface_normals(out.normal, out.opacity)


def _geometry(style, density, albedo):
    """Overlap of (density, albedo)'s normal-deviation histogram with the truth reference's (mean of 2 seeds)."""
    _, truths, uncarved, _ = _world(style)
    ref = surface_normals(uncarved.normal, uncarved.opacity)
    truth_hist = torch.stack([normal_deviation_histogram(*surface_normals(r.normal, r.opacity), *ref)
                              for r in truths]).mean(0)
    return histogram_overlap(normal_deviation_histogram(*_normals(density, albedo), *ref), truth_hist)


def _uncarved_and_noise(v, albedo):
    """The uncarved coarse shape up(v) at the truth's density, and up(v) with half its voxels emptied at random."""
    from artdeco_lite.toy.styles import DENSITY
    from artdeco_lite.voxels import upsample_nearest

    up = upsample_nearest(v, 4).astype(np.float32) * np.float32(DENSITY)
    noise = up * (np.random.default_rng(0).random(up.shape) < 0.5)
    return up, noise.astype(np.float32)


@pytest.mark.parametrize("style", ["wooden", "brick", "mossy", "golden"])
def test_geometry_figure_separates_the_truth_from_the_uncarved_shape_and_density_noise(style):
    """Truth at another seed 0.92 wooden, 0.92 brick, 0.95 mossy, 1.00 golden (its rounding has no random phase);
    the uncarved coarse shape with the truth's albedo 0.75, 0.33, 0.39, 0.44 (= the truth's share of unchanged
    pixels: wood's plank joints touch few); up(v) with half its voxels emptied at random 0.35, 0.76, 0.66, 0.53
    (brick's truth already tilts 43 % of its pixels, so noise is nearest to it there).
    The albedo never enters: the truth's geometry in its flat mean colour scores exactly the truth's."""
    v, _, _, (d, a) = _world(style)
    truth = _geometry(style, d, a)
    up, noise = _uncarved_and_noise(v, a)
    uncarved, noisy = _geometry(style, up, a), _geometry(style, noise, a)
    assert truth >= 0.85, truth
    assert uncarved < truth - 0.12 and noisy < truth - 0.15, (truth, uncarved, noisy)
    flat = np.broadcast_to(a[d > 0].mean(0), a.shape).copy()
    assert _geometry(style, d, flat) == truth


@pytest.mark.parametrize("style", ["wooden", "brick"])
def test_pixelwise_normal_agreement_would_rank_the_uncarved_shape_above_the_truth(style):
    """Why the geometry figure compares distributions: grooves sit at a random phase, so the truth at another seed
    agrees with the truth (seed 0) pixel by pixel *less* than the uncarved coarse shape does (share of pixels within
    25 deg, 32 px: wooden 0.81 vs 0.89, brick 0.27 vs 0.55; striped 0.52 vs 0.68, mossy 0.44 vs 0.60)."""
    from artdeco_lite.toy.styles import apply_style

    v, _, _, (d, a) = _world(style)
    n0, m0 = _normals(*apply_style(style, v, seed=0))

    def agree(density, albedo):
        n, m = _normals(density, albedo)
        both = m & m0
        return float(((n * n0).sum(1, keepdim=True)[both] > np.cos(np.radians(25))).float().mean())

    assert agree(_uncarved_and_noise(v, a)[0], a) > agree(d, a)


def test_normal_deviation_histogram_counts_holes_and_growth():
    n = torch.zeros(1, 3, 2, 2)
    n[:, 2] = 1.0  # every normal faces the camera
    ref_mask = torch.tensor([[[[True, True], [True, False]]]])
    tilted = n.clone()
    tilted[0, :, 0, 0] = torch.tensor([0.0, 0.6, 0.8])  # 36.9 deg -> bin 3
    mask = torch.tensor([[[[True, True], [False, True]]]])  # (1, 0) a hole, (1, 1) grown
    h = normal_deviation_histogram(tilted, mask, n, ref_mask)
    assert h.shape == (20,) and float(h.sum()) == pytest.approx(1.0)
    assert h[0] == h[3] == h[18] == h[19] == 0.25  # one pixel each: unchanged, tilted, missing, grown
    assert histogram_overlap(h, normal_deviation_histogram(n, ref_mask, n, ref_mask)) == 0.25
    with pytest.raises(ValueError, match="neither"):
        normal_deviation_histogram(n, mask & False, n, ref_mask & False)


# ------------------------------------------------------------------ the evaluation table's new columns
def test_evaluate_detailizer_rows_and_summary_carry_the_fidelity_columns():
    from artdeco_lite.toy import evaluation
    from artdeco_lite.toy.styles import apply_style

    v = _world("brick")[0]

    class Truth:  # a "detailizer" that returns the toy world's truth at another phase
        def detailize(self, coarse):
            return apply_style("brick", coarse, seed=3)

    class Flat:  # the truth's geometry in its mean colour
        def detailize(self, coarse):
            d, a = apply_style("brick", coarse, seed=3)
            return d, np.broadcast_to(a[d > 0].mean(0), a.shape).copy()

    kw = dict(style=False, image_size=SIZE)
    truth = evaluation.evaluate_detailizer(Truth(), [("chair", v)], "a brick chair", **kw)[0]
    flat = evaluation.evaluate_detailizer(Flat(), [("chair", v)], "a brick chair", **kw)[0]
    assert truth["fidelity"] >= 0.9 and truth["covered"] >= 0.9 and truth["geometry"] >= 0.85, truth
    assert flat["covered"] < 0.4 and flat["geometry"] == truth["geometry"], flat
    assert flat["texture"] < 0.15  # the existing columns are computed as before
    summary = evaluation.summarize("truth", "a brick chair", [truth, flat])
    assert summary["covered"] == pytest.approx((truth["covered"] + flat["covered"]) / 2)
    table = evaluation.format_table([summary], evaluation.SUMMARY_COLUMNS)
    assert all(h in table for h in ("fidelity", "covered", "geometry", "texture", "ms/shape"))
    no_prompt = evaluation.evaluate_detailizer(Truth(), [("chair", v)], "", **kw)[0]
    assert all(np.isnan(no_prompt[k]) for k in evaluation.FIDELITY_KEYS)
