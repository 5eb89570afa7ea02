"""Tests of the fast inference path (bf16 / channels_last / exact cropping)."""
import numpy as np
import pytest
import torch

from artdeco_lite.fast import fastpath
from artdeco_lite.networks import Detailizer
from artdeco_lite.toy.evaluation import render_views
from artdeco_lite.voxels import dilate, structure_mask


def small_shape(k: int, lo: int, hi: int) -> np.ndarray:
    v = np.zeros((k, k, k), bool)
    v[lo:hi, lo:hi, lo] = True
    v[lo, lo:hi, lo:hi] = True
    v[hi - 1, hi - 1, lo:hi] = True
    return v


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = Detailizer(width=4).eval()
    for p in m.parameters():  # x3 the default init: outputs vary (density 0.5..1, albedo 0.2..0.9), not saturated
        p.data.mul_(3.0)
    return m


@pytest.mark.parametrize("k, lo, hi", [(24, 2, 7), (24, 14, 22), (32, 10, 20), (16, 0, 16)])
def test_crop_equals_uncropped_inside_mask(model, k, lo, hi):
    v = small_shape(k, lo, hi)
    d0, a0 = model.detailize(v, fast=False, crop=False)
    assert model.last_crop is None
    d1, a1 = model.detailize(v, fast=False, crop=True)
    mask = structure_mask(v, 4, model.config.mask_dilate)  # the model's v_m
    if (lo, hi) != (0, k):
        assert model.last_crop is not None  # the test really exercises a crop
    np.testing.assert_allclose(d1[mask], d0[mask], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(a1[mask], a0[mask], rtol=1e-5, atol=1e-6)
    assert (d1[~mask] == 0).all()


def test_crop_box_margin_and_clamp():
    mask = torch.zeros(1, 1, 64, 64, 64)
    mask[..., 8:12, 40:44, 60:64] = 1  # coarse cells (2, 10, 15)
    assert fastpath.crop_box(mask, 4, 3) == ((0, 6), (7, 14), (12, 16))
    assert fastpath.crop_box(torch.zeros(1, 1, 8, 8, 8), 4, 3) is None


def test_a_crop_too_small_would_differ(model):
    """The margin matters: cropping with margin 2 < receptive field changes outputs inside the mask."""
    v = small_shape(24, 8, 14)
    vt = torch.from_numpy(v).float()[None, None]
    with torch.no_grad():
        full, _ = model.heads(vt, model.mask(vt))
        box = fastpath.crop_box(model.mask(vt), 4, 2)
        (x0, x1), (y0, y1), (z0, z1) = box
        d, _ = model.heads(vt[..., x0:x1, y0:y1, z0:z1], model.mask(vt)[..., 4 * x0:4 * x1, 4 * y0:4 * y1, 4 * z0:4 * z1])
    ref = full[..., 4 * x0:4 * x1, 4 * y0:4 * y1, 4 * z0:4 * z1]
    assert (d - ref).abs().max() > 1e-4


@pytest.mark.parametrize("k, lo, hi", [(16, 2, 9), (16, 0, 16), (24, 14, 22), (24, 0, 0)])
def test_sparse_equals_dense_inside_mask(model, k, lo, hi):
    """The fine layers evaluated only where the mask's outputs depend on them (gather + GEMM) = the dense convs."""
    if hi:
        v = small_shape(k, lo, hi)
    else:  # a bar along x near one corner: the crop is not a cube
        v = np.zeros((k, k, k), bool)
        v[3:20, 2, 1:3] = True
        v[3, 2:5, 1] = True
    d0, a0 = model.detailize(v, fast=False, crop=False)
    assert model.last_sparse is False
    d1, a1 = model.detailize(v, fast=False, sparse=True)
    assert model.last_sparse is True
    if not hi:
        assert len({b - a for a, b in model.last_crop}) > 1  # a non-cubic crop
    mask = structure_mask(v, 4, model.config.mask_dilate)
    np.testing.assert_allclose(d1[mask], d0[mask], rtol=1e-5, atol=1e-6)
    rim = dilate(mask)  # albedo: also one fine voxel outside the mask (the renderer's trilinear reads)
    np.testing.assert_allclose(a1[rim], a0[rim], rtol=1e-5, atol=1e-6)
    assert (d1[~mask] == 0).all() and (a1[~rim] == 0).all()


def test_sparse_plan_is_sparse_and_complete():
    k = 16
    need = torch.from_numpy(structure_mask(small_shape(k, 2, 9)))
    plan = fastpath.sparse_plan(need)
    assert len(plan.out) == int(need.sum())  # exactly the wanted outputs
    assert len(plan.idx7) < 0.5 * (2 * k + 1) ** 3 and len(plan.idx6) < 0.5 * (2 * k) ** 3  # far from dense
    assert plan.idx5.shape[1] == plan.idx7.shape[1] == 8 and plan.idx6.shape[1] == 27


def test_sparse_is_automatic_at_wide_widths(model):
    v = small_shape(8, 1, 5)
    model.detailize(v)
    assert model.last_sparse is False  # width 4 < SPARSE_MIN_WIDTH and a full crop: the dense convs win
    model.detailize(small_shape(24, 2, 7))
    assert model.last_sparse is True  # ... but a thin shape fills < SPARSE_MAX_FILL of its crop
    torch.manual_seed(0)
    wide = Detailizer(width=fastpath.SPARSE_MIN_WIDTH).eval()
    d, _ = wide.detailize(v)
    assert wide.last_sparse is True
    wide.detailize(v, crop=False)
    assert wide.last_sparse is False  # crop=False alone is the dense reference


@pytest.mark.skipif(not torch.ops.mkldnn._is_mkldnn_bf16_supported(), reason="no bf16 kernels on this CPU")
@pytest.mark.parametrize("sparse", [False, True])
def test_bf16_close_to_fp32(model, sparse):
    v = small_shape(16, 2, 12)
    d0, a0 = model.detailize(v, fast=False, crop=False)
    d1, a1 = model.detailize(v, fast=True, sparse=sparse)
    assert model.last_path == fastpath.BF16_PATH and model.last_sparse is sparse
    mask = structure_mask(v, 4, model.config.mask_dilate)
    assert d0[mask].std() > 0.05  # the outputs really vary, so the comparison means something
    # stated tolerance: bf16 keeps ~3 significant digits; after 9 layers we allow 2% of the density's maximum
    # and 0.02 in albedo (measured here: 0.6% and 0.004)
    assert np.abs(d1 - d0).max() <= 0.02 * d0.max()
    assert np.abs(a1 - a0)[mask].max() <= 0.02
    assert (d1[~mask] == 0).all() and (d1 >= 0).all() and (a1 >= 0).all() and (a1 <= 1).all()
    # weights are left in their original (contiguous) layout
    assert all(p.is_contiguous() for p in model.parameters())


def test_env_switch_forces_fp32(model, monkeypatch):
    monkeypatch.setenv("ARTDECO_DISABLE_BF16", "1")
    assert fastpath.choose_path(True) == fastpath.FP32_PATH
    assert fastpath.choose_path(None) == fastpath.FP32_PATH
    model.detailize(small_shape(8, 1, 5), fast=None)
    assert model.last_path == fastpath.FP32_PATH
    model.detailize(small_shape(8, 1, 5), fast=True, sparse=True)  # the switch wins over an explicit request
    assert model.last_path == fastpath.FP32_PATH
    assert "ARTDECO_DISABLE_BF16=1" in fastpath.describe() and "auto path: fp32" in fastpath.describe()


def test_auto_follows_cpu_detection(monkeypatch):
    monkeypatch.delenv("ARTDECO_DISABLE_BF16", raising=False)
    monkeypatch.setattr(fastpath, "bf16_is_fast", lambda: False)
    assert fastpath.choose_path(None) == fastpath.FP32_PATH
    assert fastpath.choose_path(True) == fastpath.BF16_PATH
    monkeypatch.setattr(fastpath, "bf16_is_fast", lambda: True)
    assert fastpath.choose_path(None) == fastpath.BF16_PATH
    assert fastpath.choose_path(False) == fastpath.FP32_PATH
    with pytest.raises(ValueError, match="fast"):
        fastpath.choose_path("auto")


@pytest.mark.parametrize("sparse", [False, True])
def test_one_detailizer_shared_by_two_threads_returns_each_thread_its_own_shape(model, sparse):
    """Nothing per call is read back from the model (the crop box, the path: per-call locals; last_* are only written)."""
    import threading

    from artdeco_lite.toy.shapes import make_shape

    corner = np.zeros((16, 16, 16), bool)
    corner[:4, :4, :4] = True  # a corner cube: a small crop; the chair's crop is the whole grid
    shapes = {"chair": make_shape("chair", 16), "corner": corner}
    ref = {n: model.detailize(v, sparse=sparse) for n, v in shapes.items()}
    results = {n: [] for n in shapes}
    start = threading.Barrier(len(shapes))

    def work(name):
        start.wait()
        for _ in range(15):
            try:
                results[name].append(model.detailize(shapes[name], sparse=sparse))
            except Exception as e:  # a crop box of the other thread can make the shapes disagree
                results[name].append(e)

    threads = [threading.Thread(target=work, args=(n,)) for n in shapes]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for name, got in results.items():
        wrong = [i for i, r in enumerate(got) if isinstance(r, Exception) or not
                 (np.array_equal(r[0], ref[name][0]) and np.array_equal(r[1], ref[name][1]))]
        assert len(got) == 15 and not wrong, f"{name}: calls {wrong} of 15 differ from the single-thread result"


@pytest.mark.parametrize("cell", [1, 2, 4])
def test_recipe_heads_crop_equals_uncropped_and_tile_beyond_the_planes(cell):
    """The toy preset's heads (position planes, coordinate features, bounded density, solid interior, shell bias) use
    absolute fine-voxel coordinates: the crop passes its offset, so cropped == whole grid inside the mask, and a
    grid larger than the planes (k = 32 at pos_grid 64) tiles them instead of failing; the sparse fine layers
    (coordinate features at the rows' absolute voxels, planes gathered per point, the dense interior floor)
    equal the dense crop inside the mask, in fp32 to rounding and in bf16 to its rounding."""
    torch.manual_seed(0)
    m = Detailizer(width=4, mask_dilate="fine", pos_grid=64, pos_grid_cell=cell, coord_features=3,
                   density_activation="sigmoid", density_scale=50.0, density_bias=3.0, solid_interior=2,
                   shell_bias=6.0).eval()
    with torch.no_grad():
        m.pos_density.normal_(0, 2.0), m.pos_albedo.normal_(0, 2.0)  # planes that vary per voxel
    for k, lo, hi in [(24, 14, 22), (32, 3, 20)]:
        v = small_shape(k, lo, hi)
        d0, a0 = m.detailize(v, fast=False, crop=False)
        d1, a1 = m.detailize(v, fast=False, crop=True)
        mask = structure_mask(v, dilate="fine")
        np.testing.assert_allclose(d1[mask], d0[mask], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(a1[mask], a0[mask], rtol=1e-5, atol=1e-5)
        assert d0.max() <= 50.0 + 1e-4  # bounded density
        d2, a2 = m.detailize(v, fast=False, crop=True, sparse=True)
        assert m.last_sparse
        np.testing.assert_allclose(d2[mask], d0[mask], rtol=1e-5, atol=1e-4)
        # the albedo also one fine voxel outside the mask: the renderer's trilinear reads see it (0 there would
        # darken every edge of the render)
        rim = dilate(mask)
        np.testing.assert_allclose(a2[rim], a0[rim], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(render_views(d2, a2, 32, 48).numpy(), render_views(d0, a0, 32, 48).numpy(),
                                   atol=1e-4)
        assert not d2[~mask].any()  # nothing outside the structure mask
        if fastpath.bf16_is_fast():
            d3, a3 = m.detailize(v, fast=True, crop=True, sparse=True)
            assert np.abs(d3[mask] - d0[mask]).max() <= 0.02 * 50 and np.abs(a3[mask] - a0[mask]).max() <= 0.02


def test_measured_peak_is_in_the_fast_paths_dtype():
    """The rooflines' peak (benchmarks/) is measured in the dtype the fast path runs on this CPU, not always bf16."""
    peak = fastpath.measured_peak(repeats=1)
    want = "bfloat16" if fastpath.choose_path(None) == fastpath.BF16_PATH else "float32"
    assert peak["dtype"] == want
    assert peak["gemm"] > 0 and peak["conv"] > 0 and peak["peak"] == max(peak["gemm"], peak["conv"])
