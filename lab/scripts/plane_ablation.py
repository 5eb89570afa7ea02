"""Which position plane carries which texture: flatten one albedo plane of a detailizer and re-evaluate it
(data/README.md, "Vertical streaks and the position planes"; issue 11).

    python lab/scripts/plane_ablation.py chair_wooden cake_striped          # plane 0 = (x, y), ~2 min per detailizer
    python lab/scripts/plane_ablation.py outputs/x/cake.pt --plane 1 2 --out-dir outputs/plane_ablation

Each plane named by ``--plane`` of the triplane albedo (0 = (x, y), 1 = (x, z), 2 = (y, z); ``Detailizer._pos``) is
replaced by its per-channel mean, so its colour offset stays and its pattern goes. An (x, y) texel is constant along
z: whatever that plane holds is painted down every wall as vertical streaks. Prints the evaluation of
``train_detailizers.evaluate`` (10 unseen test shapes) before (the checkpoint's recorded evaluation where it has one)
and after; the flattened checkpoints go to
``--out-dir`` (for ``lab/scripts/recipe_search.py --compare``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a checkout without installing
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))  # train_detailizers

import torch  # noqa: E402

from artdeco_lite.api import load_detailizer, resolve_detailizer  # noqa: E402
from train_detailizers import evaluate  # noqa: E402

KEYS = ("strict_iou", "style", "texture", "scale", "carved", "speckle")


def flattened(name: str, planes, out_dir: Path) -> Path:
    """Save ``name`` with the albedo planes ``planes`` (ints) replaced by their means; -> the new checkpoint's path."""
    det = load_detailizer(name)
    mode = getattr(det.config, "pos_grid_mode", "triplane")  # after d9900e6 the planes are always a triplane
    if mode != "triplane":
        raise SystemExit(f"{name}: pos_grid_mode is {mode!r}, not 'triplane'")
    with torch.no_grad():
        for plane in planes:
            p = det.pos_albedo[:, :, plane]
            p.copy_(p.mean(dim=(-1, -2), keepdim=True).expand_as(p))
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{Path(name).stem}_flat{''.join(map(str, planes))}.pt"
    det.metadata.pop("eval", None)  # the original's evaluation is not this file's
    det.save(path, flattened_albedo_planes=list(planes), flattened_from=str(name))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("detailizers", nargs="+", help="shipped names or checkpoint files")
    ap.add_argument("--plane", type=int, nargs="+", default=[0], choices=(0, 1, 2),
                    help="the planes to flatten: 0 = (x, y) (default), 1 = (x, z), 2 = (y, z)")
    ap.add_argument("--out-dir", type=Path, default=Path("outputs/plane_ablation"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print("| detailizer | albedo plane | " + " | ".join(KEYS) + " |")
    print("|---|---|" + "---|" * len(KEYS))
    for name in args.detailizers:
        recorded = load_detailizer(name).metadata.get("eval")  # train_detailizers.py stores the same evaluate()
        flat = " ".join(map(str, args.plane))
        rows = (("as trained", recorded or resolve_detailizer(name)),
                (f"{flat} flattened", flattened(name, args.plane, args.out_dir)))
        for label, e in rows:
            e = e if isinstance(e, dict) else evaluate(e)
            print(f"| {Path(name).stem} | {label} | " + " | ".join(f"{e[k]:.3f}" for k in KEYS) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
