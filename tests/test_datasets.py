"""Tests of augmentation (artdeco_lite/augment.py) and the shipped coarse datasets (datasets.py)."""
import numpy as np
import pytest

from artdeco_lite.augment import AugmentConfig, augment, merge, place_on_ground, resize_voxels
from artdeco_lite.toy.datasets import (DATA_DIR, generate_split, list_categories, load_coarse_dataset,
                                   load_coarse_info, save_npz_deterministic, sha256_of,
                                   write_coarse_dataset)
from artdeco_lite.toy.shapes import CATEGORIES, make_shape, simple_shape
from artdeco_lite.voxels import downsample_max


def _check_grounded_inside(v, k):
    assert v.shape == (k, k, k) and v.dtype == bool and v.any()
    assert v[:, :, 0].any()
    idx = np.argwhere(v)
    centre = (idx[:, :2].min(0) + idx[:, :2].max(0)) / 2
    assert np.all(np.abs(centre - (k - 1) / 2) <= 1.0)           # centred in x and y


# --------------------------------------------------------------------------- augmentation
@pytest.mark.parametrize("k", [16, 32])
def test_augment_keeps_shapes_nonempty_grounded_and_inside(k):
    rng = np.random.default_rng(0)
    for i, c in enumerate(CATEGORIES * 2):
        v = make_shape(c, k, i)
        a = augment(v, rng)
        _check_grounded_inside(a, k)
        ext = np.ptp(np.argwhere(a), axis=0) + 1
        assert ext.max() <= np.ceil(0.9 * k) + 1                 # largest side clamped to <= 0.9 k
        m = augment(v, rng, merge_with=make_shape(c, k, i + 100))
        _check_grounded_inside(m, k)


def test_augment_is_deterministic_under_the_rng_seed():
    v = simple_shape("chair", 16)
    a1 = augment(v, np.random.default_rng(5), merge_with=simple_shape("table", 16))
    a2 = augment(v, np.random.default_rng(5), merge_with=simple_shape("table", 16))
    assert np.array_equal(a1, a2)
    outs = {augment(v, np.random.default_rng(s)).tobytes() for s in range(6)}
    assert len(outs) > 3


def test_scale_changes_extent_as_drawn():
    """With a fixed scale (2, 1, 1) and no rotation, a 4x4x4 cube becomes 8x4x4."""
    v = np.zeros((16, 16, 16), bool)
    v[6:10, 6:10, 0:4] = True
    cfg = AugmentConfig(scale_range=(2.0, 2.0), max_side_range=(0.9, 0.9), rotate=False)
    a = augment(v, np.random.default_rng(0), config=cfg)
    assert (np.ptp(np.argwhere(a), axis=0) + 1).tolist() == [8, 8, 8]
    cfg = AugmentConfig(scale_range=(1.0, 1.0), rotate=False)
    assert np.array_equal(augment(v, np.random.default_rng(0), config=cfg), place_on_ground(v, 16))


def test_thin_parts_survive_a_strong_shrink_with_supersampling():
    line = np.zeros((12, 12, 3), bool)
    line[:, 5, 1] = True                                          # a one-voxel bar along x
    assert resize_voxels(line, (12, 4, 1), supersample=4).any()
    assert not resize_voxels(line, (12, 4, 1), supersample=1, threshold=0.9).sum() > 12


def test_merge_puts_both_on_the_ground_and_is_wider():
    rng = np.random.default_rng(1)
    a, b = simple_shape("cake", 16), simple_shape("building", 16)
    m = merge(a, b, rng)
    _check_grounded_inside(m, 16)
    assert (np.ptp(np.argwhere(m)[:, :2], axis=0) + 1).max() > 0.6 * 16


def test_augment_bad_input():
    with pytest.raises(ValueError, match="empty"):
        augment(np.zeros((8, 8, 8), bool), np.random.default_rng(0))
    with pytest.raises(ValueError, match="same shape"):
        merge(simple_shape("chair", 16), simple_shape("chair", 32), np.random.default_rng(0))


# --------------------------------------------------------------------------- datasets
def test_shipped_datasets_load():
    assert list_categories() == list(CATEGORIES)
    for c in CATEGORIES:
        for k, split, n in ((16, "train", 200), (32, "test", 40)):
            x = load_coarse_dataset(c, k, split)
            info = load_coarse_info(c, k, split)
            assert x.shape == (n, k, k, k) and x.dtype == bool
            assert x.reshape(n, -1).any(1).all() and x[:, :, :, 0].any(axis=(1, 2)).all()
            assert set(info["tags"]) == {"simple", "complex"}
            assert set(info["kinds"]) == {"generated", "augmented", "merged"}
            assert len(info["knobs"]) == n
    sizes = sum(p.stat().st_size for p in DATA_DIR.glob("*.npz"))
    assert sizes < 5e6


def test_k16_and_k32_hold_the_same_generated_shapes():
    x16 = load_coarse_dataset("table", 16, "test")
    x32 = load_coarse_dataset("table", 32, "test")
    assert load_coarse_info("table", 16, "test")["knobs"] == load_coarse_info("table", 32, "test")["knobs"]
    for i in np.flatnonzero(load_coarse_info("table", 16, "test")["kinds"] == "generated"):
        ext16 = np.ptp(np.argwhere(x16[i]), axis=0) + 1
        ext32 = np.ptp(np.argwhere(downsample_max(x32[i], 2)), axis=0) + 1   # k = 32 seen at k = 16
        assert np.abs(ext16 - ext32).max() <= 2, (i, ext16, ext32)   # rounding of round parts


def test_dataset_file_regenerates_byte_for_byte(tmp_path):
    p = write_coarse_dataset("cake", 16, tmp_path, seed=0)
    assert sha256_of(p) == sha256_of(DATA_DIR / "cake_k16.npz")


def test_generation_is_deterministic_and_seed_dependent(tmp_path):
    a = generate_split("chair", 16, 10, seed=3)
    b = generate_split("chair", 16, 10, seed=3)
    c = generate_split("chair", 16, 10, seed=4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])
    save_npz_deterministic(tmp_path / "a.npz", {"x": a[0], "t": a[1]})
    save_npz_deterministic(tmp_path / "b.npz", {"x": a[0], "t": a[1]})
    assert sha256_of(tmp_path / "a.npz") == sha256_of(tmp_path / "b.npz")
    with np.load(tmp_path / "a.npz") as f:
        assert np.array_equal(f["x"], a[0]) and f["t"].tolist() == a[1].tolist()


def test_loader_errors():
    with pytest.raises(ValueError, match="split"):
        load_coarse_dataset("chair", 16, "val")
    with pytest.raises(ValueError, match="unknown category"):
        load_coarse_dataset("sofa")
    with pytest.raises(FileNotFoundError, match="make_coarse_dataset"):
        load_coarse_dataset("chair", 64)
