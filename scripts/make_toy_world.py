"""Render the toy world (train + held-out splits) that the toy prior and the judge are trained on.

    python scripts/make_toy_world.py --seed 0 --out outputs/toyworld --groups-per-prompt 40
    python scripts/make_toy_world.py --seed 0 --out outputs/judgeworld --styles judge   # + distractor styles
    python scripts/make_toy_world.py --version 2 --seed 0 --out outputs/toyworld_v2    # + normal maps, zoom groups

``--version 2`` (issue 28) also stores each group's camera-space normal map and adds ``--zoom-groups-per-prompt``
zoom-in groups per style x category (default: half of the groups per prompt); version 1, the default, is the
world the shipped prior was trained on, rendered exactly as before.

Writes ``{out}/train.npz`` (coarse train split) and ``{out}/heldout.npz`` (coarse *test* split, seed + 1,
``--heldout-groups-per-prompt`` groups) plus ``{out}/meta.json`` (config, sizes, generation time).
Load with :func:`artdeco_lite.toy.toyworld.load_toy_world`. Not shipped (tens of MB); deterministic given the seed
(and the same torch/numpy build).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from artdeco_lite.toy.toyworld import (ALL_STYLES, DEFAULT_DIR, STYLES, ToyWorldConfig, make_toy_world,
                                       save_toy_world)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="master seed (held-out split uses seed + 1)")
    ap.add_argument("--out", default=DEFAULT_DIR, help="output directory")
    ap.add_argument("--groups-per-prompt", type=int, default=ToyWorldConfig.groups_per_prompt,
                    help="4-view groups per prompt in the train split (48 prompts)")
    ap.add_argument("--heldout-groups-per-prompt", type=int, default=4, help="groups per prompt, held-out split")
    ap.add_argument("--size", type=int, default=ToyWorldConfig.size, help="stored image side")
    ap.add_argument("--render-res", type=int, default=ToyWorldConfig.render_res, help="render side before downsampling")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1 is fastest on a shared 2-core machine; raise it on an idle laptop)")
    ap.add_argument("--styles", default="prior", help="'prior' (the 8 prompt styles, what the toy prior is "
                    "trained on), 'judge' (+ the judge-only distractor styles), or a comma-separated list")
    ap.add_argument("--splits", default="train,heldout", help="comma-separated subset of train,heldout")
    ap.add_argument("--version", type=int, choices=(1, 2), default=1,
                    help="1: albedo renders (the shipped prior's world); 2: + normal maps and zoom-in groups")
    ap.add_argument("--zoom-groups-per-prompt", type=int, default=None,
                    help="version 2: zoom-in groups per style x category (default: half of the split's groups)")
    ap.add_argument("--zoom-range", type=float, nargs=2, default=(2.0, 3.0), help="version 2: zoom factor range")
    args = ap.parse_args(argv)
    if args.version == 1 and args.zoom_groups_per_prompt:
        raise SystemExit("--zoom-groups-per-prompt needs --version 2")
    torch.set_num_threads(args.threads)
    styles = {"prior": STYLES, "judge": ALL_STYLES}.get(args.styles) or tuple(args.styles.split(","))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    for split in args.splits.split(","):
        if split not in ("train", "heldout"):
            raise SystemExit(f"unknown split {split!r}; use train and/or heldout")
        n = args.groups_per_prompt if split == "train" else args.heldout_groups_per_prompt
        n_zoom = 0 if args.version == 1 else (n // 2 if args.zoom_groups_per_prompt is None else
                                              args.zoom_groups_per_prompt)
        cfg = ToyWorldConfig(groups_per_prompt=n, size=args.size, render_res=args.render_res,
                             split="train" if split == "train" else "test", styles=styles,
                             seed=args.seed if split == "train" else args.seed + 1, version=args.version,
                             zoom_groups_per_prompt=n_zoom, zoom_range=tuple(args.zoom_range))
        t0 = time.time()
        world = make_toy_world(cfg, progress=True)
        path = save_toy_world(world, out / f"{split}.npz")
        dt = time.time() - t0
        meta[split] = dict(config=cfg.to_dict(), groups=len(world), seconds=round(dt, 1),
                           megabytes=round(path.stat().st_size / 2**20, 2))
        print(f"{split}: {len(world)} groups ({world.meta['rendered_groups']} rendered) in {dt:.0f} s -> {path} "
              f"({meta[split]['megabytes']} MB)")
    meta_path.write_text(json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
