"""``python -m artdeco_lite reproduce``: the paper's Table 1/2 and ablations (§4.2) in the toy world.

Every row trains a chair detailizer for ``prompt`` with exactly the shipped recipe -- the ``toy`` preset
(``artdeco_lite/configs/toy.json``, :func:`artdeco_lite.train_config.load_config`; the one source of truth, its
structure mask included) -- changing one thing (:data:`RUNS`), once per seed of ``seeds``:
``ours`` (the preset as is); ``lambda_1e3`` / ``lambda_1e2`` / ``lambda_0`` (the preset's lambda_reg schedule x
0.1 / 0.01 / 0: Table 2's rows relative to its 10^4 row); ``one_stage`` (all training shapes from step 0, Fig.
"ablation_initialization"); ``single_view`` (the 1-view prior ``toy_prior_1view.pt``, 4x the camera groups so each
step still sees as many renders, Fig. 7 "ablation_diffusion_model"); ``baseline`` (masked per-shape optimisation,
:func:`artdeco_lite.baseline.optimize_per_shape`, Fig. 8: no network, one job per OOD shape, as many steps per
shape as one training run, its lr from :data:`BASELINE_LR_GRID` on a tuning shape outside the evaluation sets).

Scores (:mod:`artdeco_lite.apps.reproduce_scores`): Strict/Loose-IoU, the judge's style score, the detail figures
relative to the toy truth (texture/scale/carved/detail, :mod:`artdeco_lite.toy.evaluation`), the spread of the
texture over the 4 views, density percentiles, a Render-FID analogue and time per shape, on ``n_test`` complex test
chairs and ``n_ood`` OOD chairs (3, 6 or 8 legs; training has only 4), as mean +- std over seeds. The claims and
their verdicts: :mod:`artdeco_lite.apps.claims`. Written to ``out``: ``reproduce.json``, ``reproduce.md`` and
``reproduce_views.npz`` (uint8 canonical views of each run's first test and OOD shape, first seed).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch

from ..checkpointing import atomic_savez, atomic_write_text, check_writable_dir
from ..paths import data_path, output_dir
from .claims import claims
from .reproduce_report import COLUMNS, format_markdown, table_rows
from .reproduce_scores import entries, previous_result, reference, run_job, sweep_summary

__all__ = ["ReproduceConfig", "RUNS", "RESULTS_DIR", "FORMAT", "BASELINE_LR_GRID", "run_reproduce",
           "evaluation_sets", "row_config", "tuning_shape", "table_rows", "format_markdown", "COLUMNS", "claims"]

logger = logging.getLogger(__name__)
PRIOR_DIR, RESULTS_DIR = data_path("toy_prior"), data_path("results")  # artdeco_lite.paths
FORMAT = 2  # reproduce.json layout: 2 = preset rows, seeds, detail figures, claims (1: the one-seed table)
RUNS = {  # name -> (what it tests, TrainConfig overrides, factors of the preset's values); all else is the preset
    "ours": ("the shipped recipe (toy preset) as is", {}, {}),
    "lambda_1e3": ("lambda_reg schedule x 0.1 (Table 2: 10^3 vs 10^4)", {}, {"mask_loss.lambda_reg_scale": 0.1}),
    "lambda_1e2": ("lambda_reg schedule x 0.01 (Table 2: 10^2)", {}, {"mask_loss.lambda_reg_scale": 0.01}),
    "lambda_0": ("no mask loss (Table 2: lambda_reg = 0)", {}, {"mask_loss.lambda_reg_scale": 0.0}),
    "one_stage": ("one stage: all training shapes from step 0", {"one_stage": True}, {}),
    "single_view": ("single-view prior (1 view x 4x the groups per step)", {}, {"n_groups": 4}),
    "baseline": ("masked per-shape optimisation, no network (Fig. 8)", {}, {}),
}
OOD_LEGS = (6, 8, 3)  # shapes.knob_space("chair"): OOD examples of n_legs (training draws only 4)
BASELINE_LR_GRID = (0.3, 1.0, 3.0, 10.0)  # Adam lr of the baseline's raw grids (Adam moves a raw value by <~ lr
# per step: far below 1 the density cannot pass the occupancy threshold 30 within a run; 10 saturated the albedo in
# an earlier sweep 0.01 / 0.3 / 1 / 3 / 10). The best on the tuning shape (:func:`tuning_shape`) is used.


@dataclass
class ReproduceConfig:
    """What ``reproduce`` runs; :meth:`quick` is the < 1 minute version. ``None`` = the preset's value."""

    prompt: str = "a wooden chair"  # toy vocabulary: style "wooden", category "chair"
    category: str = "chair"
    preset: str = "toy"  # TrainConfig preset name or JSON file: the recipe of every row (load_config)
    overrides: dict = field(default_factory=dict)  # TrainConfig overrides of every row on top of it (--set)
    seeds: tuple[int, ...] = (0, 1)  # every row once per seed (network init, cameras, noise): the spread
    steps: int | None = None  # SDS steps per training run (None: the preset's)
    baseline_steps: int | None = None  # steps of each per-shape optimisation (None: = steps, a matched budget)
    baseline_lr: float | None = None  # None: pick from baseline_lr_grid by the sweep; a number skips it
    baseline_lr_grid: tuple[float, ...] = BASELINE_LR_GRID
    width: int | None = None  # detailizer width (None: the preset's)
    render_size: int | None = None  # training renders (None: the preset's)
    n_samples: int | None = None  # training ray samples (None: the preset's)
    n_test: int = 10  # complex test chairs (paper: 10 shapes per prompt)
    n_ood: int = 4  # OOD chairs (n_legs cycling through OOD_LEGS); one baseline job each per seed
    eval_size: int = 64  # canonical eval views, pixels
    eval_samples: int = 96  # eval ray samples
    prior: str = str(PRIOR_DIR / "toy_prior.pt")  # multi-view prior
    prior_1view: str = str(PRIOR_DIR / "toy_prior_1view.pt")  # single-view prior (same script, --num-views 1)
    only: tuple[str, ...] | None = None  # run only these RUNS names (merged into an existing result file)
    jobs: int = 1  # parallel worker processes (spawned; 1 thread each)
    out: str = str(RESULTS_DIR)  # where the result files go

    @classmethod
    def quick(cls, **kw) -> "ReproduceConfig":
        """Tiny version (notebook live rerun, tests): 4 steps per run, 32^2 renders, 2 + 1 shapes, both seeds."""
        base = dict(steps=4, baseline_steps=4, n_test=2, n_ood=1, render_size=32, n_samples=32, eval_size=32,
                    eval_samples=48, out=str(output_dir() / "reproduce_quick"))
        return cls(**{**base, **kw})

    def __post_init__(self):
        for name in ("steps", "baseline_steps", "n_test", "n_ood", "jobs", "width", "render_size", "n_samples"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or int(v) != v or v < 1):
                raise ValueError(f"{name} must be a positive integer; got {v!r}")
        self.seeds = tuple(int(s) for s in self.seeds)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct integers, at least one; got {self.seeds!r}")
        self.baseline_lr_grid = tuple(float(x) for x in self.baseline_lr_grid)
        if self.baseline_lr is not None and not self.baseline_lr > 0 or not all(x > 0 for x in self.baseline_lr_grid):
            raise ValueError("baseline_lr and baseline_lr_grid must be > 0")
        self.only = tuple(self.only) if self.only is not None else None
        if self.only is not None and (not self.only or any(n not in RUNS for n in self.only)):
            raise ValueError(f"unknown run name(s) in {self.only}; choose from {list(RUNS)}")
        row_config(self, "ours", self.seeds[0])  # a bad preset or override fails now, before any work


def row_config(cfg: ReproduceConfig, name: str, seed: int) -> dict:
    """The resolved TrainConfig (as a dict) of row ``name`` at ``seed``: preset < the run's sizes < overrides <
    the row's own change (:data:`RUNS`) < seed. Raises what load_config / TrainConfig raise."""
    from ..train_config import TrainConfig, dotted, load_config

    kw = {k: v for k, v in dotted(load_config(cfg.preset)).items() if k != "out_dir"}
    kw.update(prompt=cfg.prompt, category=cfg.category, categories=None, checkpoint_every=0, preview_every=0)
    kw.update({k: getattr(cfg, k) for k in ("steps", "width", "render_size", "n_samples") if getattr(cfg, k)})
    kw.update(dotted(cfg.overrides))
    _, changes, factors = RUNS[name]
    kw.update(dotted(changes))
    resolved = dotted(TrainConfig.from_dict(kw).to_dict())  # the preset's values with TrainConfig's defaults filled in
    for key, f in factors.items():
        resolved[key] = type(resolved[key])(resolved[key] * f)
    return TrainConfig.from_dict({**resolved, "seed": int(seed)}).to_dict()


# --------------------------------------------------------------------------- shapes
def evaluation_sets(cfg: ReproduceConfig, k: int = 16) -> dict[str, list[tuple[str, np.ndarray]]]:
    """{"test": n_test complex test shapes of the category, "ood": n_ood chairs with OOD leg counts}."""
    from ..toy.datasets import load_coarse_dataset, load_coarse_info
    from ..toy.shapes import make_shape

    grids, tags = load_coarse_dataset(cfg.category, k, "test"), load_coarse_info(cfg.category, k, "test")["tags"]
    test = [(f"test{i}", grids[i]) for i in np.flatnonzero(tags == "complex")[: cfg.n_test]]
    ood = [(f"{n}legs_s{2000 + i}", make_shape(cfg.category, k, seed=2000 + i, complexity="simple", n_legs=n))
           for i, n in enumerate(OOD_LEGS[i % len(OOD_LEGS)] for i in range(cfg.n_ood))]
    return {"test": test, "ood": ood}


def tuning_shape(cfg: ReproduceConfig, k: int = 16) -> tuple[str, np.ndarray]:
    """The baseline's lr is tuned on this OOD chair (6 legs, seed 3000): never in an evaluation set."""
    from ..toy.shapes import make_shape

    return "tune_6legs_s3000", make_shape(cfg.category, k, seed=3000, complexity="simple", n_legs=6)


# --------------------------------------------------------------------------- jobs
def _jobs(cfg: ReproduceConfig, names, sets: dict, priors: tuple, baseline_lr: float | None) -> list[dict]:
    """Without ``baseline_lr``: the lr sweep's jobs (one per grid value, first seed). With it: one job per
    training row of ``names`` and seed (long ones first), then one per OOD shape and seed for the baseline."""
    common = dict(eval_size=cfg.eval_size, eval_samples=cfg.eval_samples)
    steps = lambda c: cfg.baseline_steps or c["steps"]  # noqa: E731  (matched budget: a whole run per shape)
    if baseline_lr is None:
        c = row_config(cfg, "baseline", cfg.seeds[0])
        return [dict(name="baseline_lr_sweep", kind="sweep", seed=cfg.seeds[0], config=c, guidance=priors[0],
                     sets={"tune": [tuning_shape(cfg)]}, lr=lr, baseline_steps=steps(c), **common)
                for lr in cfg.baseline_lr_grid]
    jobs = []
    for name in names:
        for seed in cfg.seeds:
            c = row_config(cfg, name, seed)
            if name == "baseline":
                jobs += [dict(name=name, kind="baseline", seed=seed, config=c, guidance=priors[0], sets={"ood": [s]},
                              lr=baseline_lr, baseline_steps=steps(c), **common) for s in sets["ood"]]
            else:
                jobs.append(dict(name=name, kind="train", seed=seed, config=c, sets=sets, **common,
                                 guidance=priors[name == "single_view"]))
    return jobs


def _execute(jobs: list[dict], workers: int):
    """Yield (index, result) as jobs finish: in this process for 1 worker, else in spawned processes."""
    if workers == 1:
        yield from ((i, run_job(j)) for i, j in enumerate(jobs))
        return
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(run_job, j): i for i, j in enumerate(jobs)}
        yield from ((futures[f], f.result()) for f in as_completed(futures))


def _run_all(phases: list, workers: int, progress: bool, total: int) -> list[list[dict]]:
    """Run phases of jobs (a phase may be a function of the previous phase's results) under one progress bar:
    one line per finished run, overall ETA (stderr)."""
    from tqdm.auto import tqdm

    bar = tqdm(total=total, desc="reproduce", unit="run", file=sys.stderr, disable=not progress, dynamic_ncols=True)
    t0, done = time.time(), []
    with bar:
        for phase in phases:
            jobs = phase(done[-1]) if callable(phase) else phase
            results = [None] * len(jobs)
            for i, r in _execute(jobs, workers):
                results[i] = r
                bar.update(1)
                what = f"lr {r['lr']:g}" if r["kind"] == "sweep" else f"seed {r['seed']}"
                bar.write(f"  {r['name']:18s} {what:9s} {r['wall_s']:6.0f} s train + {r['eval_s']:4.0f} s eval "
                          f"({time.time() - t0:.0f} s elapsed)", file=sys.stderr)
            done.append(results)
    return done


# --------------------------------------------------------------------------- the run
def run_reproduce(cfg: ReproduceConfig, guidance=None, guidance_1view=None, command: str = "",
                  write: bool = True, progress: bool = True) -> dict:
    """Run the table (see the module docstring); returns the payload written to ``out/reproduce.json``.

    ``guidance`` / ``guidance_1view`` replace the prior files (tests: GaussianGuidance or an untrained prior).
    With ``cfg.only`` the named runs replace theirs in an existing ``reproduce.json`` (format 2) in ``cfg.out``.
    """
    from ..train_config import PRESETS_DIR, load_config, preset_names

    out = Path(cfg.out)
    old, views = previous_result(out, FORMAT) if cfg.only else ({}, {})  # before any work: a bad file fails now
    if write:
        check_writable_dir(out, what="result folder")  # now, not after the jobs
    t_start, sets = time.time(), evaluation_sets(cfg)
    priors = (guidance, guidance_1view) if guidance is not None else (cfg.prior, cfg.prior_1view)
    missing = lambda g: g is None or (isinstance(g, str) and not Path(g).is_file())  # noqa: E731
    if missing(priors[0]):
        raise FileNotFoundError(f"toy prior not found: {cfg.prior} (train it with scripts/train_toy_prior.py)")
    names = cfg.only or tuple(RUNS)
    skipped = {"single_view": f"skipped: no single-view prior ({priors[1]})"} if (
        "single_view" in names and missing(priors[1])) else {}
    for why in skipped.values():
        logger.info(why)
    names = tuple(n for n in names if n not in skipped)
    sweep = "baseline" in names and cfg.baseline_lr is None
    first = _jobs(cfg, names, sets, priors, None) if sweep else []
    lr_of = lambda res: sweep_summary(res)["chosen"] if sweep else cfg.baseline_lr  # noqa: E731
    n_main = len(_jobs(cfg, names, sets, priors, 1.0))
    logger.info(f"reproduce: {len(first) + n_main} runs ({len(cfg.seeds)} seeds, preset {cfg.preset!r}), "
                f"{cfg.jobs} worker(s)")
    phases = [first, lambda res: _jobs(cfg, names, sets, priors, lr_of(res))] if sweep else [
        _jobs(cfg, names, sets, priors, cfg.baseline_lr or 1.0)]
    done = _run_all(phases, cfg.jobs, progress, len(first) + n_main)
    ref = reference(cfg, sets)
    runs = {n: e for n, e in old.get("runs", {}).items() if n not in skipped}
    new, new_views = entries(done[-1], ref, RUNS)
    runs.update(new)
    views.update(new_views)
    wall = time.time() - t_start
    payload = {"format": FORMAT, "prompt": cfg.prompt, "command": command or "python -m artdeco_lite reproduce",
               "settings": dataclasses.asdict(cfg),
               "preset": {"name": cfg.preset, "file": str(PRESETS_DIR / f"{cfg.preset}.json") if cfg.preset in
                          preset_names() else str(cfg.preset), "values": load_config(cfg.preset)},
               "baseline_lr": sweep_summary(done[0]) if sweep else old.get("baseline_lr", {"given": cfg.baseline_lr}),
               "eval_sets": {s: [lab for lab, _ in v] for s, v in sets.items()}, "truth": ref["truth"],
               "runs": {n: runs[n] for n in (*RUNS, "toy_world_gt") if n in runs}, "skipped": skipped,
               "wall_s": wall, "started_utc": _utc(t_start), "finished_utc": _utc(),
               "machine": f"{platform.machine()} CPU, 1 torch thread per job, {cfg.jobs} job(s) in parallel, "
                          f"torch {torch.__version__}"}
    payload["claims"] = claims(payload)
    print(f"reproduce: {len(first) + n_main} runs in {wall / 60:.1f} min ({wall:.0f} s)", file=sys.stderr)
    if write:  # each file atomically (temporary file + os.replace): a killed run leaves the old result whole
        atomic_savez(out / "reproduce_views.npz", **views)  # notebook 07 draws them
        atomic_write_text(out / "reproduce.md", format_markdown(payload))
        atomic_write_text(out / "reproduce.json", json.dumps(_finite(payload), indent=1, default=_json) + "\n")  # the index
    return payload


def _json(x):
    return float(x) if isinstance(x, np.floating) else int(x) if isinstance(x, np.integer) else str(x)


def _finite(x):
    """nan -> None everywhere (strict JSON: null), tuples -> lists."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and x != x else x


def _utc(t: float | None = None) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t))
