"""The editor's incremental detailization equals the whole forward after every edit (artdeco_lite.fast.incremental)."""
import numpy as np
import pytest
import torch

from artdeco_lite.fast.incremental import IncrementalDetailizer
from artdeco_lite.networks import Detailizer
from artdeco_lite.train import TrainConfig
from artdeco_lite.ui.widgets import add_box, office_chair, remove_box

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def recipe():
    """The recipe's heads (planes, coordinate features, shell bias, solid interior) with non-trivial weights."""
    torch.manual_seed(0)
    m = Detailizer(TrainConfig.preset("toy", width=4).detailizer).eval()
    with torch.no_grad():
        for name, p in m.named_parameters():
            p.mul_(3.0) if "pos_" not in name else p.normal_(0.0, 1.0)  # planes at zero init would test nothing
    return m


def edits(k, n, seed):
    """n random box edits (alternately add / remove, some touching the grid's edges) of the office chair."""
    rng = np.random.default_rng(seed)
    v, out = office_chair(k), []
    for e in range(n):
        lo = rng.integers(0, k - 2, 3)
        lo[e % 3] = 0 if e % 4 == 1 else lo[e % 3]  # at the low edge
        hi = np.minimum(lo + rng.integers(1, 5, 3), k)
        if e % 4 == 3:
            hi[e % 3] = k  # at the high edge
        new = add_box(v, tuple(lo), tuple(hi)) if e % 2 == 0 else remove_box(v, tuple(lo), tuple(hi))
        if new.any():
            v = new
            out.append(v)
    return out


@pytest.mark.parametrize("k", [12, 16])
def test_every_edit_equals_the_whole_forward(recipe, k):
    inc = IncrementalDetailizer(recipe, fast=False)
    d, a = inc.detailize(office_chair(k))
    assert inc.last_update == "full"
    kinds = set()
    for v in edits(k, 10, seed=k):
        d, a = inc.detailize(v)
        kinds.add(inc.last_update)
        d_ref, a_ref = recipe.detailize(v, fast=False)
        np.testing.assert_allclose(d, d_ref, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(a, a_ref, rtol=1e-5, atol=1e-5)
    assert "edit" in kinds
    assert d.max() > 30 and (d < 1).any() and a.std() > 0.05  # not a trivial field


def test_an_edit_recomputes_only_near_the_change(recipe):
    k = 16
    inc = IncrementalDetailizer(recipe, fast=False)
    v = office_chair(k)
    inc.detailize(v)
    d0, _ = inc.detailize(add_box(v, (0, 0, 0), (1, 1, 1)))  # one corner voxel
    assert inc.last_update == "edit" and inc.last_changed == 1
    rf = recipe.receptive_field()
    assert inc.last_regions == [((0, 1 + rf),) * 3]
    assert inc.last_share == pytest.approx((1 + rf) ** 3 / k ** 3)
    d1, _ = inc.detailize(add_box(v, (0, 0, 0), (1, 1, 1)))  # the same grid again: nothing to do
    assert inc.last_update == "unchanged" and np.array_equal(d0, d1)


def test_change_boxes_keep_far_apart_changes_apart():
    from artdeco_lite.fast.incremental import change_boxes

    c = np.zeros((32, 32, 32), bool)
    c[2:4, 10:12, 10:12] = c[28:30, 10:12, 10:12] = True  # two armrests on opposite sides
    assert sorted(change_boxes(c, rf=9)) == [((2, 4), (10, 12), (10, 12)), ((28, 30), (10, 12), (10, 12))]
    c[5, 10, 10] = True  # a third change next to the first: merged with it
    assert sorted(change_boxes(c, rf=9)) == [((2, 6), (10, 12), (10, 12)), ((28, 30), (10, 12), (10, 12))]


def test_other_k_or_changed_weights_run_the_whole_forward(recipe):
    inc = IncrementalDetailizer(recipe, fast=False)
    inc.detailize(office_chair(12))
    inc.detailize(office_chair(16))
    assert inc.last_update == "full"
    m = Detailizer(width=4).eval()
    inc = IncrementalDetailizer(m, fast=False)
    v = office_chair(12)
    inc.detailize(v)
    with torch.no_grad():
        m.G_a.layers[-1].bias.add_(1.0)  # the user trained on: the cache is stale
    _, a = inc.detailize(v)
    assert inc.last_update == "full"
    np.testing.assert_allclose(a, m.detailize(v, fast=False, sparse=True)[1], atol=1e-6)  # (w=4 alone: dense)
    inc.reset()
    inc.detailize(v)
    assert inc.last_update == "full"


def test_bad_input_is_a_clear_error(recipe):
    inc = IncrementalDetailizer(recipe, fast=False)
    with pytest.raises(ValueError, match="cubic|shape"):
        inc.detailize(np.ones((4, 4, 5), bool))
    with pytest.raises(ValueError, match="empty|occupied"):
        inc.detailize(np.zeros((8, 8, 8), bool))


def test_bf16_kernels_agree_with_the_whole_bf16_forward(recipe):
    """The bf16 path (channels_last coarse activations, sliced and written back) on a few edits (emulated on a CPU
    without native bf16: slower, same maths)."""
    inc = IncrementalDetailizer(recipe, fast=True)
    inc.detailize(office_chair(12))
    for v in edits(12, 4, seed=3):
        d, a = inc.detailize(v)
        d_ref, a_ref = recipe.detailize(v, fast=True)
        assert inc.last_path == recipe.last_path
        np.testing.assert_allclose(d, d_ref, rtol=1e-2, atol=0.5)  # bf16 rounding of the logits (density up to 50)
        np.testing.assert_allclose(a, a_ref, rtol=1e-2, atol=1e-2)
