"""Evaluation metrics of the ART-DECO supplementary ("Evaluation metrics").

Structure consistency (Strict-IoU, Loose-IoU; DECOR-GAN ``evalAE.py``)::

    v'  = maxpool_{K/k}( v_d > 30 )                 # voxelize the density at 30, pool down to k^3
    Strict-IoU = |v & v'|_1 / |v | v'|_1            # supplementary, Strict-IoU equation
    Loose-IoU  = |v & v'|_1 / |v|_1                 # supplementary, Loose-IoU equation

``v`` is the coarse input (k, k, k), ``v_d`` the detailizer's density (K, K, K) in units of 1/length
in the [-1, 1]^3 frame (see :mod:`artdeco_lite.voxels`). A fine voxel is occupied iff its density is
**strictly greater** than the threshold (density exactly 30 is empty), as in ``density > threshold``
of threestudio's isosurface code.

Detail figures (a departure: not in the paper, whose CLIP score and Render-FID with real networks are
assumed to see texture; the toy judge alone was once fooled by palette). Computed from rendered views
and from the density, they tell a style's detail from its mean colour painted on the coarse shape:

* :func:`texture_energy` -- mean square of ``Y - G_sigma * Y`` (luminance minus its Gaussian blur, sigma 2 px at
  32 px: the band of 3-13 px periods where the toy styles' features live) over the *eroded* silhouette;
* :func:`band_energies` / :func:`texture_period` -- a difference-of-Gaussians spectrum of the luminance and its
  energy-weighted dominant period in pixels (many thin stripes ~4 px; two broad bands ~15 px);
* :func:`carved_fraction` -- ``1 - |(v_d > 30) & up(v)| / |up(v)|``: how much of the nearest-upsampled coarse
  shape the detail removed (grooves, rounded edges, pits);
* :func:`view_consistency` -- how much the texture energy and the mean luminance change between the canonical
  views (a multi-view prior should give one consistent texture; a single-view one can paint each view its own way,
  the Janus problem of Fig. 7, "ablation_diffusion_model");
* :func:`surface_detail` -- exposed voxel faces per occupied voxel of ``v_d > 30``, relative to the same for
  ``up(v)``, minus 1: 0 for the coarse shape itself, > 0 for grooves / bumps.

Fidelity to the truth (colour both ways, and a geometry figure that colour noise cannot meet):
:mod:`artdeco_lite.fidelity`, on the un-composited :func:`surface_colours` of rendered views.

Rendering metrics: the paper uses CLIP score and Render-FID with real CLIP / Stable Diffusion; this
project replaces them by the toy judge's analogues, :func:`artdeco_lite.toy.judge.style_score` and
:func:`artdeco_lite.toy.judge.render_fid` (the method's modules never import the toy world).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from .voxels import downsample_max, upsample_nearest, validate_voxels

__all__ = ["OCCUPANCY_THRESHOLD", "StructureScores", "binarize", "voxelize_density", "strict_iou", "loose_iou",
           "structure_scores", "TEXTURE_SIZE", "TEXTURE_SIGMA", "BAND_SIGMAS", "texture_energy", "band_energies",
           "band_periods", "texture_period", "carved_fraction", "grown_fraction", "surface_detail", "gaussian_blur",
           "view_consistency", "albedo_saturation", "surface_colours"]

OCCUPANCY_THRESHOLD = 30.0  # supplementary, Strict-IoU: "voxelize the density field using a threshold value of 30"
TEXTURE_SIZE = 32  # image side the texture figures are measured at (the toy prior's resolution)
TEXTURE_SIGMA = 2.0  # Gaussian of the texture high-pass, px at TEXTURE_SIZE (passes 89% of a 6 px period, 27% of 16 px)
BAND_SIGMAS = (0.5, 1.0, 2.0, 4.0, 8.0)  # DoG band edges, px at TEXTURE_SIZE (band peaks at 3.3, 6.5, 13, 26 px)
_SILHOUETTE_OPACITY = 0.5  # a pixel is inside the silhouette if its rendered opacity exceeds this


class StructureScores(NamedTuple):
    strict_iou: float  # |v & v'| / |v | v'|
    loose_iou: float  # |v & v'| / |v|


def _check_density(density, name: str = "density") -> np.ndarray:
    d = np.asarray(density)
    if d.ndim != 3 or len(set(d.shape)) != 1 or d.shape[0] == 0:
        raise ValueError(f"{name} must be a cubic 3D array (K, K, K) indexed [x, y, z]; got shape {d.shape}")
    if not np.issubdtype(d.dtype, np.number) and d.dtype != bool:
        raise ValueError(f"{name} must be numeric; got dtype {d.dtype}")
    if np.issubdtype(d.dtype, np.floating) and not np.isfinite(d).all():
        raise ValueError(f"{name} contains NaN or inf")
    return d


def binarize(density, threshold: float = OCCUPANCY_THRESHOLD) -> np.ndarray:
    """Occupancy of a density grid: ``density > threshold`` (strict). (K, K, K) -> bool (K, K, K)."""
    return _check_density(density) > float(threshold)


def voxelize_density(density, k: int, threshold: float = OCCUPANCY_THRESHOLD) -> np.ndarray:
    """``v'`` of the supplementary: binarize at ``threshold``, then max-pool (K, K, K) down to (k, k, k)."""
    occ = binarize(density, threshold)
    K = occ.shape[0]
    if int(k) != k or k < 1 or K % k:
        raise ValueError(f"density resolution K={K} is not a multiple of the coarse resolution k={k}")
    return downsample_max(occ, K // int(k))


def structure_scores(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> StructureScores:
    """Strict-IoU and Loose-IoU of a detailed density against its coarse input.

    Parameters
    ----------
    density : array_like float, (K, K, K), K a multiple of k
        Detailed density v_d (1/length units).
    coarse : array_like bool or 0/1, (k, k, k), not empty
        The coarse input v.
    threshold : float
        Occupancy threshold (paper: 30); a fine voxel is occupied iff ``density > threshold``.

    Returns
    -------
    StructureScores(strict_iou, loose_iou), floats in [0, 1].
    """
    v = validate_voxels(coarse, name="coarse")  # non-empty, so |v| >= 1 and |v | v'| >= 1
    v_prime = voxelize_density(density, v.shape[0], threshold)
    inter = np.count_nonzero(v & v_prime)
    union = np.count_nonzero(v | v_prime)
    return StructureScores(inter / union, inter / np.count_nonzero(v))


def strict_iou(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Strict-IoU = |v & v'| / |v | v'| (see :func:`structure_scores`)."""
    return structure_scores(density, coarse, threshold).strict_iou


def loose_iou(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Loose-IoU = |v & v'| / |v|: the share of coarse voxels that the detailed shape fills (see structure_scores)."""
    return structure_scores(density, coarse, threshold).loose_iou


# --------------------------------------------------------------------------- texture (rendered views)
def _image_pair(images, opacity) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate views: images (N, 3, H, W) and opacity (N, 1, H, W) or (N, H, W), torch or numpy, finite, N >= 1
    -> float32 CPU tensors (N, 3, H, W), (N, 1, H, W)."""
    x = torch.as_tensor(np.asarray(images) if not isinstance(images, torch.Tensor) else images).detach().float().cpu()
    a = torch.as_tensor(np.asarray(opacity) if not isinstance(opacity, torch.Tensor) else opacity).detach().float().cpu()
    if a.ndim == 3:
        a = a[:, None]
    if x.ndim != 4 or x.shape[1] != 3 or a.shape != (x.shape[0], 1) + x.shape[2:] or x.shape[0] == 0:
        raise ValueError(f"need images (N, 3, H, W) in [0, 1] and opacity (N, 1, H, W) or (N, H, W), N >= 1; "
                         f"got {tuple(x.shape)} and {tuple(a.shape)}")
    if not (torch.isfinite(x).all() and torch.isfinite(a).all()):
        raise ValueError("images or opacity contain NaN or inf")
    return x, a


def _uncomposite(x: torch.Tensor, a: torch.Tensor, background) -> tuple[torch.Tensor, torch.Tensor]:
    """The *un-composited* colour ``(rgb - (1 - opacity) background) / opacity`` of views x (N, 3, H, W) with
    opacity a (N, 1, H, W), clamped to [0, 1] and zero outside the silhouette, and the silhouette
    ``opacity > 0.5`` (N, 1, H, W) float 0/1: partly covered edge pixels and semi-transparent surfaces do not mix
    the background in."""
    inside = (a > _SILHOUETTE_OPACITY).float()
    bg = torch.as_tensor(background, dtype=torch.float32).reshape(-1)
    if bg.numel() not in (1, 3):
        raise ValueError(f"background must be a grey level or an RGB colour; got {background!r}")
    return ((x - (1 - a) * bg.view(1, -1, 1, 1)) / a.clamp(min=_SILHOUETTE_OPACITY)).clamp(0, 1) * inside, inside


def _views(images, opacity, size: int, background) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Validate and area-resize views -> luminance (N, 1, S, S) of the un-composited colour (:func:`_uncomposite`),
    silhouette (N, 1, S, S) float 0/1, and the silhouette eroded by one pixel (bool), where the figures are read
    (so its edge is not counted as texture)."""
    x, a = _image_pair(images, opacity)
    if int(size) != size or size < 8:
        raise ValueError(f"size must be an integer >= 8; got {size!r}")
    if x.shape[-2:] != (size, size):
        x, a = (F.interpolate(t, size=(int(size),) * 2, mode="area") for t in (x, a))
    x, inside = _uncomposite(x, a, background)
    lum = (x * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)  # Rec. 601 luma
    core = -F.max_pool2d(-inside, 3, stride=1, padding=1) > 0.5  # 3x3 erosion
    return lum, inside, core


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur with zero padding, radius ceil(3 sigma). (N, 1, H, W) -> (N, 1, H, W)."""
    r = max(1, math.ceil(3 * sigma))
    g = torch.exp(-torch.arange(-r, r + 1, dtype=torch.float32) ** 2 / (2 * sigma**2))
    g = g / g.sum()
    x = F.conv2d(x, g.view(1, 1, 1, -1), padding=(0, r))
    return F.conv2d(x, g.view(1, 1, -1, 1), padding=(r, 0))


def _masked_blur(y: torch.Tensor, m: torch.Tensor, sigma: float) -> torch.Tensor:
    """Normalised convolution ``G * (y m) / G * m``: a blur of y that never mixes in the background."""
    return gaussian_blur(y * m, sigma) / gaussian_blur(m, sigma).clamp(min=1e-6)


def _highpass(lum: torch.Tensor, inside: torch.Tensor, sigma: float) -> torch.Tensor:
    """``Y - G_sigma * Y`` with the blur kept inside the silhouette: the texture the figures measure."""
    return lum - _masked_blur(lum, inside, sigma)


def texture_energy(images, opacity, size: int = TEXTURE_SIZE, sigma: float = TEXTURE_SIGMA,
                   background=1.0) -> float:
    """Texture energy of rendered views: mean over the eroded silhouette of ``(Y - G_sigma * Y)^2``.

    images : (N, 3, H, W) in [0, 1] (torch or numpy), e.g. the 4 canonical views of one shape;
    opacity : (N, 1, H, W) or (N, H, W), the renderer's opacity (silhouette = opacity > 0.5);
    background : what the views were composited on (default white, as :func:`artdeco_lite.render.render`).
    Views are area-resized to ``size`` (32: where the toy styles' features are 3-6 px periods); ``sigma`` is
    in px at that size. The blur is a normalised convolution inside the silhouette. Returns a float >= 0
    (luminance^2 units; 0 for a flat colour and for an empty silhouette: no surface, no texture).
    """
    lum, inside, core = _views(images, opacity, size, background)
    if not core.any():
        return 0.0
    return float((_highpass(lum, inside, sigma)[core] ** 2).mean())


SPECKLE_SIZE, SPECKLE_SIGMA = 64, 0.6  # px: the 1-2 px band of a 64 px render of a 64^3 grid (one fine voxel ~1 px)


def speckle_energy(images, opacity, size: int = SPECKLE_SIZE, sigma: float = SPECKLE_SIGMA, background=1.0) -> float:
    """:func:`texture_energy` in the finest band a 64 px render shows (features of 1-2 fine voxels), which the
    prior at 32 px cannot see: per-voxel noise ("speckle") scores high here, a smooth or flat surface ~0."""
    return texture_energy(images, opacity, size=size, sigma=sigma, background=background)


def band_periods(sigmas=BAND_SIGMAS) -> np.ndarray:
    """Peak period (px) of each DoG band ``G_a - G_b`` for consecutive sigmas: the period where its response
    ``exp(-2 pi^2 a^2 f^2) - exp(-2 pi^2 b^2 f^2)`` peaks, ``1 / f = pi sqrt(2 (b^2 - a^2) / ln(b^2 / a^2))``. (B,)"""
    a, b = np.asarray(sigmas[:-1], float), np.asarray(sigmas[1:], float)
    if len(sigmas) < 2 or not (a > 0).all() or not (b > a).all():
        raise ValueError(f"sigmas must be >= 2 increasing positive values; got {sigmas}")
    return np.pi * np.sqrt(2 * (b**2 - a**2) / np.log(b**2 / a**2))


def band_energies(images, opacity, size: int = TEXTURE_SIZE, sigmas=BAND_SIGMAS, background=1.0) -> np.ndarray:
    """Band-energy spectrum of the luminance: for consecutive ``sigmas`` (a, b), the mean square over the eroded
    silhouette of ``G_a * Y - G_b * Y`` (normalised convolutions). Same inputs as :func:`texture_energy`.
    Returns (len(sigmas) - 1,) float64, fine to coarse (peak periods: :func:`band_periods`); zeros if empty."""
    band_periods(sigmas)  # validates
    lum, inside, core = _views(images, opacity, size, background)
    if not core.any():
        return np.zeros(len(sigmas) - 1)
    blurred = [_masked_blur(lum, inside, s) for s in sigmas]
    return np.array([float(((lo - hi)[core] ** 2).mean()) for lo, hi in zip(blurred[:-1], blurred[1:])])


def texture_period(images, opacity, size: int = TEXTURE_SIZE, sigmas=BAND_SIGMAS, background=1.0) -> float:
    """Dominant texture scale (px at ``size``): the band-energy-weighted geometric mean of the band periods.

    Tells "many thin stripes" (~4 px for the toy styles at 32 px) from "two broad bands" (~15 px). nan when the
    views carry no band energy (an empty silhouette or an exactly flat colour): there is no scale to read.
    """
    e = band_energies(images, opacity, size, sigmas, background)
    if e.sum() <= 1e-12:
        return math.nan
    return float(np.exp((e * np.log(band_periods(sigmas))).sum() / e.sum()))


def view_consistency(images, opacity, size: int = TEXTURE_SIZE, sigma: float = TEXTURE_SIGMA,
                     background=1.0) -> dict:
    """Spread of the texture across N views of one shape (e.g. the 4 canonical views), views as in
    :func:`texture_energy`. Returns ``texture_view_cv`` = std / mean of the per-view texture energy (0 when every
    view carries the same energy; nan when no view has any) and ``lum_view_std`` = std of the per-view mean
    luminance over the silhouette (nan with fewer than 2 non-empty views). Lower = more consistent."""
    lum, inside, core = _views(images, opacity, size, background)
    hp, energy, mean_lum = _highpass(lum, inside, sigma), [], []
    for i in range(len(lum)):  # per view: its own texture energy and mean luminance
        if core[i].any():
            energy.append(float((hp[i][core[i]] ** 2).mean()))
            mean_lum.append(float(lum[i][inside[i] > 0].mean()))
    e = np.asarray(energy)
    cv = float(e.std() / e.mean()) if e.size and e.mean() > 1e-12 else math.nan
    return {"texture_view_cv": cv, "lum_view_std": float(np.std(mean_lum)) if len(mean_lum) > 1 else math.nan}


# --------------------------------------------------------------------------- geometric detail (density)
def _occupancy_and_coarse(density, coarse, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """``density > threshold`` (K, K, K) and the nearest-upsampled coarse shape up(v) (K, K, K), both bool."""
    v = validate_voxels(coarse, name="coarse")  # non-empty
    occ = binarize(density, threshold)
    K, k = occ.shape[0], v.shape[0]
    if K % k:
        raise ValueError(f"density resolution K={K} is not a multiple of the coarse resolution k={k}")
    return occ, upsample_nearest(v, K // k)


def carved_fraction(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Share of the nearest-upsampled coarse shape that the detailed shape leaves empty:
    ``1 - |(density > threshold) & up(v)| / |up(v)|``, in [0, 1].

    density : (K, K, K) float; coarse : (k, k, k) bool, not empty, K a multiple of k. 0 for ``up(v)`` itself,
    1 for an empty output; the toy styles that carve remove 5-20 %. Material outside up(v) is not counted
    (Strict-IoU sees it).
    """
    occ, up = _occupancy_and_coarse(density, coarse, threshold)
    return 1.0 - np.count_nonzero(occ & up) / np.count_nonzero(up)


def grown_fraction(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Material outside the nearest-upsampled coarse shape, relative to it: ``|(density > threshold) & ~up(v)| /
    |up(v)|`` (>= 0; 0 for the toy world's truth, which only carves). The growth Strict-IoU counts, in fine voxels.

    density : (K, K, K) float; coarse : (k, k, k) bool, not empty, K a multiple of k.
    """
    occ, up = _occupancy_and_coarse(density, coarse, threshold)
    return np.count_nonzero(occ & ~up) / np.count_nonzero(up)


def _faces_per_voxel(occ: np.ndarray) -> float:
    """Exposed voxel faces (between an occupied voxel and an empty one or the grid's border) per occupied voxel."""
    p = np.pad(occ, 1)
    faces = sum(np.count_nonzero(np.diff(p, axis=ax)) for ax in range(3))
    return faces / np.count_nonzero(occ)


def surface_detail(density, coarse, threshold: float = OCCUPANCY_THRESHOLD) -> float:
    """Surface detail: exposed faces per occupied voxel of ``density > threshold``, relative to the same for up(v),
    minus 1. (K, K, K) density and (k, k, k) coarse as in :func:`carved_fraction`.

    0 for up(v) itself (and any output with its surface-to-volume ratio); > 0 when grooves, pits or bumps add
    surface (the toy truth: ~0.1-0.4); < 0 for a smoother, fuller shape. nan for an empty output (no surface).
    """
    occ, up = _occupancy_and_coarse(density, coarse, threshold)
    if not occ.any():
        return math.nan
    return _faces_per_voxel(occ) / _faces_per_voxel(up) - 1.0


def albedo_saturation(density, albedo, threshold: float = OCCUPANCY_THRESHOLD, eps: float = 0.01) -> float:
    """Share of the albedo channels of the occupied voxels (``density > threshold``) below ``eps`` or above
    ``1 - eps``: (K, K, K) density, (K, K, K, 3) albedo -> [0, 1], nan for an empty output. The toy world's truth
    scores 0 for every style but dotted (pure white dots: ~0.1); a sigmoid albedo driven past the palette
    (SDS pushing colours to saturation) approaches 1, and loses its gradient with it."""
    occ = _check_density(density) > threshold
    a = np.asarray(albedo, dtype=np.float32)
    if a.shape != occ.shape + (3,):
        raise ValueError(f"albedo must be (K, K, K, 3) for a (K, K, K) density; got {a.shape} and {occ.shape}")
    if not occ.any():
        return math.nan
    on = a[occ]
    return float(np.mean((on < eps) | (on > 1.0 - eps)))


def surface_colours(images, opacity, background=1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Un-composited surface colour of rendered views: images (N, 3, H, W) composited on ``background``, opacity
    (N, 1, H, W) or (N, H, W) -> colour (N, 3, H, W) in [0, 1] and mask (N, 1, H, W) bool (opacity > 0.5), the
    object pixels (see :func:`_uncomposite`)."""
    x, inside = _uncomposite(*_image_pair(images, opacity), background)
    return x, inside > 0.5
