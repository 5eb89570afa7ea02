"""Tests of the detailizer networks (paper §3.1, supplementary "Network architecture")."""
import numpy as np
import pytest
import torch
import torch.nn as nn

from artdeco_lite import heads
from artdeco_lite.networks import Detailizer, DetailizerConfig, UpsampleCNN, receptive_field_of
from artdeco_lite.voxels import structure_mask


def chair(k: int) -> np.ndarray:
    """A tiny chair-like grid: seat slab, back slab, four legs."""
    v = np.zeros((k, k, k), bool)
    a, b = k // 4, 3 * k // 4
    v[a:b, a:b, k // 2] = True  # seat
    v[a:b, a, k // 2:b] = True  # back
    for x in (a, b - 1):
        for y in (a, b - 1):
            v[x, y, a:k // 2] = True  # legs
    return v


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return Detailizer(width=4).eval()


def test_upsample_cnn_layout():
    net = UpsampleCNN(1, 3, width=64)
    convs = [m for m in net.layers]
    assert [type(m).__name__ for m in convs] == ["Conv3d"] * 5 + ["ConvTranspose3d", "Conv3d"] * 2
    assert [m.out_channels for m in convs] == [64, 128, 256, 256, 512, 256, 256, 128, 3]
    assert [m.dilation[0] for m in convs[:5]] == [1, 2, 2, 1, 1]
    # official DECORGAN: about 18.7M parameters per network at w = 64
    assert abs(UpsampleCNN(1, 1, width=64).num_params() - 18.7e6) < 0.05e6


@pytest.mark.parametrize("k", [16, 32])
def test_output_shapes(k):
    torch.manual_seed(1)
    m = Detailizer(width=2).eval()
    with torch.no_grad():
        out = m(torch.from_numpy(chair(k)).float()[None, None].repeat(2, 1, 1, 1, 1))
    K = 4 * k
    assert out.density.shape == (2, 1, K, K, K)
    assert out.albedo.shape == (2, 3, K, K, K)
    assert out.mask.shape == (2, 1, K, K, K)
    d, a = m.detailize(chair(k), fast=False)
    assert d.shape == (K, K, K) and a.shape == (K, K, K, 3)
    assert d.dtype == np.float32 and a.dtype == np.float32


def test_density_zero_outside_mask_and_ranges(model):
    v = chair(16)
    torch.manual_seed(2)
    for p in model.parameters():  # large random weights: outputs far from softplus(0)
        p.data.normal_(0, 0.5)
    d, a = model.detailize(v, fast=False, crop=False)
    mask = structure_mask(v, 4, "coarse")
    assert (d[~mask] == 0).all()
    assert (d[mask] > 0).any()
    assert (d >= 0).all() and np.isfinite(d).all()
    assert (a >= 0).all() and (a <= 1).all()
    torch.manual_seed(0)
    model.load_state_dict(Detailizer(width=4).state_dict())


@pytest.mark.parametrize("mode", ["coarse", "fine", "none"])
def test_mask_modes(mode):
    m = Detailizer(width=2, mask_dilate=mode)
    v = chair(8)
    d, _ = m.detailize(v, fast=False)
    assert ((d > 0) <= structure_mask(v, 4, mode)).all()


def test_receptive_field_from_layout_and_empirical():
    torch.manual_seed(3)
    m = Detailizer(width=2).eval()
    assert m.receptive_field() == 9  # 1+2+2+1+1 from the coarse convs, 2 from the upsampling stages
    k, c = 24, 12
    base = torch.zeros(1, 1, k, k, k)
    pert = base.clone()
    pert[0, 0, c, c, c] = 1
    with torch.no_grad():
        changed = (m.G_d(pert) - m.G_d(base)).abs()[0, 0] > 0
    cells = np.argwhere(changed.numpy()) // 4  # coarse cell of each changed output
    dist = np.abs(cells - c).max(1)
    assert dist.max() == m.receptive_field()  # tight: reaches exactly r, never beyond


def test_receptive_field_of_simple_stacks():
    assert receptive_field_of([nn.Conv3d(1, 1, 3, padding=1)]) == 1
    assert receptive_field_of([nn.Conv3d(1, 1, 3, padding=2, dilation=2)] * 2) == 4


def test_config_and_kwargs():
    assert Detailizer(width=64).config.width == 64
    assert Detailizer(DetailizerConfig(width=8), width=3).config.width == 3
    with pytest.raises(ValueError, match="factor"):
        DetailizerConfig(factor=2)
    with pytest.raises(ValueError, match="mask_dilate"):
        DetailizerConfig(mask_dilate="big")
    with pytest.raises(ValueError, match="width"):
        DetailizerConfig(width=0)
    with pytest.raises(ValueError, match="density_activation"):
        DetailizerConfig(density_activation="sigmod")  # an unknown value is an error, never softplus
    with pytest.raises(ValueError, match="pos_grid_mode.*retired"):  # only the triplane mode is left
        DetailizerConfig.from_dict({"pos_grid": 16, "pos_grid_mode": "full"})
    assert DetailizerConfig.from_dict({"pos_grid": 16, "pos_grid_mode": "triplane"}) == DetailizerConfig(pos_grid=16)
    s = Detailizer(width=8).summary(16)
    assert "586,052" in s and "K=64" in s and "RF=9" in s


def test_save_load_round_trip(tmp_path, model):
    path = tmp_path / "det.pt"
    model.save(path, prompt="a wooden chair", step=7)
    m2 = Detailizer.load(path)
    assert m2.config == model.config
    assert m2.metadata == {"prompt": "a wooden chair", "step": 7}
    assert not list(tmp_path.glob(".tmp_*"))  # atomic write left no temporary file
    v = chair(16)
    d1, a1 = model.detailize(v, fast=False)
    d2, a2 = m2.detailize(v, fast=False)
    np.testing.assert_array_equal(d1, d2)
    np.testing.assert_array_equal(a1, a2)
    torch.save({"nope": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a Detailizer checkpoint"):
        Detailizer.load(tmp_path / "bad.pt")


@pytest.mark.parametrize("bad, match", [
    (np.zeros((4, 4)), "3D"),
    (np.zeros((4, 4, 5)), "cubic"),
    (np.zeros((4, 4, 4)), "empty"),
    (np.full((4, 4, 4), 0.5), "binary"),
])
def test_bad_input(model, bad, match):
    with pytest.raises(ValueError, match=match):
        model.detailize(bad)


def test_forward_bad_input(model):
    with pytest.raises(ValueError, match=r"\(B, 1, k, k, k\)"):
        model(torch.zeros(1, 2, 4, 4, 4))
    with pytest.raises(ValueError, match="fast"):
        model.detailize(chair(8), fast="yes")


def test_gradient_reaches_both_networks():
    torch.manual_seed(4)
    m = Detailizer(width=2)
    out = m(torch.from_numpy(chair(8)).float()[None, None])
    loss = out.density.mean() + out.albedo.mean()
    loss.backward()
    for net in (m.G_d, m.G_a):
        for name, p in net.named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_position_texels_upsample_periodically_and_smoothly():
    """pos_grid_cell = c stores (G/c)-sided planes and reads them linearly upsampled to G (no detail finer than c
    voxels). Constant texels give a constant field; the field is periodic with period G (the planes tile space);
    neighbouring voxels differ by at most 1/c of the largest texel step; c = 1 reads the texels as they are."""
    torch.manual_seed(0)
    m = Detailizer(width=2, pos_grid=16, pos_grid_cell=2)
    assert tuple(m.pos_albedo.shape) == (1, 3, 3, 8, 8) and tuple(m.pos_density.shape) == (1, 1, 3, 8, 8)
    a = torch.arange(32)  # two periods: read_planes wraps them
    idx = heads.grid_index((0, 0, 0), (32, 32, 32))
    assert all(torch.equal(i.flatten(), a) for i in idx)
    with torch.no_grad():
        m.pos_albedo.fill_(0.7)
        np.testing.assert_allclose(heads.read_planes(m.pos_albedo, idx, 2).numpy(), 0.7 * 3, rtol=1e-6)
        m.pos_albedo.normal_()
        f = heads.read_planes(m.pos_albedo, idx, 2)
        assert f.shape == (1, 3, 32, 32, 32)
        assert torch.equal(f[:, :, :16], f[:, :, 16:]) and torch.equal(f[..., :16], f[..., 16:])
        p = m.pos_albedo
        step = max((p - p.roll(1, d)).abs().max() for d in (-1, -2))
        diff = (f - f.roll(1, -1)).abs().max()
        assert 0 < diff <= 2 * step / 2 + 1e-5  # two planes vary along z; a texel step spread over c = 2 voxels
    m1 = Detailizer(width=2, pos_grid=16, pos_grid_cell=1)
    with torch.no_grad():
        m1.pos_albedo.normal_()
        b = torch.arange(16)
        f1 = heads.read_planes(m1.pos_albedo, (b[:, None, None], b[None, :, None], b[None, None, :]), 1)
        q = m1.pos_albedo[0]  # (3, 3, 16, 16): the triplane (x, y), (x, z), (y, z), summed
        assert torch.equal(f1[0], q[:, 0][:, :, :, None] + q[:, 1][:, :, None, :] + q[:, 2][:, None, :, :])
        pts = torch.randint(0, 16, (50, 3))  # the point form (sparse path) reads the same values
        assert torch.equal(heads.read_planes(m1.pos_albedo, tuple(pts.T), 1)[0].T,
                           f1[0, :, pts[:, 0], pts[:, 1], pts[:, 2]].T)
    with pytest.raises(ValueError, match="pos_grid_cell"):
        Detailizer(width=2, pos_grid=16, pos_grid_cell=3)


def test_solid_floor_is_r_erosions_by_one_voxel():
    """heads.solid_floor = the nearest-upsampled coarse shape eroded r times by a 3^3 cube with the outside
    empty (written here as r max-pools), times the full density; shapes on the grid border included; None at 0."""
    torch.manual_seed(0)
    for r in (1, 2):
        cfg = DetailizerConfig(width=2, solid_interior=r, density_activation="sigmoid", density_scale=50.0)
        v = (torch.rand(2, 1, 8, 8, 8) > 0.3).float()
        v[..., 0] = 1.0  # a full ground layer touching the border
        ref = torch.nn.functional.interpolate(v, scale_factor=4, mode="nearest")
        for _ in range(r):
            ref = -torch.nn.functional.max_pool3d(-torch.nn.functional.pad(ref, (1,) * 6), 3, 1)
        assert torch.equal(heads.solid_floor(cfg, v), 50.0 * ref)
        assert ref.sum() > 0 and not ref[..., 0].any()  # the border layer is eroded (outside = empty)
    assert heads.solid_floor(DetailizerConfig(), v) is None


def test_compose_is_the_papers_heads_at_the_defaults():
    """With every departure off, compose is §3.1: v_d = softplus(G_d) * v_m, v_a = sigmoid(G_a)."""
    g = torch.Generator().manual_seed(0)
    d, a = torch.randn(2, 1, 4, 4, 4, generator=g), torch.randn(2, 3, 4, 4, 4, generator=g)
    mask = (torch.rand(2, 1, 4, 4, 4, generator=g) > 0.5).float()
    dens, alb = heads.compose(DetailizerConfig(), d, a, heads.grid_index((0, 0, 0), (4, 4, 4)), mask)
    assert torch.equal(dens, torch.nn.functional.softplus(d) * mask) and torch.equal(alb, torch.sigmoid(a))


def test_fourier_features_at_points_equal_the_grid_features():
    pts = torch.randint(0, 40, (30, 3))
    grid = heads.fourier_coords((40, 40, 40), 3)[0]  # (18, 40, 40, 40)
    assert torch.equal(heads.fourier_features_at(pts, 3), grid[:, pts[:, 0], pts[:, 1], pts[:, 2]].T)


def test_no_import_circle_among_the_method_modules():
    """artdeco_lite/*.py and artdeco_lite/fast/*.py import one another without a circle (lazy imports included):
    the fast paths know the network only through its interface and import heads, never networks."""
    import ast
    from pathlib import Path

    pkg = Path(heads.__file__).parent
    files = {".".join(p.relative_to(pkg.parent).with_suffix("").parts): p
             for p in [*pkg.glob("*.py"), *pkg.glob("fast/*.py")] if p.name != "__init__.py"}
    graph = {}
    for name, path in files.items():
        here = name.rsplit(".", 1)[0].split(".")
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                mod = ".".join(here[:len(here) - node.level + 1] + [node.module] * bool(node.module)) \
                    if node.level else node.module
                deps.update(m for m in (mod, *(f"{mod}.{a.name}" for a in node.names)) if m in files)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name in files)
        graph[name] = deps - {name}

    def reaches(start, goal):
        seen, todo = set(), list(graph[start])
        while todo:
            d = todo.pop()
            if d == goal:
                return True
            if d not in seen:
                seen.add(d)
                todo.extend(graph[d])
        return False

    assert {"artdeco_lite.heads", "artdeco_lite.fast.sparse_cnn"} <= graph.keys()
    assert "artdeco_lite.heads" in graph["artdeco_lite.fast.sparse_cnn"]  # (the walk sees relative imports)
    circles = sorted(n for n in graph if reaches(n, n))
    assert not circles, f"import circles through {circles}"


@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last_3d])
def test_mix_coords_equals_the_one_by_one_conv_of_the_concatenated_features(layout):
    """UpsampleCNN.mix_coords (two GEMMs, separable features) == mix(cat([x, heads.fourier_coords])), values and grads,
    in both layouts (channels_last_3d: the CPU trainer's, a GEMM on a view whose output stays channels_last)."""
    torch.manual_seed(0)
    net = UpsampleCNN(1, 3, 8, coord_features=6)
    x = torch.randn(2, 16, 12, 10, 8, dtype=torch.float64).contiguous(memory_format=layout).requires_grad_()
    net = net.double()
    off = (3, 5, 7)
    ff = heads.fourier_coords(x.shape[2:], 6, off).double()
    ref = net.mix(torch.cat([x, ff.expand(2, -1, -1, -1, -1)], 1))
    out = net.mix_coords(x, off)
    assert torch.allclose(out, ref, atol=1e-6)  # fourier_axis is float32: its rounding, nothing else
    if layout == torch.channels_last_3d:  # no copy back to the default layout
        assert out.is_contiguous(memory_format=layout)
    params = [x, net.mix.weight, net.mix.bias]
    g_ref = torch.autograd.grad((ref * ref.detach().sin()).sum(), params)
    g_out = torch.autograd.grad((out * out.detach().sin()).sum(), params)
    for a, b in zip(g_ref, g_out):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-5)
