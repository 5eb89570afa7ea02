"""``python -m artdeco_lite train``: a new run (``--config`` < flags < ``--set``) or ``--resume RUN_DIR``.

Without ``--config`` a new run uses the ``toy`` preset (``artdeco_lite/configs/toy.json``, how the shipped
detailizers were trained with the toy prior) and says so; ``TrainConfig()``'s defaults are the paper's method, which
the toy prior does not carry.

Nothing lost, nothing overwritten: ``--out`` and the run folder are checked before training; every run
has a folder (``--run-dir``, default ``outputs/runs/<prompt>``) with the resumable ``checkpoint.pt``,
``config.json``, ``metrics.jsonl`` and ``cli.json`` (its ``--out`` / ``--prior``, for ``--resume``); a folder that
holds an earlier run's checkpoint is refused unless ``--overwrite``, and every check (the prompt through the prior's
text encoder, the training shapes, the step and seed bounds) runs before anything in the folder is deleted or
written; one train at a time per folder (:class:`~artdeco_lite.checkpointing.RunLock`, held for the whole run);
Ctrl-C / SIGTERM checkpoint after the step (:mod:`artdeco_lite.runlog`, exit 128 + signal); if saving ``--out``
still fails at the end (a full disk), the weights are kept in the run folder and the error says where. Under
``torchrun`` every rank trains and rank 0 writes.
"""
from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from pathlib import Path

from .args import UsageError, config_overrides, slug

__all__ = ["cmd_train", "RUN_FILE"]


def cmd_train(args) -> int:
    """Train (or, with ``--resume RUN_DIR``, continue) a detailizer; see the module docstring."""
    from ..checkpointing import RunLock, atomic_write_text, check_writable_dir, check_writable_file
    from ..toy.toy_prior import load_toy_prior
    from ..train_config import TrainConfig

    run_dir, cfg, out, prior = (_resumed_run if args.resume else _new_run)(args, TrainConfig)
    _check_bounds(cfg)
    check_writable_file(out, what="--out checkpoint")  # before minutes of training, not after
    check_writable_dir(run_dir, what="run folder")
    guidance = load_toy_prior(prior)  # FileNotFoundError / ValueError (exit 2) if it is missing or unreadable
    shapes = _preflight(cfg, guidance)  # every check before the run folder is touched (nothing lost, nothing left)
    main_rank = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 writes (artdeco_lite.distributed)
    with RunLock(run_dir, what="run folder") if main_rank else contextlib.nullcontext():  # one train per folder
        if not args.resume:
            _claim_run_dir(run_dir, args.overwrite, clear=main_rank)  # every rank checks: all refuse, or none
            if main_rank:
                atomic_write_text(run_dir / RUN_FILE, json.dumps({"out": str(out), "prior": prior}, indent=1) + "\n")
        return _train_and_save(cfg, guidance, out, run_dir, shapes, resume=bool(args.resume), main_rank=main_rank)


MAX_STEPS = 10_000_000  # months of CPU time at the toy scale: a larger step count is a typo
SEED_RANGE = (-2**63, 2**63 - 1)  # what torch's generators take (a rank adds a small offset to its seed)


def _check_bounds(cfg) -> None:
    """Refuse values TrainConfig takes but no run can use: a step count past :data:`MAX_STEPS`, a seed outside
    64 bits (torch would say only "Overflow when unpacking long long", after the run folder is written)."""
    if cfg.steps > MAX_STEPS:
        raise UsageError(f"--steps (TrainConfig.steps) must be <= {MAX_STEPS:,}; got {cfg.steps:,}")
    if not SEED_RANGE[0] <= cfg.seed <= SEED_RANGE[1]:
        raise UsageError(f"--seed (TrainConfig.seed) must be a 64-bit integer, {SEED_RANGE[0]} to {SEED_RANGE[1]}; "
                         f"got {cfg.seed}")


def _preflight(cfg, guidance) -> dict:
    """The checks the trainer makes only after it has written into the run folder, made first: the prompt goes
    through the prior's text encoder (too many words: ValueError) and the training shapes for ``cfg.k`` load
    (none shipped: FileNotFoundError). -> the shapes, as ``train_detailizer`` keyword arguments."""
    from ..toy.shapes import simple_shape
    from ..toy.training import toy_training_shapes

    guidance.encode_prompt([cfg.prompt])
    if not (cfg.one_stage or cfg.stage1_steps < cfg.steps):  # stage 1 only: no training set
        return {"stage1_shape": simple_shape(cfg.category_list[0], cfg.k)}
    simple, train = toy_training_shapes(cfg)
    return {"stage1_shape": simple, "shapes": train}


RUN_FILE = "cli.json"  # in the run folder: --out and --prior of the run, for `train --resume RUN_DIR`
_RUN_OUTPUTS = ("checkpoint.pt", "detailizer.pt")  # a run folder holding one of these is not reused silently


def _new_run(args, TrainConfig):
    """(run folder, TrainConfig, --out path, prior) of a new run: preset/file < flags < --set."""
    from ..paths import output_dir
    from ..toy.text import prompt_categories  # the toy vocabulary: ValueError on an unknown word
    from ..train_config import load_config

    preset = args.config or "toy"  # the toy prior needs the toy recipe: the default
    if os.environ.get("RANK", "0") == "0":  # the first log line says which recipe runs
        print(f"train: config {preset!r}" + (" (the default: the toy preset, artdeco_lite/configs/toy.json, the "
                                             "shipped detailizers' recipe)" if not args.config else ""), flush=True)
    kwargs = load_config(preset)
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
    kwargs.update(config_overrides(args.set, TrainConfig))
    run_dir = Path(args.run_dir) if args.run_dir else output_dir() / "runs" / slug(prompt)
    kwargs["out_dir"] = str(run_dir)
    cfg = TrainConfig.from_dict(kwargs)  # ValueError on a bad category / step count / override value
    out = Path(args.out) if args.out else _default_out(prompt)
    if out.suffix != ".pt":
        raise UsageError(f"--out must end in .pt; got {out}")
    return run_dir, cfg, out, args.prior


def _resumed_run(args, TrainConfig):
    """(run folder, TrainConfig, --out path, prior) of ``--resume RUN_DIR``: the run's own saved config."""
    from ..runlog import CONFIG_FILE
    from ..train_config import load_config

    run_dir = Path(args.resume)
    given = [f for f, v in (("--prompt", args.prompt), ("--config", args.config), ("--category", args.category),
                            ("--steps", args.steps), ("--seed", args.seed), ("--set", args.set),
                            ("--run-dir", args.run_dir)) if v]
    if given:
        raise UsageError(f"--resume continues the run with its saved config; drop {', '.join(given)} "
                         "(only --out and --prior may be given)")
    if not (run_dir / "checkpoint.pt").is_file():
        raise FileNotFoundError(f"nothing to resume in {run_dir}: it holds no checkpoint.pt")
    try:  # load_config: one JSON object of known fields, else a ValueError
        saved = load_config(run_dir / CONFIG_FILE)
        extra = json.loads((run_dir / RUN_FILE).read_text()) if (run_dir / RUN_FILE).is_file() else {}
        if not isinstance(extra, dict):
            raise ValueError(f"{RUN_FILE} must hold one JSON object; got {type(extra).__name__}")
        cfg = TrainConfig.from_dict({**saved, "out_dir": str(run_dir)})  # older (flat) config.json files too
    except (OSError, ValueError, TypeError) as e:
        raise ValueError(f"cannot resume {run_dir}: its {CONFIG_FILE} / {RUN_FILE} is unreadable ({e})") from None
    out = Path(args.out or extra.get("out") or _default_out(cfg.prompt))
    return run_dir, cfg, out, args.prior or extra.get("prior")


def _default_out(prompt: str) -> Path:
    from ..paths import output_dir

    return output_dir() / "checkpoints" / f"{slug(prompt)}.pt"


def _claim_run_dir(run_dir: Path, overwrite: bool, clear: bool = True) -> None:
    """Refuse a run folder that holds an earlier run's checkpoint, unless ``--overwrite`` (then, with ``clear``,
    delete it)."""
    held = [run_dir / n for n in _RUN_OUTPUTS if (run_dir / n).is_file()]
    if held and not overwrite:
        raise UsageError(f"run folder {run_dir} already holds {held[0].name}: continue it with --resume {run_dir}, "
                         "start again in it with --overwrite, or pick another --run-dir")
    for p in held if clear else ():
        p.unlink(missing_ok=True)


def _train_and_save(cfg, guidance, out: Path, run_dir: Path, shapes: dict, resume: bool, main_rank: bool = True) -> int:
    """Train (``shapes``: :func:`_preflight`'s) and save ``--out``; if that fails, save the weights elsewhere and say
    where. -> the exit code (128 + signal when interrupted)."""
    from ..distributed import shutdown
    from ..runlog import TrainingInterrupted
    from ..toy.training import train_detailizer

    t0 = time.perf_counter()
    try:  # under torchrun every rank trains (artdeco_lite.distributed); rank 0 writes
        det = train_detailizer(cfg, guidance, resume=resume, **shapes).detailizer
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
    meta = dict(wall_time_s=round(wall, 1), config=cfg.to_dict())  # + the trainer's metadata
    try:
        det.save(out, **meta)
    except OSError as e:  # checked before training, yet it failed now: keep the weights somewhere safe
        safe = run_dir / "detailizer.pt"
        try:
            det.save(safe, **meta)
        except OSError:
            import tempfile

            safe = Path(tempfile.gettempdir()) / f"artdeco_{slug(cfg.prompt)}_{os.getpid()}.pt"
            det.save(safe, **meta)
        raise OSError(f"could not write {out}; the trained weights are safe in {safe} ({e.strerror or e})") from None
    print(f"wrote {out} ({cfg.steps} steps in {wall:.0f} s; run folder {run_dir}); use it with --detailizer {out}, "
          f"or copy it to data/checkpoints/ to list it")
    return 0
