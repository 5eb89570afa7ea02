"""One run of the recipe search of issue 11: train a detailizer with TrainConfig overrides, then show it on unseen
shapes next to the toy world's truth and print its detail figures.

    python scripts/recipe_search.py NAME STYLE CATEGORY '{"pos_grid": 0, "coord_features": 0}'   # JSON overrides

The overrides are relative to the toy preset (the shipped recipe). Writes outputs/recipe_search/NAME/
(run folder: config.json, metrics.jsonl, previews) and outputs/recipe_search/sheet_NAME.png: the truth row above the
output row, 4 canonical views of 4 unseen test shapes. The failure gallery in data/results/gallery/ came from these
runs (data/README.md lists each one's overrides); one run is ~0.6-1 s per step on one thread.

    python scripts/recipe_search.py --compare OUT.png STYLE CATEGORY LABEL=CKPT.pt [LABEL=CKPT.pt ...]

draws the truth above several trained detailizers on the same 4 unseen shapes (the x0-vs-ISM gallery sheets).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from artdeco_lite.toy.evaluation import (detail_figures, relative_detail, render_views, test_shapes,  # noqa: E402
                                         truth_figures)
from artdeco_lite.toy.styles import apply_style  # noqa: E402
from artdeco_lite.toy.text import make_prompt  # noqa: E402
from artdeco_lite.toy.toy_prior import load_toy_prior  # noqa: E402
from artdeco_lite.toy.training import train_detailizer  # noqa: E402
from artdeco_lite.metrics import structure_scores  # noqa: E402
from artdeco_lite.train_config import TrainConfig  # noqa: E402

OUT = REPO / "outputs" / "recipe_search"


def sheet(rows, path: Path, title: str, labels=("truth", "output")) -> None:
    """rows: [(views (4,3,H,W), ...) per shape], one tuple entry per label -> one PNG, one row per label."""
    from matplotlib.figure import Figure

    n, r_n = 4 * len(rows), len(labels)
    fig = Figure(figsize=(0.8 * n, 0.25 + 0.83 * r_n))
    axes = fig.subplots(r_n, n, squeeze=False)
    for s, per_label in enumerate(rows):
        for v in range(4):
            for r, views in enumerate(per_label):
                ax = axes[r, 4 * s + v]
                ax.imshow(views[v].permute(1, 2, 0).clamp(0, 1).numpy(), interpolation="nearest")
                ax.set_xticks([]), ax.set_yticks([])
    for r, label in enumerate(labels):
        axes[r, 0].set_ylabel(label, fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def compare(path: Path, style: str, category: str, checkpoints: dict, title: str) -> None:
    """The truth (seed 1) above each trained detailizer of ``checkpoints`` ({label: .pt path}) on 4 unseen test
    shapes of ``category``, 96 px renders -> one PNG."""
    from artdeco_lite.api import load_detailizer

    dets = {label: load_detailizer(ck) for label, ck in checkpoints.items()}
    rows = [(render_views(*apply_style(style, v, seed=1), size=96),
             *(render_views(*d.detailize(v), size=96) for d in dets.values()))
            for _, v in test_shapes(category, 4, 16)]
    sheet(rows, path, title, labels=("truth", *dets))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["-h"], ["--help"]):
        print(__doc__.strip())
        return 0
    if len(argv) < (5 if argv[:1] == ["--compare"] else 4) or (argv[0] != "--compare" and argv[0].startswith("-")):
        print(f"recipe_search.py: expected NAME STYLE CATEGORY JSON or --compare OUT.png STYLE CATEGORY "
              f"LABEL=CKPT.pt ..., got {argv}\n\n{__doc__.strip()}", file=sys.stderr)
        return 2
    if argv[0] == "--compare":  # --compare OUT.png STYLE CATEGORY LABEL=CKPT.pt [LABEL=CKPT.pt ...]
        out, style, category, *pairs = argv[1:]
        bad = [p for p in pairs if "=" not in p]
        if bad:
            print(f"recipe_search.py --compare: each checkpoint is LABEL=CKPT.pt, got {bad}", file=sys.stderr)
            return 2
        compare(Path(out), style, category, dict(p.split("=", 1) for p in pairs), f"{style} {category}: truth vs "
                + " vs ".join(p.split("=", 1)[0] for p in pairs) + " (4 unseen test shapes)")
        return 0
    name, style, category, over = argv[:4]
    try:
        over = json.loads(over)
    except json.JSONDecodeError as err:
        print(f"recipe_search.py: the overrides must be a JSON object, e.g. '{{\"steps\": 200}}': {err}",
              file=sys.stderr)
        return 2
    if not isinstance(over, dict):
        print(f"recipe_search.py: the overrides must be a JSON object, got {over!r}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    cfg = TrainConfig.preset("toy", prompt=make_prompt(style, category), category=category, out_dir=str(OUT / name),
                             checkpoint_every=0, **over)
    t0 = time.time()
    det = train_detailizer(cfg, load_toy_prior(), progress=True).detailizer.eval()
    minutes = (time.time() - t0) / 60
    rows, figs = [], []
    for label, v in test_shapes(category, 4, cfg.k):
        density, albedo = det.detailize(v)
        views, opacity = render_views(density, albedo, with_opacity=True)
        rel = relative_detail(detail_figures(density, v, views, opacity), truth_figures(style, v))
        s = structure_scores(density, v)
        figs.append({**rel, "strict_iou": s.strict_iou, "loose_iou": s.loose_iou,
                     "density_p50": float(np.percentile(density[density > 0], 50)) if (density > 0).any() else 0.0})
        rows.append((render_views(*apply_style(style, v, seed=1)), views))
    mean = {k: round(float(np.nanmean([f[k] for f in figs])), 3) for k in figs[0]}
    sheet(rows, OUT / f"sheet_{name}.png", f"{name}  texture {mean['texture']:.2f}  S-IoU {mean['strict_iou']:.2f}  "
                                           f"L-IoU {mean['loose_iou']:.2f}  carved {mean['carved']:.2f} x truth")
    print(json.dumps({"name": name, "style": style, "category": category, "overrides": over,
                      "minutes": round(minutes, 2), **mean}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
