"""``python -m artdeco_lite reproduce``: the paper's Table 1/2 and ablations (§4.2) in the toy world.

Each run is a short two-stage training (:func:`artdeco_lite.train.train_detailizer`) of a chair detailizer for
``prompt``, same seed, steps and config, changing one thing (:data:`RUNS`): ``ours`` (two-stage, multi-view prior,
lambda_reg 1e4 -> 10, i.e. Table 2's row 10^4); ``lambda_1e3`` / ``lambda_1e2`` / ``lambda_0`` (the whole
lambda_reg schedule scaled by 0.1 / 0.01 / 0: Table 2's rows name its start value); ``one_stage`` (all training
shapes from step 0, Fig. "ablation_initialization"); ``single_view`` (the 1-view prior ``toy_prior_1view.pt``,
4 camera groups of 1 view per step so each step still sees 4 renders, Fig. "ablation_diffusion_model");
``baseline`` (masked per-shape optimisation, :func:`artdeco_lite.baseline.optimize_per_shape`, Fig. 8
"baseline_comp": no network, one job per OOD shape).

Evaluation (supplementary "Evaluation metrics", toy analogues): Strict/Loose-IoU, the judge's style score (CLIP
score), a Render-FID analogue (judge features of the 4 canonical views vs the toy-world ground truth
``apply_style(style, v)`` of the same shapes; the paper uses Stable Diffusion samples) and time per shape, on
``n_test`` *complex* test chairs and ``n_ood`` OOD chairs (3, 6 or 8 legs; training has only 4). Written to
``out``: ``reproduce.json``, ``reproduce.md`` and ``reproduce_views.npz`` (uint8 canonical views of each run's
first test and OOD shape).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch

from ..checkpointing import atomic_savez, atomic_write_text, check_writable_dir
from ..paths import data_path, output_dir

__all__ = ["ReproduceConfig", "RUNS", "RESULTS_DIR", "run_reproduce", "evaluation_sets", "table_rows",
           "format_markdown", "COLUMNS"]

logger = logging.getLogger(__name__)
PRIOR_DIR, RESULTS_DIR = data_path("toy_prior"), data_path("results")  # artdeco_lite.paths
RUNS = {  # name -> (what it tests, TrainConfig overrides); "baseline" is the per-shape optimisation
    "ours": ("two-stage, multi-view prior, lambda_reg 1e4 -> 10 (= Table 2 row 10^4)", {}),
    "lambda_1e3": ("lambda_reg schedule x 0.1 (starts at 1e3)", {"lambda_reg_scale": 0.1}),
    "lambda_1e2": ("lambda_reg schedule x 0.01 (starts at 1e2)", {"lambda_reg_scale": 0.01}),
    "lambda_0": ("no mask loss (lambda_reg = 0)", {"lambda_reg_scale": 0.0}),
    "one_stage": ("one stage: all training shapes from step 0", {"one_stage": True}),
    "single_view": ("single-view prior (1 view x 4 groups per step)", {"n_groups": 4}),
    "baseline": ("masked per-shape optimisation, no network (Fig. 8)", {}),
}
SHIPPED_TRAIN_SET = {"guidance_scale": 7.5, "mask_dilate": "none"}  # = TRAIN_SET of scripts/train_detailizers.py:
# with the TrainConfig defaults (CFG 50, one-coarse-voxel dilation) no run's density passes 30 in 300 steps
OOD_LEGS = (6, 8, 3)  # shapes.knob_space("chair"): OOD examples of n_legs (training draws only 4)


@dataclass
class ReproduceConfig:
    """What ``reproduce`` runs; :meth:`quick` is the < 1 minute version."""

    prompt: str = "a wooden chair"  # toy vocabulary: style "wooden", category "chair"
    category: str = "chair"
    steps: int = 300  # SDS steps per training run (both stages; stage 1 = 30%)
    baseline_steps: int = 300  # steps of each per-shape optimisation: one shape gets a whole training run's budget
    baseline_lr: float = 3.0  # Adam lr of its raw grids. Adam moves a raw value by <~ lr per step, so below ~1 the
    # density (softplus) cannot pass the occupancy threshold 30 in 150 steps; 10 saturates the albedo (a sweep
    # 0.01 / 0.3 / 1 / 3 / 10 on one OOD chair against an early prior checkpoint)
    width: int = 8  # detailizer width (TrainConfig default)
    train_set: dict = field(default_factory=lambda: dict(SHIPPED_TRAIN_SET))  # TrainConfig overrides of every row
    n_test: int = 10  # complex test chairs (paper: 10 shapes per prompt)
    n_ood: int = 4  # OOD chairs (n_legs cycling through OOD_LEGS); one baseline job each
    seed: int = 0  # every run: the same seed (network init, cameras, noise)
    render_size: int = 64  # training renders (TrainConfig default)
    n_samples: int = 64  # training ray samples (TrainConfig default)
    eval_size: int = 64  # canonical eval views, pixels
    eval_samples: int = 96  # eval ray samples
    prior: str = str(PRIOR_DIR / "toy_prior.pt")  # multi-view prior
    prior_1view: str = str(PRIOR_DIR / "toy_prior_1view.pt")  # single-view prior (same script, --num-views 1)
    only: tuple[str, ...] | None = None  # run only these RUNS names (merged into an existing result file)
    jobs: int = 1  # parallel worker processes (spawned; 1 thread each)
    out: str = str(RESULTS_DIR)  # where the result files go

    @classmethod
    def quick(cls, **kw) -> "ReproduceConfig":
        """Tiny version (notebook live rerun, ~40 s): 4 steps per run, 32^2 renders, 2 + 1 shapes."""
        base = dict(steps=4, baseline_steps=4, n_test=2, n_ood=1, render_size=32, n_samples=32, eval_size=32,
                    eval_samples=48, out=str(output_dir() / "reproduce_quick"))
        return cls(**{**base, **kw})

    def __post_init__(self):
        for name in ("steps", "baseline_steps", "n_test", "n_ood", "jobs", "width"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer; got {getattr(self, name)!r}")
        self.only = tuple(self.only) if self.only is not None else None
        if self.only is not None and (not self.only or any(n not in RUNS for n in self.only)):
            raise ValueError(f"unknown run name(s) in {self.only}; choose from {list(RUNS)}")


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


# --------------------------------------------------------------------------- one job (runs in a worker)
def _score(density, albedo, v, prompt, size, n_samples) -> tuple[dict, torch.Tensor]:
    """Strict/Loose-IoU + style of one detailed shape, and its 4 canonical views (4, 3, size, size)."""
    from ..metrics import structure_scores
    from ..toy.evaluation import render_views, style_score

    s, views = structure_scores(density, v), render_views(density, albedo, size, n_samples)
    inside = np.asarray(density)[np.asarray(density) > 0]  # why an IoU is 0: how dense the output gets at all
    return {"strict_iou": s.strict_iou, "loose_iou": s.loose_iou, "style": style_score(views, prompt),
            "density_p99": float(np.percentile(inside, 99)) if inside.size else 0.0}, views


def _run_job(job: dict) -> dict:
    """Train (or optimise one shape), then score (a job of :func:`_jobs`). Returns name, kind, wall_s, config,
    curves (per-step losses), rows {set: [per-shape metrics]}, views {set: (n, 4, 3, H, W)}."""
    from ..baseline import optimize_per_shape
    from ..toy.toy_prior import load_toy_prior
    from ..toy.training import train_detailizer
    from ..train import TrainConfig

    torch.set_num_threads(1)
    g, cfg = job["guidance"], TrainConfig(**job["config"])
    guidance = load_toy_prior(g) if isinstance(g, str) else g
    score = lambda d, a, v: _score(d, a, v, cfg.prompt, job["eval_size"], job["eval_samples"])  # noqa: E731
    t0 = time.perf_counter()
    rows, views = {}, {}
    if job["kind"] == "baseline":  # one OOD shape: its optimisation time is its time per shape
        (set_name, [(label, v)]), = job["sets"].items()
        res = optimize_per_shape(v, guidance, steps=job["baseline_steps"], lr=job["baseline_lr"], config=cfg)
        wall, history = time.perf_counter() - t0, res.history
        m, vw = score(res.density, res.albedo, v)
        rows[set_name], views[set_name] = [{"label": label, **m, "ms": wall * 1e3}], vw[None]
    else:
        det, history = train_detailizer(cfg, guidance, progress=False)
        wall = time.perf_counter() - t0
        for set_name, shapes in job["sets"].items():
            det.detailize(shapes[0][1])  # warm-up: ms is the steady state
            rows[set_name], vs = [], []
            for label, v in shapes:
                t1 = time.perf_counter()
                density, albedo = det.detailize(v)
                ms = (time.perf_counter() - t1) * 1e3  # (e) feed-forward time
                m, vw = score(density, albedo, v)
                rows[set_name].append({"label": label, **m, "ms": ms})
                vs.append(vw)
            views[set_name] = torch.stack(vs)
    curves = {k: [float(f"{h[k]:.4g}") for h in history] for k in ("sds", "reg", "lambda_reg")}  # per step
    return {"name": job["name"], "kind": job["kind"], "wall_s": wall, "eval_s": time.perf_counter() - t0 - wall,
            "config": dataclasses.asdict(cfg), "curves": curves, "rows": rows, "views": views}  # the full config


# --------------------------------------------------------------------------- jobs, reference, merging
def _jobs(cfg: ReproduceConfig, sets: dict, guidance, guidance_1view) -> list[dict]:
    """One job per training run (RUNS order: the long ones first), then one per OOD shape for the baseline."""
    base = dict(prompt=cfg.prompt, category=cfg.category, steps=cfg.steps, seed=cfg.seed, width=cfg.width,
                render_size=cfg.render_size, n_samples=cfg.n_samples, checkpoint_every=0, **cfg.train_set)
    common = dict(eval_size=cfg.eval_size, eval_samples=cfg.eval_samples, baseline_steps=cfg.baseline_steps,
                  baseline_lr=cfg.baseline_lr)
    priors = (guidance, guidance_1view) if guidance is not None else (cfg.prior, cfg.prior_1view)
    return [dict(name=name, kind="baseline" if name == "baseline" else "train", config={**base, **RUNS[name][1]},
                 guidance=priors[name == "single_view"], sets=ss, **common) for name in cfg.only or RUNS
            for ss in ([{"ood": [s]} for s in sets["ood"]] if name == "baseline" else [sets])]


def _reference(cfg: ReproduceConfig, sets: dict) -> dict:
    """Toy-world ground truth: the prompt's style applied to each coarse shape (styles.apply_style), scored."""
    from ..toy.styles import apply_style
    from ..toy.text import parse_prompt

    style, _ = parse_prompt(cfg.prompt)
    rows, views = {}, {}
    for set_name, shapes in sets.items():
        scored = [_score(*apply_style(style, v, 4, seed=i), v, cfg.prompt, cfg.eval_size, cfg.eval_samples)
                  for i, (_, v) in enumerate(shapes)]
        rows[set_name] = [{"label": lab, **m, "ms": None} for (lab, _), (m, _) in zip(shapes, scored)]
        views[set_name] = torch.stack([vw for _, vw in scored])
    return {"name": "toy_world_gt", "kind": "reference", "rows": rows, "views": views, "wall_s": 0.0}


def _merge(results: list[dict]) -> dict:
    """Job results (in job order) -> one entry per run name (the baseline's per-shape jobs concatenated)."""
    merged = {}
    for r in results:
        m = merged.setdefault(r["name"], {**r, "rows": {}, "views": {}, "wall_s": 0.0})
        m["wall_s"] += r["wall_s"]
        for s in r["rows"]:
            m["rows"][s] = m["rows"].get(s, []) + r["rows"][s]
            m["views"][s] = torch.cat([m["views"][s], r["views"][s]]) if s in m["views"] else r["views"][s]
    return merged


def _entry(r: dict, ref_views: dict, seed: int) -> dict:
    """One run's JSON entry: means per set + Render-FID analogue vs the ground-truth views of the same shapes."""
    from ..toy.evaluation import render_fid

    summary = {}
    for s, rows in r["rows"].items():
        summary[s] = {k: None if rows[0][k] is None else float(np.mean([x[k] for x in rows]))
                      for k in ("strict_iou", "loose_iou", "style", "ms", "density_p99") if k in rows[0]}
        a, b = r["views"][s].flatten(0, 1), ref_views[s].flatten(0, 1)  # (n * 4, 3, H, W)
        summary[s]["render_fid"] = render_fid(a, b) if r["kind"] != "reference" else 0.0
    train = r["kind"] == "train"
    return {"what": RUNS[r["name"]][0] if r["name"] in RUNS else "toy-world ground truth (styles.apply_style)",
            "kind": r["kind"], "summary": summary, "per_shape": r["rows"], "seed": seed,
            "train_s": r["wall_s"] if train else None, "s_per_step": r["wall_s"] / r["config"]["steps"] if train
            else None, "wall_s": r["wall_s"], "eval_s": r.get("eval_s", 0.0), "config": r.get("config"),
            "curves": r.get("curves")}


# --------------------------------------------------------------------------- the table and the files
COLUMNS = [("run", "run", ""), ("test_strict_iou", "S-IoU", ".3f"), ("test_loose_iou", "L-IoU", ".3f"),
           ("test_style", "style", ".1f"), ("test_render_fid", "FID", ".1f"), ("ood_strict_iou", "OOD S-IoU", ".3f"),
           ("ood_loose_iou", "OOD L-IoU", ".3f"), ("ood_style", "OOD style", ".1f"),
           ("ood_render_fid", "OOD FID", ".1f"), ("s_per_shape", "s/shape", ".3f"), ("train_s", "train s", ".0f"),
           ("s_per_step", "s/step", ".2f")]
LEGEND = ("test = complex test chairs; OOD = chairs with 3, 6 or 8 legs (never trained on). S-/L-IoU = Strict-/Loose-IoU; "
          "style = the toy judge's CLIP-score analogue (chance 9.1); FID = Render-FID analogue against the toy-world "
          "ground truth of the same shapes (judge features; lower is better; small sets, compare within a column); "
          "s/shape = one feed-forward detailization (OOD set), for the baseline its whole per-shape optimisation.")


def table_rows(payload: dict) -> list[dict]:
    """Flat rows for :data:`COLUMNS` (missing values -> nan, printed n/a)."""
    rows = []
    for name, e in payload["runs"].items():
        row = {"run": name, "train_s": e["train_s"], "s_per_step": e["s_per_step"]}
        row.update({f"{s}_{k}": v for s, d in e["summary"].items() for k, v in d.items()})
        row["s_per_shape"] = None if row.get("ood_ms") is None else row["ood_ms"] / 1e3
        rows.append({k: (math.nan if row.get(k) is None else row[k]) for k, _, _ in COLUMNS})
    return rows


def format_markdown(payload: dict) -> str:
    """The result file as markdown: settings, the table (plain text in a code block), legend, runs."""
    from ..toy.evaluation import format_table

    st = payload["settings"]
    lines = [f"# reproduce: toy-world ablations, {payload['prompt']!r}", "",
             f"`{payload['command']}` -- finished {payload['finished_utc']}, {payload['machine']}", "",
             f"{st['steps']} SDS steps per training run (30% stage 1), seed {st['seed']}; baseline "
             f"{st['baseline_steps']} steps per shape; {st['n_test']} test + {st['n_ood']} OOD shapes; "
             f"total wall {payload['wall_s']:.0f} s", "", "```", format_table(table_rows(payload), COLUMNS), "```",
             "", LEGEND, "", "| run | what |", "|---|---|"]
    lines += [f"| {n} | {e['what']} |" for n, e in payload["runs"].items()]
    lines += [f"| {n} | {why} |" for n, why in payload["skipped"].items()]
    return "\n".join(lines) + "\n"


def _execute(jobs: list[dict], workers: int):
    """Yield (index, result) as jobs finish: in this process for 1 worker, else in spawned processes."""
    if workers == 1:
        yield from ((i, _run_job(j)) for i, j in enumerate(jobs))
        return
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_run_job, j): i for i, j in enumerate(jobs)}
        yield from ((futures[f], f.result()) for f in as_completed(futures))


def run_reproduce(cfg: ReproduceConfig, guidance=None, guidance_1view=None, command: str = "",
                  write: bool = True) -> dict:
    """Run the table (see the module docstring); returns the payload written to ``out/reproduce.json``.

    ``guidance`` / ``guidance_1view`` replace the prior files (tests: GaussianGuidance or an untrained prior).
    With ``cfg.only`` the named runs replace theirs in an existing ``reproduce.json`` in ``cfg.out``.
    """
    out = Path(cfg.out)
    old, views = _previous_result(out) if cfg.only else ({}, {})  # before any work: a corrupt file fails now
    if write:
        check_writable_dir(out, what="result folder")  # now, not after the jobs
    t_start, sets = time.time(), evaluation_sets(cfg)
    jobs = _jobs(cfg, sets, guidance, guidance_1view)  # a missing 1-view prior skips its row, others raise
    missing = lambda g: g is None or (isinstance(g, str) and not Path(g).is_file())  # noqa: E731
    if any(missing(j["guidance"]) for j in jobs if j["name"] != "single_view"):
        raise FileNotFoundError(f"toy prior not found: {cfg.prior} (train it with scripts/train_toy_prior.py)")
    skipped = {j["name"]: f"skipped: no single-view prior ({j['guidance']})" for j in jobs if missing(j["guidance"])}
    jobs = [j for j in jobs if j["name"] not in skipped]
    for why in skipped.values():
        logger.info(why)
    logger.info(f"reproduce: {len(jobs)} jobs ({cfg.steps} steps per training run, baseline {cfg.baseline_steps} steps "
          f"per shape), {cfg.jobs} worker(s)")
    results = [None] * len(jobs)
    for i, r in _execute(jobs, cfg.jobs):
        results[i] = r
        logger.info(f"  {r['name']:12s} {r['wall_s']:6.0f} s  ({time.time() - t_start:.0f} s elapsed)")
    ref = _reference(cfg, sets)
    runs = {n: e for n, e in old.get("runs", {}).items() if n not in skipped}
    for name, r in {**_merge(results), "toy_world_gt": ref}.items():
        runs[name] = _entry(r, ref["views"], cfg.seed)
        for s, vw in r["views"].items():  # first shape of each set as uint8 (4, H, W, 3), for pictures
            views[f"{name}/{s}"] = (vw[0].permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)
    payload = {"prompt": cfg.prompt, "command": command or "python -m artdeco_lite reproduce",
               "settings": dataclasses.asdict(cfg), "eval_sets": {s: [lab for lab, _ in v] for s, v in sets.items()},
               "runs": {n: runs[n] for n in (*RUNS, "toy_world_gt") if n in runs}, "skipped": skipped,
               "wall_s": time.time() - t_start, "started_utc": _utc(t_start), "finished_utc": _utc(),
               "machine": f"{platform.machine()} CPU, 1 torch thread per job, {cfg.jobs} job(s) in parallel, "
                          f"torch {torch.__version__}"}
    if write:  # each file atomically (temporary file + os.replace): a killed run leaves the old result whole
        atomic_savez(out / "reproduce_views.npz", **views)  # notebook 07 draws them
        atomic_write_text(out / "reproduce.md", format_markdown(payload))
        atomic_write_text(out / "reproduce.json", json.dumps(payload, indent=1) + "\n")  # last: the index
    return payload


def _previous_result(out: Path) -> tuple[dict, dict]:
    """(reproduce.json, reproduce_views.npz) of an earlier run in ``out`` for ``--only`` to merge into; ({}, {})
    where there is none. A file that cannot be read is a ValueError naming it (raised before any job runs)."""
    path, vpath = out / "reproduce.json", out / "reproduce_views.npz"
    if not path.is_file():
        return {}, {}
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict) or not isinstance(old.get("runs", {}), dict):
            raise ValueError("not a reproduce result (no 'runs' table)")
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot merge --only into {path}: {e}; move it away or run without --only") from None
    try:
        views = dict(np.load(vpath, allow_pickle=False)) if vpath.is_file() else {}
    except Exception as e:  # truncated zip, ...
        raise ValueError(f"cannot merge --only into {vpath}: {type(e).__name__}: {e}; move it away") from None
    return old, views


def _utc(t: float | None = None) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t))
