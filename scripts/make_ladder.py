"""Issue 11's ladder: where the style's texture survives, rung by rung, on one unseen coarse shape per prompt.

    python scripts/make_ladder.py                    # -> data/results/ladder.npz + ladder.json (~4 min, 1 thread)
    python scripts/make_ladder.py --quick            # 10 steps per optimisation (tests only; not shipped)
    python scripts/make_ladder.py --prior P --out-dir outputs/ladder_P   # the rungs under another toy prior

Rungs (all with the shipped toy prior, or ``--prior``'s for rungs 1-3, and the recipe's SDS settings, TrainConfig
defaults: x0 form, CFG 7.5, t ~ U(0.02, 0.5), rescale 0.5):

0. ``truth``      -- the toy world's ``apply_style(style, coarse, seed=0)``, rendered like every 3D rung;
1. ``ddim``       -- DDIM samples of the prior for the prompt (20 steps, CFG 5): what the prior itself draws;
2. ``sds_2d``     -- 2D SDS on the truth's fixed silhouette (4 views, 32 px, from flat grey, 300 Adam steps, lr 0.05):
                     the prior's texture with no 3D and no network (:func:`artdeco_lite.ui.playground.optimize_images`);
3. ``per_shape``  -- the masked per-shape baseline (3D grids of this one shape, 300 steps, lr 1.0, 64 px renders;
                     :func:`artdeco_lite.baseline.optimize_per_shape`), paper Fig. 8;
4. ``detailizer`` -- the shipped detailizer's feed-forward output (it never saw this shape).

Each rung's figures (:mod:`artdeco_lite.metrics`) are relative to the truth's mean over
:data:`artdeco_lite.toy.evaluation.TRUTH_SEEDS`: texture (energy at the prior's 32 px), scale (texture period
ratio), speckle (1-2 px band at 64 px; 3D rungs only) and, for 3D rungs, Strict-/Loose-IoU. DDIM samples have no
opacity: their silhouette is "not white" (any channel below 0.92). Seeds: 0 everywhere.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

PROMPTS = {"a striped cake": "cake_striped", "a wooden chair": "chair_wooden"}  # prompt -> shipped detailizer
RUNGS = ("truth", "ddim", "sds_2d", "per_shape", "detailizer")
SDS_2D_STEPS, SDS_2D_LR = 300, 0.05
PER_SHAPE_STEPS, PER_SHAPE_LR = 300, 1.0  # lr 1.0: in reproduce's BASELINE_LR_GRID (0.3 leaves density below 30)


def ladder_for(prompt: str, detailizer: str, steps_2d: int, steps_3d: int, prior_path=None) -> dict:
    """All rungs for one prompt (``prior_path``: None = the shipped prior) -> {"views": {rung: (4, 3, 64, 64)
    float}, "figures": {rung: {...}}, "shape": label}."""
    from artdeco_lite.api import load_detailizer
    from artdeco_lite.baseline import optimize_per_shape
    from artdeco_lite.cameras import canonical_views
    from artdeco_lite.metrics import structure_scores, texture_energy, texture_period
    from artdeco_lite.sampling import ddim_sample
    from artdeco_lite.toy.evaluation import (detail_figures, relative_detail, render_views, test_shapes,
                                             truth_figures)
    from artdeco_lite.toy.styles import apply_style
    from artdeco_lite.toy.text import parse_prompt
    from artdeco_lite.toy.toy_prior import load_toy_prior
    from artdeco_lite.train_config import TrainConfig
    from artdeco_lite.ui.playground import optimize_images

    style, category = parse_prompt(prompt)[:2]
    label, coarse = test_shapes(category, 1)[0]
    cfg = TrainConfig.preset("toy", k=coarse.shape[0], prompt=prompt, category=category)  # the shipped recipe
    prior = load_toy_prior(prior_path)
    c2w = canonical_views().c2w
    truth = truth_figures(style, coarse)
    views, figs, timing = {}, {}, {}

    def add_3d(name, density, albedo, seconds):
        v, op = render_views(density, albedo, 64, 96, with_opacity=True)
        s = structure_scores(density, coarse)
        figs[name] = {**relative_detail(detail_figures(density, coarse, v, op), truth),
                      "strict_iou": s.strict_iou, "loose_iou": s.loose_iou, "seconds": seconds}
        views[name] = v.numpy()

    def add_2d(name, images, opacity, seconds):
        f = {"texture_energy": texture_energy(images, opacity), "texture_period": texture_period(images, opacity)}
        figs[name] = {"texture": f["texture_energy"] / truth["texture_energy"],
                      "scale": f["texture_period"] / truth["texture_period"], "seconds": seconds}
        views[name] = torch.nn.functional.interpolate(images, size=64, mode="nearest").numpy()

    t0 = time.perf_counter()
    d, a = apply_style(style, coarse, seed=0)
    add_3d("truth", d, a, time.perf_counter() - t0)

    t0 = time.perf_counter()
    sample = ddim_sample(prior, [prompt], c2w, n_steps=20, guidance_scale=5.0,
                         generator=torch.Generator().manual_seed(0)).clamp(0, 1)  # (4, 3, 32, 32)
    add_2d("ddim", sample, (sample < 0.92).any(1, keepdim=True).float(), time.perf_counter() - t0)

    _, op32 = render_views(d, a, prior.image_size, 96, with_opacity=True)
    sil = (op32 > 0.5).float()  # the truth's silhouette at the prior's resolution, fixed
    t0 = time.perf_counter()
    r = optimize_images(prior, prompt, c2w=c2w, steps=steps_2d, lr=SDS_2D_LR, form=cfg.sds.form,
                        guidance_scale=cfg.sds.guidance_scale, t_schedule=cfg.sds.t_range,
                        recon_std_rescale=cfg.sds.recon_std_rescale, seed=0, snapshots=2, silhouette=sil,
                        init=torch.full((4, 3, prior.image_size, prior.image_size), 0.5))  # flat grey: no texture
    add_2d("sds_2d", r.final, sil, time.perf_counter() - t0)

    t0 = time.perf_counter()
    per = optimize_per_shape(coarse, prior, steps=steps_3d, lr=PER_SHAPE_LR, config=cfg)
    add_3d("per_shape", per.density, per.albedo, time.perf_counter() - t0)

    det = load_detailizer(detailizer)
    det.detailize(coarse)  # warm-up
    t0 = time.perf_counter()
    d, a = det.detailize(coarse)
    add_3d("detailizer", d, a, time.perf_counter() - t0)
    return {"views": views, "figures": figs, "shape": label, "style": style, "detailizer": detailizer}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10 steps per optimisation, written to outputs/ladder/")
    ap.add_argument("--out-dir", default=None, help="default: data/results (outputs/ladder with --quick)")
    ap.add_argument("--prior", default=None, help="toy prior file for rungs 1-3 (default: the shipped one; the "
                                                  "detailizer rung is always the shipped detailizer)")
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    out = Path(args.out_dir or (REPO / ("outputs/ladder" if args.quick else "data/results")))
    out.mkdir(parents=True, exist_ok=True)
    steps = (10, 10) if args.quick else (SDS_2D_STEPS, PER_SHAPE_STEPS)
    t0 = time.perf_counter()
    result, arrays = {"rungs": list(RUNGS), "steps": {"sds_2d": steps[0], "per_shape": steps[1]}, "prompts": {}}, {}
    for i, (prompt, name) in enumerate(PROMPTS.items()):
        r = ladder_for(prompt, name, *steps, prior_path=args.prior)
        result["prompts"][prompt] = {k: r[k] for k in ("figures", "shape", "style", "detailizer")}
        arrays[f"views_{i}"] = np.stack([(r["views"][k] * 255).round().astype(np.uint8) for k in RUNGS])
        print(prompt, json.dumps({k: {m: round(x, 3) for m, x in f.items()} for k, f in r["figures"].items()}))
    result["seconds"] = time.perf_counter() - t0
    result["command"] = "python scripts/make_ladder.py" + (" --quick" if args.quick else "") + (
        f" --prior {args.prior}" if args.prior else "")
    np.savez_compressed(out / "ladder.npz", prompts=np.array(list(PROMPTS)), rungs=np.array(RUNGS), **arrays)
    (out / "ladder.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    print(f"wrote {out / 'ladder.npz'} and ladder.json in {result['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
