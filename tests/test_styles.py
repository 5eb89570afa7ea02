"""Tests of the toy-world styles (artdeco_lite.toy.styles): mask containment, determinism, distinctness, geometry."""
import itertools

import numpy as np
import pytest

from artdeco_lite.toy.shapes import make_shape
from artdeco_lite.toy.styles import DENSITY, GEOMETRY_STYLES, STYLES, apply_style, style_palette
from artdeco_lite.voxels import dilate, downsample_max, structure_mask, upsample_nearest


def _shapes():
    thin = np.zeros((8, 8, 8), bool)
    thin[3, 3, :] = True  # a one-voxel pole: the thinnest part a style must not cut
    thin[2:6, 2:6, 0] = True
    lone = np.zeros((8, 8, 8), bool)
    lone[4, 4, 4] = True  # an isolated single voxel
    return {"chair": make_shape("chair", 16, seed=3), "cake": make_shape("cake", 16, seed=1),
            "thin": thin, "lone": lone}


SHAPES = _shapes()
_CACHE = {}


def styled(style, name, seed=0):
    key = (style, name, seed)
    if key not in _CACHE:
        _CACHE[key] = apply_style(style, SHAPES[name], 4, seed)
    return _CACHE[key]


@pytest.mark.parametrize("style", STYLES)
@pytest.mark.parametrize("name", list(SHAPES))
def test_density_inside_every_structure_mask_and_keeps_every_coarse_voxel(style, name):
    v = SHAPES[name]
    d, a = styled(style, name)
    K = 4 * v.shape[0]
    assert d.shape == (K, K, K) and a.shape == (K, K, K, 3)
    assert d.dtype == np.float32 and a.dtype == np.float32
    assert set(np.unique(d)) <= {0.0, DENSITY}
    assert a.min() >= 0 and a.max() <= 1
    occ = d > 30  # the paper's occupancy threshold
    for mode in ("coarse", "fine", "none"):  # carving only: inside even the undilated mask
        assert not (occ & ~structure_mask(v, 4, dilate=mode)).any(), mode
    # every coarse voxel keeps material and nothing new appears: Strict-IoU = 1 at the coarse level
    np.testing.assert_array_equal(downsample_max(occ, 4), v)
    # close to the upsampled coarse shape: details are a few fine voxels deep, so every voxel of the
    # upsampled shape lies within 3 fine voxels (golden's rounded corners) of the detailed shape
    up = upsample_nearest(v, 4)
    assert not (up & ~dilate(occ, 3)).any()
    assert occ.sum() / up.sum() > 0.4


@pytest.mark.parametrize("style", STYLES)
def test_deterministic_under_seed_and_seed_varies(style):
    d0, a0 = styled(style, "chair", 0)
    d1, a1 = apply_style(style, SHAPES["chair"], 4, 0)
    np.testing.assert_array_equal(d0, d1)
    np.testing.assert_array_equal(a0, a1)
    d2, a2 = styled(style, "chair", 1)
    assert not np.array_equal(a0, a2)  # a different seed moves the texture phase / colours


def _albedo_stats(style):
    d, a = styled(style, "chair")
    surf = a[d > 0]
    return np.concatenate([surf.mean(0), surf.std(0)])


def test_every_style_differs_from_every_other_in_albedo_statistics():
    stats = {s: _albedo_stats(s) for s in STYLES}
    for s, t in itertools.combinations(STYLES, 2):
        gap = np.abs(stats[s] - stats[t]).max()
        assert gap > 0.08, f"{s} and {t} have nearly equal albedo mean/std ({gap:.3f})"


def test_at_least_half_the_styles_change_geometry_and_the_flag_is_honest():
    up = upsample_nearest(SHAPES["chair"], 4)
    changed = {s for s in STYLES if (styled(s, "chair")[0] > 0).sum() < 0.97 * up.sum()}
    assert changed == set(GEOMETRY_STYLES)
    assert 2 * len(changed) >= len(STYLES)
    for s in set(STYLES) - changed:
        np.testing.assert_array_equal(styled(s, "chair")[0] > 0, up)


def test_texture_has_fine_scale_detail():
    # every style's surface albedo varies between neighbouring 2-4 voxel blocks (a texture, not a flat colour)
    for s in STYLES:
        d, a = styled(s, "chair")
        lum = a.mean(-1)
        surf = d > 0
        frac = []
        for ax in range(3):
            a0, a1 = [np.take(x, range(4, x.shape[ax]), ax) for x in (lum, surf)]
            b0, b1 = [np.take(x, range(0, x.shape[ax] - 4), ax) for x in (lum, surf)]
            frac.append(np.mean(np.abs(a0 - b0)[a1 & b1] > 0.05))
        assert max(frac) > 0.1, (s, frac)


def test_bad_input():
    with pytest.raises(ValueError, match="unknown style"):
        apply_style("plaid", SHAPES["chair"])
    with pytest.raises(ValueError, match="empty"):
        apply_style("brick", np.zeros((8, 8, 8), bool))
    with pytest.raises(ValueError, match="factor"):
        apply_style("brick", SHAPES["chair"], factor=1)
    assert style_palette("golden").shape == (2, 3)


# ------------------------------------------------------------------ judge-only palette twins (issue 11)
def _pattern_stats(d, a):
    """Albedo std over the shape (3,) and the anisotropy of the pattern: mean |luminance step| to the next voxel
    along x, y, z, divided by the largest of the three (3,)."""
    lum, inside = a.mean(-1), d > 0
    steps = [np.abs(np.diff(lum, axis=ax))[(np.diff(inside, axis=ax) == 0) & np.delete(inside, 0, ax)].mean()
             for ax in range(3)]
    return np.concatenate([a[inside].std(0), np.array(steps) / max(steps)])


def test_distractors_share_a_palette_with_a_style_but_not_its_texture_and_stay_out_of_the_vocabulary():
    from artdeco_lite.toy.styles import ALL_STYLES, DISTRACTOR_INFO, DISTRACTOR_STYLES
    from artdeco_lite.toy.text import VOCAB, Tokenizer
    from artdeco_lite.toy.toy_prior import DEFAULT_PRIOR_PATH

    assert len(DISTRACTOR_STYLES) >= 2 and ALL_STYLES[:len(STYLES)] == STYLES
    for twin, (_, palette_of, rule_of) in DISTRACTOR_INFO.items():
        assert palette_of in STYLES and rule_of in STYLES and palette_of != rule_of
        np.testing.assert_array_equal(style_palette(twin), style_palette(palette_of))  # palette says nothing
        d, a = apply_style(twin, SHAPES["chair"], 4, seed=0)
        dp, ap = styled(palette_of, "chair")
        assert not (d > 30)[~upsample_nearest(SHAPES["chair"], 4)].any()  # carving only, like every style
        assert np.abs(_pattern_stats(d, a) - _pattern_stats(dp, ap)).max() > 0.05  # same colours, another pattern
        assert twin not in VOCAB  # judge-only: the prompt vocabulary (and so the toy prior) never sees it
        with pytest.raises(ValueError, match="unknown word"):
            Tokenizer().tokenize(f"a {twin} chair")
    if DEFAULT_PRIOR_PATH.exists():  # the shipped prior was trained with exactly today's word -> id table
        import torch

        assert torch.load(DEFAULT_PRIOR_PATH, map_location="cpu", weights_only=True)["vocab"] == Tokenizer().word_to_id
