"""Cameras: MVDream group sampling, the OpenGL c2w convention, rays vs projection, camera condition."""
import math

import pytest
import torch

from artdeco_lite.cameras import (Cameras, canonical_views, cameras_from_spherical, get_rays, intrinsics,
                                  look_at_c2w, mvdream_camera_condition, orbit_cameras, project_points,
                                  sample_camera_group, sample_camera_groups, sample_zoom_group, surface_points,
                                  view_condition)


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_group_shares_elevation_fovy_distance_and_is_90_degrees_apart():
    for seed in range(5):
        c = sample_camera_group(gen(seed))
        assert len(c) == 4
        for f in (c.elevation, c.fovy, c.distance):
            assert torch.all(f == f[0])
        gaps = torch.diff(c.azimuth)
        assert torch.allclose(gaps, torch.full((3,), 90.0), atol=1e-4)
        assert -180.0 <= c.azimuth[0] < -90.0  # (u + 0) / 4 * 360 - 180 with u in [0, 1)
        assert 0.0 <= c.elevation[0] <= 30.0
        assert math.radians(15) <= c.fovy[0] <= math.radians(60)
        scale = c.distance[0] * torch.tan(c.fovy[0] / 2)  # distance = U(0.8, 1.0) / tan(fovy / 2)
        assert 0.8 - 1e-5 <= scale <= 1.0 + 1e-5


def test_groups_are_group_major_and_independent():
    c = sample_camera_groups(gen(1), n_groups=3)
    assert len(c) == 12
    elev = c.elevation.reshape(3, 4)
    assert torch.all(elev == elev[:, :1])
    assert len(set(elev[:, 0].tolist())) == 3


def test_sampling_is_deterministic_given_a_generator():
    a, b, other = (sample_camera_groups(gen(s), 2) for s in (7, 7, 8))
    assert torch.equal(a.c2w, b.c2w) and torch.equal(a.azimuth, b.azimuth)
    assert not torch.allclose(a.c2w, other.c2w)


def test_c2w_is_opengl_look_at_with_z_up():
    c = cameras_from_spherical([0, 20, 45], [0, 90, 200], [3.0, 2.0, 1.5], 40.0)
    R, eye = c.c2w[:, :3, :3], c.positions
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(3), atol=1e-5)
    to_origin = torch.nn.functional.normalize(-eye, dim=-1)
    assert torch.allclose(-R[:, :, 2], to_origin, atol=1e-5)  # the camera looks along -z_cam, at the origin
    assert torch.all(R[:, 2, 1] > 0)  # y_cam (up) leans to world +z
    assert torch.allclose(R[:, 2, 0], torch.zeros(3), atol=1e-6)  # x_cam (right) is horizontal
    assert torch.allclose(eye[0], torch.tensor([3.0, 0, 0]), atol=1e-5)  # azimuth 0 = +x axis
    assert torch.allclose(eye[1], 2.0 * torch.tensor([0, math.cos(math.radians(20)), math.sin(math.radians(20))]),
                          atol=1e-5)
    assert torch.allclose(c.c2w[:, 3], torch.tensor([0, 0, 0, 1.0]).expand(3, 4))


def test_eval_cameras():
    c = canonical_views()
    assert torch.allclose(c.azimuth, torch.tensor([0.0, 90, 180, 270]))
    assert torch.allclose(c.distance, torch.full((4,), 3.0)) and torch.allclose(c.elevation, torch.full((4,), 15.0))
    assert torch.allclose(c.fovy, torch.full((4,), math.radians(40)))
    assert len(orbit_cameras(7, start_azimuth=10)) == 7
    assert torch.allclose(orbit_cameras(3, start_azimuth=10).azimuth, torch.tensor([10.0, 130, 250]))


def test_rays_are_unit_and_reproject_to_their_pixel_centres():
    c = cameras_from_spherical([10, 25], [30, 250], [2.5, 3.0], [40, 25])
    H, W = 6, 8
    o, d = get_rays(c, H, W)
    assert o.shape == d.shape == (2, H, W, 3)
    assert torch.allclose(d.norm(dim=-1), torch.ones(2, H, W), atol=1e-6)
    pts = (o + 1.7 * d)  # a point on each ray
    for v in range(2):
        uv = project_points(c[v], pts[v].reshape(-1, 3), H, W)[0].reshape(H, W, 2)
        jj, ii = torch.meshgrid(torch.arange(W) + 0.5, torch.arange(H) + 0.5, indexing="xy")
        assert torch.allclose(uv[..., 0], jj, atol=1e-4) and torch.allclose(uv[..., 1], ii, atol=1e-4)


def test_centre_ray_hits_origin_and_up_is_row_zero():
    c = cameras_from_spherical(20.0, 60.0, 3.0, 40.0)
    o, d = get_rays(c, 5, 5)
    centre = o[0, 2, 2] + 3.0 * d[0, 2, 2]
    assert torch.allclose(centre, torch.zeros(3), atol=1e-5)
    assert d[0, 0, 2, 2] > d[0, 4, 2, 2]  # the top row looks higher (world z) than the bottom row
    uv, depth = project_points(c, torch.tensor([[0.0, 0, 0.5], [0.0, 0, -0.5]]), 5, 5, return_depth=True)
    assert uv[0, 0, 1] < 2.5 < uv[0, 1, 1] and torch.all(depth > 0)


def test_intrinsics_agree_with_project_points():
    c = cameras_from_spherical([5, 15], [0, 120], 2.0, [30, 50])
    pts = torch.tensor([[0.2, -0.3, 0.1], [0.5, 0.5, -0.4]])
    Kmat = intrinsics(c.fovy, 32, 48)
    w2c = torch.linalg.inv(c.c2w)
    cam = torch.einsum("vij,nj->vni", w2c[:, :3, :3], pts) + w2c[:, None, :3, 3]
    cam = cam * torch.tensor([1.0, -1.0, -1.0])  # OpenGL -> OpenCV camera axes (y down, z forward)
    pix = torch.einsum("vij,vnj->vni", Kmat, cam)
    assert torch.allclose(pix[..., :2] / pix[..., 2:], project_points(c, pts, 32, 48), atol=1e-4)


def test_mvdream_condition_has_unit_translation():
    c = sample_camera_groups(gen(3), 2)
    cond = mvdream_camera_condition(c)
    assert cond.shape == (8, 16)
    m = cond.reshape(8, 4, 4)  # row-major flattening
    assert torch.allclose(m[:, :3, 3].norm(dim=-1), torch.ones(8), atol=1e-6)
    assert torch.allclose(m[:, :3, :3], c.c2w[:, :3, :3])
    assert torch.allclose(cond[:, 3], c.c2w[:, 0, 3] / c.distance, atol=1e-5)
    assert torch.allclose(cond[:, 12:], torch.tensor([0, 0, 0, 1.0]).expand(8, 4))


def test_indexing_concat_and_to():
    c = canonical_views()
    assert len(c[1]) == 1 and torch.equal(c[1].c2w[0], c.c2w[1])
    assert torch.equal(c[-1].azimuth, c.azimuth[3:])
    assert torch.equal(c[torch.tensor([3, 0])].azimuth, torch.tensor([270.0, 0.0]))
    cc = Cameras.cat([c, c[:2]])
    assert len(cc) == 6 and torch.equal(cc.c2w[4:], c.c2w[:2])
    assert cc.to("cpu").device.type == "cpu"


def test_bad_input_raises():
    with pytest.raises(ValueError, match="radians"):
        cameras_from_spherical(0, 0, 3.0, 200.0)  # fovy 200 deg converts to > pi
    with pytest.raises(ValueError, match="fovy"):
        Cameras(torch.eye(4)[None], torch.tensor([40.0]), torch.zeros(1), torch.zeros(1), torch.ones(1))
    with pytest.raises(ValueError, match="shape"):
        Cameras(torch.eye(4), torch.ones(1), torch.zeros(1), torch.zeros(1), torch.ones(1))
    with pytest.raises(ValueError, match="parallel"):
        look_at_c2w(torch.tensor([[0.0, 0, 2]]))
    with pytest.raises(ValueError, match="n_views"):
        sample_camera_group(gen(), n_views=0)
    with pytest.raises(ValueError, match="low <= high"):
        sample_camera_group(gen(), elevation_range=(30, 0))


# ------------------------------------------------------------------ zoom-in groups (geometry v2, issue 28)
def test_zoom_group_keeps_the_eyes_narrows_the_fovy_and_centres_the_point():
    point = torch.tensor([0.3, -0.2, 0.1])
    base = sample_camera_group(gen(5))
    z = sample_zoom_group(gen(5), point, zoom_range=(2.0, 3.0))  # same draws first: the same eyes and fovy
    assert len(z) == 4 and torch.allclose(z.positions, base.positions)
    ratio = torch.tan(base.fovy / 2) / torch.tan(z.fovy / 2)
    assert torch.allclose(ratio, ratio[0].expand(4)) and 2.0 <= float(ratio[0]) <= 3.0  # one zoom per group
    assert torch.equal(z.look_at, point.expand(4, 3))
    uv = project_points(z, point[None], 32, 32)[:, 0]
    assert torch.allclose(uv, torch.full_like(uv, 16.0), atol=1e-3)  # the point is at every view's centre
    d = torch.diff(z.azimuth) % 360
    assert torch.allclose(d, torch.full_like(d, 90.0))  # MVDream's layout kept
    vc = view_condition(z)
    assert vc.shape == (4, 4) and torch.equal(vc[:, 0], z.fovy) and torch.equal(vc[:, 1:], z.look_at)
    with pytest.raises(ValueError, match="zoom_range"):
        sample_zoom_group(gen(), point, zoom_range=(0.5, 2.0))


def test_look_at_survives_indexing_concatenation_and_defaults_to_the_origin():
    plain, zoom = sample_camera_group(gen(1)), sample_zoom_group(gen(2), torch.tensor([0.5, 0.0, 0.0]))
    assert plain.look_at is None and torch.equal(view_condition(plain)[:, 1:], torch.zeros(4, 3))
    both = Cameras.cat([plain, zoom])
    assert torch.equal(both.look_at[:4], torch.zeros(4, 3)) and torch.equal(both.look_at[4:], zoom.look_at)
    assert torch.equal(both[5].look_at, zoom.look_at[1:2]) and both.to("cpu").look_at is not None
    with pytest.raises(ValueError, match="look_at"):
        Cameras(plain.c2w, plain.fovy, plain.elevation, plain.azimuth, plain.distance, torch.zeros(3, 3))


def test_surface_points_are_the_shell_of_a_cube():
    v = torch.zeros(8, 8, 8, dtype=torch.bool)
    v[2:6, 2:6, 2:6] = True
    pts = surface_points(v)
    assert pts.shape == (64 - 8, 3)  # the 2^3 inner voxels are not surface
    assert float(pts.abs().max()) == 0.375 and float(pts.abs().min()) == 0.125  # centres -1 + (i + 0.5) / 4
    full = surface_points(torch.ones(4, 4, 4, dtype=torch.bool))
    assert len(full) == 56  # outside the grid counts as empty: the full grid's border is surface
    with pytest.raises(ValueError, match="non-empty"):
        surface_points(torch.zeros(4, 4, 4, dtype=torch.bool))
