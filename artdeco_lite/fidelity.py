"""Fidelity to the toy world's truth: figures that colour noise with the right mean cannot meet (a departure: the
paper has no truth to compare with; its CLIP score and Render-FID are replaced here by the toy judge).

Both compare an output's renders with the truth's renders of the same coarse shape from the same cameras:

* :func:`colour_fidelity` -- (precision, recall): the share of the output's surface pixels whose colour lies within
  0.12 RGB of some truth pixel (in the style's palette), and the share of the truth's pixels the output covers;
* :func:`normal_deviation_histogram` + :func:`histogram_overlap` -- the geometry figure: how the camera-space normal
  map (``render(normals=True)``) departs from the uncarved coarse shape's, as a distribution of angles, overlapped
  with the truth's. The albedo never enters it.

What each separates (truth, flat colour, coloured noise, the uncarved shape), measured: docs/results.md and
tests/test_fidelity.py.
"""
from __future__ import annotations

import numpy as np
import torch

from .metrics import surface_colours

__all__ = ["COLOUR_TOL", "surface_normals", "share_within", "colour_fidelity", "DEVIATION_BIN_DEG",
           "normal_deviation_histogram", "histogram_overlap"]

COLOUR_TOL = 0.12  # RGB distance (Euclidean, [0, 1] units) under which two colours count as the same
_CDIST_BLOCK = 1 << 22  # distances computed at once (16 MB of float32)


def surface_normals(normal_map, opacity, background=1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit camera-space normals of a rendered normal map (``render(normals=True).normal``: (n + 1) / 2 composited
    with the albedo's weights on ``background``): normal_map (N, 3, H, W), opacity (N, 1, H, W) or (N, H, W) ->
    n (N, 3, H, W), unit length on the mask (zero where the composited normal vanishes), and mask (N, 1, H, W)
    bool (opacity > 0.5)."""
    x, mask = surface_colours(normal_map, opacity, background)
    n = 2.0 * x - 1.0  # sum_i w_i n_i / opacity: the weighted mean normal (|n| <= 1)
    return n / n.norm(dim=1, keepdim=True).clamp_min(1e-6) * mask, mask


def _pixels(colours, mask) -> torch.Tensor:
    """The masked pixels of colours (N, C, H, W) under mask (N, 1, H, W) (bool, or float read as > 0.5) -> (P, C)."""
    c = torch.as_tensor(np.asarray(colours) if not isinstance(colours, torch.Tensor) else colours).detach().float()
    m = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask).detach()
    m = m if m.dtype == torch.bool else m > 0.5
    if m.ndim == 3:
        m = m[:, None]
    if c.ndim != 4 or m.shape != (c.shape[0], 1) + c.shape[2:]:
        raise ValueError(f"need colours (N, C, H, W) and a mask (N, 1, H, W) or (N, H, W); got {tuple(c.shape)} "
                         f"and {tuple(m.shape)}")
    return c.cpu().permute(0, 2, 3, 1)[m.cpu()[:, 0]]


def share_within(a: torch.Tensor, b: torch.Tensor, tol: float) -> float:
    """Share of the rows of a (P, C) within Euclidean distance ``tol`` of *some* row of b (Q, C), Q >= 1.

    Exact and deterministic: blocks of rows against all of b by ``torch.cdist`` without the matrix-product
    shortcut (whose rounding could move a distance across ``tol``). 0.0 for P = 0."""
    if len(a) == 0:
        return 0.0
    rows = max(1, _CDIST_BLOCK // len(b))
    hit = [(torch.cdist(a[i:i + rows], b, compute_mode="donot_use_mm_for_euclid_dist").amin(1) <= tol)
           for i in range(0, len(a), rows)]
    return float(torch.cat(hit).float().mean())


def colour_fidelity(out_rgb, out_mask, truth_rgb, truth_mask, tol: float = COLOUR_TOL) -> tuple[float, float]:
    """Colour fidelity both ways between an output's views and the truth's views of the same shape.

    out_rgb (N, 3, H, W), out_mask (N, 1, H, W) or (N, H, W); truth_rgb (M, 3, H', W'), truth_mask likewise
    (same cameras, or several truth seeds stacked: each side is a *set* of pixel colours, so the view count and
    size may differ). Colours in [0, 1], preferably un-composited (:func:`surface_colours`).

    Returns (precision, recall):

    * precision = share of the output's object pixels whose colour lies within ``tol`` (Euclidean RGB) of some
      truth object pixel: the output's colours are the style's palette (coloured noise and off-palette drift
      score low, a flat colour between two palette colours scores ~0);
    * recall = share of the truth's object pixels within ``tol`` of some output pixel: the output covers the
      palette (a flat colour covers few truth colours).

    Convention: an output with no object pixel scores (0.0, 0.0) (no colour in the palette, none covered); a
    truth with no object pixel raises ValueError (there is no palette to compare with).
    """
    out, truth = _pixels(out_rgb, out_mask), _pixels(truth_rgb, truth_mask)
    if out.shape[1] != 3 or truth.shape[1] != 3:
        raise ValueError(f"colours must have 3 channels; got {out.shape[1]} and {truth.shape[1]}")
    if len(truth) == 0:
        raise ValueError("the truth's views have no object pixel (mask empty): nothing to compare with")
    if len(out) == 0:
        return 0.0, 0.0
    return share_within(out, truth, tol), share_within(truth, out, tol)


DEVIATION_BIN_DEG = 10.0  # width of the angle bins of normal_deviation_histogram


def normal_deviation_histogram(normals, mask, ref_normals, ref_mask, bin_deg: float = DEVIATION_BIN_DEG) -> torch.Tensor:
    """How a surface's orientation departs from a reference surface seen from the same cameras, as a histogram.

    normals, ref_normals (N, 3, H, W) unit camera-space normals and mask, ref_mask (N, 1, H, W) bool
    (:func:`surface_normals`), the reference being the uncarved coarse shape. Over the union of the two
    silhouettes U, returns (B + 2,) shares summing to 1: B = 180 / bin_deg bins of the angle between the two
    normals on pixels both cover, then "missing" (reference pixels the surface leaves uncovered: see-through
    holes, rounded-off silhouettes) and "grown" (surface outside the reference's silhouette). The coarse shape
    itself puts all its mass in bin 0; the toy world's truth puts 10-45 % of its pixels above 25 deg (grooves,
    pits, rounded edges); noise puts most of them there. Raises ValueError if U is empty.

    The geometry figure is the :func:`histogram_overlap` of the output's histogram with the truth's: it compares
    distributions, not pixels, on purpose. The truth's grooves, courses and pits sit at a random phase
    (``apply_style``'s seed), so a per-pixel normal agreement scores the truth at another seed *below* the uncarved
    coarse shape (measured: docs/results.md). The albedo never enters: colour noise cannot move it."""
    both, union = mask & ref_mask, mask | ref_mask
    n_union = int(union.sum())
    if n_union == 0:
        raise ValueError("neither silhouette has a pixel: no surface to compare")
    n_bins = int(round(180.0 / bin_deg))
    cos = (normals * ref_normals).sum(1, keepdim=True)[both].clamp(-1.0, 1.0)
    angle = torch.rad2deg(torch.acos(cos))
    counts = torch.bincount((angle / bin_deg).long().clamp(max=n_bins - 1), minlength=n_bins).float()
    extra = torch.tensor([float((ref_mask & ~mask).sum()), float((mask & ~ref_mask).sum())])
    return torch.cat([counts, extra]) / n_union


def histogram_overlap(p: torch.Tensor, q: torch.Tensor) -> float:
    """Histogram intersection sum_b min(p_b, q_b) of two histograms (B,) that each sum to 1: 1 for the same
    distribution, 0 for disjoint ones."""
    if p.shape != q.shape:
        raise ValueError(f"histograms must have one shape; got {tuple(p.shape)} and {tuple(q.shape)}")
    return float(torch.minimum(p, q).sum())

