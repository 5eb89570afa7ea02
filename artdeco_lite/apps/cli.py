"""Command line: ``python -m artdeco_lite {list, info, detailize, train, evaluate, demo, reproduce}``.

Any bad input (wrong shape, non-binary or empty grid, NaN, too large a grid, unknown detailizer, unknown prompt
word, missing or unreadable file, bad suffix, bad option or ``--set`` value, unwritable output) prints exactly one
line ``error: ...`` on stderr and exits with code 2, before any slow work; output files are written atomically, so
a failed command leaves no partial file.

``train`` always has a run folder (``--run-dir``, default ``outputs/runs/<prompt>``) with the resumable
``checkpoint.pt``, ``config.json`` and ``metrics.jsonl``; Ctrl-C / SIGTERM checkpoint after the current step (exit
128 + signal) and ``train --resume RUN_DIR`` continues bit-identically; a folder holding an earlier run's
checkpoint is refused unless ``--overwrite``. The library logs through ``logging``; the CLI shows INFO on stderr.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path


__all__ = ["main", "build_parser"]

EXIT_BAD_INPUT = 2
from ..voxels import MAX_K  # largest coarse grid `detailize` accepts (output (4k)^3; the paper uses k = 32)


class UsageError(ValueError):
    """Bad command-line input (reported as one ``error:`` line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's default prints the usage too; we promise exactly one line
        raise UsageError(message)


def _one_line(msg: object) -> str:
    return " ".join(str(msg).split())


# --------------------------------------------------------------------------- commands
def cmd_list(args) -> int:
    from ..api import CHECKPOINT_DIR, detailizer_info, list_detailizers

    names = list_detailizers()
    if not names:
        print(f"no detailizer shipped in {CHECKPOINT_DIR} (train one: python -m artdeco_lite train --prompt ...)")
    for n in names:
        try:
            meta = detailizer_info(n)
        except ValueError as e:  # one unreadable file must not hide the others: say so and go on
            print(f"warning: skipped {n}: {_one_line(e)}", file=sys.stderr)
            continue
        print(f"{n:24s} category={meta.get('category', '?'):9s} steps={meta.get('steps', '?')}  "
              f"prompt={meta.get('prompt', '?')!r}")
    return 0


def cmd_info(args) -> int:
    from ..api import detailizer_info

    print(json.dumps(detailizer_info(args.name), indent=2, default=str))
    return 0


def cmd_detailize(args) -> int:
    from ..api import load_detailizer
    from ..export import check_mesh_suffix, export_mesh
    from ..voxels import load_voxels

    check_mesh_suffix(args.out)  # before any work: a bad suffix must not cost a forward pass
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
    """Train (or, with ``--resume RUN_DIR``, continue) a detailizer; see ``train --help`` and README "bad input"."""
    from ..checkpointing import check_writable_dir, check_writable_file
    from ..toy.toy_prior import load_toy_prior
    from ..train_config import TrainConfig

    run_dir, cfg, out, prior = (_resumed_run if args.resume else _new_run)(args, TrainConfig)
    check_writable_file(out, what="--out checkpoint")  # before minutes of training, not after
    check_writable_dir(run_dir, what="run folder")
    guidance = load_toy_prior(prior)  # FileNotFoundError / ValueError (exit 2) if it is missing or unreadable
    main_rank = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 writes (artdeco_lite.distributed)
    if not args.resume:
        _claim_run_dir(run_dir, args.overwrite, clear=main_rank)  # every rank checks: all refuse, or none
        if main_rank:
            from ..checkpointing import atomic_write_text

            atomic_write_text(run_dir / RUN_FILE, json.dumps({"out": str(out), "prior": prior}, indent=1) + "\n")
    return _train_and_save(cfg, guidance, out, run_dir, resume=bool(args.resume), main_rank=main_rank)


RUN_FILE = "cli.json"  # in the run folder: --out and --prior of the run, for `train --resume RUN_DIR`
_RUN_OUTPUTS = ("checkpoint.pt", "detailizer.pt")  # a run folder holding one of these is not reused silently


def _new_run(args, TrainConfig):
    """(run folder, TrainConfig, --out path, prior) of a new run: preset/file < flags < --set."""
    from ..paths import output_dir
    from ..toy.text import prompt_categories  # the toy vocabulary: ValueError on an unknown word
    from ..train_config import load_config

    kwargs = load_config(args.config) if args.config else {}
    kwargs.pop("out_dir", None)  # a run folder's config.json names its old folder: the folder is --run-dir's
    prompt = args.prompt if args.prompt is not None else kwargs.get("prompt")
    if prompt is None:
        raise UsageError("train needs --prompt (or a --config file that sets prompt), or --resume RUN_DIR")
    cats = prompt_categories(prompt)  # before any slow work; "furniture" -> ("chair", "table")
    kwargs["prompt"] = prompt
    if args.category is not None:
        kwargs.update(category=args.category, categories=None)
    elif args.prompt is not None or not ({"category", "categories"} & kwargs.keys()):  # from the prompt
        kwargs.update(category=cats[0], categories=None if len(cats) == 1 else list(cats))
    for key in ("steps", "seed"):
        if getattr(args, key) is not None:
            kwargs[key] = getattr(args, key)
    kwargs.update(_config_overrides(args.set, TrainConfig))
    run_dir = Path(args.run_dir) if args.run_dir else output_dir() / "runs" / _slug(prompt)
    kwargs["out_dir"] = str(run_dir)
    cfg = TrainConfig(**kwargs)  # ValueError on a bad category / step count / override value
    out = Path(args.out) if args.out else _default_out(prompt)
    if out.suffix != ".pt":
        raise UsageError(f"--out must end in .pt; got {out}")
    return run_dir, cfg, out, args.prior


def _resumed_run(args, TrainConfig):
    """(run folder, TrainConfig, --out path, prior) of ``--resume RUN_DIR``: the run's own saved config."""
    from ..runlog import CONFIG_FILE

    run_dir = Path(args.resume)
    given = [f for f, v in (("--prompt", args.prompt), ("--config", args.config), ("--category", args.category),
                            ("--steps", args.steps), ("--seed", args.seed), ("--set", args.set),
                            ("--run-dir", args.run_dir)) if v]
    if given:
        raise UsageError(f"--resume continues the run with its saved config; drop {', '.join(given)} "
                         "(only --out and --prior may be given)")
    if not (run_dir / "checkpoint.pt").is_file():
        raise FileNotFoundError(f"nothing to resume in {run_dir}: it holds no checkpoint.pt")
    try:
        saved = json.loads((run_dir / CONFIG_FILE).read_text())
        extra = json.loads((run_dir / RUN_FILE).read_text()) if (run_dir / RUN_FILE).is_file() else {}
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot resume {run_dir}: its {CONFIG_FILE} / {RUN_FILE} is unreadable ({e})") from None
    cfg = TrainConfig(**{**saved, "out_dir": str(run_dir)})
    out = Path(args.out or extra.get("out") or _default_out(cfg.prompt))
    return run_dir, cfg, out, args.prior or extra.get("prior")


def _default_out(prompt: str) -> Path:
    from ..paths import output_dir

    return output_dir() / "checkpoints" / f"{_slug(prompt)}.pt"


def _claim_run_dir(run_dir: Path, overwrite: bool, clear: bool = True) -> None:
    """Refuse a run folder that holds an earlier run's checkpoint, unless ``--overwrite`` (then, with ``clear``,
    delete it)."""
    held = [run_dir / n for n in _RUN_OUTPUTS if (run_dir / n).is_file()]
    if held and not overwrite:
        raise UsageError(f"run folder {run_dir} already holds {held[0].name}: continue it with --resume {run_dir}, "
                         "start again in it with --overwrite, or pick another --run-dir")
    for p in held if clear else ():
        p.unlink(missing_ok=True)


def _train_and_save(cfg, guidance, out: Path, run_dir: Path, resume: bool, main_rank: bool = True) -> int:
    import dataclasses

    from ..distributed import shutdown
    from ..runlog import TrainingInterrupted
    from ..toy.training import train_detailizer

    t0 = time.perf_counter()
    try:  # under torchrun every rank trains (artdeco_lite.distributed); rank 0 writes
        det = train_detailizer(cfg, guidance, resume=resume).detailizer
    except TrainingInterrupted as e:
        if main_rank:
            print(f"stopped after step {e.step} of {cfg.steps}; checkpoint in {run_dir}. Continue with: "
                  f"python -m artdeco_lite train --resume {run_dir}", file=sys.stderr)
        return 128 + e.signum  # the shell's convention for "killed by signal N"
    finally:
        shutdown()
    wall = time.perf_counter() - t0
    if not main_rank:
        return 0
    meta = dict(wall_time_s=round(wall, 1), config=dataclasses.asdict(cfg))  # + the trainer's metadata
    try:
        det.save(out, **meta)
    except OSError as e:  # checked before training, yet it failed now: keep the weights somewhere safe
        safe = run_dir / "detailizer.pt"
        try:
            det.save(safe, **meta)
        except OSError:
            import tempfile

            safe = Path(tempfile.gettempdir()) / f"artdeco_{_slug(cfg.prompt)}_{os.getpid()}.pt"
            det.save(safe, **meta)
        raise OSError(f"could not write {out} ({e.strerror or e}); the trained weights are safe in {safe}") from None
    print(f"wrote {out} ({cfg.steps} steps in {wall:.0f} s; run folder {run_dir}); use it with --detailizer {out}, "
          f"or copy it to data/checkpoints/ to list it")
    return 0


def _config_overrides(pairs, config_cls) -> dict:
    """``["guidance_scale=7.5", "mask_dilate=fine"]`` -> {field: value}; values are read as JSON, else as text."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(config_cls)}
    out = {}
    for pair in pairs or ():
        key, sep, text = pair.partition("=")
        if not sep or key not in names:
            raise UsageError(f"--set wants FIELD=VALUE with a {config_cls.__name__} field; got {pair!r}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def _slug(text: str) -> str:
    return "_".join("".join(c if c.isalnum() else " " for c in text.lower()).split()) or "detailizer"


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
    from .reproduce import RUNS, SHIPPED_TRAIN_SET, ReproduceConfig, run_reproduce
    from ..train_config import TrainConfig

    if args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1; got {args.jobs}")
    only = tuple(n for n in args.only.split(",") if n) if args.only else None
    if only is not None and (not only or any(n not in RUNS for n in only)):
        raise UsageError(f"--only takes run names from {list(RUNS)} (comma-separated); got {args.only!r}")
    kw = {k: v for k, v in (("steps", args.steps), ("baseline_steps", args.baseline_steps), ("out", args.out),
                            ("prior", args.prior)) if v is not None}
    train_set = {**SHIPPED_TRAIN_SET, **_config_overrides(args.set, TrainConfig)}
    TrainConfig(**train_set)  # a bad value fails here, before any work
    if args.prior is not None and Path(args.prior).is_file():
        from ..toy.toy_prior import load_toy_prior

        load_toy_prior(args.prior)  # an unreadable prior: one error line now, not a traceback from a worker
    cfg = (ReproduceConfig.quick if args.quick else ReproduceConfig)(only=only, jobs=args.jobs, train_set=train_set,
                                                                     **kw)
    command = "python -m artdeco_lite reproduce" + "".join(
        f" {flag} {val}" for flag, val in (("--only", args.only), ("--jobs", args.jobs), ("--steps", args.steps),
                                           ("--baseline-steps", args.baseline_steps), ("--out", args.out),
                                           ("--prior", args.prior))
        if val is not None) + "".join(f" --set {p}" for p in args.set or ()) + (" --quick" if args.quick else "")
    run_reproduce(cfg, command=command)
    print(f"wrote {Path(cfg.out) / 'reproduce.json'} and reproduce.md")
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
                        f"{', '.join(preset_names())} (toy = how the shipped detailizers were trained). Flags and "
                        "--set override it")
    s.add_argument("--category", default=None, help="coarse training shapes (default: the prompt's category)")
    s.add_argument("--steps", type=int, default=None, help="SDS steps (default: the config's or the trainer's)")
    s.add_argument("--out", default=None, help="checkpoint path (default outputs/checkpoints/<prompt>.pt)")
    s.add_argument("--seed", type=int, default=None, help="seed (default 0; same seed, same result)")
    s.add_argument("--run-dir", default=None, help="run folder: checkpoint.pt (resumable), config.json, metrics.jsonl, "
                   "previews (default outputs/runs/<prompt>)")
    s.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue an interrupted run from its "
                   "checkpoint (bit-identical at the same thread count), with its saved config")
    s.add_argument("--overwrite", action="store_true", help="reuse a run folder that holds an earlier checkpoint")
    s.add_argument("--prior", default=None, help="toy prior file (default: the shipped data/toy_prior/toy_prior.pt)")
    s.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a TrainConfig field, e.g. --set guidance_scale=7.5 (repeatable; JSON values)")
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

    s = sub.add_parser("reproduce", help="the ablation table of the toy world (lambda_reg, one/two-stage, baseline, "
                                         "single/multi-view prior, speed) -> data/results/reproduce.json")
    s.add_argument("--quick", action="store_true", help="tiny version (< 1 min; writes outputs/reproduce_quick/)")
    s.add_argument("--only", default=None, help="comma-separated run names; replaces them in an existing result")
    s.add_argument("--jobs", type=int, default=1, help="parallel worker processes (1 thread each; default 1)")
    s.add_argument("--steps", type=int, default=None, help="SDS steps per training run (default 300; quick 4)")
    s.add_argument("--baseline-steps", type=int, default=None, help="per-shape baseline steps (default 300; quick 4)")
    s.add_argument("--out", default=None, help="result folder (default data/results; quick outputs/reproduce_quick)")
    s.add_argument("--prior", default=None, help="multi-view toy prior (default data/toy_prior/toy_prior.pt)")
    s.add_argument("--set", action="append", metavar="FIELD=VALUE", help="TrainConfig override of every row (on top "
                   "of the shipped set's guidance_scale=7.5 mask_dilate=none), e.g. --set guidance_scale=50")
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


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad input)."""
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
