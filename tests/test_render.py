"""Volume renderer: analytic transmission, projection geometry, naive == optimised, gradients."""
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from artdeco_lite.cameras import canonical_views, cameras_from_spherical, project_points, sample_camera_groups
from artdeco_lite.render import (composite, ray_box_intersect, render, render_coarse_opacity, sample_grid)


def box_grid(K, boxes, value=1.0):
    """(1, 1, K, K, K) grid with ``value`` inside index boxes ((x0, x1), (y0, y1), (z0, z1))."""
    d = torch.zeros(1, 1, K, K, K)
    for (x0, x1), (y0, y1), (z0, z1) in boxes:
        d[0, 0, x0:x1, y0:y1, z0:z1] = value
    return d


def const_albedo(density, rgb=(0.2, 0.5, 0.8)):
    return torch.tensor(rgb).reshape(1, 3, 1, 1, 1).expand(density.shape[0], 3, *density.shape[2:]).contiguous()


@pytest.mark.parametrize("skip_empty", [False, True])
@pytest.mark.parametrize("stratified", [False, True])
def test_uniform_slab_transmits_exp_minus_sigma_L(skip_empty, stratified):
    K, sigma = 32, 3.0
    L = 8 * 2.0 / K  # voxels 12..19 along x: thickness 0.5
    d = box_grid(K, [((12, 20), (0, K), (0, K))], sigma)
    cam = cameras_from_spherical(0.0, 0.0, 3.0, 10.0)  # on +x, looking along -x; 1x1 image = the axis ray
    out = render(d, const_albedo(d), cam, 1, 1, n_samples=256, background=torch.zeros(3), skip_empty=skip_empty,
                 stratified=stratified, generator=torch.Generator().manual_seed(0))
    T = 1 - out.opacity.item()
    assert abs(T - math.exp(-sigma * L)) < 1e-3
    assert torch.allclose(out.rgb.flatten(), torch.tensor([0.2, 0.5, 0.8]) * (1 - T), atol=1e-6)
    # the expected depth lies inside the slab (camera at x = 3, slab at x in [-0.25, 0.25])
    assert 2.75 < out.depth.item() / out.opacity.item() < 3.25


def convex_hull_2d(p):
    """Counter-clockwise hull of (N, 2) points (Andrew's monotone chain) -> (M, 2)."""
    pts = sorted(map(tuple, p.tolist()))

    def half(seq):
        h = []
        for q in seq:
            while len(h) >= 2 and ((h[-1][0] - h[-2][0]) * (q[1] - h[-2][1])
                                   - (h[-1][1] - h[-2][1]) * (q[0] - h[-2][0])) <= 0:
                h.pop()  # not a left turn
            h.append(q)
        return h[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def signed_distance_to_polygon(hull, xy):
    """Max over the edges of a convex CCW polygon of the signed distance to the edge's line (> 0 outside).
    <= -m means at least m inside; >= m means at least m outside."""
    e = np.roll(hull, -1, 0) - hull
    n = np.stack([e[:, 1], -e[:, 0]], 1) / np.linalg.norm(e, axis=1, keepdims=True)  # outward normals
    return ((xy[:, None, :] - hull[None]) * n[None]).sum(-1).max(1)


def polygon_area(hull):
    x, y = hull[:, 0], hull[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_opaque_cube_silhouette_matches_its_projected_corners():
    K, H = 32, 64
    d = box_grid(K, [((8, 24), (8, 24), (8, 24))], 1e3)  # the cube [-0.5, 0.5]^3
    cams = cameras_from_spherical([15, 30], [30, 200], [3.0, 2.5], 40.0)
    op = render(d, const_albedo(d), cams, H, H, n_samples=128).opacity[:, 0].numpy()
    jj, ii = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(H) + 0.5, indexing="xy")
    pix = torch.stack([jj, ii], -1).reshape(-1, 2).double().numpy()

    def hulls_of_cube(half):
        corners = torch.cartesian_prod(*[torch.tensor([-half, half])] * 3)
        return [convex_hull_2d(uv.double().numpy()) for uv in project_points(cams, corners, H, H)]

    # trilinear interpolation spreads the density half a voxel beyond the faces, so the silhouette of the
    # opaque cube lies between the projections of the cube and of the cube grown by half a voxel
    inner, outer = hulls_of_cube(0.5), hulls_of_cube(0.5 + 1.0 / K)
    for v in range(2):
        o = op[v]
        assert (o[signed_distance_to_polygon(inner[v], pix).reshape(H, H) <= -1.0] > 0.99).all()
        assert (o[signed_distance_to_polygon(outer[v], pix).reshape(H, H) >= 1.0] < 0.01).all()
        assert polygon_area(inner[v]) < o.sum() < polygon_area(outer[v])
        assert len(inner[v]) == 6  # a general view of a cube has a hexagonal silhouette


@pytest.mark.parametrize("layout", ["batched", "numpy"])
def test_one_voxel_lands_on_the_pixel_its_centre_projects_to(layout):
    K, H = 16, 64
    ijk = (3, 10, 12)  # asymmetric, so any swapped or flipped axis moves the blob
    d = torch.zeros(1, 1, K, K, K)
    d[(0, 0) + ijk] = 200.0
    centre = torch.tensor([[-1 + (i + 0.5) * 2 / K for i in ijk]])
    cams = cameras_from_spherical([20, 10, 35], [30, 160, 290], 3.0, 45.0)
    if layout == "numpy":
        out = render(d[0, 0].numpy(), np.ones((K, K, K, 3), np.float32), cams, H, H, n_samples=256)
    else:
        out = render(d, torch.ones(1, 3, K, K, K), cams, H, H, n_samples=256)
    uv = project_points(cams, centre, H, H)[:, 0]
    jj, ii = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(H) + 0.5, indexing="xy")
    for v in range(3):
        w = out.opacity[v, 0]
        assert w.sum() > 0.5
        centroid = torch.stack([(w * jj).sum(), (w * ii).sum()]) / w.sum()
        assert torch.allclose(centroid, uv[v], atol=0.35)
        row, col = divmod(int(w.argmax()), H)  # the brightest pixel is (one of) the nearest to the projection
        assert abs(col + 0.5 - uv[v, 0]) < 1.0 and abs(row + 0.5 - uv[v, 1]) < 1.0


def test_zero_density_renders_pure_background():
    K = 8
    d, a = torch.zeros(2, 1, K, K, K), torch.rand(2, 3, K, K, K)
    cams = sample_camera_groups(torch.Generator().manual_seed(0), 2)
    for skip in (False, True):
        out = render(d, a, cams, 8, 8, skip_empty=skip)
        assert torch.equal(out.rgb, torch.ones_like(out.rgb)) and torch.equal(out.opacity, torch.zeros(8, 1, 8, 8))
        col = render(d, a, cams, 8, 8, background=torch.tensor([0.1, 0.2, 0.3]), skip_empty=skip).rgb
        assert torch.allclose(col, torch.tensor([0.1, 0.2, 0.3]).reshape(1, 3, 1, 1).expand(8, 3, 8, 8))
        per_view = torch.rand(8, 3)
        pv = render(d, a, cams, 8, 8, background=per_view, skip_empty=skip).rgb
        assert torch.allclose(pv, per_view[..., None, None].expand(8, 3, 8, 8))
    r1 = render(d, a, cams, 4, 4, background="random", generator=torch.Generator().manual_seed(5)).rgb
    r2 = render(d, a, cams, 4, 4, background="random", generator=torch.Generator().manual_seed(5)).rgb
    assert torch.equal(r1, r2) and r1[:, :, 0, 0].std(0).min() > 0  # one colour per view, reproducible
    assert torch.equal(r1, r1[:, :, :1, :1].expand_as(r1))


def test_opacity_in_unit_interval_even_for_huge_density():
    g = torch.Generator().manual_seed(1)
    d = torch.rand(1, 1, 12, 12, 12, generator=g) * 1e4
    d[d < 5e3] = 0
    out = render(d, torch.rand(1, 3, 12, 12, 12, generator=g), canonical_views(), 16, 16, n_samples=32)
    assert out.opacity.min() >= 0 and out.opacity.max() <= 1 + 1e-6 and out.opacity.max() > 0.999
    assert torch.isfinite(out.rgb).all() and out.rgb.min() >= 0 and out.rgb.max() <= 1 + 1e-6


def _chairs(K=24, B=2, seed=0):
    """Two different box-union shapes as density = softplus(p) * mask, the network's parameterisation."""
    g = torch.Generator().manual_seed(seed)
    m = torch.zeros(B, 1, K, K, K)
    m[0, 0, 4:20, 4:20, 10:13] = 1   # seat
    m[0, 0, 4:7, 4:20, 13:22] = 1    # back
    m[0, 0, 4:6, 4:6, 2:10] = 1      # one leg
    if B > 1:
        m[1, 0, 8:16, 8:16, 3:21] = 1  # a column
    p = (torch.randn(B, 1, K, K, K, generator=g) * 2 + 2).requires_grad_()
    a = torch.rand(B, 3, K, K, K, generator=g).requires_grad_()
    return m, p, a


def test_optimised_path_equals_naive_path_values_and_gradients():
    m, p, a = _chairs()
    cams = sample_camera_groups(torch.Generator().manual_seed(2), 2, n_views=2)
    w_rgb = torch.rand(4, 3, 20, 20, generator=torch.Generator().manual_seed(3))
    res = []
    for skip in (False, True):
        p.grad = a.grad = None
        out = render(F.softplus(p) * m, a, cams, 20, 20, n_samples=48, stratified=True, background="random",
                     generator=torch.Generator().manual_seed(4), skip_empty=skip, chunk=100)
        ((out.rgb * w_rgb).sum() + out.opacity.pow(2).sum() + 0.1 * out.depth.sum()).backward()
        res.append((out.rgb, out.opacity, out.depth, p.grad.clone(), a.grad.clone()))
    assert res[0][1].max() > 0.9 and (res[0][1] < 1e-3).float().mean() > 0.2  # both hits and misses
    for x, y in zip(*res):
        assert torch.allclose(x, y, atol=1e-5, rtol=1e-5)
    assert res[0][3].abs().sum() > 0 and res[0][4].abs().sum() > 0


def test_batched_groups_render_their_own_shape():
    m, p, a = _chairs()
    d = (F.softplus(p) * m).detach()
    cams = sample_camera_groups(torch.Generator().manual_seed(6), 2, n_views=2)
    both = render(d, a.detach(), cams, 12, 12)
    for b in range(2):
        one = render(d[b:b + 1], a[b:b + 1].detach(), cams[2 * b:2 * b + 2], 12, 12)
        assert torch.allclose(both.rgb[2 * b:2 * b + 2], one.rgb, atol=1e-6)
    assert not torch.allclose(both.opacity[:2], render(d[1:], a[1:].detach(), cams[:2], 12, 12).opacity)


@pytest.mark.parametrize("skip_empty", [False, True])
def test_gradcheck_tiny_float64(skip_empty):
    K = 4
    m = torch.zeros(1, 1, K, K, K, dtype=torch.float64)
    m[0, 0, 1:3, 1:3, 1:4] = 1
    g = torch.Generator().manual_seed(0)
    p = torch.randn(1, 1, K, K, K, generator=g, dtype=torch.float64).requires_grad_()
    a = torch.rand(1, 3, K, K, K, generator=g, dtype=torch.float64).requires_grad_()
    cams = cameras_from_spherical([20, 35], [30, 150], 2.5, 35.0)

    def f(p, a):
        out = render(F.softplus(p) * 3 * m, a, cams, 3, 3, n_samples=12, background=torch.tensor([0.3, 0.6, 0.9]),
                     skip_empty=skip_empty, occupancy=m)
        return out.rgb, out.opacity, out.depth

    assert torch.autograd.gradcheck(f, (p, a), eps=1e-6, atol=1e-5)


def test_composite_is_the_written_out_alpha_compositing():
    g = torch.Generator().manual_seed(0)
    sigma, delta, c = torch.rand(3, 10, generator=g) * 5, torch.full((3, 1), 0.1), torch.rand(3, 10, 3, generator=g)
    w, op, rgb, _ = composite(sigma, delta, c)
    alpha = 1 - torch.exp(-sigma * delta)
    T = torch.cumprod(torch.cat([torch.ones(3, 1), 1 - alpha[:, :-1]], 1), 1)  # exclusive product
    assert torch.allclose(w, T * alpha, atol=1e-6) and torch.allclose(op, 1 - torch.prod(1 - alpha, 1), atol=1e-6)
    assert torch.allclose(rgb, (T * alpha)[..., None].mul(c).sum(1), atol=1e-6)


def test_sample_grid_matches_voxel_centre_convention():
    K = 8
    grid = torch.arange(K ** 3, dtype=torch.float32).reshape(1, K, K, K)
    ijk = torch.tensor([[0, 1, 2], [7, 3, 5], [4, 6, 0]])
    centres = -1 + (ijk + 0.5) * 2 / K
    vals = sample_grid(grid, centres)[:, 0]
    assert torch.equal(vals, grid[0, ijk[:, 0], ijk[:, 1], ijk[:, 2]])
    mid = sample_grid(grid, (centres[:1] + torch.tensor([[1.0 / K, 0, 0]])))[0, 0]  # half-way to x + 1
    assert mid == 0.5 * (grid[0, 0, 1, 2] + grid[0, 1, 1, 2])
    assert sample_grid(grid, torch.tensor([[1.5, 0.0, 0.0]]))[0, 0] == 0  # zero outside the box


def test_ray_box_intersect():
    o = torch.tensor([[3.0, 0, 0], [3.0, 3.0, 0], [0.0, 0, 0]])
    d = torch.tensor([[-1.0, 0, 0], [-1.0, 0, 0], [0.0, 0, 1.0]])
    near, far, hit = ray_box_intersect(o, d)
    assert hit.tolist() == [True, False, True]
    assert torch.allclose(near[[0, 2]], torch.tensor([2.0, 0.0]))
    assert torch.allclose(far[[0, 2]], torch.tensor([4.0, 1.0]))


def test_coarse_opacity_is_a_near_binary_silhouette():
    mask = box_grid(16, [((4, 12), (4, 12), (2, 14))])
    cams = canonical_views()
    op = render_coarse_opacity(mask, cams, 32, 32)
    assert op.shape == (4, 1, 32, 32)
    assert ((op < 0.02) | (op > 0.98)).float().mean() > 0.9
    ref = render(mask * 100.0, torch.ones(1, 3, 16, 16, 16), cams, 32, 32, skip_empty=False).opacity
    assert torch.allclose(op, ref, atol=1e-5)
    assert torch.allclose(render_coarse_opacity(mask[0, 0].bool().numpy(), cams, 32, 32), op)


def test_stratified_is_deterministic_given_a_generator():
    m, p, a = _chairs(K=16, B=1)
    d = (F.softplus(p) * m).detach()
    cams = canonical_views()

    def run(seed):
        return render(d, a.detach(), cams, 16, 16, n_samples=16, stratified=True,
                      generator=torch.Generator().manual_seed(seed)).rgb

    assert torch.equal(run(0), run(0)) and not torch.allclose(run(0), run(1))


def test_bad_input_raises_clear_errors():
    d, a = torch.ones(1, 1, 8, 8, 8), torch.ones(1, 3, 8, 8, 8)
    cams = canonical_views()
    with pytest.raises(ValueError, match="albedo must be"):
        render(d, torch.ones(1, 3, 4, 4, 4), cams, 4, 4)
    with pytest.raises(ValueError, match="equal groups"):
        render(torch.ones(3, 1, 8, 8, 8), torch.ones(3, 3, 8, 8, 8), cams, 4, 4)
    with pytest.raises(ValueError, match=">= 0"):
        render(-d, a, cams, 4, 4)
    with pytest.raises(ValueError, match="background"):
        render(d, a, cams, 4, 4, background="black")
    with pytest.raises(ValueError, match="density must be"):
        render(torch.ones(8, 8), a, cams, 4, 4)
    with pytest.raises(ValueError, match="outside `occupancy`"):
        render(d, a, cams, 4, 4, occupancy=torch.zeros(1, 1, 8, 8, 8))
    with pytest.raises(ValueError, match="binary"):
        render_coarse_opacity(d * 0.5, cams, 4, 4)
