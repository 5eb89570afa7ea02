"""How much of the toy world's carving an albedo-only render shows, per geometry style (data/README.md, issue 11).

    python lab/scripts/carving_visibility.py            # 4 test shapes per style, ~1 min on 1 thread

For each geometry style, on 4 coarse test shapes of the category a shipped detailizer pairs it with:
``toy.evaluation.carving_visibility`` (truth vs the same albedo on the uncarved shape, and vs flat mean colour, 4
canonical views at the prior's 32 px). Deterministic (style seed 0).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a checkout without installing

import numpy as np  # noqa: E402
import torch  # noqa: E402

from artdeco_lite.toy.evaluation import carving_visibility, test_shapes  # noqa: E402

PAIRS = {"wooden": "chair", "brick": "building", "striped": "cake", "golden": "animal", "mossy": "table"}


def main() -> None:
    torch.set_num_threads(1)
    print("| style | category | pixels the carving changes | pixels flat colour changes | pixels whose opacity it changes |")
    print("|---|---|---|---|---|")
    for style, category in PAIRS.items():
        rows = [carving_visibility(style, v) for _, v in test_shapes(category, 4)]
        m = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
        print(f"| {style} | {category} | {100 * m['carving']:.1f} % | {100 * m['flat']:.1f} % | "
              f"{100 * m['silhouette']:.1f} % |")


if __name__ == "__main__":
    main()
