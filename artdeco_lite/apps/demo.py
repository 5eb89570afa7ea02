"""The main job (``make demo`` = ``python -m artdeco_lite demo``).

1. Detailize a few coarse test shapes per category with every shipped detailizer (``data/checkpoints``),
   write the meshes (GLB) and a picture sheet (rows: shapes; columns: coarse | 4 canonical views) to
   ``outputs/demo/``, and print Strict-/Loose-IoU, the toy judge's style score and ms per detailization.
2. A short live SDS training run with the toy prior, to show that training works, and its preview.

Every piece that is missing (no shipped detailizer, no dataset, renderer, judge, trainer or prior) is
replaced or skipped with a one-line message saying so; the demo always exits 0.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..api import list_detailizers, load_detailizer
from ..metrics import structure_scores, style_score

UNTRAINED_DENSITY_BIAS = 60.0  # fallback net: softplus(logit + 60) ~ 60 > 30, the mask renders/exports as a solid

__all__ = ["DemoConfig", "run_demo", "test_shapes", "evaluate_detailizer", "render_views", "format_table"]


@dataclass
class DemoConfig:
    out: Path = Path("outputs/demo")  # where meshes, the picture sheet and the live-run preview go
    shapes_per_category: int = 2  # coarse test shapes per detailizer (quick: 1)
    k: int = 16  # coarse resolution when a checkpoint does not say (toy config: 16 -> 64)
    image_size: int = 64  # side of every rendered view in the sheet
    n_samples: int = 96  # ray samples per pixel (~2.3 per 64^3 voxel on the ~2.7-long diagonal)
    live_steps: int = 30  # SDS steps of the live run (~1.7 s/step on 2 cores: about a minute)
    live_steps_quick: int = 3  # ... with quick=True
    live_prompt: str = "a wooden chair"  # prompt of the live run (toy vocabulary)
    seed: int = 0  # seeds the untrained fallback detailizer and the live run
    quick: bool = False  # fewer shapes and steps (the tests use this)
    messages: list = field(default_factory=list)  # what was missing / skipped, for the summary


def say(cfg: DemoConfig, msg: str) -> None:
    print(msg, flush=True)
    cfg.messages.append(msg)


# --------------------------------------------------------------------------- inputs
def test_shapes(category: str, n: int, k: int = 16, cfg: DemoConfig | None = None,
                split: str = "test") -> list[tuple[str, np.ndarray]]:
    """``n`` shapes evenly spaced over a coarse split of ``category``, as (label, bool (k, k, k)) pairs.

    Falls back to procedural shapes (:func:`artdeco_lite.toy.shapes.make_shape`, seeds 1000+ for "test", 0+
    otherwise) when the dataset module or that category's file is not available.
    """
    try:
        from ..toy.datasets import load_coarse_dataset

        grids = np.asarray(load_coarse_dataset(category, k=k, split=split))
    except (ImportError, FileNotFoundError) as e:
        from ..toy.shapes import make_shape

        s0 = 1000 if split == "test" else 0
        if cfg is not None:
            say(cfg, f"note: no coarse {split} set for {category} ({' '.join(str(e).split())}); using procedural "
                     f"shapes (seeds {s0}+)")
        return [(f"{category}_s{s0 + i}", make_shape(category, k=k, seed=s0 + i)) for i in range(n)]
    idx = np.unique(np.linspace(0, len(grids) - 1, min(n, len(grids))).round().astype(int))  # spread over the split
    return [(f"{category}_{split}{i}", grids[i].astype(bool)) for i in idx]


def shipped_or_untrained(cfg: DemoConfig) -> list[tuple[str, object]]:
    """(name, Detailizer) for every shipped checkpoint, or one untrained ``Detailizer(width=8)``."""
    from ..networks import Detailizer

    names = list_detailizers()
    if names:
        return [(n, load_detailizer(n)) for n in names]
    say(cfg, "NOTE: no trained detailizer is shipped in data/checkpoints yet -- running an UNTRAINED "
             f"Detailizer(width=8) (random weights; density bias {UNTRAINED_DENSITY_BIAS:g} so that the structure "
             "mask shows as a solid: expect the dilated coarse shape in random colours, no style)")
    torch.manual_seed(cfg.seed)
    det = Detailizer(width=8, density_bias=UNTRAINED_DENSITY_BIAS).eval()
    det.metadata = {"prompt": "", "category": "chair", "note": "untrained"}
    return [("untrained", det)]


# --------------------------------------------------------------------------- rendering
def render_views(density, albedo, size: int = 64, n_samples: int = 96) -> torch.Tensor:
    """The 4 canonical eval views (azimuth 0/90/180/270, elevation 15) -> rgb (4, 3, size, size) in [0, 1]."""
    from ..cameras import canonical_views
    from ..render import render

    with torch.no_grad():
        return render(density, albedo, canonical_views(), size, size, n_samples=n_samples).rgb.clamp(0, 1)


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


# --------------------------------------------------------------------------- evaluation
def judge_missing() -> str | None:
    """None if the toy judge (module + weights) loads, else why not (one line)."""
    try:
        from ..toy.judge import load_judge

        load_judge()
    except (ImportError, FileNotFoundError, ValueError, OSError) as e:
        return f"style score n/a: the toy judge is not available ({' '.join(str(e).split())})"
    return None


def evaluate_detailizer(det, shapes, prompt: str, image_size: int = 64, n_samples: int = 96, style: bool = True,
                        keep: bool = False, progress: str | None = None) -> list[dict]:
    """Detailize each (label, voxels) in ``shapes`` and score it.

    Returns one dict per shape: label, strict_iou, loose_iou, style (toy judge; nan without it), ms (wall
    time of ``det.detailize``), and with ``keep`` also coarse, density, albedo and views (4, 3, H, W).
    """
    from tqdm.auto import tqdm

    judge_ok = style and bool(prompt) and judge_missing() is None
    det.detailize(shapes[0][1])  # warm-up (allocations, kernel selection) so ms is the steady state
    rows = []
    for label, v in tqdm(shapes, desc=progress or "detailize", leave=False, disable=progress is None):
        t0 = time.perf_counter()
        density, albedo = det.detailize(v)
        ms = (time.perf_counter() - t0) * 1e3
        s = structure_scores(density, v)
        row = {"label": label, "strict_iou": s.strict_iou, "loose_iou": s.loose_iou, "ms": ms, "style": math.nan}
        if judge_ok or keep:
            views = render_views(density, albedo, image_size, n_samples)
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
                "style = the toy judge's CLIP-score analogue, 100 * p(prompt's style | view), chance 12.5\n"
                "ms/shape = one detailization (k^3 -> (4k)^3) on this machine")

SUMMARY_COLUMNS = [("detailizer", "detailizer", ""), ("prompt", "prompt", ""), ("n", "shapes", "d"),
                   ("strict_iou", "Strict-IoU", ".3f"), ("loose_iou", "Loose-IoU", ".3f"),
                   ("style", "style", ".1f"), ("ms", "ms/shape", ".1f")]


def summarize(name: str, prompt: str, rows: list[dict]) -> dict:
    """Means over shapes of one detailizer's rows (for :data:`SUMMARY_COLUMNS`)."""
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("strict_iou", "loose_iou", "style", "ms")}
    return {"detailizer": name, "prompt": prompt or "-", "n": len(rows), **mean}


# --------------------------------------------------------------------------- outputs
def save_sheet(entries: list[tuple[str, np.ndarray, torch.Tensor]], path: Path, size: int, n_samples: int) -> None:
    """Picture sheet: one row per (title, coarse voxels, views (4, 3, H, W)); columns coarse | 4 views."""
    from matplotlib.figure import Figure  # no pyplot: no global backend switch, nothing left open

    n = len(entries)
    fig = Figure(figsize=(5 * 1.6, n * 1.75))
    axes = fig.subplots(n, 5, squeeze=False)
    heads = ["coarse (3/4 view)", "0 deg", "90 deg", "180 deg", "270 deg"]
    for r, (title, coarse, views) in enumerate(entries):
        imgs = [render_coarse(coarse, size, n_samples)] + [v.permute(1, 2, 0).numpy() for v in views]
        for c, img in enumerate(imgs):
            ax = axes[r, c]
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if r == 0:
                ax.set_title(heads[c], fontsize=8)
        axes[r, 0].set_ylabel(title, fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def live_training(cfg: DemoConfig) -> None:
    """A short SDS run with the toy prior (:func:`artdeco_lite.train.train_detailizer`) and its previews."""
    try:
        from ..toy.toy_prior import load_toy_prior
        from ..train import TrainConfig, train_detailizer
    except ImportError as e:
        say(cfg, f"skipping the live SDS run: the trainer or the toy prior is not available ({e})")
        return
    try:
        prior = load_toy_prior()
    except (FileNotFoundError, ValueError, OSError) as e:
        say(cfg, f"skipping the live SDS run: the toy prior could not be loaded ({e})")
        return
    steps = cfg.live_steps_quick if cfg.quick else cfg.live_steps
    run_dir = cfg.out / "live_training"
    tcfg = TrainConfig(prompt=cfg.live_prompt, category="chair", k=cfg.k, steps=steps, seed=cfg.seed,
                       out_dir=str(run_dir), checkpoint_every=0)
    shapes = [v for _, v in test_shapes("chair", 8, cfg.k, split="train")]  # stage-2 training set
    print(f"\nlive SDS run: {steps} steps, prompt {tcfg.prompt!r}, category chair (a real run: "
          f"python -m artdeco_lite train --prompt ... --steps 300, ~9 min)", flush=True)
    t0 = time.perf_counter()
    det = train_detailizer(tcfg, prior, shapes=shapes).detailizer
    wall = time.perf_counter() - t0
    (label, v), = test_shapes("chair", 1, cfg.k)
    density, albedo = det.detailize(v)
    views = render_views(density, albedo, cfg.image_size, cfg.n_samples)
    save_sheet([(f"after {steps} SDS steps\n{label}", v, views)], run_dir / "detailized_test_shape.png",
               cfg.image_size, cfg.n_samples)
    print(f"live SDS run: {steps} steps in {wall:.0f} s ({wall / steps:.1f} s/step); previews, detailizer.pt and "
          f"detailized_test_shape.png in {run_dir}/", flush=True)


def run_demo(cfg: DemoConfig | None = None) -> list[dict]:
    """The main job (see the module docstring). Returns the per-detailizer summary rows."""
    from ..export import EXPORT_THRESHOLD, export_mesh

    cfg = cfg or DemoConfig()
    cfg.out = Path(cfg.out)
    t_start = time.perf_counter()
    n = 1 if cfg.quick else cfg.shapes_per_category
    sheet, summary, n_meshes = [], [], 0
    if judge_missing():
        say(cfg, judge_missing())
    for name, det in shipped_or_untrained(cfg):
        meta = det.metadata
        category, prompt = meta.get("category", "chair"), meta.get("prompt", "")
        k = int(meta.get("k", cfg.k))
        rows = evaluate_detailizer(det, test_shapes(category, n, k, cfg), prompt, cfg.image_size, cfg.n_samples,
                                   keep=True, progress=f"{name}")
        for r in rows:
            try:
                export_mesh(r["density"], r["albedo"], cfg.out / "meshes" / f"{name}__{r['label']}.glb")
                n_meshes += 1
            except ValueError as e:  # nothing above the export threshold (e.g. an untrained net)
                say(cfg, f"no mesh for {name} / {r['label']}: {e}")
            title = f"{name}\n{r['label']}\nS {r['strict_iou']:.2f} L {r['loose_iou']:.2f}"
            title += "" if math.isnan(r["style"]) else f" st {r['style']:.0f}"
            sheet.append((title, r["coarse"], r["views"]))
        summary.append(summarize(name, prompt, rows))
    save_sheet(sheet, cfg.out / "sheet.png", cfg.image_size, cfg.n_samples)
    print(f"\nwrote {cfg.out / 'sheet.png'} and {n_meshes} meshes (GLB, iso-level {EXPORT_THRESHOLD:g}) "
          f"in {cfg.out / 'meshes'}/")
    print("\n" + format_table(summary, SUMMARY_COLUMNS) + "\n" + TABLE_LEGEND + "\n", flush=True)
    live_training(cfg)
    print(f"demo finished in {time.perf_counter() - t_start:.0f} s; outputs in {cfg.out}/")
    return summary
