"""Evaluating detailizers in the toy world: test shapes, the canonical eval views, the structure scores, the
toy judge's style score (the stand-in for the paper's CLIP score), the detail figures relative to the toy
world's truth for the same coarse shape (:func:`detail_figures`, :func:`relative_detail`), and a plain-text table.

Used by the demo, the CLI's ``evaluate``, ``reproduce``, the training scripts and the notebooks.
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch

from ..fidelity import colour_fidelity, histogram_overlap, normal_deviation_histogram, surface_normals
from ..metrics import (carved_fraction, speckle_energy, structure_scores, surface_colours, surface_detail,
                       texture_energy, texture_period, view_consistency)
from .judge import style_score  # the toy judge's CLIP-score analogue (its one home: toy/judge.py)

__all__ = ["test_shapes", "render_views", "render_coarse", "judge_missing", "evaluate_detailizer", "format_table",
           "summarize", "TABLE_LEGEND", "SUMMARY_COLUMNS", "detail_figures", "truth_figures", "relative_detail",
           "DETAIL_KEYS", "TRUTH_SEEDS", "carving_visibility", "render_eval", "render_uncarved", "truth_renders", "FIDELITY_KEYS",
           "fidelity_figures"]

TRUTH_SEEDS = (0, 1)  # texture phases of the toy world's truth the detail figures are relative to (mean figures)


# --------------------------------------------------------------------------- inputs
def test_shapes(category: str, n: int, k: int = 16, split: str = "test", *,
                note: Callable[[str], None] | None = None) -> list[tuple[str, np.ndarray]]:
    """``n`` shapes evenly spaced over a coarse split of ``category``, as (label, bool (k, k, k)) pairs.

    Falls back to procedural shapes (:func:`artdeco_lite.toy.shapes.make_shape`, seeds 1000+ for "test", 0+
    otherwise) when the dataset module or that category's file is not available; ``note`` (e.g. the demo's
    message log) is then told so in one line.
    """
    try:
        from .datasets import load_coarse_dataset

        grids = np.asarray(load_coarse_dataset(category, k=k, split=split))
    except (ImportError, FileNotFoundError) as e:
        from .shapes import make_shape

        s0 = 1000 if split == "test" else 0
        if note is not None:
            note(f"note: no coarse {split} set for {category} ({' '.join(str(e).split())}); using procedural "
                 f"shapes (seeds {s0}+)")
        return [(f"{category}_s{s0 + i}", make_shape(category, k=k, seed=s0 + i)) for i in range(n)]
    idx = np.unique(np.linspace(0, len(grids) - 1, min(n, len(grids))).round().astype(int))  # spread over the split
    return [(f"{category}_{split}{i}", grids[i].astype(bool)) for i in idx]


# --------------------------------------------------------------------------- rendering
def render_eval(density, albedo, size: int = 64, n_samples: int = 96):
    """The 4 canonical eval views of a (K, K, K) density and (K, K, K, 3) albedo with the camera-space normal map:
    a RenderOutput with rgb (4, 3, size, size) on white and opacity (4, 1, size, size) clamped to [0, 1], normal
    (4, 3, size, size) on white (rgb and opacity bit for bit those of :func:`render_views`)."""
    from ..cameras import canonical_views
    from ..render import render

    with torch.no_grad():
        out = render(density, albedo, canonical_views(), size, size, n_samples=n_samples, normals=True)
    out.rgb, out.opacity = out.rgb.clamp(0, 1), out.opacity.clamp(0, 1)
    return out


def render_views(density, albedo, size: int = 64, n_samples: int = 96, with_opacity: bool = False):
    """The 4 canonical eval views (azimuth 0/90/180/270, elevation 15) -> rgb (4, 3, size, size) in [0, 1] on
    white; with ``with_opacity`` the pair (rgb, opacity (4, 1, size, size))."""
    from ..cameras import canonical_views
    from ..render import render

    with torch.no_grad():
        out = render(density, albedo, canonical_views(), size, size, n_samples=n_samples)
    rgb = out.rgb.clamp(0, 1)
    return (rgb, out.opacity.clamp(0, 1)) if with_opacity else rgb


def render_coarse(voxels, size: int = 64, n_samples: int = 96) -> np.ndarray:
    """Coarse voxels from a 3/4 front view (azimuth -60, elevation 25), grey, shaded -> (size, size, 3) in [0, 1].

    The renderer has no lighting (albedo only, as in the paper), so a uniform grey grid would render as a flat
    silhouette; Lambertian shading from depth-map normals makes its structure readable.
    """
    from ..cameras import cameras_from_spherical
    from ..render import COARSE_DENSITY, render
    from ..voxels import upsample_nearest

    dens = upsample_nearest(np.asarray(voxels, np.float32), 4) * COARSE_DENSITY
    grey = np.ones(dens.shape + (3,), np.float32)
    with torch.no_grad():
        out = render(dens, grey, cameras_from_spherical(25.0, -60.0, 3.0, 40.0), size, size, n_samples=n_samples)
    op = out.opacity[0, 0].numpy()
    z = np.where(op > 1e-3, out.depth[0, 0].numpy() / np.maximum(op, 1e-3), 0.0)
    gy, gx = np.gradient(z * size / 2.0)  # depth slope per pixel, roughly in world units
    n = np.stack([-gx, -gy, np.ones_like(z)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    shade = 0.3 + 0.6 * np.clip(n @ np.array([-0.45, -0.45, 0.77]), 0, 1)  # light from the upper left
    grey_img = op * shade + (1 - op)  # composite on white
    return np.repeat(np.clip(grey_img, 0, 1)[..., None], 3, axis=-1)


# --------------------------------------------------------------------------- detail relative to the truth
DETAIL_KEYS = ("texture", "scale", "carved", "detail", "speckle")  # relative_detail's keys (evaluate_detailizer's columns)


def detail_figures(density, coarse, views: torch.Tensor, opacity: torch.Tensor) -> dict:
    """The absolute detail figures of one detailed shape (:mod:`artdeco_lite.metrics`), from its density
    (K, K, K), its coarse input (k, k, k) and its canonical views (4, 3, H, W) + opacity (4, 1, H, W)
    (:func:`render_views` with ``with_opacity``): texture_energy, texture_period (px at 32 px),
    carved_fraction, surface_detail, and the spread over the views (texture_view_cv, lum_view_std:
    :func:`artdeco_lite.metrics.view_consistency`, the multi-view consistency of Fig. 7)."""
    return {"texture_energy": texture_energy(views, opacity), "texture_period": texture_period(views, opacity),
            "speckle_energy": speckle_energy(views, opacity),
            "carved_fraction": carved_fraction(density, coarse), "surface_detail": surface_detail(density, coarse),
            **view_consistency(views, opacity)}


def truth_renders(style: str, coarse, seeds=TRUTH_SEEDS, image_size: int = 64, n_samples: int = 96) -> list:
    """The toy world's truth ``apply_style(style, coarse, seed=s)`` (64^3 for k = 16) for each of ``seeds``, as
    (density (K, K, K), :func:`render_eval` output) pairs: rendered like the detailizer's output."""
    from .styles import apply_style

    v = np.asarray(coarse, bool)
    pairs = []
    for seed in seeds:
        density, albedo = apply_style(style, v, seed=int(seed))
        pairs.append((density, render_eval(density, albedo, image_size, n_samples)))
    return pairs


def truth_figures(style: str, coarse, seeds=TRUTH_SEEDS, image_size: int = 64, n_samples: int = 96,
                  renders: list | None = None) -> dict:
    """:func:`detail_figures` of the toy world's truth (:func:`truth_renders`, or the given ``renders`` of it),
    averaged over ``seeds``: one texture phase alone can move a shape's figures by 2-4x (a surface that misses
    the dot lattice has no dots)."""
    v = np.asarray(coarse, bool)
    renders = truth_renders(style, v, seeds, image_size, n_samples) if renders is None else renders
    figs = [detail_figures(density, v, out.rgb, out.opacity) for density, out in renders]
    return {k: float(np.nanmean([f[k] for f in figs])) if np.isfinite([f[k] for f in figs]).any() else math.nan
            for k in figs[0]}


FIDELITY_KEYS = ("fidelity", "covered", "geometry")  # fidelity_figures' keys (evaluate_detailizer's columns)


def render_uncarved(coarse, image_size: int = 64, n_samples: int = 96):
    """:func:`render_eval` of the uncarved coarse shape: up(v) at the truth's density (grey albedo), the reference
    surface of the geometry figure. coarse (k, k, k) bool -> RenderOutput."""
    from ..voxels import upsample_nearest
    from .styles import DENSITY

    up = upsample_nearest(np.asarray(coarse, bool), 4).astype(np.float32) * np.float32(DENSITY)
    return render_eval(up, np.full(up.shape + (3,), 0.5, np.float32), image_size, n_samples)


def fidelity_figures(out, truths: list, uncarved) -> dict:
    """Fidelity of an output's :func:`render_eval` views ``out`` to the truth's (``truths``: RenderOutputs of the
    same cameras, e.g. the seeds of :func:`truth_renders`), figures colour noise cannot meet
    (:mod:`artdeco_lite.metrics`):

    * fidelity = colour precision: share of the output's surface pixels within 0.12 RGB of some pixel of the truth
      renders (all seeds pooled), the surface colour un-composited from the white background;
    * covered = colour recall: share of the truth's surface pixels (all seeds) within 0.12 of some output pixel;
    * geometry = overlap of the output's normal-deviation histogram against the uncarved coarse shape
      (``uncarved``: :func:`render_uncarved`) with the truth's (mean over seeds).
    """
    col = [surface_colours(r.rgb, r.opacity) for r in truths]
    o_rgb, o_mask = surface_colours(out.rgb, out.opacity)
    fidelity, covered = colour_fidelity(o_rgb, o_mask, torch.cat([c for c, _ in col]), torch.cat([m for _, m in col]))
    ref = surface_normals(uncarved.normal, uncarved.opacity)
    hist = lambda r: normal_deviation_histogram(*surface_normals(r.normal, r.opacity), *ref)  # noqa: E731
    truth_hist = torch.stack([hist(r) for r in truths]).mean(0)
    return {"fidelity": fidelity, "covered": covered, "geometry": histogram_overlap(hist(out), truth_hist)}


def carving_visibility(style: str, coarse, seed: int = 0, size: int = 32, threshold: float = 0.1) -> dict:
    """How much of the truth's carving an albedo-only render shows (the renderer has no lighting, as the paper's).

    Renders the toy world's truth ``apply_style(style, coarse, seed)`` from the 4 canonical views (64 px, area-
    downsampled to the prior's ``size``) beside two variants: the same albedo on the *uncarved* upsampled coarse
    shape, and the carved shape in the truth's *mean colour*. Returns the fraction of silhouette pixels whose
    colour differs by more than ``threshold`` (max over RGB) -- ``"carving"`` and ``"flat"`` -- and
    ``"silhouette"``, the fraction of those pixels whose opacity the carving changes by more than 0.1. A style
    whose carving changes few pixels gives SDS nothing to carve by: wooden's plank joints change ~0.5 %.
    """
    import torch.nn.functional as F

    from ..voxels import upsample_nearest
    from .styles import DENSITY, apply_style

    density, albedo = apply_style(style, coarse, seed=seed)  # K = 4k (apply_style's default factor)
    uncarved = upsample_nearest(np.asarray(coarse, np.float32), 4) * DENSITY
    flat = np.broadcast_to(albedo[density > 0].mean(0), albedo.shape).copy()
    (rt, ot), (ru, ou), (rf, _) = (render_views(d, a, 64, with_opacity=True)
                                   for d, a in ((density, albedo), (uncarved, albedo), (density, flat)))
    rt, ot, ru, ou, rf = (F.interpolate(x, size=(size, size), mode="area") for x in (rt, ot, ru, ou, rf))
    inside = (ot > 0.5) | (ou > 0.5)  # (4, 1, size, size)
    n = inside.float().sum().clamp_min(1)
    changed = lambda a, b: float((((a - b).abs().amax(1, keepdim=True) > threshold) & inside).float().sum() / n)
    return {"carving": changed(rt, ru), "flat": changed(rt, rf),
            "silhouette": float((((ot - ou).abs() > 0.1) & inside).float().sum() / n)}


def _ratio(a: float, b: float, floor: float = 1e-9) -> float:
    return a / b if np.isfinite(a) and np.isfinite(b) and abs(b) > floor else math.nan


def relative_detail(figures: dict, truth: dict) -> dict:
    """Output figures / truth figures (:data:`DETAIL_KEYS`), 1 = as much detail as the toy world's truth:

    * texture = texture energy ratio (flat mean colour ~0, truth at another seed ~0.7-1.5);
    * scale = texture period ratio (> 1: coarser than the truth, e.g. two broad bands for many thin
      stripes; only meaningful where texture is not ~0);
    * carved = carved-fraction ratio (0 for the full upsampled coarse shape);
    * detail = surface-detail ratio;
    * speckle = energy in the 1-2 px band of the 64 px views (per-voxel noise the prior at 32 px cannot see);
      > 1 is noisier than the truth.
    carved and detail are nan for styles whose truth does not change geometry (ratio to 0), as is scale for
    outputs with no texture energy at all.
    """
    return {"texture": _ratio(figures["texture_energy"], truth["texture_energy"]),
            "scale": _ratio(figures["texture_period"], truth["texture_period"]),
            "carved": _ratio(figures["carved_fraction"], truth["carved_fraction"], 1e-3),
            "detail": _ratio(figures["surface_detail"], truth["surface_detail"], 1e-3),
            "speckle": _ratio(figures["speckle_energy"], truth["speckle_energy"])}


# --------------------------------------------------------------------------- evaluation
def judge_missing() -> str | None:
    """None if the toy judge (its weights file) loads, else why not (one line)."""
    try:
        from .judge import load_judge

        load_judge()
    except (ImportError, FileNotFoundError, ValueError, OSError) as e:
        return f"style score n/a: the toy judge is not available ({' '.join(str(e).split())})"
    return None


def evaluate_detailizer(det, shapes, prompt: str, image_size: int = 64, n_samples: int = 96, style: bool = True,
                        keep: bool = False, progress: str | None = None, detail: bool = True) -> list[dict]:
    """Detailize each (label, voxels) in ``shapes`` and score it.

    Returns one dict per shape: label, strict_iou, loose_iou, style (toy judge; nan without it), ms (wall
    time of ``det.detailize``), with ``detail`` (and a prompt) the :data:`DETAIL_KEYS` ratios to the toy
    world's truth for the same coarse shape (:func:`relative_detail`; nan without a prompt), the
    :data:`FIDELITY_KEYS` (:func:`fidelity_figures`; nan without a prompt) plus the
    absolute figures of output and truth under "figures" / "truth", and with ``keep`` also coarse, density,
    albedo and views (4, 3, H, W).
    """
    from tqdm.auto import tqdm

    from .text import parse_prompt

    judge_ok = style and bool(prompt) and judge_missing() is None
    style_name = parse_prompt(prompt)[0] if prompt and detail else None
    det.detailize(shapes[0][1])  # warm-up (allocations, kernel selection) so ms is the steady state
    rows = []
    for label, v in tqdm(shapes, desc=progress or "detailize", leave=False, disable=progress is None):
        t0 = time.perf_counter()
        density, albedo = det.detailize(v)
        ms = (time.perf_counter() - t0) * 1e3
        s = structure_scores(density, v)
        row = {"label": label, "strict_iou": s.strict_iou, "loose_iou": s.loose_iou, "ms": ms, "style": math.nan,
               **dict.fromkeys(DETAIL_KEYS + FIDELITY_KEYS, math.nan)}
        if judge_ok or keep or style_name:
            out = render_eval(density, albedo, image_size, n_samples)
            views, opacity = out.rgb, out.opacity
            if style_name:
                truths = truth_renders(style_name, v, image_size=image_size, n_samples=n_samples)
                row["figures"] = detail_figures(density, v, views, opacity)
                row["truth"] = truth_figures(style_name, v, renders=truths)
                row.update(relative_detail(row["figures"], row["truth"]))
                row.update(fidelity_figures(out, [r for _, r in truths], render_uncarved(v, image_size, n_samples)))
            if judge_ok:
                row["style"] = style_score(views, prompt)  # toy CLIP-score analogue, in [0, 100]
            if keep:
                row.update(coarse=v, density=density, albedo=albedo, views=views)
        rows.append(row)
    return rows


def format_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Plain-text table. columns: (key, header, format spec); nan prints as n/a."""
    def cell(r, key, spec):
        x = r.get(key, "")
        if isinstance(x, float) and math.isnan(x):
            return "n/a"
        return format(x, spec) if spec else str(x)

    cells = [[h for _, h, _ in columns]] + [[cell(r, k, s) for k, _, s in columns] for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(columns))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(line, widths)))
             for line in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


TABLE_LEGEND = ("Strict-IoU = |v & v'| / |v | v'|, Loose-IoU = |v & v'| / |v|  (v' = density > 30 max-pooled to k; "
                "supplementary 'Evaluation metrics')\n"
                "style = the toy judge's CLIP-score analogue, 100 * p(prompt's style | view), chance 9.1; it also knows palette "
                "twins and an 'untextured' class, so a flat mean colour scores low\n"
                "texture / scale / carved / detail = output / toy-world truth for the same coarse shape (1 = as the "
                "truth): high-passed luminance energy at 32 px, dominant texture period (> 1 coarser), carved "
                "fraction of up(v), surface-to-volume excess; n/a where the truth has none\n"
                "fidelity / covered = share of the output's surface pixels within 0.12 RGB of a truth pixel (in the "
                "style's palette) / of the truth's pixels within 0.12 of an output pixel (1 = as the truth; a flat or "
                "noisy colour scores low on one of them); geometry = overlap of the output's and the truth's "
                "distributions of normal-map angle to the uncarved coarse shape (1 = carved as the truth; colour "
                "cannot move it)\n"
                "ms/shape = one detailization (k^3 -> (4k)^3) on this machine")

SUMMARY_COLUMNS = [("detailizer", "detailizer", ""), ("prompt", "prompt", ""), ("n", "shapes", "d"),
                   ("strict_iou", "Strict-IoU", ".3f"), ("loose_iou", "Loose-IoU", ".3f"),
                   ("style", "style", ".1f"), ("texture", "texture", ".2f"), ("scale", "scale", ".2f"),
                   ("carved", "carved", ".2f"), ("detail", "detail", ".2f"), ("fidelity", "fidelity", ".2f"),
                   ("covered", "covered", ".2f"), ("geometry", "geometry", ".2f"), ("ms", "ms/shape", ".1f")]


def summarize(name: str, prompt: str, rows: list[dict]) -> dict:
    """Means over shapes of one detailizer's rows (for :data:`SUMMARY_COLUMNS`); the detail ratios ignore
    shapes where they are nan (nan if all are)."""
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("strict_iou", "loose_iou", "style", "ms")}
    for k in DETAIL_KEYS + FIDELITY_KEYS:
        vals = [r.get(k, math.nan) for r in rows]
        mean[k] = float(np.nanmean(vals)) if np.isfinite(vals).any() else math.nan
    return {"detailizer": name, "prompt": prompt or "-", "n": len(rows), **mean}
