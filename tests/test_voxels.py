"""Tests of the voxel convention module (artdeco_lite/voxels.py)."""
import numpy as np
import pytest
import torch

from artdeco_lite.voxels import (bounding_box, dilate, dilate_t, downsample_max, structure_mask,
                                 structure_mask_t, upsample_nearest, validate_voxels, voxel_centers)


def _one_voxel(k=8, at=(3, 4, 2)):
    v = np.zeros((k, k, k), bool)
    v[at] = True
    return v


def _random_grid(k=8, seed=0, p=0.15):
    return np.random.default_rng(seed).random((k, k, k)) < p


# --------------------------------------------------------------------------- validation errors
@pytest.mark.parametrize("bad, match", [
    (np.ones((4, 4, 5)), "cubic"),
    (np.ones((4, 4)), "3D"),
    (np.ones((2, 4, 4, 4)), "3D"),
    (np.full((4, 4, 4), 0.5), "binary"),
    (np.arange(64).reshape(4, 4, 4), "binary"),
    (np.zeros((4, 4, 4)), "empty"),
    (np.where(np.eye(4)[None].repeat(4, 0) > 0, np.nan, 1.0), "NaN"),
    (np.full((4, 4, 4), np.inf), "NaN or inf"),
    (np.zeros((0, 0, 0)), "size 0"),
    (np.full((2, 2, 2), "a"), "dtype"),
])
def test_validate_rejects_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        validate_voxels(bad)


def test_validate_error_names_the_argument_and_shape():
    with pytest.raises(ValueError, match=r"coarse must be cubic.*\(4, 4, 5\)"):
        validate_voxels(np.ones((4, 4, 5)), name="coarse")


def test_validate_accepts_bool_int_float_and_tensor():
    v = _random_grid()
    for x in (v, v.astype(np.uint8), v.astype(np.float32), torch.from_numpy(v.astype(np.float32))):
        out = validate_voxels(x)
        assert out.dtype == bool and np.array_equal(out, v)
    assert not validate_voxels(np.zeros((3, 3, 3)), allow_empty=True).any()


@pytest.mark.parametrize("fn", [structure_mask, bounding_box])
def test_public_functions_validate(fn):
    with pytest.raises(ValueError, match="empty"):
        fn(np.zeros((4, 4, 4), bool))


def test_bad_factor_and_mode():
    v = _one_voxel()
    with pytest.raises(ValueError, match="factor"):
        structure_mask(v, factor=0)
    with pytest.raises(ValueError, match="dilate must be one of"):
        structure_mask(v, dilate="both")
    with pytest.raises(ValueError, match="not divisible"):
        downsample_max(np.ones((6, 6, 6), bool), 4)
    with pytest.raises(ValueError, match="non-negative"):
        dilate(v, -1)


# --------------------------------------------------------------------------- geometry
def test_voxel_centers_convention():
    c = voxel_centers(4)
    np.testing.assert_allclose(c, [-0.75, -0.25, 0.25, 0.75])
    assert np.isclose(voxel_centers(16)[0], -1 + 1 / 16)


def test_dilation_grows_by_exactly_one_voxel():
    """One voxel dilates to its 3^3 neighbourhood: Chebyshev distance <= 1, nothing further."""
    v = _one_voxel(8, (3, 4, 2))
    d = dilate(v, 1)
    idx = np.argwhere(d)
    assert d.sum() == 27
    assert np.abs(idx - [3, 4, 2]).max() == 1
    assert dilate(v, 2).sum() == 125


def test_dilation_equals_chebyshev_distance_one_on_random_grid():
    v = _random_grid(8, seed=1, p=0.05)
    pts = np.argwhere(v)
    grid = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1)            # (8, 8, 8, 3)
    cheb = np.abs(grid[..., None, :] - pts).max(-1).min(-1)                         # distance to set
    np.testing.assert_array_equal(dilate(v, 1), cheb <= 1)
    assert np.array_equal(dilate(v, 0), v)


def test_dilation_at_the_border_stays_in_the_grid():
    d = dilate(_one_voxel(4, (0, 0, 0)))
    assert d.shape == (4, 4, 4) and d.sum() == 8


def test_upsample_then_downsample_roundtrip():
    v = _random_grid(6, seed=2)
    up = upsample_nearest(v, 3)
    assert up.shape == (18, 18, 18) and up.dtype == bool and up.sum() == 27 * v.sum()
    assert np.array_equal(downsample_max(up, 3), v)
    assert np.array_equal(up[::3, ::3, ::3], v)


def test_bounding_box():
    v = np.zeros((8, 8, 8), bool)
    v[1, 2, 3] = v[4, 6, 5] = True
    lo, hi = bounding_box(v)
    assert lo.tolist() == [1, 2, 3] and hi.tolist() == [5, 7, 6]


@pytest.mark.parametrize("mode", ["coarse", "fine", "none"])
def test_mask_contains_the_upsampled_input(mode):
    v = _random_grid(8, seed=3)
    m = structure_mask(v, factor=4, dilate=mode)
    up = upsample_nearest(v, 4)
    assert m.shape == (32, 32, 32) and m.dtype == bool
    assert np.all(m[up])


def test_mask_variants_counts_and_nesting_for_one_voxel():
    v = _one_voxel(8, (3, 4, 2))
    none, fine, coarse = (structure_mask(v, 4, m) for m in ("none", "fine", "coarse"))
    assert none.sum() == 4 ** 3                    # the voxel's 4^3 block
    assert fine.sum() == 6 ** 3                    # grown by one fine voxel
    assert coarse.sum() == 27 * 4 ** 3             # the 3^3 coarse neighbourhood, upsampled
    assert np.all(coarse[fine]) and np.all(fine[none])
    assert np.array_equal(coarse, upsample_nearest(dilate(v), 4))


def test_torch_and_numpy_masks_agree():
    v = _random_grid(8, seed=4)
    t = torch.from_numpy(np.stack([v, ~v]).astype(np.float32))[:, None]            # (2, 1, 8, 8, 8)
    for mode in ("coarse", "fine", "none"):
        mt = structure_mask_t(t, 2, mode)
        assert mt.shape == (2, 1, 16, 16, 16)
        assert np.array_equal(mt[0, 0].numpy() > 0.5, structure_mask(v, 2, mode))
    assert torch.equal(dilate_t(t, 0), t)
