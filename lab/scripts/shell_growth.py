"""Material grown into the structure mask's shell, and what Eq. (2) sees of it (issue 11, Strict-IoU).

    python lab/scripts/shell_growth.py                                   # the shipped striped detailizers
    python lab/scripts/shell_growth.py data/checkpoints/chair_wooden.pt other.pt --category chair table

Prints two tables (seed 0, 1 thread, ~1 min):

1. per checkpoint and unseen test shape: the fine voxels above the occupancy threshold (30) *outside* the
   upsampled coarse voxels ("shell", % of ``|upsample(v)|``: growth, which Strict-IoU counts), the fine voxels of
   ``upsample(v)`` below it ("carved", %), and Strict-IoU;
2. the mask loss of Eq. (2) (``losses.mask_loss``, 64 px, the training cameras) against the coarse render m_hat,
   for ``upsample(v)`` at the detailizer's density 50, for ``upsample(v)`` grown by one fine voxel (a filled shell)
   and for the toy world's carved truth: if a filled shell costs far more than ``upsample(v)``, the mask loss can
   see it, and growth that survives training comes from SDS.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from artdeco_lite.cameras import sample_camera_groups  # noqa: E402
from artdeco_lite.losses import mask_loss  # noqa: E402
from artdeco_lite.metrics import OCCUPANCY_THRESHOLD, carved_fraction, grown_fraction, structure_scores  # noqa: E402
from artdeco_lite.networks import Detailizer  # noqa: E402
from artdeco_lite.render import render_coarse_opacity  # noqa: E402
from artdeco_lite.toy.evaluation import test_shapes  # noqa: E402
from artdeco_lite.toy.styles import apply_style  # noqa: E402
from artdeco_lite.voxels import dilate_t, upsample_nearest_t  # noqa: E402

SHIPPED = {"data/checkpoints/furniture_striped.pt": ("chair", "table"), "data/checkpoints/cake_striped.pt": ("cake",)}


def growth_rows(path: str, categories, n: int) -> list[str]:
    """Table 1 rows of one checkpoint: shell / carved % of |upsample(v)| and Strict-IoU per unseen shape."""
    det = Detailizer.load(path).eval()
    rows = []
    for cat in categories:
        for label, v in test_shapes(cat, n):
            density, _ = det.detailize(v)
            rows.append(f"| {Path(path).stem} | {label} | {100 * grown_fraction(density, v):.1f} | "
                        f"{100 * carved_fraction(density, v):.1f} | {structure_scores(density, v).strict_iou:.3f} |")
    return rows


def mask_loss_rows(categories, style: str, n: int, groups: int) -> list[str]:
    """Table 2 rows: mean Eq. (2) loss of upsample(v), a filled one-voxel shell and the truth, per category."""
    gen = torch.Generator().manual_seed(0)
    rows = []
    for cat in categories:
        losses = {"upsample(v)": [], "+ one-voxel shell": [], "truth (carved)": []}
        for _, v in test_shapes(cat, n, split="train"):
            up = upsample_nearest_t(torch.tensor(v, dtype=torch.float32)[None, None], 4)
            truth = (torch.tensor(apply_style(style, v)[0])[None, None] > OCCUPANCY_THRESHOLD).float()  # density 50
            for _ in range(groups):
                cams = sample_camera_groups(gen, 1, n_views=4)
                m_hat = render_coarse_opacity(up, cams, 64, 64)
                for name, grid in zip(losses, (up, dilate_t(up), truth)):
                    m = render_coarse_opacity(grid, cams, 64, 64, density=50.0)
                    losses[name].append(float(mask_loss(m, m_hat)))
        rows.append(f"| {cat} | " + " | ".join(f"{np.mean(x):.2e}" for x in losses.values()) + " |")
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="*", help="detailizer files (default: the shipped striped ones)")
    ap.add_argument("--category", nargs="+", default=None, help="categories of the given checkpoints' test shapes")
    ap.add_argument("--shapes", type=int, default=3, help="shapes per category")
    ap.add_argument("--style", default="striped", help="the toy-world style of the truth in table 2")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    plan = {p: tuple(args.category or ("chair",)) for p in args.checkpoints} or SHIPPED
    print("| checkpoint | shape | shell % | carved % | Strict-IoU |\n|---|---|---|---|---|")
    for path, cats in plan.items():
        print("\n".join(growth_rows(path, cats, args.shapes)))
    cats = sorted({c for cs in plan.values() for c in cs})
    print(f"\nEq. (2) against m_hat (64 px, {args.shapes} training shapes x 3 camera groups; density 50):\n")
    print("| category | upsample(v) | + one-voxel shell | truth (carved) |\n|---|---|---|---|")
    print("\n".join(mask_loss_rows(cats, args.style, args.shapes, groups=3)))


if __name__ == "__main__":
    main()
