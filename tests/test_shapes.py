"""Tests of the procedural coarse shapes (artdeco_lite/shapes.py)."""
import numpy as np
import pytest

from artdeco_lite.toy.shapes import CATEGORIES, knob_space, make_shape, shape_info, simple_shape
from artdeco_lite.voxels import dilate


def _components(v):
    """Number of 26-connected components (flood fill by repeated dilation)."""
    left, n = v.copy(), 0
    while left.any():
        comp = np.zeros_like(v)
        comp[tuple(np.argwhere(left)[0])] = True
        while True:
            grown = dilate(comp) & v
            if np.array_equal(grown, comp):
                break
            comp = grown
        left &= ~comp
        n += 1
    return n


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("k", [16, 32])
def test_shapes_are_grounded_centred_and_inside(category, k):
    for seed in range(4):
        v = make_shape(category, k, seed)
        assert v.shape == (k, k, k) and v.dtype == bool and v.any()
        assert v[:, :, 0].any(), "the shape must stand on z index 0"
        idx = np.argwhere(v)
        assert idx[:, 2].max() < k - 1, "the top of the grid stays free"
        centre = (idx[:, :2].min(0) + idx[:, :2].max(0)) / 2
        assert np.all(np.abs(centre - (k - 1) / 2) <= k * 0.12)


@pytest.mark.parametrize("category", CATEGORIES)
def test_deterministic_under_seed(category):
    a, b = make_shape(category, 16, 7), make_shape(category, 16, 7)
    assert np.array_equal(a, b)
    assert shape_info(category, 16, 7) == shape_info(category, 16, 7)
    others = [make_shape(category, 16, s) for s in range(8)]
    assert len({o.tobytes() for o in others}) > 4, "different seeds should give different shapes"


@pytest.mark.parametrize("category", CATEGORIES)
def test_simple_and_complex_tags(category):
    spec = knob_space(category)["structural"]
    for seed in range(6):
        s = shape_info(category, 16, seed, "simple")
        c = shape_info(category, 16, seed, "complex")
        assert s["tag"] == "simple" and c["tag"] == "complex"
        assert all(s["knobs"][n] == canon for n, (canon, _, _) in spec.items())
        assert any(c["knobs"][n] != canon for n, (canon, _, _) in spec.items())
        # Random draws never produce out-of-distribution values.
        assert all(c["knobs"][n] in (canon, *alts) for n, (canon, alts, _) in spec.items())
    tags = {shape_info(category, 16, seed)["tag"] for seed in range(20)}
    assert tags == {"simple", "complex"}


@pytest.mark.parametrize("category", CATEGORIES)
def test_simple_shape_is_canonical_and_connected(category):
    for k in (16, 32):
        v = simple_shape(category, k)
        assert np.array_equal(v, simple_shape(category, k))
        assert _components(v) == 1


@pytest.mark.parametrize("category", ["chair", "table", "animal", "building"])
def test_complex_shapes_are_connected_at_k16(category):
    for seed in range(5):
        assert _components(make_shape(category, 16, seed, "complex")) == 1, seed


def test_legs_are_one_voxel_thick_at_k16():
    """The thinnest chair legs survive at k = 16 (parts are at least one voxel thick)."""
    v = make_shape("chair", 16, 0, "simple", leg_thickness=0.01)
    feet = np.argwhere(v[:, :, 0])
    assert len(feet) == 4                     # four legs, one voxel each


def test_out_of_distribution_knobs_are_expressible():
    six = make_shape("chair", 16, 0, "simple", n_legs=6)
    assert len(np.argwhere(make_shape("chair", 32, 0, "simple", n_legs=6, leg_thickness=0.03)[:, :, 0])) == 6
    assert shape_info("chair", 16, 0, "simple", n_legs=6)["tag"] == "complex"   # the tag follows the knobs
    assert six[:, :, 0].sum() > make_shape("chair", 16, 0, "simple")[:, :, 0].sum()
    one, two = make_shape("animal", 32, 0, heads=1), make_shape("animal", 32, 0, heads=2)
    assert two.sum() > one.sum()
    assert make_shape("cake", 16, 0, tiers=5).any() and make_shape("building", 16, 0, towers=6).any()


def test_same_seed_same_knobs_at_both_resolutions():
    assert shape_info("table", 16, 3)["knobs"] == shape_info("table", 32, 3)["knobs"]


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown category"):
        make_shape("sofa")
    with pytest.raises(ValueError, match="unknown knob"):
        make_shape("chair", legs=3)
    with pytest.raises(ValueError, match="complexity"):
        make_shape("chair", complexity="medium")
    with pytest.raises(ValueError, match="k must be"):
        make_shape("chair", k=4)
