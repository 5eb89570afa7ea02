"""Command line: ``python -m artdeco_lite {list, info, detailize, train, evaluate, demo, reproduce}``.

Any bad input (wrong shape, non-binary or empty grid, NaN, too large a grid, unknown detailizer, unknown prompt
word, missing or unreadable file, bad suffix, bad option or ``--set`` value, unwritable output) prints exactly one
line ``error: ...`` on stderr and exits with code 2, before any slow work; output files are written atomically, so
a failed command leaves no partial file.

``train`` always has a run folder (``--run-dir``, default ``outputs/runs/<prompt>``) with the resumable
``checkpoint.pt``, ``config.json`` and ``metrics.jsonl``; Ctrl-C / SIGTERM checkpoint after the current step (exit
128 + signal) and ``train --resume RUN_DIR`` continues bit-identically; a folder holding an earlier run's
checkpoint is refused unless ``--overwrite``, and so is a folder another ``train`` holds (its ``.lock``). Error and
warning lines are cut to 300 characters. The library logs through ``logging``; the CLI shows INFO on stderr.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from ..voxels import MAX_K  # largest coarse grid `detailize` accepts (output (4k)^3; the paper uses k = 32)
from .args import UsageError, config_overrides

__all__ = ["main", "build_parser"]

EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints the usage too; we promise exactly one line
        raise UsageError(message)


MAX_LINE = 300  # characters of an error / warning message: a 1 MB prompt must not echo back as a 1 MB line


def _one_line(msg: object) -> str:
    """A message as one line (newlines and runs of blanks -> one space), cut to :data:`MAX_LINE` with "..."."""
    text = " ".join(str(msg).split())
    return text if len(text) <= MAX_LINE else text[:MAX_LINE - 3] + "..."


def _shown(value: object) -> str:
    """A metadata value as printable text: control characters (newlines, ANSI escapes) written as escapes, so a
    checkpoint cannot forge output lines or colour the terminal."""
    text = str(value)
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


# --------------------------------------------------------------------------- commands
def cmd_list(args) -> int:
    from ..api import CHECKPOINT_DIR, detailizer_info, list_detailizers

    names = list_detailizers()
    if not names:
        print(f"no detailizer shipped in {CHECKPOINT_DIR} (train one: python -m artdeco_lite train --prompt ...)")
    for n in names:
        try:  # formatting inside: odd metadata (a number, a dict) is one more unreadable file
            meta = detailizer_info(n)
            line = (f"{_shown(n):24s} category={_shown(meta.get('category', '?')):9s} "
                    f"steps={_shown(meta.get('steps', '?'))}  prompt={_shown(repr(meta.get('prompt', '?')))}")
        except (ValueError, TypeError) as e:  # one unreadable file must not hide the others: say so and go on
            print(f"warning: skipped {_shown(n)}: {_one_line(e)}", file=sys.stderr)
            continue
        print(line)
    return 0


def cmd_info(args) -> int:
    from ..api import detailizer_info

    print(json.dumps(detailizer_info(args.name), indent=2, default=str))
    return 0


def cmd_detailize(args) -> int:
    from ..api import load_detailizer
    from ..checkpointing import check_writable_file
    from ..export import check_mesh_suffix, export_mesh
    from ..voxels import load_voxels

    check_mesh_suffix(args.out)  # before any work: a bad suffix or an unwritable --out must not cost a forward pass
    check_writable_file(args.out, what="--out mesh")
    v = load_voxels(args.input, max_k=MAX_K)  # the size is checked from the header, before the data is read
    k = v.shape[0]
    det = load_detailizer(args.detailizer)
    trained_k = det.metadata.get("k")
    if trained_k is not None and int(trained_k) != k:
        print(f"note: this detailizer was trained on {trained_k}^3 grids; the input is {k}^3 (it still runs: the "
              "networks are fully convolutional, but details will be scaled differently)")
    t0 = time.perf_counter()
    density, albedo = det.detailize(v)
    ms = (time.perf_counter() - t0) * 1e3
    mesh = export_mesh(density, albedo, args.out, threshold=args.threshold, smooth=args.smooth)
    K = density.shape[0]
    print(f"wrote {args.out}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces "
          f"({k}^3 -> {K}^3 in {ms:.0f} ms, iso-level {args.threshold:g})")
    return 0


def cmd_train(args) -> int:
    from .train_command import cmd_train as run  # the run folder, --config, --resume: artdeco_lite.apps.train_command

    return run(args)


def cmd_evaluate(args) -> int:
    from ..api import list_detailizers, load_detailizer
    from ..toy.evaluation import (SUMMARY_COLUMNS, TABLE_LEGEND, evaluate_detailizer, format_table, judge_missing, summarize,
                       test_shapes)

    if args.n_shapes < 1:
        raise UsageError(f"--n-shapes must be >= 1; got {args.n_shapes}")
    names = list_detailizers() if args.detailizer == "all" else [args.detailizer]
    if not names:
        raise ValueError("no detailizer shipped in data/checkpoints; pass --detailizer PATH.pt")
    dets = [(n, load_detailizer(n)) for n in names]  # validate every name before the slow part
    if not args.no_style and judge_missing():
        print(judge_missing())
    summary = []
    for name, det in dets:
        meta = det.metadata
        category, prompt = meta.get("category", "chair"), meta.get("prompt", "")
        shapes = test_shapes(category, args.n_shapes, int(meta.get("k", 16)))
        rows = evaluate_detailizer(det, shapes, prompt, progress=str(name), style=not args.no_style,
                                   detail=not args.no_style)
        summary.append(summarize(str(name), prompt, rows))
    print(format_table(summary, SUMMARY_COLUMNS))
    print(TABLE_LEGEND)
    return 0


def cmd_demo(args) -> int:
    from .demo import DemoConfig, run_demo

    run_demo(DemoConfig(out=Path(args.out), quick=args.quick))
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import RUNS, ReproduceConfig, run_reproduce
    from ..train_config import TrainConfig

    if args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1; got {args.jobs}")
    only = tuple(n for n in args.only.split(",") if n) if args.only else None
    if only is not None and (not only or any(n not in RUNS for n in only)):
        raise UsageError(f"--only takes run names from {list(RUNS)} (comma-separated); got {args.only!r}")
    try:
        seeds = tuple(int(x) for x in args.seeds.split(",")) if args.seeds else None
    except ValueError:
        raise UsageError(f"--seeds takes comma-separated integers, e.g. 0,1; got {args.seeds!r}") from None
    kw = {k: v for k, v in (("steps", args.steps), ("baseline_steps", args.baseline_steps), ("out", args.out),
                            ("prior", args.prior), ("preset", args.config), ("seeds", seeds),
                            ("baseline_lr", args.baseline_lr)) if v is not None}
    overrides = config_overrides(args.set, TrainConfig)  # on top of the preset; checked with it below
    if args.prior is not None and Path(args.prior).is_file():
        from ..toy.toy_prior import load_toy_prior

        load_toy_prior(args.prior)  # an unreadable prior: one error line now, not a traceback from a worker
    cfg = (ReproduceConfig.quick if args.quick else ReproduceConfig)(only=only, jobs=args.jobs, overrides=overrides,
                                                                     **kw)  # a bad preset / value: ValueError now
    command = "python -m artdeco_lite reproduce" + "".join(
        f" {flag} {val}" for flag, val in (("--config", args.config), ("--seeds", args.seeds), ("--only", args.only),
                                           ("--jobs", args.jobs), ("--steps", args.steps),
                                           ("--baseline-steps", args.baseline_steps),
                                           ("--baseline-lr", args.baseline_lr), ("--out", args.out),
                                           ("--prior", args.prior))
        if val is not None) + "".join(f" --set {p}" for p in args.set or ()) + (" --quick" if args.quick else "")
    payload = run_reproduce(cfg, command=command)
    print(f"wrote {Path(cfg.out) / 'reproduce.json'} and reproduce.md (run time {payload['wall_s'] / 60:.1f} min)")
    print((Path(cfg.out) / "reproduce.md").read_text())
    return 0


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from ..export import EXPORT_THRESHOLD
    from ..train_config import preset_names

    p = _Parser(prog="python -m artdeco_lite", description="ART-DECO-lite: text-guided 3D detailizers on a CPU.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("list", help="list the shipped detailizers")
    s.set_defaults(func=cmd_list)

    s = sub.add_parser("info", help="show one detailizer's metadata (prompt, category, steps, seed, ...)")
    s.add_argument("name", help="shipped name or path to a .pt checkpoint")
    s.set_defaults(func=cmd_info)

    s = sub.add_parser("detailize", help="coarse voxels (.npy) -> detailed mesh (.glb/.ply/.obj)")
    s.add_argument("input", metavar="IN.npy", help="(k, k, k) bool or 0/1 array indexed [x, y, z], z up")
    s.add_argument("--detailizer", required=True, help="shipped name (see `list`) or path to a .pt checkpoint")
    s.add_argument("--out", required=True, help="output mesh; format from the suffix: .glb, .ply or .obj")
    s.add_argument("--threshold", type=float, default=EXPORT_THRESHOLD,
                   help=f"iso-level of the surface in density units (default {EXPORT_THRESHOLD:g}, the paper's "
                        "occupancy threshold; lower keeps more faint material)")
    s.add_argument("--smooth", action="store_true", help="Taubin-smooth the mesh")
    s.set_defaults(func=cmd_detailize)

    s = sub.add_parser("train", help="train a detailizer for a prompt with SDS and the toy prior")
    s.add_argument("--prompt", default=None, help='e.g. "a wooden chair" (toy vocabulary; required unless --config '
                   "sets it or --resume)")
    s.add_argument("--config", default=None, metavar="FILE|PRESET",
                   help=f"TrainConfig fields from a JSON file (e.g. a run folder's config.json) or a preset: "
                        f"{', '.join(preset_names())} (default toy = how the shipped detailizers were trained; "
                        "paper = the official scale). Flags and --set override it")
    s.add_argument("--category", default=None, help="coarse training shapes (default: the prompt's category)")
    s.add_argument("--steps", type=int, default=None, help="SDS steps (default: the config's)")
    s.add_argument("--out", default=None, help="checkpoint path (default outputs/checkpoints/<prompt>.pt)")
    s.add_argument("--seed", type=int, default=None, help="seed (default 0; same seed, same result)")
    s.add_argument("--run-dir", default=None, help="run folder: checkpoint.pt (resumable), config.json, metrics.jsonl, "
                   "previews (default outputs/runs/<prompt>)")
    s.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue an interrupted run from its "
                   "checkpoint (bit-identical at the same thread count), with its saved config")
    s.add_argument("--overwrite", action="store_true", help="reuse a run folder that holds an earlier checkpoint")
    s.add_argument("--prior", default=None, help="toy prior file (default: the shipped data/toy_prior/toy_prior.pt)")
    s.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a TrainConfig field, e.g. --set guidance_scale=7.5 or --set sds.guidance_scale=7.5 "
                        "(repeatable; JSON values)")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("evaluate", help="Strict/Loose-IoU, style score and speed on the test split")
    s.add_argument("--detailizer", default="all", help="shipped name, path, or `all` (default)")
    s.add_argument("--n-shapes", type=int, default=10, help="test shapes per detailizer (default 10, the paper's)")
    s.add_argument("--no-style", action="store_true",
                   help="skip rendering, the toy judge and the detail figures (IoU and speed only)")
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("demo", help="the main job: detailize test shapes, meshes + picture sheet, live SDS run")
    s.add_argument("--out", default="outputs/demo", help="output folder (default outputs/demo)")
    s.add_argument("--quick", action="store_true", help="one shape per detailizer and a very short live run")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("reproduce", help="the paper's claims in the toy world (lambda_reg, one/two-stage, baseline, "
                                         "single/multi-view prior, speed) -> data/results/reproduce.json")
    s.add_argument("--quick", action="store_true", help="tiny version (< 1 min; writes outputs/reproduce_quick/)")
    s.add_argument("--config", default=None, metavar="FILE|PRESET",
                   help="the recipe of every row: a preset or JSON file of TrainConfig fields (default toy, the "
                        "shipped detailizers' recipe)")
    s.add_argument("--seeds", default=None, help="comma-separated seeds, every row once per seed (default 0,1)")
    s.add_argument("--only", default=None, help="comma-separated run names; replaces them in an existing result")
    s.add_argument("--jobs", type=int, default=1, help="parallel worker processes (1 thread each; default 1)")
    s.add_argument("--steps", type=int, default=None, help="SDS steps per training run (default: the preset's; "
                   "quick 4)")
    s.add_argument("--baseline-steps", type=int, default=None, help="per-shape baseline steps (default: = steps)")
    s.add_argument("--baseline-lr", type=float, default=None, help="the baseline's Adam lr (default: the best of "
                   "the sweep reproduce.BASELINE_LR_GRID on a tuning shape)")
    s.add_argument("--out", default=None, help="result folder (default data/results; quick outputs/reproduce_quick)")
    s.add_argument("--prior", default=None, help="multi-view toy prior (default data/toy_prior/toy_prior.pt)")
    s.add_argument("--set", action="append", metavar="FIELD=VALUE", help="TrainConfig override of every row on top "
                   "of the preset, e.g. --set guidance_scale=50 (recorded in the result)")
    s.set_defaults(func=cmd_reproduce)
    return p


def _show_library_logs() -> None:
    """The library logs through ``logging`` (never print); the CLI shows INFO on stdout with its other output and
    warnings on stderr (installed once per process)."""
    log = logging.getLogger("artdeco_lite")
    if any(getattr(h, "_artdeco_cli", False) for h in log.handlers):
        return
    for stream, keep in ((sys.stdout, lambda r: r.levelno < logging.WARNING),
                         (sys.stderr, lambda r: r.levelno >= logging.WARNING)):
        h = _StreamHandler(stream)
        h.setFormatter(logging.Formatter("%(message)s"))
        h.addFilter(keep)
        h._artdeco_cli = True
        log.addHandler(h)
    log.setLevel(logging.INFO)
    log.propagate = False


class _StreamHandler(logging.StreamHandler):
    """A StreamHandler that looks up sys.stdout / sys.stderr at each record (pytest and notebooks swap them)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._name = "stdout" if stream is sys.stdout else "stderr"

    def emit(self, record):
        self.stream = getattr(sys, self._name)
        super().emit(record)


def _printable_streams() -> None:
    """Let stdout / stderr write any text: a character the console's encoding lacks (a file name with a tick
    under ``PYTHONIOENCODING=ascii``) is written as a backslash escape instead of failing after the work is done."""
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad input)."""
    _printable_streams()
    _show_library_logs()
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except (ValueError, OSError) as e:  # OSError: missing / unwritable / not-a-folder paths (they name the path)
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ImportError as e:
        print(f"error: a required part of artdeco_lite is not available: {_one_line(e)}", file=sys.stderr)
        return 1
