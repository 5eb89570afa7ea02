"""Differentiable volume rendering of voxel density/albedo grids (paper §3.2, x_i = R(v_d, v_a; c_i)).

The volume-rendering equation (NeRF, Mildenhall et al. 2021) along a ray r(t) = o + t d,

    C(r) = int T(t) sigma(t) c(t) dt,   T(t) = exp(-int_near^t sigma(s) ds),

is discretised with S samples t_i and bin widths delta (alpha compositing):

    alpha_i = 1 - exp(-sigma_i delta),   T_i = exp(-sum_{j<i} sigma_j delta),   w_i = T_i alpha_i,
    rgb = sum_i w_i c_i + (1 - sum_i w_i) * background.

Grids follow :mod:`artdeco_lite.voxels` (indexed [x, y, z], spanning [-1, 1]^3, voxel centres at
``-1 + (i + 0.5) 2 / K``) and are sampled trilinearly with ``F.grid_sample(align_corners=False)``, which uses
exactly that voxel-centre convention, with zeros outside the grid. Cameras: :mod:`artdeco_lite.cameras`.

Deliberate departures from the official code (threestudio + nerfacc), all for a readable CPU renderer:

* S samples per ray between the ray's entry into and exit from the [-1, 1]^3 box (bin width
  ``(far - near) / S``), instead of a fixed step of 1.732 * 2 / 512; ``n_samples=256`` gives a similar step.
* Stratified jitter is one random offset per ray (as nerfacc's stratified marching), shared by its samples.
* ``background="random"`` draws one colour per *view*; the official code draws one per batch, with
  probability 0.5, and otherwise uses a small MLP on the view direction.

Speed (``skip_empty=True``; ``skip_empty=False`` is the plain dense reference): rays that miss the occupied
box are not marched, each ray only visits the index range of samples inside that box, the grid is only
sampled where a sample's trilinear cell holds an occupied voxel, and the kept samples of all rays are sampled
and composited at once (packed), with hand-written backwards (:mod:`artdeco_lite.raymarch`). Skipped samples
have sigma = 0 exactly, so the picture is the same and so are the gradients wrt albedo and wrt every voxel
inside ``occupancy`` (default ``density > 0``).

Normal maps (``normals=True``; the geometry the albedo render hides, shown to the prior): per sample the outward
normal n_i = -grad sigma / |grad sigma| of the trilinearly read density, by central differences over one fine
voxel (:func:`artdeco_lite.raymarch.density_normals`; the 6 density reads per sample are one 3-channel read of
the grid's central differences, the same numbers by linearity of trilinear reads). The official ART-DECO forward
difference points inward (+grad sigma); here n = -grad sigma, outward. The normals are composited with the albedo's
weights, as three more colour channels of the same compositing call, N = sum_i w_i n_i (not renormalised: a
half-transparent or flat-field pixel has |N| < 1), rotated into the **camera frame** of :mod:`artdeco_lite.cameras`
(OpenGL: x right, y up, z towards the viewer; a face looking at the camera is (0, 0, 1)) and mapped to RGB like
the albedo: normal = sum_i w_i (R^T n_i + 1) / 2 + (1 - opacity) * normal_background = (R^T N + opacity) / 2 + ...
The default normal background is **white**: no unit normal maps to (1, 1, 1) (the nearest, (1, 1, 1)/sqrt 3, is
(0.79, 0.79, 0.79)), so the silhouette is always visible, whereas (0.5, 0.5, 1) would hide the outline of every
face that looks at the camera; white is also the albedo render's default background.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .cameras import Cameras, get_rays
from .raymarch import density_gradient_grid, march_packed, ray_box_intersect, sample_features, sample_grid

__all__ = ["RenderOutput", "render", "render_coarse_opacity", "ray_box_intersect", "sample_grid",
           "composite"]

COARSE_DENSITY = 100.0  # official code: the coarse mask is rendered at density mask * 100


@dataclass
class RenderOutput:
    """rgb (V, 3, H, W) composited on the background; opacity (V, 1, H, W) = sum of weights (the
    "rendered mask" m_i of Eq. (2)); depth (V, 1, H, W) = sum_i w_i t_i, the expected distance from the
    camera centre (0 where nothing is hit; divide by opacity for the depth of the surface); normal (V, 3, H, W)
    in [0, 1], the camera-space normal map (n + 1) / 2 over its background, only with ``render(normals=True)``
    (else None; see the module docstring)."""

    rgb: torch.Tensor
    opacity: torch.Tensor
    depth: torch.Tensor
    normal: torch.Tensor | None = None


# --------------------------------------------------------------------------- building blocks
def composite(sigma, delta, color=None, t=None):
    """Alpha compositing along the last axis (the discrete volume-rendering equation).

    sigma : (R, S) densities; delta : (R, 1) or (R, S) bin widths; color : (R, S, 3) or None;
    t : (R, S) sample distances or None. Returns (weights (R, S), opacity (R,), rgb (R, 3) or None,
    depth (R,) or None).
    """
    sd = sigma * delta
    alpha = -torch.expm1(-sd)  # 1 - exp(-sigma delta)
    # exclusive cumulative sum: T_i = exp(-sum_{j<i} sigma_j delta_j), exactly (no cumprod round-off)
    trans = torch.exp(-torch.cat([torch.zeros_like(sd[:, :1]), sd[:, :-1].cumsum(-1)], dim=-1))
    w = trans * alpha
    rgb = None if color is None else (w[..., None] * color).sum(-2)
    depth = None if t is None else (w * t).sum(-1)
    return w, w.sum(-1), rgb, depth


def _as_batched(density, albedo):
    """Accept (B,1,K,K,K)+(B,3,K,K,K) or (K,K,K)+(K,K,K,3) (torch or numpy); return the batched pair."""
    def to_t(a):
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)) if isinstance(a, np.ndarray) else a

    density, albedo = to_t(density), to_t(albedo)
    if not isinstance(density, torch.Tensor):
        raise ValueError(f"density must be a torch tensor or numpy array; got {type(density).__name__}")
    if density.ndim == 3:
        density = density[None, None]
        if albedo is not None:
            if albedo.ndim != 4 or albedo.shape[-1] != 3:
                raise ValueError(f"with a (K,K,K) density, albedo must be (K,K,K,3); got {tuple(albedo.shape)}")
            albedo = albedo.permute(3, 0, 1, 2)[None]
    if density.ndim != 5 or density.shape[1] != 1 or not (density.shape[2] == density.shape[3] == density.shape[4]):
        raise ValueError(f"density must be (B,1,K,K,K) or (K,K,K); got {tuple(density.shape)}")
    if albedo is not None and (albedo.ndim != 5 or albedo.shape[1] != 3 or albedo.shape[0] != density.shape[0]
                               or albedo.shape[2:] != density.shape[2:]):
        raise ValueError(f"albedo must be (B,3,K,K,K) matching density {tuple(density.shape)}; "
                         f"got {tuple(albedo.shape)}")
    if not density.is_floating_point():
        density = density.float()
    if albedo is not None:
        albedo = albedo.to(density.dtype)
    return density, albedo


def _background(background, V, H, W, generator, like):
    """(V, 3, 1, 1) or (V, 3, H, W) background colour."""
    if background is None:
        return torch.ones(V, 3, 1, 1, dtype=like.dtype, device=like.device)
    if isinstance(background, str):
        if background != "random":
            raise ValueError(f"background must be None, a colour, (V,3), (V,3,H,W) or 'random'; got {background!r}")
        return torch.rand(V, 3, generator=generator).to(like)[..., None, None]
    bg = torch.as_tensor(background).to(like)
    if bg.shape == (3,):
        return bg.reshape(1, 3, 1, 1).expand(V, 3, 1, 1)
    if bg.shape == (V, 3):
        return bg[..., None, None]
    if bg.shape == (V, 3, H, W):
        return bg
    raise ValueError(f"background of shape {tuple(bg.shape)} does not fit (3,), ({V},3) or ({V},3,{H},{W})")


# --------------------------------------------------------------------------- per-shape marchers
def _march_dense(grid, o, d, jitter, n_samples, chunk, normals=False):
    """Reference path: every sample of every ray. grid (C,K,K,K) [c, x, y, z]; o, d (R,3) in (x,y,z); jitter (R,).

    Returns opacity (R,), features (R, C - 1 + 3 normals) or None (albedo, then the world normal), depth (R,)."""
    Cc = grid.shape[0] - 1 + 3 * bool(normals)
    grad_grid = density_gradient_grid(grid) if normals else None
    near, far, hit = ray_box_intersect(o, d)
    steps = torch.arange(n_samples, device=o.device).to(o.dtype)
    ops, rgbs, depths = [], [], []
    for s in range(0, o.shape[0], chunk):
        sl = slice(s, s + chunk)
        n0 = near[sl, None]
        delta = (far[sl, None] - n0).clamp(min=0.0) / n_samples  # (Rc, 1) bin width; 0 for rays that miss
        t = n0 + (steps + jitter[sl, None]) * delta  # (Rc, S) sample distances
        pts = o[sl, None] + t[..., None] * d[sl, None]  # (Rc, S, 3)
        sigma, color = sample_features(grid, pts.reshape(-1, 3), grad_grid)
        _, op, rgb, dep = composite(sigma.reshape(t.shape), delta, color.reshape(*t.shape, Cc) if Cc else None, t)
        ops.append(op), rgbs.append(rgb), depths.append(dep)
    return torch.cat(ops), (torch.cat(rgbs) if Cc else None), torch.cat(depths)


def _render_grids(grid, cameras, H, W, n_samples, stratified, generator, occupancy, skip_empty, chunk,
                  normals=False):
    """grid (B,C,K,K,K). Returns opacity (V,1,H,W), rgb (V,3,H,W) or None, depth (V,1,H,W), and the composited
    world normal N = sum_i w_i n_i (V,3,H,W) if ``normals`` (else None)."""
    B, C, K = grid.shape[0], grid.shape[1], grid.shape[-1]
    V = len(cameras)
    if V == 0 or V % B:
        raise ValueError(f"{V} cameras cannot be split into {B} equal groups (views must be B * n_views, "
                         f"group-major: group b renders shape b)")
    if n_samples < 1 or chunk < 1:
        raise ValueError(f"n_samples and chunk must be >= 1; got {n_samples}, {chunk}")
    cameras = cameras.to(grid.device)
    o, d = get_rays(cameras, H, W)
    o, d = o.reshape(B, -1, 3).to(grid.dtype), d.reshape(B, -1, 3).to(grid.dtype)
    if stratified:
        jitter = torch.rand(V * H * W, generator=generator).to(o).reshape(B, -1)
    else:
        jitter = torch.full((B, o.shape[1]), 0.5, dtype=o.dtype, device=o.device)
    occ = (grid[:, 0].detach() > 0 if occupancy is None else occupancy) if skip_empty else None
    res = [_march_dense(grid[b], o[b], d[b], jitter[b], n_samples, chunk, normals) if occ is None else
           march_packed(grid[b], o[b], d[b], jitter[b], n_samples, occ[b], chunk, normals) for b in range(B)]
    opacity = torch.cat([r[0] for r in res]).reshape(V, 1, H, W)
    depth = torch.cat([r[2] for r in res]).reshape(V, 1, H, W)
    feats = None if C == 1 and not normals else \
        torch.cat([r[1] for r in res]).reshape(V, H, W, -1).permute(0, 3, 1, 2)  # (V, C - 1 [+ 3], H, W)
    rgb = None if C == 1 else feats[:, :C - 1]
    return opacity, rgb, depth, (feats[:, -3:] if normals else None)


def _normal_map(n_world, opacity, cameras, bg):
    """Camera-space normal map in [0, 1]: n_world (V,3,H,W) = sum_i w_i n_i, opacity (V,1,H,W), bg (V,3,1|H,1|W).

    R = c2w[:3, :3] has the camera's right, up and back axes as columns, so n_cam = R^T n (OpenGL axes);
    sum_i w_i (R^T n_i + 1) / 2 = (R^T N + opacity) / 2 (rotation and mapping are linear, so they commute with the
    compositing sum), plus the background's remainder (1 - opacity) bg."""
    rot = cameras.c2w[:, :3, :3].to(n_world)
    n_cam = torch.einsum("vji,vjhw->vihw", rot, n_world)
    return 0.5 * (n_cam + opacity) + (1.0 - opacity) * bg


def _check_occupancy(occupancy, density):
    if occupancy is None:
        return None
    occ = torch.as_tensor(occupancy, device=density.device)
    if occ.ndim == 3:
        occ = occ[None, None]
    if occ.shape != density.shape:
        raise ValueError(f"occupancy must have the density's shape {tuple(density.shape)}; got {tuple(occ.shape)}")
    occ = occ[:, 0] > 0
    if ((density.detach()[:, 0] != 0) & ~occ).any():
        raise ValueError("density is non-zero outside `occupancy`; skipping those samples would change the render")
    return occ


# --------------------------------------------------------------------------- public API
def render(density, albedo, cameras: Cameras, H: int, W: int, n_samples: int = 64, stratified: bool = False,
           generator: torch.Generator | None = None, background=None, skip_empty: bool = True,
           chunk: int = 8192, occupancy=None, normals: bool = False, normal_background=None) -> RenderOutput:
    """Render density/albedo grids from ``cameras``: x_i = R(v_d, v_a; c_i) of paper §3.2.

    Parameters
    ----------
    density : (B, 1, K, K, K) >= 0 (network layout) or (K, K, K) (numpy-style layout), torch or numpy.
    albedo : (B, 3, K, K, K) in [0, 1], or (K, K, K, 3) with a (K, K, K) density.
    cameras : B * n_views views, group-major: views [b * n_views, (b + 1) * n_views) render shape b.
    H, W : image size.
    n_samples : S samples per ray between its entry into and exit from the [-1, 1]^3 box.
    stratified : one random offset per ray (training); otherwise bin midpoints (evaluation).
    generator : torch.Generator (CPU) for the jitter and the random background; None = global RNG.
    background : None (white), a (3,) colour, (V, 3) per view, (V, 3, H, W), or "random"
        (one uniform colour per view from ``generator``; drawn before the jitter).
    skip_empty : skip rays/samples in empty space (same picture, faster); False = dense reference path.
    chunk : rays marched at once (bounds the memory of the forward pass).
    occupancy : optional (B, 1, K, K, K) or (K, K, K) mask of the voxels that may be non-zero (e.g. the
        structure mask); default ``density > 0``. Gradients wrt density are exact inside it.
    normals : also render the camera-space normal map (one more 3-channel read per sample, equal to 6 density
        reads; see the module docstring). The random draws and the other outputs are those of ``normals=False``
        (bit for bit on the ``skip_empty`` path; to float rounding, ~1e-7, on the dense one).
    normal_background : the normal map's background, as ``background`` (default None = white); "random" is
        drawn after the jitter.

    Returns
    -------
    RenderOutput with rgb (V, 3, H, W), opacity (V, 1, H, W), depth (V, 1, H, W), and normal (V, 3, H, W) in
    [0, 1] if ``normals`` (else None).
    """
    density, albedo = _as_batched(density, albedo)
    if albedo is None:
        raise ValueError("render needs an albedo grid; use render_coarse_opacity for opacity only")
    if (density.detach() < 0).any():
        raise ValueError("density must be >= 0 (apply softplus/relu first)")
    occ = _check_occupancy(occupancy, density)
    V = len(cameras)
    bg = _background(background, V, H, W, generator, density)
    grid = torch.cat([density, albedo], dim=1)  # (B, 4, K, K, K): one trilinear lookup for all channels
    opacity, rgb, depth, n_world = _render_grids(grid, cameras, H, W, n_samples, stratified, generator, occ,
                                                 skip_empty, chunk, normals)
    out = RenderOutput(rgb + (1.0 - opacity) * bg, opacity, depth)
    if normals:
        nbg = _background(normal_background, V, H, W, generator, density)
        out.normal = _normal_map(n_world, opacity, cameras.to(density.device), nbg)
    return out


def render_coarse_opacity(mask, cameras: Cameras, H: int, W: int, density: float = COARSE_DENSITY,
                          n_samples: int = 64, stratified: bool = False, generator: torch.Generator | None = None,
                          skip_empty: bool = True, chunk: int = 8192) -> torch.Tensor:
    """Rendered mask m_hat_i of the coarse structure (paper Eq. (2)): the mask at a constant density.

    mask : (B, 1, K, K, K) or (K, K, K) in {0, 1}. Returns opacity (V, 1, H, W), near-binary at the
    official density of 100.
    """
    m, _ = _as_batched(mask, None)
    if ((m != 0) & (m != 1)).any():
        raise ValueError("mask must be binary (0/1)")
    opacity, _, _, _ = _render_grids(m * density, cameras, H, W, n_samples, stratified, generator, None,
                                     skip_empty, chunk)
    return opacity
