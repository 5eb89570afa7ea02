"""Albedo saturation of detailizers against the toy world's truth (data/README.md, "Albedo saturation"; issue 11).

    python lab/scripts/albedo_saturation.py                      # every shipped detailizer, 4 test shapes each (~1 min)
    python lab/scripts/albedo_saturation.py outputs/x/cake.pt    # a checkpoint file (or a shipped name)

For each detailizer: ``metrics.albedo_saturation`` (the share of the occupied voxels' albedo channels below 0.01 or
above 0.99) on its categories' coarse test shapes, beside the truth ``apply_style(style, v, seed=1)`` of the same
shapes (0 for every style).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a checkout without installing

import numpy as np  # noqa: E402
import torch  # noqa: E402

from artdeco_lite.api import list_detailizers, load_detailizer  # noqa: E402
from artdeco_lite.metrics import albedo_saturation  # noqa: E402
from artdeco_lite.toy.evaluation import test_shapes  # noqa: E402
from artdeco_lite.toy.styles import apply_style  # noqa: E402
from artdeco_lite.toy.text import parse_prompt  # noqa: E402


def saturation_row(det, shapes_per_category: int = 2) -> tuple[float, float]:
    """(detailizer's mean saturation, the truth's) over its categories' first test shapes."""
    style = parse_prompt(det.metadata["prompt"])[0]
    cats = det.metadata.get("categories") or [det.metadata["category"]]
    ours, truth = [], []
    for category in cats:
        for _, v in test_shapes(category, shapes_per_category):
            ours.append(albedo_saturation(*det.detailize(v)))
            truth.append(albedo_saturation(*apply_style(style, v, seed=1)))
    return float(np.mean(ours)), float(np.mean(truth))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("detailizers", nargs="*", help="shipped names or checkpoint files (default: every shipped one)")
    ap.add_argument("--shapes", type=int, default=2, help="test shapes per category (default 2)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print("| detailizer | prompt | saturated albedo | truth |")
    print("|---|---|---|---|")
    for name in args.detailizers or list_detailizers():
        det = load_detailizer(name)
        ours, truth = saturation_row(det, args.shapes)
        print(f"| {name} | {det.metadata['prompt']} | {ours:.3f} | {truth:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
