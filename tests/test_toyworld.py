"""Tests of the toy-world dataset builder (artdeco_lite.toy.toyworld): augmentation, rendering, relabelling, I/O."""
import numpy as np
import pytest
import torch

from artdeco_lite.toy.shapes import make_shape
from artdeco_lite.toy.toyworld import (ToyWorldConfig, augment_coarse, load_toy_world, make_toy_world, render_styled,
                                   save_toy_world, style_swatches)
from artdeco_lite.cameras import sample_camera_group
from artdeco_lite.toy.styles import STYLES, apply_style


def test_augment_keeps_voxels_and_ground():
    v = make_shape("chair", 16, seed=2)
    rng = np.random.default_rng(0)
    for _ in range(8):
        a = augment_coarse(v, rng)
        assert a.shape == v.shape and a.sum() == v.sum()
        assert a[:, :, 0].sum() == v[:, :, 0].sum()  # rotations about z keep the shape standing on z = 0


def test_render_styled_shapes_and_background():
    d, a = apply_style("striped", make_shape("table", 16, seed=0), 4, 0)
    cams = sample_camera_group(torch.Generator().manual_seed(0))
    rgb, op = render_styled(d, a, cams, torch.Generator().manual_seed(1), size=16, render_res=32,
                            background=torch.tensor([0.0, 1.0, 0.0]))
    assert rgb.shape == (4, 3, 16, 16) and op.shape == (4, 1, 16, 16)
    assert 0 <= rgb.min() and rgb.max() <= 1
    corner_empty = op[:, 0, 0, 0] < 0.01
    assert torch.allclose(rgb[corner_empty, :, 0, 0], torch.tensor([0.0, 1.0, 0.0]), atol=1e-3)
    assert (op > 0.99).any()  # the shape is opaque somewhere


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    cfg = ToyWorldConfig(groups_per_prompt=2, size=16, render_res=16, n_samples=32, styles=("brick",),
                         categories=("chair", "table"), seed=3)
    world = make_toy_world(cfg)
    path = save_toy_world(world, tmp_path_factory.mktemp("tw") / "train.npz")
    return cfg, world, path


def test_tiny_world_contents_and_furniture_relabel(tiny_world):
    cfg, w, _ = tiny_world
    assert len(w) == 6  # 2 chair + 2 table groups, + 2 relabelled "piece of furniture" groups
    assert w.images.shape == (6, 4, 16, 16, 3) and w.images.dtype == np.uint8
    assert w.opacity.shape == (6, 4, 16, 16) and w.c2w.shape == (6, 4, 4, 4) and w.fovy.shape == (6, 4)
    assert w.coarse.shape == (6, 16, 16, 16) and w.coarse.dtype == bool
    assert list(w.prompts[:4]) == ["a brick chair"] * 2 + ["a brick table"] * 2
    assert list(w.prompts[4:]) == ["a brick piece of furniture"] * 2
    assert sorted(w.categories[4:]) == ["chair", "table"]  # one of each, real categories kept
    assert set(w.styles) == {"brick"}
    assert w.images_float().shape == (6, 4, 3, 16, 16)


def test_save_load_roundtrip_and_determinism(tiny_world):
    cfg, w, path = tiny_world
    w2 = load_toy_world(path)
    for name in ("images", "opacity", "c2w", "fovy", "prompts", "styles", "categories", "coarse"):
        np.testing.assert_array_equal(getattr(w2, name), getattr(w, name))
    assert load_toy_world(path.parent, "train").meta["groups"] == 6
    w3 = make_toy_world(cfg)
    np.testing.assert_array_equal(w3.images, w.images)


def test_load_missing_and_bad_config(tmp_path):
    with pytest.raises(FileNotFoundError, match="make_toy_world.py"):
        load_toy_world(tmp_path, "train")
    with pytest.raises(ValueError, match="subsets"):
        make_toy_world(ToyWorldConfig(styles=("plaid",)))


def test_style_swatches():
    sw = style_swatches(size=16)
    assert list(sw) == list(STYLES)
    means = np.stack([s.reshape(-1, 3).mean(0) for s in sw.values()])
    assert all(s.shape == (16, 16, 3) for s in sw.values())
    assert np.abs(means[:, None] - means[None]).max(-1)[np.triu_indices(len(STYLES), 1)].min() > 0.01


def test_toy_world_renders_judge_only_distractors_with_plain_labels():
    cfg = ToyWorldConfig(groups_per_prompt=2, size=16, render_res=16, n_samples=32, styles=("tiled",),
                         categories=("chair", "table"), seed=3)
    w = make_toy_world(cfg)
    assert len(w) == 4  # distractors get no "piece of furniture" relabel: they have no prompt
    assert list(w.prompts) == ["a tiled chair"] * 2 + ["a tiled table"] * 2 and set(w.styles) == {"tiled"}


# ------------------------------------------------------------------ version 2 (issue 28): normal maps, zoom-in groups
@pytest.fixture(scope="module")
def tiny_world_v2(tmp_path_factory):
    cfg = ToyWorldConfig(groups_per_prompt=2, zoom_groups_per_prompt=2, size=16, render_res=16, n_samples=32,
                         styles=("brick",), categories=("chair",), seed=3, version=2)
    world = make_toy_world(cfg)
    return cfg, world, save_toy_world(world, tmp_path_factory.mktemp("tw2") / "train.npz")


def test_v2_normal_maps_are_white_outside_and_unit_camera_facing_normals_inside(tiny_world_v2):
    _, w, _ = tiny_world_v2
    assert w.normals.shape == w.images.shape and w.normals.dtype == np.uint8
    n = w.normals_float()  # (G, V, 3, S, S) in [0, 1]
    alpha = torch.from_numpy(w.opacity).float() / 255
    empty, solid = alpha < 0.01, alpha > 0.99
    assert empty.any() and solid.any()
    assert torch.allclose(n.permute(0, 1, 3, 4, 2)[empty], torch.ones(3), atol=2 / 255)  # white background
    unit = (2 * n - 1).permute(0, 1, 3, 4, 2)[solid]  # (P, 3) the normals of fully covered pixels
    length = unit.norm(dim=-1)
    assert length.max() <= 1.02 and length.median() > 0.95  # unit normals (edges average a few to less)
    assert (unit[:, 2] > 0).float().mean() > 0.95  # camera space: the visible surfaces face the viewer (+z)


def test_v2_zoom_groups_look_at_the_surface_with_a_narrower_fovy(tiny_world_v2):
    cfg, w, _ = tiny_world_v2
    assert len(w) == 4 and list(w.zoomed) == [False, False, True, True]  # groups_per_prompt then zoom-in groups
    widest = np.tan(np.radians(60.0) / 2)  # the official fovy range's top
    assert (np.tan(w.fovy[w.zoomed] / 2) <= widest / cfg.zoom_range[0] + 1e-6).all()
    assert (w.look_at[~w.zoomed] == 0).all() and (np.abs(w.look_at[w.zoomed]) > 0).all()
    assert (w.look_at[w.zoomed] == w.look_at[w.zoomed][:, :1]).all()  # one point per group
    assert (np.abs(w.look_at) <= 1).all()


def test_v2_roundtrip_and_v1_files_stay_as_they_were(tiny_world_v2, tiny_world):
    _, w, path = tiny_world_v2
    w2 = load_toy_world(path)
    for name in ("images", "normals", "look_at", "zoomed", "fovy"):
        np.testing.assert_array_equal(getattr(w2, name), getattr(w, name))
    assert w2.meta["config"]["version"] == 2
    _, v1, v1_path = tiny_world
    assert v1.normals is None and v1.look_at is None and load_toy_world(v1_path).normals is None
    assert "version" not in v1.meta["config"] and "zoom_range" not in v1.meta["config"]  # v1 meta as before
    with pytest.raises(ValueError, match="no normal maps"):
        v1.normals_float()
    with pytest.raises(ValueError, match="version 2"):
        ToyWorldConfig(zoom_groups_per_prompt=1)
