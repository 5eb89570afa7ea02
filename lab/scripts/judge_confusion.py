"""What the toy judge takes a detailizer's renders for: its class probabilities on unseen test shapes (issue 11).

The style score (:func:`artdeco_lite.toy.evaluation.style_score`) is 100 x p(prompt's style); when it is low, this
says which class took the rest (a palette twin such as "mottled" = striped's colours in mossy's patches,
"untextured", another style):

    python lab/scripts/judge_confusion.py cake_striped                 # a shipped detailizer, its category's shapes
    python lab/scripts/judge_confusion.py outputs/x/cake_striped.pt --category cake --shapes 10

Prints the classes' mean probability (%) over the shapes and the top three per shape (seed 0, 1 thread, ~20 s).
The renders are the evaluation's (``render_views``: 4 canonical views at 64 px, 96 samples per ray), as in
``evaluate_detailizer``; each shape's probabilities are the mean over its 4 views.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from artdeco_lite.api import load_detailizer  # noqa: E402
from artdeco_lite.networks import Detailizer  # noqa: E402
from artdeco_lite.toy.evaluation import render_views, test_shapes  # noqa: E402
from artdeco_lite.toy.judge import JUDGE_CLASSES, classify  # noqa: E402


def confusion(det: Detailizer, categories, n: int) -> tuple[list[str], torch.Tensor]:
    """Per unseen test shape, the judge's mean style probabilities over its 4 views: (labels, (S, classes))."""
    labels, probs = [], []
    for cat in categories:
        for label, v in test_shapes(cat, n):
            density, albedo = det.detailize(v)
            probs.append(classify(render_views(density, albedo, 64, 96))["style"].mean(0))
            labels.append(label)
    return labels, torch.stack(probs)


def report(labels, probs: torch.Tensor, floor: float = 0.01) -> list[str]:
    """Lines: the mean probability (%) of each class above ``floor``, then each shape's top three classes."""
    mean = probs.mean(0)
    order = [int(i) for i in mean.argsort(descending=True) if mean[i] > floor]
    lines = ["mean over shapes: " + ", ".join(f"{JUDGE_CLASSES[i]} {100 * float(mean[i]):.1f} %" for i in order)]
    for label, p in zip(labels, probs):
        top = [int(i) for i in p.argsort(descending=True)[:3]]
        lines.append(f"  {label}: " + ", ".join(f"{JUDGE_CLASSES[i]} {100 * float(p[i]):.0f}" for i in top))
    return lines


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("detailizer", help="a shipped name (data/checkpoints/<name>.pt) or a .pt file")
    ap.add_argument("--category", nargs="+", default=None,
                    help="test-shape categories (default: the checkpoint's training categories)")
    ap.add_argument("--shapes", type=int, default=10, help="shapes per category (the evaluation uses 10 in all)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        det = load_detailizer(args.detailizer)  # a shipped name or a .pt file
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"no detailizer file {args.detailizer}: {e}") from None
    path = Path(args.detailizer)
    meta = det.metadata
    cats = args.category or list(meta.get("categories") or ())
    if not cats:
        raise SystemExit(f"{path} records no training categories: pass --category")
    labels, probs = confusion(det, cats, args.shapes)
    print(f"{path.name} ({meta.get('prompt', '?')!r}), {len(labels)} unseen test shapes of {', '.join(cats)}:")
    print("\n".join(report(labels, probs)))


if __name__ == "__main__":
    main()
