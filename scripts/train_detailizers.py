"""Train the shipped detailizers into data/checkpoints/ with the two-stage curriculum (paper §3.4), then evaluate them.

    python scripts/train_detailizers.py --jobs 2                 # the shipped set: toy preset (800 steps), seed 0 (~7.5 min each, two at a time)
    python scripts/train_detailizers.py --only chair_wooden --steps 600
    python scripts/train_detailizers.py --summary                # the table of the trained set (from the JSONs)

Each detailizer trains in its own subprocess (``--jobs`` at a time, one torch thread each) through the CLI's
``python -m artdeco_lite train`` (:func:`artdeco_lite.apps.cli.cmd_train`: config, prompt, categories, k, steps, seed
and wall time go into the checkpoint's metadata). The same subprocess then evaluates it on the category's coarse
*test* split (:func:`artdeco_lite.toy.evaluation.evaluate_detailizer`: Strict-/Loose-IoU, the toy judge's style score,
ms per detailization) and writes the result into the metadata (``eval``) and next to it as ``<name>.json``.
Previews, the resumable ``checkpoint.pt`` and the log of each run go to ``--run-root/<name>/``.

Without the trained toy prior (``data/toy_prior/toy_prior.pt``), ``--untrained-prior`` runs the pipeline end to
end against a randomly initialised prior (for testing the script only: the result has no style).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # run from a checkout without installing

from artdeco_lite.train_config import load_config  # noqa: E402

# name -> prompt; the categories come from the prompt (artdeco_lite.toy.text.prompt_categories: furniture = chair + table)
SHIPPED = {
    "chair_wooden": "a wooden chair",
    "building_brick": "a brick building",
    "animal_golden": "a golden animal",
    "furniture_wooden": "a wooden piece of furniture",  # cross-category (paper §4.3): chairs + tables
    "cake_striped": "a striped cake",
    "table_mossy": "a mossy table",  # a geometry style (bumps and pits) on a category no other detailizer has
    "furniture_striped": "a striped piece of furniture",  # a second cross-category detailizer (corrugated bands)
}
OPTIONAL: dict[str, str] = {}  # trained only with --all or --only NAME
ALL = {**SHIPPED, **OPTIONAL}
# The shipped recipe is the `toy` preset (artdeco_lite/configs/toy.json, `train --config toy`): the TrainConfig
# defaults (the paper's method at a CPU scale) plus every departure the toy prior needs, each with its reason, and
# the shipped runs' scale pinned. Each checkpoint's metadata records its full config.
PRESET = "toy"
TRAIN_SET = load_config(PRESET)
EVAL_SHAPES = 10  # test shapes per detailizer (the paper evaluates 10 per category), split over its categories


def single_thread_env() -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    env.setdefault("PYTHONPATH", str(REPO))
    return env


def set_args(args) -> list[str]:
    """CLI arguments: the preset first, then the command line's own ``--set`` pairs (they override it)."""
    return ["--config", PRESET] + [a for pair in args.set or () for a in ("--set", pair)]


# --------------------------------------------------------------------------- one run (in its own subprocess)
def evaluate(path: Path, n_shapes: int = EVAL_SHAPES) -> dict:
    """Strict/Loose-IoU, style score and ms per detailization of the checkpoint at ``path`` on its test shapes."""
    import numpy as np

    from artdeco_lite.api import load_detailizer
    from artdeco_lite.toy.evaluation import DETAIL_KEYS, evaluate_detailizer, judge_missing, summarize, test_shapes

    det = load_detailizer(path)
    meta = det.metadata
    cats = list(meta.get("categories") or [meta["category"]])
    per = [n_shapes // len(cats) + (i < n_shapes % len(cats)) for i in range(len(cats))]
    shapes = [s for c, n in zip(cats, per) for s in test_shapes(c, n, int(meta["k"]))]
    t0 = time.perf_counter()
    rows = evaluate_detailizer(det, shapes, meta["prompt"], keep=True)  # keep: each row holds its density too
    mean = summarize(path.stem, meta["prompt"], rows)
    inside = [r["density"][r["density"] > 0] for r in rows]  # the density where the mask allows it
    density = {f"p{q}": round(float(np.mean([np.percentile(d, q) if d.size else 0.0 for d in inside])), 2)
               for q in (10, 50, 99)}
    keys = ("strict_iou", "loose_iou", "style", *DETAIL_KEYS)
    return {"n_shapes": len(rows), "split": "test", "categories": cats,
            **{k: round(mean[k], 4) for k in keys + ("ms",)},
            "style_note": judge_missing() or ("toy judge: 100 * p(prompt's style | view) over 8 styles, 2 palette "
                                              "twins and 'untextured', chance 9.1"),
            "detail_note": "texture / scale / carved / detail: output / toy-world truth (mean of seeds 0, 1) for the same shape",
            "ms_note": "one detailization k^3 -> (4k)^3, 1 torch thread, mean over the shapes",
            "density": density, "density_note": "percentiles of the density inside the mask, mean over the shapes; "
                                                 "the toy truth is 0 or 50",
            "eval_wall_s": round(time.perf_counter() - t0, 1),
            "per_shape": [{k: (round(float(r[k]), 4) if k != "label" else r[k])
                           for k in ("label",) + keys + ("ms",)} for r in rows],
            "std": {k: round(float(np.nanstd([r[k] for r in rows])), 4) for k in keys}}


HISTORY_KEYS = ("stage", "sds", "reg", "lambda_reg", "t_min", "t_max", "time_s")


def compact_history(run_dir: Path) -> dict:
    """The run's per-step losses and schedules, column-wise (from the trainer's ``checkpoint.pt``), or {}."""
    from artdeco_lite.checkpointing import load_checkpoint

    path = run_dir / "checkpoint.pt"
    if not path.is_file():
        return {}
    hist = load_checkpoint(path)["history"]
    return {k: [round(float(h[k]), 5) if k != "stage" else int(h[k]) for h in hist] for k in HISTORY_KEYS}


def worker(args) -> int:
    """Train one detailizer with the CLI, evaluate it, store the eval in its metadata and ``<name>.json``."""
    import torch

    from artdeco_lite.apps.cli import main as cli_main
    from artdeco_lite.networks import Detailizer

    torch.set_num_threads(1)
    name, out_dir, run_dir = args.worker, Path(args.out_dir), Path(args.run_root) / args.worker
    path = out_dir / f"{name}.pt"
    cmd = ["train", "--prompt", ALL[name], "--seed", str(args.seed), "--out", str(path), "--run-dir", str(run_dir),
           "--overwrite"]  # retraining replaces the earlier run
    cmd += ["--steps", str(args.steps)] if args.steps is not None else []
    cmd += ["--prior", args.prior] if args.prior else []
    cmd += set_args(args)
    if not getattr(args, "evaluate_only", False):
        print("python -m artdeco_lite " + " ".join(f'"{c}"' if " " in c else c for c in cmd), flush=True)
        rc = cli_main(cmd)
        if rc:
            return rc
    ev = evaluate(path)
    det = Detailizer.load(path)
    det.save(path, eval={k: v for k, v in ev.items() if k != "per_shape"}, command=args.command_line)
    record = {"name": name, **{k: det.metadata[k] for k in ("prompt", "categories", "k", "steps", "seed",
                                                            "wall_time_s")},
              "command": args.command_line, "bytes": path.stat().st_size, "eval": ev}
    if args.prior:
        record["prior"] = args.prior
    record["history"] = "@history@"  # per step, for notebook 06's loss curves; one line per column
    text = json.dumps(record, indent=2).replace('"@history@"', json.dumps(compact_history(run_dir)))
    (out_dir / f"{name}.json").write_text(text + "\n")
    print(f"{name}: strict {ev['strict_iou']:.3f} loose {ev['loose_iou']:.3f} style {ev['style']:.1f} "
          f"{ev['ms']:.0f} ms, trained in {record['wall_time_s']:.0f} s -> {path}", flush=True)
    return 0


def _training_command(path: Path) -> str:
    """The command stored in a trained checkpoint's metadata (for re-evaluations), or ""."""
    from artdeco_lite.networks import Detailizer

    return str(Detailizer.load(path).metadata.get("command") or "") if path.is_file() else ""


# --------------------------------------------------------------------------- the launcher
def launch(names, args, command_line: str) -> int:
    """Run one subprocess per name, ``args.jobs`` at a time; returns the number of failed runs."""
    run_root = Path(args.run_root)
    run_root.mkdir(parents=True, exist_ok=True)
    Path(args.out_dir).mkdir(parents=True, exist_ok=True)
    queue, running, failed = list(names), {}, 0
    t0 = time.perf_counter()
    while queue or running:
        while queue and len(running) < args.jobs:
            name = queue.pop(0)
            cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", name, "--seed", str(args.seed),
                   "--out-dir", args.out_dir, "--run-root", args.run_root, "--command-line", command_line]
            cmd += ["--steps", str(args.steps)] if args.steps is not None else []
            cmd += ["--prior", args.prior] if args.prior else []
            cmd += [a for pair in args.set or () for a in ("--set", pair)]
            log = open(run_root / f"{name}.log", "w")
            running[name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=single_thread_env(),
                                              cwd=REPO), log, time.perf_counter())
            print(f"[{time.perf_counter() - t0:6.0f} s] started {name} (log {run_root / f'{name}.log'})", flush=True)
        time.sleep(2)
        for name, (proc, log, start) in list(running.items()):
            if proc.poll() is not None:
                log.close()
                del running[name]
                failed += proc.returncode != 0
                status = "done" if proc.returncode == 0 else f"FAILED (exit {proc.returncode}, see its log)"
                print(f"[{time.perf_counter() - t0:6.0f} s] {name} {status} after {time.perf_counter() - start:.0f} s",
                      flush=True)
    return failed


def summary_table(out_dir: Path, names) -> str:
    """Markdown table of the runs' ``<name>.json`` records (for data/README.md)."""
    lines = ["| detailizer | prompt | training shapes | steps | train wall s | Strict-IoU | Loose-IoU | style | "
             "texture | scale | carved | detail | speckle | density p50 / p99 | ms / shape | size |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        p = out_dir / f"{name}.json"
        if not p.is_file():
            continue
        r = json.loads(p.read_text())
        e = r["eval"]
        fig = " | ".join("n/a" if e.get(k) is None or e[k] != e[k] else f"{e[k]:.2f}"
                         for k in ("texture", "scale", "carved", "detail", "speckle"))
        dens = e.get("density") or {}
        lines.append(f"| {name} | {r['prompt']} | {' + '.join(r['categories'])} (k={r['k']}) | {r['steps']} | "
                     f"{r['wall_time_s']:.0f} | {e['strict_iou']:.3f} | {e['loose_iou']:.3f} | "
                     f"{e['style']:.1f} | {fig} | {dens.get('p50', float('nan')):.0f} / {dens.get('p99', float('nan')):.0f} | "
                     f"{e['ms']:.0f} | {r['bytes'] / 1e3:.0f} kB |")
    return "\n".join(lines)


def untrained_prior(path: Path) -> str:
    """Save a randomly initialised toy prior (seed 0) to ``path`` for an end-to-end test of this script."""
    import torch

    from artdeco_lite.toy.toy_prior import ToyMVDiffusion

    torch.manual_seed(0)
    ToyMVDiffusion().save(path, note="UNTRAINED: for testing scripts/train_detailizers.py only")
    return str(path)


def main(argv=None) -> int:
    from artdeco_lite.api import CHECKPOINT_DIR

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", choices=sorted(ALL), help="train only these (default: the shipped set)")
    ap.add_argument("--all", action="store_true", help=f"also train the optional ones ({', '.join(OPTIONAL)})")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time (one torch thread each)")
    ap.add_argument("--steps", type=int, default=None, help=f"SDS steps of both stages (default: the {PRESET!r} "
                    "preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out-dir", default=str(CHECKPOINT_DIR), help="where <name>.pt and <name>.json go")
    ap.add_argument("--run-root", default="outputs/train_detailizers", help="logs, previews, resumable state")
    ap.add_argument("--prior", default=None, help="toy prior file (default: the shipped one)")
    ap.add_argument("--untrained-prior", action="store_true",
                    help="use a random toy prior (testing the script without data/toy_prior/toy_prior.pt)")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help=f"override a TrainConfig field on top of the {PRESET!r} preset (repeatable)")
    ap.add_argument("--summary", action="store_true", help="only print the table of the existing <name>.json")
    ap.add_argument("--evaluate-only", action="store_true",
                    help="re-evaluate the trained <name>.pt in --out-dir (and rewrite <name>.json) without training")
    ap.add_argument("--worker", choices=sorted(ALL), help=argparse.SUPPRESS)
    ap.add_argument("--command-line", default="", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args)
    names = args.only or list(ALL if args.all else SHIPPED)
    if args.summary:
        print(summary_table(Path(args.out_dir), names))
        return 0
    if args.jobs < 1:
        ap.error("--jobs must be >= 1")
    if args.evaluate_only:  # one after the other, in this process; the record keeps the training command
        for name in names:
            args.worker = name
            args.command_line = args.command_line or _training_command(Path(args.out_dir) / f"{name}.pt")
            if worker(args):
                return 1
        print(summary_table(Path(args.out_dir), names))
        return 0
    command_line = "python scripts/train_detailizers.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.untrained_prior:
        Path(args.run_root).mkdir(parents=True, exist_ok=True)
        args.prior = untrained_prior(Path(args.run_root) / "untrained_prior.pt")
    t0 = time.perf_counter()
    failed = launch(names, args, command_line)
    print(f"\n{len(names) - failed}/{len(names)} runs finished in {time.perf_counter() - t0:.0f} s\n")
    print(summary_table(Path(args.out_dir), names))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
