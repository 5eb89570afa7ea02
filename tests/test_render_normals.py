"""Normal maps from the density field (render(..., normals=True)): analytic shapes, background, fast == reference,
gradcheck, and normals=False unchanged."""
import math

import pytest
import torch
import torch.nn.functional as F

from artdeco_lite import raymarch
from artdeco_lite.cameras import cameras_from_spherical, get_rays, sample_camera_groups
from artdeco_lite.render import render


def coords(K):
    c = -1 + (torch.arange(K, dtype=torch.float32) + 0.5) * 2 / K
    return torch.meshgrid(c, c, c, indexing="ij")


def ball(K=32, r0=0.6, slope=100.0):
    """(1, 1, K, K, K) density slope * (r0 - r) inside the ball of radius r0 (smooth, so grad sigma is radial)."""
    X, Y, Z = coords(K)
    return (slope * (r0 - (X**2 + Y**2 + Z**2).sqrt())).clamp(min=0)[None, None]


def grey(d):
    return torch.full((d.shape[0], 3, *d.shape[2:]), 0.5)


def pixel_normals(out, bg=1.0):
    """Unit camera-space normals (V, 3, H, W) from the [0, 1] map: normal = (R^T N + opacity) / 2 + (1 - op) bg."""
    op = out.opacity
    return F.normalize((out.normal - (1 - op) * bg) * 2 - op, dim=1)


def angle_deg(a, b):
    return torch.rad2deg(torch.acos((a * b).sum(1).clamp(-1, 1)))


def central_difference_6_reads(grid, pts):
    """The definition: (sigma(p + h e) - sigma(p - h e)) / (2 h), h = 2 / K, of the trilinear read, per axis e."""
    h = 2.0 / grid.shape[-1]
    e = h * torch.eye(3, dtype=pts.dtype)
    return torch.stack([(raymarch.sample_grid(grid[:1], pts + e[k]) - raymarch.sample_grid(grid[:1], pts - e[k]))[:, 0]
                        for k in range(3)], 1) / (2 * h)


def test_gradient_grid_read_is_the_6_read_central_difference():
    g = torch.Generator().manual_seed(0)
    grid = torch.rand(4, 8, 8, 8, generator=g, dtype=torch.float64) * 5
    pts = torch.rand(500, 3, generator=g, dtype=torch.float64) * 2 - 1
    pts[:50] = pts[:50].sign() * (1 - torch.rand(50, 3, generator=g, dtype=torch.float64) * 0.2)  # near the faces
    pts[50, :] = torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)  # a corner
    G = raymarch.density_gradient_grid(grid)
    assert G.shape == (3, 10, 10, 10)
    assert torch.allclose(raymarch.sample_grid(G, pts / (1 + 2 / 8)), central_difference_6_reads(grid, pts),
                          atol=1e-10)


def test_sample_features_reads_sigma_albedo_and_the_outward_normal():
    d = ball()[0]
    grid = torch.cat([d, torch.rand(3, *d.shape[1:], generator=torch.Generator().manual_seed(1))])
    pts = torch.tensor([[0.4, 0.0, 0.0], [0.0, -0.3, 0.0], [0.2, 0.2, 0.2], [0.9, -1.0, 0.3]])
    sigma, color = raymarch.sample_features(grid, pts, raymarch.density_gradient_grid(grid))
    ref_sigma, ref_albedo = raymarch.sample_features(grid, pts)
    assert torch.equal(sigma, ref_sigma) and torch.equal(color[:, :3], ref_albedo)
    n = color[:, 3:]
    assert torch.allclose(n[:3], F.normalize(pts[:3], dim=1), atol=1e-2)  # radial, outward (-grad sigma)
    assert torch.allclose(n[:3].norm(dim=1), torch.ones(3), atol=1e-5)
    g = central_difference_6_reads(grid, pts)
    assert torch.allclose(n, -g / (g.square().sum(1, keepdim=True) + raymarch.NORMAL_EPS ** 2).sqrt(), atol=1e-5)
    flat = raymarch.density_gradient_grid(torch.full((1, 8, 8, 8), 3.0))
    assert raymarch.density_normals(flat, torch.zeros(1, 3)).abs().max() == 0  # a flat field has no normal


def test_ball_normals_are_radial():
    cams = cameras_from_spherical([15.0, 40.0], [30.0, 200.0], 3.0, 40.0)
    H = 49  # odd: the centre pixel's ray goes through the ball's centre
    out = render(ball(), grey(ball()), cams, H, H, n_samples=64, normals=True)
    assert out.normal.shape == (2, 3, H, H) and out.normal.min() >= 0 and out.normal.max() <= 1
    n = pixel_normals(out)
    # the centre pixel sees the ball's front: the camera-space normal is (0, 0, 1), RGB (0.5, 0.5, 1)
    assert angle_deg(n[:, :, H // 2, H // 2], torch.tensor([[0.0, 0, 1]])).max() < 1
    assert torch.allclose(out.normal[:, :, H // 2, H // 2], torch.tensor([[0.5, 0.5, 1.0]]), atol=0.01)
    # every covered pixel: the normal of the ball at the expected surface point o + (depth / opacity) d
    o, d = get_rays(cams, H, H)
    p = o + (out.depth / out.opacity.clamp(min=1e-6)).permute(0, 2, 3, 1) * d
    expect = torch.einsum("vji,vhwj->vihw", cams.c2w[:, :3, :3], F.normalize(p, dim=-1))
    cov = out.opacity[:, 0] > 0.99
    assert cov.sum() > 600 and angle_deg(n, expect)[cov].max() < 3
    # silhouette pixels: the normal's xy direction points away from the image centre
    rim = (out.opacity[:, 0] > 0.5) & (n[:, 2] < 0.5)
    j, i = torch.meshgrid(torch.arange(H) + 0.5 - H / 2, -(torch.arange(H) + 0.5 - H / 2), indexing="xy")
    radial = F.normalize(torch.stack([j, i]), dim=0)  # image-plane direction from the centre, y up
    cos_xy = (F.normalize(n[:, :2], dim=1) * radial).sum(1)
    assert rim.sum() > 50 and cos_xy[rim].min() > 0.98


TILTED = F.normalize(torch.tensor([1.0, 0.5, 0.3]), dim=0)


@pytest.mark.parametrize("skip_empty", [False, True])
@pytest.mark.parametrize("face, kind, tol", [(torch.tensor([1.0, 0, 0]), "binary", 0.1), (TILTED, "ramp", 1.5)])
def test_slab_normal_is_its_face_normal_in_camera_space(skip_empty, face, kind, tol):
    """Half space face . p < -0.1, outward normal ``face``: a binary one on voxel faces (exact), and a tilted
    one with a linear density ramp (trilinear reads of a linear field are exact; a binary tilted face would be a
    voxel staircase, whose normals are not the plane's)."""
    K = 32
    X, Y, Z = coords(K)
    depth = -0.1 - (face[0] * X + face[1] * Y + face[2] * Z)  # > 0 inside
    d = (200.0 * (depth > 0) if kind == "binary" else (100.0 * depth).clamp(min=0))[None, None]
    cams = cameras_from_spherical([25.0, -10.0], [35.0, -20.0], 3.0, 8.0)  # narrow views of the face only
    out = render(d, grey(d), cams, 16, 16, n_samples=128, normals=True, skip_empty=skip_empty)
    assert (out.opacity > 0.99).all()
    n_cam = torch.einsum("vji,j->vi", cams.c2w[:, :3, :3], face)[..., None, None]
    assert angle_deg(pixel_normals(out), n_cam).max() < tol
    assert torch.allclose(out.normal, (n_cam + 1).expand_as(out.normal) / 2, atol=0.01)  # and |N| ~ 1


def test_background_pixels_are_the_background_normal_colour():
    cams = cameras_from_spherical(10.0, [0.0, 90.0], 3.0, 60.0)
    bg = torch.tensor([0.1, 0.2, 0.3])
    for nbg, colour in ((None, torch.ones(3)), (bg, bg)):
        out = render(ball(r0=0.3), grey(ball()), cams, 24, 24, normals=True, normal_background=nbg)
        miss = out.opacity[:, 0] == 0
        assert miss.sum() > 100
        assert torch.equal(out.normal.permute(0, 2, 3, 1)[miss], colour.expand(int(miss.sum()), 3))


def _chairs(K=16):
    g = torch.Generator().manual_seed(0)
    m = torch.zeros(2, 1, K, K, K)
    m[0, 0, 3:13, 3:13, 7:9] = 1
    m[0, 0, 3:5, 3:13, 9:15] = 1
    m[1, 0, 5:11, 5:11, 2:14] = 1
    p = (torch.randn(2, 1, K, K, K, generator=g) * 2 + 2).requires_grad_()
    a = torch.rand(2, 3, K, K, K, generator=g).requires_grad_()
    return m, p, a


def test_packed_path_equals_dense_path_with_normals():
    m, p, a = _chairs()
    cams = sample_camera_groups(torch.Generator().manual_seed(2), 2, n_views=2)
    w = torch.rand(2, 4, 3, 16, 16, generator=torch.Generator().manual_seed(3))
    res = []
    for skip in (False, True):
        p.grad = a.grad = None
        out = render(F.softplus(p) * m, a, cams, 16, 16, n_samples=40, stratified=True, background="random",
                     generator=torch.Generator().manual_seed(4), skip_empty=skip, chunk=70, normals=True,
                     normal_background="random")
        ((out.rgb * w[0]).sum() + (out.normal * w[1]).sum() + out.opacity.sum()).backward()
        res.append((out.rgb, out.normal, out.opacity, out.depth, p.grad.clone(), a.grad.clone()))
    assert (res[0][2] < 1e-3).float().mean() > 0.2 and res[0][2].max() > 0.9
    for x, y in zip(*res):
        assert torch.allclose(x, y, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("skip_empty", [False, True])
def test_normals_false_is_unchanged_and_normals_true_keeps_the_other_outputs(skip_empty):
    m, p, a = _chairs()
    cams = sample_camera_groups(torch.Generator().manual_seed(5), 2, n_views=2)
    kw = dict(n_samples=32, stratified=True, background="random", skip_empty=skip_empty)
    runs = [render(F.softplus(p) * m, a, cams, 12, 12, generator=torch.Generator().manual_seed(6), normals=nm, **kw)
            for nm in (False, False, True)]
    assert runs[0].normal is None
    for f in ("rgb", "opacity", "depth"):
        assert torch.equal(getattr(runs[0], f), getattr(runs[1], f))
        # the packed path composites the normal as extra channels of the same call: bit-identical;
        # the dense path's sum over samples may round differently with 6 channels
        assert torch.allclose(getattr(runs[0], f), getattr(runs[2], f), atol=1e-6, rtol=0)
    # gradients of rgb are those of the normals=False call
    grads = []
    for nm in (False, True):
        p.grad = None
        out = render(F.softplus(p) * m, a, cams, 12, 12, generator=torch.Generator().manual_seed(6), normals=nm, **kw)
        out.rgb.square().sum().backward()
        grads.append(p.grad.clone())
    assert torch.allclose(*grads, atol=1e-6)


@pytest.mark.parametrize("skip_empty", [False, True])
def test_normal_map_gradcheck_tiny_float64(skip_empty):
    K = 4
    m = torch.zeros(1, 1, K, K, K, dtype=torch.float64)
    m[0, 0, 1:3, 1:3, 1:4] = 1
    p = torch.randn(1, 1, K, K, K, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = torch.full((1, 3, K, K, K), 0.5, dtype=torch.float64)
    cams = cameras_from_spherical([20, 35], [30, 150], 2.5, 35.0)

    def f(p):
        return render(F.softplus(p) * 3 * m, a, cams, 3, 3, n_samples=12, skip_empty=skip_empty, occupancy=m,
                      normals=True, normal_background=torch.tensor([0.3, 0.6, 0.9])).normal

    assert torch.autograd.gradcheck(f, (p.requires_grad_(),), eps=1e-6, atol=1e-5)
