"""The main job (``make demo`` = ``python -m artdeco_lite demo``).

1. Detailize a few coarse test shapes per category with every shipped detailizer (``data/checkpoints``),
   write the meshes (GLB) and a picture sheet (rows: shapes; columns: coarse | 4 canonical views) to
   ``outputs/demo/``, and print Strict-/Loose-IoU, the toy judge's style score and ms per detailization.
2. A short live SDS training run with the toy prior, to show that training works, and its preview.

Every piece that is missing (no shipped detailizer, no dataset, renderer, judge, trainer or prior) is
replaced or skipped with a one-line message saying so; the demo always exits 0.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..api import list_detailizers, load_detailizer
from ..toy.evaluation import (SUMMARY_COLUMNS, TABLE_LEGEND, evaluate_detailizer, format_table, judge_missing,
                              render_coarse, render_views, summarize, test_shapes)

UNTRAINED_DENSITY_BIAS = 60.0  # fallback net: softplus(logit + 60) ~ 60 > 30, the mask renders/exports as a solid

__all__ = ["DemoConfig", "run_demo", "save_sheet"]

logger = logging.getLogger(__name__)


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

    def note(self, msg: str) -> None:
        """Log ``msg`` (INFO: the CLI prints it, a notebook shows it once logging is configured) and remember it in
        :attr:`messages`."""
        logger.info(msg)
        self.messages.append(msg)


def shipped_or_untrained(cfg: DemoConfig) -> list[tuple[str, object]]:
    """(name, Detailizer) for every shipped checkpoint, or one untrained ``Detailizer(width=8)``."""
    from ..networks import Detailizer

    names = list_detailizers(missing_ok=True)  # no data: the untrained fallback below
    if names:
        return [(n, load_detailizer(n)) for n in names]
    cfg.note("NOTE: no trained detailizer is shipped in data/checkpoints yet -- running an UNTRAINED "
             f"Detailizer(width=8) (random weights; density bias {UNTRAINED_DENSITY_BIAS:g} so that the structure "
             "mask shows as a solid: expect the dilated coarse shape in random colours, no style)")
    torch.manual_seed(cfg.seed)
    det = Detailizer(width=8, density_bias=UNTRAINED_DENSITY_BIAS).eval()
    det.metadata = {"prompt": "", "category": "chair", "note": "untrained"}
    return [("untrained", det)]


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
        from ..toy.training import train_detailizer
        from ..train import TrainConfig
    except ImportError as e:
        cfg.note(f"skipping the live SDS run: the trainer or the toy prior is not available ({e})")
        return
    try:
        prior = load_toy_prior()
    except (FileNotFoundError, ValueError, OSError) as e:
        cfg.note(f"skipping the live SDS run: the toy prior could not be loaded ({e})")
        return
    steps = cfg.live_steps_quick if cfg.quick else cfg.live_steps
    run_dir = cfg.out / "live_training"
    tcfg = TrainConfig.preset("toy", prompt=cfg.live_prompt, category="chair", k=cfg.k, steps=steps,
                              seed=cfg.seed, out_dir=str(run_dir), checkpoint_every=0)  # the shipped recipe
    shapes = [v for _, v in test_shapes("chair", 8, cfg.k, split="train")]  # stage-2 training set
    print(f"\nlive SDS run (toy preset): {steps} steps, prompt {tcfg.prompt!r}, category chair (a real run: "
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
        cfg.note(judge_missing())
    for name, det in shipped_or_untrained(cfg):
        meta = det.metadata
        category, prompt = meta.get("category", "chair"), meta.get("prompt", "")
        k = int(meta.get("k", cfg.k))
        shapes = test_shapes(category, n, k, note=cfg.note)
        rows = evaluate_detailizer(det, shapes, prompt, cfg.image_size, cfg.n_samples, keep=True, progress=f"{name}")
        for r in rows:
            try:
                export_mesh(r["density"], r["albedo"], cfg.out / "meshes" / f"{name}__{r['label']}.glb")
                n_meshes += 1
            except ValueError as e:  # nothing above the export threshold (e.g. an untrained net)
                cfg.note(f"no mesh for {name} / {r['label']}: {e}")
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
