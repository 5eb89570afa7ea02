"""Packed-sample marcher (artdeco_lite.raymarch): its compositing Function is exact (gradcheck), and it renders like
the dense marcher (values and gradients)."""
import torch
import torch.nn.functional as F

from artdeco_lite import raymarch
from artdeco_lite.cameras import sample_camera_groups
from artdeco_lite.render import composite, render


def _packed(g, n_rays=5, dtype=torch.float64):
    counts = torch.tensor([3, 0, 5, 1, 4])[:n_rays]
    ray = torch.repeat_interleave(torch.arange(n_rays), counts)
    N = ray.shape[0]
    s = (torch.rand(N, generator=g, dtype=dtype) * 2).requires_grad_()
    color = torch.rand(N, 3, generator=g, dtype=dtype).requires_grad_()
    t = torch.rand(N, generator=g, dtype=dtype).cumsum(0)
    return s, color, t, ray, counts


def test_composite_packed_equals_written_out_compositing():
    s, color, t, ray, counts = _packed(torch.Generator().manual_seed(2))
    op, rgb, dep = raymarch.CompositePacked.apply(s, color, t, ray, len(counts))
    for r, (sl_s, sl_c, sl_t) in enumerate(zip(s.split(counts.tolist()), color.split(counts.tolist()),
                                               t.split(counts.tolist()))):
        _, o, c, d = composite(sl_s[None], torch.ones(1, 1, dtype=s.dtype), sl_c[None], sl_t[None])
        assert torch.allclose(op[r], o[0]) and torch.allclose(rgb[r], c[0]) and torch.allclose(dep[r], d[0])


def test_composite_packed_gradcheck_float64():
    s, color, t, ray, counts = _packed(torch.Generator().manual_seed(3))
    assert torch.autograd.gradcheck(lambda s, c: raymarch.CompositePacked.apply(s, c, t, ray, len(counts)),
                                    (s, color), eps=1e-6, atol=1e-6)


def test_cell_occupancy_is_the_trilinear_support():
    occ = torch.zeros(5, 5, 5, dtype=torch.bool)
    occ[2, 3, 0] = True
    cell = raymarch.cell_occupancy(occ)
    assert cell.shape == (7, 7, 7) and int(cell.sum()) == 8  # the 2^3 cells whose corners include the voxel
    assert cell[2:4, 3:5, 0:2].all() and not cell[-1].any()


def test_packed_marcher_renders_like_the_dense_path():
    g = torch.Generator().manual_seed(5)
    m = torch.zeros(1, 1, 12, 12, 12)
    m[0, 0, 3:9, 4:8, 2:10] = 1
    p = torch.randn(1, 1, 12, 12, 12, generator=g).requires_grad_()
    a = torch.rand(1, 3, 12, 12, 12, generator=g).requires_grad_()
    cams = sample_camera_groups(torch.Generator().manual_seed(6), 1, n_views=2)
    res = []
    for skip in (False, True):
        p.grad = a.grad = None
        out = render(F.softplus(p) * m, a, cams, 10, 10, n_samples=32, stratified=True, skip_empty=skip,
                     generator=torch.Generator().manual_seed(7), chunk=30)
        (out.rgb.square().sum() + out.opacity.sum() + out.depth.sum()).backward()
        res.append((out.rgb, out.opacity, out.depth, p.grad.clone(), a.grad.clone()))
    for x, y in zip(*res):
        assert torch.allclose(x, y, atol=1e-5, rtol=1e-5)
