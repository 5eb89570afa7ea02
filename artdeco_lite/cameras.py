"""Cameras for multi-view rendering: MVDream-style sampling, eval orbits, rays, projection.

Convention (keep it everywhere)
-------------------------------
* **World frame = voxel frame**: the grid spans ``[-1, 1]^3`` (see :mod:`artdeco_lite.voxels`), **z is up**.
* Cameras sit on a sphere around the origin and look at it. A camera at elevation ``e`` and azimuth
  ``a`` (degrees) and distance ``d`` is at ``d * (cos e cos a, cos e sin a, sin e)``; azimuth 0 puts the
  camera on the +x axis (threestudio's "front" view, so a shape's front should face +x), azimuth 90 on +y.
* ``c2w`` (camera-to-world, ``(V, 4, 4)``) follows the **OpenGL / threestudio** convention: its columns are
  the camera axes in world coordinates, ``x_cam`` = right, ``y_cam`` = up, ``z_cam`` = backwards (the camera
  looks along ``-z_cam``), and the last column is the camera centre.
* ``fovy`` is the *vertical* field of view in **radians** (the sampling functions take degrees, like the
  official configs). Pixels are square; pixel ``(row i, col j)`` has its centre at ``(j + 0.5, i + 0.5)``;
  row 0 is the top of the image.
* **Zoom-in groups** (:func:`sample_zoom_group`, a DEPARTURE for the toy prior v2): the 4 views of an
  official group keep their eyes but look at one point of the shape's surface with a 2-3x narrower fovy, so the
  prior's 32 px see the fine voxels. ``Cameras.look_at`` records that point (None = the origin, every other
  sampler); :func:`view_condition` gives the prior (fovy, look-at).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch

__all__ = [
    "Cameras",
    "look_at_c2w",
    "cameras_from_spherical",
    "sample_camera_group",
    "sample_camera_groups",
    "orbit_cameras",
    "canonical_views",
    "intrinsics",
    "get_rays",
    "mvdream_camera_condition",
    "project_points",
    "sample_zoom_group",
    "surface_points",
    "view_condition",
]


@dataclass
class Cameras:
    """A batch of ``V`` pinhole cameras (see the module docstring for the convention).

    Attributes
    ----------
    c2w : (V, 4, 4) float32 camera-to-world matrices (OpenGL convention).
    fovy : (V,) vertical field of view, radians.
    elevation : (V,) degrees.
    azimuth : (V,) degrees.
    distance : (V,) distance of the camera centre from the origin.
    look_at : (V, 3) the world point each view looks at, or None = the origin (all but zoom-in groups).
    """

    c2w: torch.Tensor
    fovy: torch.Tensor
    elevation: torch.Tensor
    azimuth: torch.Tensor
    distance: torch.Tensor
    look_at: torch.Tensor | None = None

    def __post_init__(self):
        if self.c2w.ndim != 3 or self.c2w.shape[1:] != (4, 4):
            raise ValueError(f"c2w must have shape (V, 4, 4); got {tuple(self.c2w.shape)}")
        v = self.c2w.shape[0]
        for name in ("fovy", "elevation", "azimuth", "distance"):
            t = getattr(self, name)
            if t.shape != (v,):
                raise ValueError(f"{name} must have shape ({v},) to match c2w; got {tuple(t.shape)}")
        if self.look_at is not None and tuple(self.look_at.shape) != (v, 3):
            raise ValueError(f"look_at must have shape ({v}, 3) to match c2w (or be None); got "
                             f"{tuple(self.look_at.shape)}")
        if (self.fovy <= 0).any() or (self.fovy >= math.pi).any():
            raise ValueError("fovy must be in (0, pi) radians; did you pass degrees?")

    def __len__(self) -> int:
        return self.c2w.shape[0]

    def __getitem__(self, idx) -> "Cameras":
        """Select views with an int, a slice, an index tensor or a bool mask; always returns ``Cameras``."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1) if idx != -1 else slice(-1, None)
        return Cameras(self.c2w[idx], self.fovy[idx], self.elevation[idx], self.azimuth[idx], self.distance[idx],
                       None if self.look_at is None else self.look_at[idx])

    def to(self, device) -> "Cameras":
        return Cameras(*(getattr(self, f).to(device) for f in self._fields()),
                       None if self.look_at is None else self.look_at.to(device))

    @property
    def targets(self) -> torch.Tensor:
        """(V, 3) the points looked at: ``look_at``, or zeros (the origin) where it is None."""
        return self.look_at if self.look_at is not None else torch.zeros(len(self), 3, device=self.device)

    @property
    def device(self) -> torch.device:
        return self.c2w.device

    @property
    def positions(self) -> torch.Tensor:
        """(V, 3) camera centres in world coordinates."""
        return self.c2w[:, :3, 3]

    @staticmethod
    def _fields():
        return ("c2w", "fovy", "elevation", "azimuth", "distance")

    @staticmethod
    def cat(cams: Sequence["Cameras"]) -> "Cameras":
        """Concatenate several camera batches along the view axis."""
        if len(cams) == 0:
            raise ValueError("Cameras.cat needs at least one Cameras object")
        look_at = None if all(c.look_at is None for c in cams) else torch.cat([c.targets for c in cams])
        return Cameras(*(torch.cat([getattr(c, f) for c in cams]) for f in Cameras._fields()), look_at)


# --------------------------------------------------------------------------- construction
def look_at_c2w(eye: torch.Tensor, target: torch.Tensor | None = None, up: torch.Tensor | None = None) -> torch.Tensor:
    """OpenGL camera-to-world matrices for cameras at ``eye`` looking at ``target``.

    Parameters
    ----------
    eye : (V, 3) camera centres.
    target : (V, 3) or (3,) points looked at (default: the origin).
    up : (3,) or (V, 3) world up (default: +z). Must not be parallel to the viewing direction.

    Returns
    -------
    (V, 4, 4) matrices with columns (right, up, back, eye).
    """
    eye = torch.as_tensor(eye, dtype=torch.float32)
    if eye.ndim != 2 or eye.shape[1] != 3:
        raise ValueError(f"eye must have shape (V, 3); got {tuple(eye.shape)}")
    target = torch.zeros(3) if target is None else torch.as_tensor(target, dtype=torch.float32)
    up = torch.tensor([0.0, 0.0, 1.0]) if up is None else torch.as_tensor(up, dtype=torch.float32)
    forward = torch.nn.functional.normalize(target - eye, dim=-1)  # (V, 3) viewing direction
    right = torch.linalg.cross(forward, up.expand_as(forward), dim=-1)
    if (right.norm(dim=-1) < 1e-6).any():
        raise ValueError("look_at_c2w: the up vector is parallel to the viewing direction (elevation +-90 deg?)")
    right = torch.nn.functional.normalize(right, dim=-1)
    cam_up = torch.linalg.cross(right, forward, dim=-1)
    c2w = torch.zeros(eye.shape[0], 4, 4)
    c2w[:, :3, 0], c2w[:, :3, 1], c2w[:, :3, 2], c2w[:, :3, 3] = right, cam_up, -forward, eye
    c2w[:, 3, 3] = 1.0
    return c2w


def cameras_from_spherical(elevation, azimuth, distance, fovy_deg) -> Cameras:
    """Cameras looking at the origin from spherical coordinates (degrees); all inputs broadcast to (V,)."""
    elev, azim, dist, fovy = torch.broadcast_tensors(
        *(torch.as_tensor(a, dtype=torch.float32).reshape(-1) for a in (elevation, azimuth, distance, fovy_deg))
    )
    e, a = torch.deg2rad(elev), torch.deg2rad(azim)
    eye = dist[:, None] * torch.stack([e.cos() * a.cos(), e.cos() * a.sin(), e.sin()], dim=-1)
    return Cameras(look_at_c2w(eye), torch.deg2rad(fovy), elev.clone(), azim.clone(), dist.clone())


def _uniform(generator: torch.Generator, lo: float, hi: float, n: int = 1) -> torch.Tensor:
    if hi < lo:
        raise ValueError(f"range must be (low, high) with low <= high; got ({lo}, {hi})")
    return lo + (hi - lo) * torch.rand(n, generator=generator)


def sample_camera_group(
    generator: torch.Generator,
    n_views: int = 4,
    elevation_range: tuple[float, float] = (0.0, 30.0),
    fovy_range: tuple[float, float] = (15.0, 60.0),
    distance_scale_range: tuple[float, float] = (0.8, 1.0),
) -> Cameras:
    """One MVDream camera group (official ``random_multiview.py`` sampling).

    The ``n_views`` views share one elevation ~ U(elevation_range) deg, one fovy ~ U(fovy_range) deg and
    one distance ``U(distance_scale_range) / tan(fovy / 2)`` (so the object fills a similar part of the
    image whatever the fovy); azimuths are ``(u + i) / n * 360 - 180`` deg with one ``u ~ U(0, 1)``,
    i.e. evenly spaced (90 deg apart for 4 views) with a random phase.
    """
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1; got {n_views}")
    elev = _uniform(generator, *elevation_range)
    fovy = _uniform(generator, *fovy_range)
    dist = _uniform(generator, *distance_scale_range) / torch.tan(torch.deg2rad(fovy) / 2)
    u = torch.rand(1, generator=generator)
    azim = (u + torch.arange(n_views)) / n_views * 360.0 - 180.0
    return cameras_from_spherical(elev, azim, dist, fovy)


def sample_camera_groups(generator: torch.Generator, n_groups: int, n_views: int = 4, **kwargs) -> Cameras:
    """``n_groups`` independent groups from :func:`sample_camera_group`, group-major: (n_groups * n_views) views."""
    if n_groups < 1:
        raise ValueError(f"n_groups must be >= 1; got {n_groups}")
    return Cameras.cat([sample_camera_group(generator, n_views, **kwargs) for _ in range(n_groups)])


def sample_zoom_group(generator: torch.Generator, look_at: torch.Tensor, n_views: int = 4,
                      zoom_range: tuple[float, float] = (2.0, 3.0), **kwargs) -> Cameras:
    """A zoom-in group (DEPARTURE; MVDream-threestudio's unused ``zoom_range`` narrows the fovy around the
    origin, this one around a part): an official group (:func:`sample_camera_group`, ``kwargs``), whose views keep
    their eyes but look at the world point ``look_at`` (3,) with ``tan(fovy / 2)`` divided by a zoom z ~
    U(zoom_range), shared by the group (so a part appears z times larger). MVDream's layout (4 views, 90 deg apart
    in azimuth, one elevation) is kept; the ``elevation``/``azimuth``/``distance`` fields stay the eyes' (seen from
    the origin) and ``look_at`` records the point, (n_views, 3)."""
    if not zoom_range[0] >= 1.0:
        raise ValueError(f"zoom_range must be (low, high) with 1 <= low <= high; got {zoom_range}")
    base = sample_camera_group(generator, n_views, **kwargs)
    zoom = _uniform(generator, *zoom_range)
    target = torch.as_tensor(look_at, dtype=torch.float32).reshape(1, 3).expand(n_views, 3).clone()
    fovy = 2 * torch.atan(torch.tan(base.fovy / 2) / zoom)
    return Cameras(look_at_c2w(base.positions, target), fovy, base.elevation, base.azimuth, base.distance, target)


def surface_points(voxels: torch.Tensor) -> torch.Tensor:
    """World centres (P, 3) of the surface voxels of a binary grid (K, K, K), indexed [x, y, z] like
    :mod:`artdeco_lite.voxels`: the occupied voxels with an empty voxel among their 26 neighbours (outside the grid
    counts as empty). Where the detail a zoom-in group should look at lies."""
    occ = torch.as_tensor(voxels).bool()
    if occ.ndim != 3 or not occ.any():
        raise ValueError(f"voxels must be a non-empty (K, K, K) grid; got shape {tuple(occ.shape)}")
    pad = torch.nn.functional.pad(occ[None, None].float(), (1,) * 6)  # outside the grid = empty
    inner = -torch.nn.functional.max_pool3d(-pad, 3, stride=1, padding=0)[0, 0] > 0  # all 26 neighbours occupied
    idx = (occ & ~inner).nonzero()  # never empty: the border of the occupied box is surface
    return -1.0 + (idx.float() + 0.5) * 2.0 / occ.shape[0]


def view_condition(cameras: Cameras) -> torch.Tensor:
    """The toy prior v2's view condition beside MVDream's c2w: (V, 4) = (fovy in radians, look-at x, y, z); the
    look-at is 0 for every group but zoom-in groups. MVDream's flattened c2w carries neither."""
    return torch.cat([cameras.fovy[:, None], cameras.targets], dim=1)


def orbit_cameras(n: int, elevation: float = 15.0, distance: float = 3.0, fovy: float = 40.0,
                  start_azimuth: float = 0.0) -> Cameras:
    """``n`` fixed evaluation cameras evenly spaced in azimuth (official eval: distance 3, fovy 40, elev 15)."""
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    return cameras_from_spherical(elevation, start_azimuth + torch.arange(n) * 360.0 / n, distance, fovy)


def canonical_views(elevation: float = 15.0, distance: float = 3.0, fovy: float = 40.0) -> Cameras:
    """The four eval views at azimuths 0, 90, 180, 270 deg."""
    return orbit_cameras(4, elevation, distance, fovy, 0.0)


# --------------------------------------------------------------------------- rays & projection
def intrinsics(fovy: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """(V, 3, 3) pinhole intrinsics ``[[f, 0, W/2], [0, f, H/2], [0, 0, 1]]`` with ``f = H / (2 tan(fovy/2))``."""
    fovy = torch.as_tensor(fovy, dtype=torch.float32).reshape(-1)
    f = 0.5 * H / torch.tan(fovy / 2)
    K = torch.zeros(fovy.shape[0], 3, 3, device=fovy.device)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = f, f, W / 2, H / 2, 1.0
    return K


def get_rays(cameras: Cameras, H: int, W: int) -> tuple[torch.Tensor, torch.Tensor]:
    """World-space rays through pixel centres.

    Returns
    -------
    origins : (V, H, W, 3) camera centres.
    directions : (V, H, W, 3) unit directions.
    """
    if H < 1 or W < 1:
        raise ValueError(f"H and W must be positive; got {H}, {W}")
    dev = cameras.device
    f = 0.5 * H / torch.tan(cameras.fovy / 2)  # (V,)
    j = torch.arange(W, device=dev, dtype=torch.float32) + 0.5
    i = torch.arange(H, device=dev, dtype=torch.float32) + 0.5
    x = (j[None, None, :] - W / 2) / f[:, None, None]  # (V, 1, W)
    y = -(i[None, :, None] - H / 2) / f[:, None, None]  # (V, H, 1); row 0 is the top
    d_cam = torch.stack(torch.broadcast_tensors(x, y, -torch.ones_like(x)), dim=-1)  # (V, H, W, 3)
    dirs = torch.einsum("vij,vhwj->vhwi", cameras.c2w[:, :3, :3], d_cam)
    dirs = torch.nn.functional.normalize(dirs, dim=-1)
    origins = cameras.c2w[:, None, None, :3, 3].expand_as(dirs)
    return origins, dirs


def project_points(cameras: Cameras, pts: torch.Tensor, H: int, W: int, return_depth: bool = False):
    """Project world points into every view.

    Parameters
    ----------
    pts : (N, 3) world points.

    Returns
    -------
    uv : (V, N, 2) pixel coordinates, ``uv[..., 0]`` = column (x, right), ``uv[..., 1]`` = row (down);
        the centre of pixel (row i, col j) is (j + 0.5, i + 0.5), matching :func:`get_rays`.
    depth : (V, N) distance in front of the camera along its viewing axis (only if ``return_depth``).
    """
    pts = torch.as_tensor(pts, dtype=torch.float32, device=cameras.device)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts must have shape (N, 3); got {tuple(pts.shape)}")
    w2c = torch.linalg.inv(cameras.c2w)  # (V, 4, 4)
    p = torch.einsum("vij,nj->vni", w2c[:, :3, :3], pts) + w2c[:, None, :3, 3]  # (V, N, 3) camera coords
    depth = -p[..., 2]
    f = (0.5 * H / torch.tan(cameras.fovy / 2))[:, None]
    uv = torch.stack([W / 2 + f * p[..., 0] / depth, H / 2 - f * p[..., 1] / depth], dim=-1)
    return (uv, depth) if return_depth else uv


def mvdream_camera_condition(cameras) -> torch.Tensor:
    """MVDream's camera embedding input: c2w with its translation scaled to unit length, flattened row-major.

    ``cameras``: a :class:`Cameras` or a (V, 4, 4) camera-to-world tensor. Returns (V, 16).
    (MVDream ``normalize_camera``; the official guidance uses the "rotation" condition.)
    """
    c2w = cameras.c2w if hasattr(cameras, "c2w") else cameras
    if not torch.is_tensor(c2w) or c2w.dim() != 3 or tuple(c2w.shape[1:]) != (4, 4):
        raise ValueError(f"c2w must have shape (N, 4, 4); got {tuple(getattr(c2w, 'shape', ()))}")
    c = c2w.float().clone()
    t = c[:, :3, 3]
    c[:, :3, 3] = t / (t.norm(dim=-1, keepdim=True) + 1e-8)
    return c.reshape(-1, 16)
