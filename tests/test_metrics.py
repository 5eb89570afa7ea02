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


def test_style_score_has_one_home_in_the_judge():
    judge = pytest.importorskip("artdeco_lite.toy.judge")
    from artdeco_lite.toy import evaluation

    assert evaluation.style_score is judge.style_score and not hasattr(evaluation, "render_fid")  # no wrappers
    torch.manual_seed(0)
    net = judge.JudgeNet().eval()  # random weights
    imgs = torch.rand(4, 3, 32, 32)
    assert 0.0 <= judge.style_score(imgs, "a wooden chair", judge=net) <= 100.0
    with pytest.raises(ValueError, match="unknown word"):
        judge.style_score(imgs, "a qwzxv chair", judge=net)


# ------------------------------------------------------------------ detail figures (issue 11): synthetic cases
from artdeco_lite.metrics import (band_energies, band_periods, carved_fraction, grown_fraction, surface_detail,  # noqa: E402
                                  texture_energy, texture_period)


def _square_views(pattern=None, size=32, n=2):
    """n views of a 20x20 px square on white; inside: grey 0.5, or 0.5 + 0.3 * pattern (H, W)."""
    op = torch.zeros(n, 1, size, size)
    op[..., 6:26, 6:26] = 1.0
    lum = torch.full((size, size), 0.5) if pattern is None else 0.5 + 0.3 * pattern
    img = (op * lum + (1 - op)).repeat(1, 3, 1, 1)
    return img, op


def _stripes(period, size=32):
    y = torch.arange(size, dtype=torch.float32)[:, None].expand(size, size)
    return torch.sin(2 * np.pi * y / period)


def test_texture_energy_zero_for_flat_colour_high_for_stripes_and_ignores_the_silhouette_edge():
    flat = texture_energy(*_square_views())
    assert flat == pytest.approx(0.0, abs=1e-10)  # the square's edge on white is not texture (eroded, normalised blur)
    fine = texture_energy(*_square_views(_stripes(4)))
    assert fine == pytest.approx(0.09 * 0.5, rel=0.1)  # 0.3^2 / 2: a 4 px sine passes the sigma-2 high-pass ~fully
    assert texture_energy(*_square_views(_stripes(16))) < 0.4 * fine  # broad bands are mostly below the band
    img, op = _square_views(_stripes(4))
    big = torch.nn.functional.interpolate(img, scale_factor=2, mode="nearest")  # 64 px views are area-resized
    assert texture_energy(big, torch.nn.functional.interpolate(op, scale_factor=2)) == pytest.approx(fine, rel=1e-5)


def test_texture_period_tells_thin_stripes_from_broad_bands():
    assert band_periods((1.0, 2.0)) == pytest.approx([6.5], abs=0.05)  # DoG peak, 6.5 sigma for a ratio of 2
    thin, broad = texture_period(*_square_views(_stripes(4))), texture_period(*_square_views(_stripes(14)))
    assert 3.0 < thin < 6.0 and broad > 2.0 * thin, (thin, broad)
    e = band_energies(*_square_views(_stripes(4)))
    assert e.shape == (4,) and e.argmax() == 0
    assert np.isnan(texture_period(*_square_views()))  # flat colour: no scale to read


def test_texture_figures_empty_silhouette_and_bad_input():
    img, op = _square_views(_stripes(4))
    assert texture_energy(img, 0 * op) == 0.0 and np.isnan(texture_period(img, 0 * op))
    assert texture_energy(img.numpy(), op[:, 0].numpy()) == texture_energy(img, op)  # numpy, (N, H, W) opacity
    with pytest.raises(ValueError, match="opacity"):
        texture_energy(img, op[:1])
    with pytest.raises(ValueError, match="NaN"):
        texture_energy(img * np.nan, op)


def test_carved_fraction_and_surface_detail_hand_counted():
    v = np.zeros((4, 4, 4), bool)
    v[1:3, 1:3, 1:3] = True  # a 2^3 block -> 8^3 fine voxels at factor 4
    full = v.repeat(4, 0).repeat(4, 1).repeat(4, 2) * 50.0
    assert carved_fraction(full, v) == 0.0 and surface_detail(full, v) == 0.0
    grooved = full.copy()
    grooved[:, :, 8] = 0.0  # a 1-voxel cut through the block (fine z 4..11): 64 of 512 voxels
    assert carved_fraction(grooved, v) == pytest.approx(64 / 512)
    # block 8^3: 384 faces / 512 voxels; cut into slabs 8x8x4 (2*64 + 4*32 = 256 faces) and 8x8x3 (128 + 96 = 224)
    assert surface_detail(grooved, v) == pytest.approx(((256 + 224) / 448) / (384 / 512) - 1)
    outside = full.copy()
    outside[0, 0, 0] = 50.0  # material outside up(v) is not carving
    assert carved_fraction(outside, v) == 0.0
    empty = np.zeros_like(full)
    assert carved_fraction(empty, v) == 1.0 and np.isnan(surface_detail(empty, v))
    with pytest.raises(ValueError, match="empty"):
        carved_fraction(full, np.zeros_like(v))
    with pytest.raises(ValueError, match="multiple"):
        surface_detail(np.zeros((10, 10, 10)), v)



def test_grown_fraction_counts_only_material_outside_up_v():
    v = np.zeros((4, 4, 4), bool)
    v[1:3, 1:3, 1:3] = True  # 8^3 = 512 fine voxels
    full = v.repeat(4, 0).repeat(4, 1).repeat(4, 2) * 50.0
    assert grown_fraction(full, v) == 0.0
    grown = full.copy()
    grown[3, 4:12, 4:12] = 50.0  # one fine-voxel layer on one face, outside up(v): 64 voxels
    grown[4, 4, 4] = 0.0  # carving inside is not growth
    assert grown_fraction(grown, v) == pytest.approx(64 / 512)
    with pytest.raises(ValueError, match="empty"):
        grown_fraction(full, np.zeros_like(v))

# ------------------------------------------------------------------ detail relative to the toy world's truth
def _toy():
    from artdeco_lite.toy import evaluation, styles
    from artdeco_lite.toy.datasets import load_coarse_dataset

    return evaluation, styles, load_coarse_dataset("chair", 16, "test")[5]


def _relative(evaluation, density, albedo, v, truth):
    views, op = evaluation.render_views(density, albedo, with_opacity=True)
    return evaluation.relative_detail(evaluation.detail_figures(density, v, views, op), truth)


@pytest.mark.parametrize("style", ["brick", "striped", "wooden", "checkered"])
def test_detail_figures_separate_truth_from_flat_blurred_and_coarse(style, blur_albedo):
    evaluation, styles, v = _toy()
    truth = evaluation.truth_figures(style, v)  # seeds 0 and 1
    other = _relative(evaluation, *styles.apply_style(style, v, seed=2), v, truth)  # truth at another phase
    # the phase moves one shape's figures (wooden grain: up to ~2x); the reference is the mean of two phases
    assert 0.6 < other["texture"] < 2.5 and 0.6 < other["scale"] < 1.5, other
    d, a = styles.apply_style(style, v, seed=0)
    up = np.repeat(np.repeat(np.repeat(v, 4, 0), 4, 1), 4, 2) * styles.DENSITY
    flat = _relative(evaluation, up, np.broadcast_to(a[d > 0].mean(0), a.shape).copy(), v, truth)  # mean colour
    assert flat["texture"] < 0.15, flat
    blurred = _relative(evaluation, d, blur_albedo(a), v, truth)
    assert blurred["texture"] < 0.25, blurred
    if style in styles.GEOMETRY_STYLES:
        assert 0.5 < other["carved"] < 2.0 and 0.5 < other["detail"] < 2.0, other  # phase vs thin parts
        assert flat["carved"] == 0.0 and flat["detail"] == 0.0  # the full upsampled coarse shape: no carving
    else:
        assert np.isnan(other["carved"]) and np.isnan(flat["detail"])  # truth has no geometry to compare with


def test_detail_figures_of_an_empty_output_and_evaluate_detailizer_columns():
    evaluation, styles, v = _toy()
    truth = evaluation.truth_figures("brick", v)
    empty = _relative(evaluation, np.zeros((64, 64, 64), np.float32), np.zeros((64, 64, 64, 3), np.float32), v, truth)
    assert empty["texture"] == 0.0 and empty["carved"] == pytest.approx(1 / truth["carved_fraction"])
    assert np.isnan(empty["scale"]) and np.isnan(empty["detail"])

    class Truth:  # a "detailizer" that returns the toy world's truth at another phase
        def detailize(self, coarse):
            return styles.apply_style("brick", coarse, seed=3)

    rows = evaluation.evaluate_detailizer(Truth(), [("chair", v)], "a brick chair", style=False)
    assert 0.6 < rows[0]["texture"] < 2.5 and 0.6 < rows[0]["carved"] < 1.6
    summary = evaluation.summarize("truth", "a brick chair", rows)
    assert set(evaluation.DETAIL_KEYS) <= set(summary) and summary["texture"] == rows[0]["texture"]
    assert "texture" in evaluation.format_table([summary], evaluation.SUMMARY_COLUMNS)


def test_view_consistency_zero_for_identical_views_and_high_for_one_textured_view():
    from artdeco_lite.metrics import view_consistency

    rng = np.random.default_rng(0)
    op = torch.zeros(4, 1, 32, 32)
    op[:, :, 4:28, 4:28] = 1.0
    tex = torch.from_numpy(rng.uniform(0.2, 0.8, (1, 3, 32, 32)).astype(np.float32))
    same = tex.expand(4, 3, 32, 32) * op + (1 - op)
    c = view_consistency(same, op)
    assert c["texture_view_cv"] == pytest.approx(0.0, abs=1e-6) and c["lum_view_std"] == pytest.approx(0.0, abs=1e-6)
    janus = torch.cat([same[:1], torch.full((3, 3, 32, 32), 0.5) * op[1:] + (1 - op[1:])])  # one textured view
    assert view_consistency(janus, op)["texture_view_cv"] > 1.5
    assert np.isnan(view_consistency(torch.ones(4, 3, 32, 32), torch.zeros(4, 1, 32, 32))["texture_view_cv"])


@pytest.mark.parametrize("style", ["golden", "wooden"])
def test_speckle_separates_per_voxel_noise_from_the_truth_and_flat_colour(style):
    """The texture figure at 32 px cannot see per-voxel noise (the prior cannot either); speckle, in the 1-2 px
    band of the 64 px views, can: the truth at another phase ~1, flat colour ~0, truth + per-voxel noise >> 1."""
    evaluation, styles, v = _toy()
    truth = evaluation.truth_figures(style, v)
    d, a = styles.apply_style(style, v, seed=2)
    other = _relative(evaluation, d, a, v, truth)
    assert 0.6 < other["speckle"] < 1.6, other
    flat = _relative(evaluation, d, np.broadcast_to(a[d > 0].mean(0), a.shape).copy(), v, truth)
    assert flat["speckle"] < 0.1, flat
    rng = np.random.default_rng(0)
    noisy = np.clip(a + rng.normal(0, 0.15, a.shape[:3] + (1,)), 0, 1).astype(np.float32)  # per-voxel brightness
    assert _relative(evaluation, d, noisy, v, truth)["speckle"] > 2.5


def test_carving_visibility_wood_grooves_hide_in_albedo_only_renders_brick_and_golden_show():
    """The renderer has no lighting: a carved groove shows only by parallax or at the silhouette. Wooden's 1-voxel
    plank joints change almost no pixel, so SDS has nothing to carve them by; golden's rounded edges change many."""
    evaluation, styles, v = _toy()
    wood = evaluation.carving_visibility("wooden", v)
    gold = evaluation.carving_visibility("golden", v)
    brick = evaluation.carving_visibility("brick", v)
    assert wood["carving"] < 0.03, wood
    assert gold["carving"] > 0.15 and gold["silhouette"] > 0.05, gold
    assert brick["carving"] > 5 * wood["carving"], (brick, wood)
    for r in (wood, gold, brick):
        assert 0.0 <= r["carving"] <= 1.0 and r["flat"] >= r["carving"] - 0.05, r  # colour shows more than carving
    with pytest.raises(ValueError):
        evaluation.carving_visibility("no-such-style", v)


def test_albedo_saturation_separates_the_truth_from_a_saturated_albedo():
    """The truth's palettes do not saturate (0 for every style but dotted's pure white dots); the same shape with
    each channel pushed to 0 or 1
    (what a sigmoid albedo driven past the palette becomes) scores 1; a half-saturated mix scores about 0.5."""
    from artdeco_lite.metrics import albedo_saturation

    _, styles, v = _toy()
    for style in styles.STYLES:
        d, a = styles.apply_style(style, v, seed=1)
        assert albedo_saturation(d, a) == 0.0 if style != "dotted" else 0.0 < albedo_saturation(d, a) < 0.2, style
    d, a = styles.apply_style("brick", v, seed=1)
    binary = (a > 0.5).astype(np.float32)  # every channel at 0 or 1
    assert albedo_saturation(d, binary) == 1.0
    half = a.copy()
    half[::2] = binary[::2]
    assert 0.4 < albedo_saturation(d, half) < 0.6
    assert np.isnan(albedo_saturation(np.zeros_like(d), a))  # nothing occupied
    with pytest.raises(ValueError, match="albedo"):
        albedo_saturation(d, a[..., :2])
