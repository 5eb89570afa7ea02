"""The jobs of ``reproduce`` (:mod:`artdeco_lite.apps.reproduce`) and how their results become table entries.

A job trains one row at one seed (or optimises one shape per-shape, or tries one lr of the baseline's sweep) and
scores every evaluation shape: Strict/Loose-IoU, the judge's style score, density percentiles, the absolute detail
figures (:func:`artdeco_lite.toy.evaluation.detail_figures`, with the spread over the 4 views). The main process
then divides by the toy truth of the same shapes (:func:`~artdeco_lite.toy.evaluation.truth_figures`, computed once,
:func:`reference`) and averages over shapes (per seed) and over seeds (mean, std).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["run_job", "reference", "entries", "sweep_summary", "previous_result", "SCORE_KEYS", "stats"]

SCORE_KEYS = ("strict_iou", "loose_iou", "style", "ms", "density_p50", "density_p90", "density_p99", "texture",
              "scale", "carved", "detail", "texture_view_cv", "lum_view_std", "view_cv_gap", "texture_gap")


def _score(density, albedo, v, prompt: str, size: int, n_samples: int) -> tuple[dict, torch.Tensor]:
    """Strict/Loose-IoU, style, density percentiles and absolute detail figures of one detailed shape, and its 4
    canonical views (4, 3, size, size)."""
    from ..metrics import structure_scores
    from ..toy.evaluation import detail_figures, render_views
    from ..toy.judge import style_score

    s = structure_scores(density, v)
    views, opacity = render_views(density, albedo, size, n_samples, with_opacity=True)
    d = np.asarray(density)
    inside = d[d > 0]  # why an IoU is 0: how dense the output gets at all (p99 < 30: an empty grid)
    p = np.percentile(inside, (50, 90, 99)) if inside.size else np.zeros(3)
    return {"strict_iou": s.strict_iou, "loose_iou": s.loose_iou, "style": style_score(views, prompt),
            "density_p50": float(p[0]), "density_p90": float(p[1]), "density_p99": float(p[2]),
            "figures": detail_figures(density, v, views, opacity)}, views


def run_job(job: dict) -> dict:
    """Train (or optimise one shape), then score. Returns name, kind, seed, lr, wall_s, eval_s, config, curves
    (per-step losses), rows {set: [per-shape metrics]}, views {set: (n, 4, 3, H, W)}."""
    from ..baseline import optimize_per_shape
    from ..toy.toy_prior import load_toy_prior
    from ..toy.training import train_detailizer
    from ..train import TrainConfig

    torch.set_num_threads(1)
    g, cfg = job["guidance"], TrainConfig.from_dict(job["config"])
    guidance = load_toy_prior(g) if isinstance(g, str) else g
    score = lambda d, a, v: _score(d, a, v, cfg.prompt, job["eval_size"], job["eval_samples"])  # noqa: E731
    t0 = time.perf_counter()
    rows, views = {}, {}
    if job["kind"] in ("baseline", "sweep"):  # one shape: its optimisation time is its time per shape
        (set_name, [(label, v)]), = job["sets"].items()
        res = optimize_per_shape(v, guidance, steps=job["baseline_steps"], lr=job["lr"], config=cfg)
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
                ms = (time.perf_counter() - t1) * 1e3  # C5: feed-forward time
                m, vw = score(density, albedo, v)
                rows[set_name].append({"label": label, **m, "ms": ms})
                vs.append(vw)
            views[set_name] = torch.stack(vs)
    curves = {k: [float(f"{h[k]:.4g}") for h in history] for k in ("sds", "reg", "lambda_reg")}  # per step
    return {"name": job["name"], "kind": job["kind"], "seed": job["seed"], "lr": job.get("lr"), "wall_s": wall,
            "eval_s": time.perf_counter() - t0 - wall, "config": job["config"], "curves": curves, "rows": rows,
            "views": views}


def reference(cfg, sets: dict) -> dict:
    """Toy-world truth: per shape the truth figures the detail columns divide by (mean of TRUTH_SEEDS), and the
    row ``toy_world_gt`` (the prompt's style applied to each coarse shape at seed i, scored like a run)."""
    from ..toy.evaluation import truth_figures
    from ..toy.styles import apply_style
    from ..toy.text import parse_prompt

    style, _ = parse_prompt(cfg.prompt)
    t0, rows, views, truth = time.perf_counter(), {}, {}, {}
    for set_name, shapes in sets.items():
        truth[set_name] = {lab: truth_figures(style, v, image_size=cfg.eval_size, n_samples=cfg.eval_samples)
                           for lab, v in shapes}
        scored = [_score(*apply_style(style, v, 4, seed=i), v, cfg.prompt, cfg.eval_size, cfg.eval_samples)
                  for i, (_, v) in enumerate(shapes)]
        rows[set_name] = [{"label": lab, **m, "ms": math.nan} for (lab, _), (m, _) in zip(shapes, scored)]
        views[set_name] = torch.stack([vw for _, vw in scored])
    return {"name": "toy_world_gt", "kind": "reference", "seed": 0, "rows": rows, "views": views, "truth": truth,
            "wall_s": 0.0, "eval_s": time.perf_counter() - t0, "config": None, "curves": None, "lr": None}


def _relative(row: dict, truth: dict) -> dict:
    """A job's per-shape row with the detail figures relative to the truth of its shape (toy.evaluation)."""
    from ..toy.evaluation import relative_detail

    f = row["figures"]
    rel = relative_detail(f, truth)
    return {**row, **rel, "texture_view_cv": f["texture_view_cv"],
            "lum_view_std": f["lum_view_std"], "view_cv_gap": abs(f["texture_view_cv"] - truth["texture_view_cv"]),
            "texture_gap": abs(rel["texture"] - 1.0)}  # C4: closer to the truth's spread / texture is better


def _mean(xs) -> float:
    xs = np.asarray([math.nan if x is None else x for x in xs], float)
    return float(np.nanmean(xs)) if np.isfinite(xs).any() else math.nan


def stats(xs) -> dict:
    """mean, std (ddof 1; nan for one value) and n of the finite values in ``xs`` (None counts as nan)."""
    xs = np.asarray([math.nan if x is None else x for x in xs], float)
    xs = xs[np.isfinite(xs)]
    return {"mean": float(xs.mean()) if xs.size else math.nan,
            "std": float(xs.std(ddof=1)) if xs.size > 1 else math.nan, "n": int(xs.size)}


def entries(results: list[dict], ref: dict, runs: dict) -> tuple[dict, dict]:
    """Job results + the reference -> ({run name: JSON entry}, {"name/set": uint8 (4, H, W, 3) views of the first
    shape, first seed}). ``runs`` is the table's row definitions (:data:`artdeco_lite.apps.reproduce.RUNS`:
    name -> (what, overrides, factors)). An entry: what, kind, overrides, factors, config (resolved, first seed),
    seeds, per_seed {seed: summary (means over shapes + render_fid), per_shape, train_s, s_per_step, wall_s, eval_s,
    curves}, summary {set: {key: stats over seeds}}."""
    from ..toy.judge import render_fid

    grouped: dict = {}
    for r in [*results, ref]:  # the baseline's per-shape jobs of one seed concatenated
        g = grouped.setdefault(r["name"], {}).setdefault(r["seed"], {**r, "rows": {}, "views": {}, "wall_s": 0.0,
                                                                      "eval_s": 0.0})
        g["wall_s"] += r["wall_s"]
        g["eval_s"] += r["eval_s"]
        for s in r["rows"]:
            g["rows"][s] = g["rows"].get(s, []) + [_relative(x, ref["truth"][s][x["label"]]) for x in r["rows"][s]]
            g["views"][s] = torch.cat([g["views"][s], r["views"][s]]) if s in g["views"] else r["views"][s]
    out, views = {}, {}
    for name, by_seed in grouped.items():
        per_seed = {}
        for seed, r in sorted(by_seed.items()):
            summary = {s: {k: _mean(x[k] for x in rows) for k in SCORE_KEYS} for s, rows in r["rows"].items()}
            for s in summary:
                a, b = r["views"][s].flatten(0, 1), ref["views"][s].flatten(0, 1)  # (n * 4, 3, H, W)
                summary[s]["render_fid"] = render_fid(a, b) if r["kind"] != "reference" else 0.0
            train = r["kind"] == "train"
            per_seed[str(seed)] = {
                "summary": summary, "per_shape": {s: [dict(x) for x in rows] for s, rows in r["rows"].items()},
                "train_s": r["wall_s"] if train else None, "wall_s": r["wall_s"], "eval_s": r["eval_s"],
                "s_per_step": r["wall_s"] / r["config"]["steps"] if train else None, "curves": r["curves"]}
        first = by_seed[min(by_seed)]
        sets = list(per_seed[str(min(by_seed))]["summary"])
        keys = (*SCORE_KEYS, "render_fid")
        out[name] = {"what": runs[name][0] if name in runs else "toy-world truth (styles.apply_style)",
                     "kind": first["kind"], "overrides": runs[name][1] if name in runs else None,
                     "factors": runs[name][2] if name in runs else None, "config": first["config"],
                     "seeds": sorted(by_seed), "lr": first["lr"], "per_seed": per_seed,
                     "summary": {s: {k: stats([p["summary"][s][k] for p in per_seed.values()]) for k in keys}
                                 for s in sets},
                     "train_s": stats([p["train_s"] for p in per_seed.values()])}
        for s, vw in first["views"].items():  # first shape of each set as uint8 (4, H, W, 3), for pictures
            views[f"{name}/{s}"] = (vw[0].permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)
    return out, views


SWEEP_CRITERION = "mean of Strict-IoU, Loose-IoU and style / 100 on the tuning shape (ties: the smaller lr)"


def sweep_summary(results: list[dict]) -> dict:
    """The baseline's lr sweep (one result per grid value) -> grid, scores and the chosen lr (SWEEP_CRITERION)."""
    scores = []
    for r in sorted(results, key=lambda r: r["lr"]):
        (_, [m]), = r["rows"].items()
        crit = np.mean([m["strict_iou"], m["loose_iou"], (m["style"] if np.isfinite(m["style"]) else 0.0) / 100])
        scores.append({"lr": r["lr"], "strict_iou": m["strict_iou"], "loose_iou": m["loose_iou"], "style": m["style"],
                       "density_p99": m["density_p99"], "score": float(crit)})
    best = max(scores, key=lambda s: (s["score"], -s["lr"]))
    (_, [m0]), = results[0]["rows"].items()
    return {"grid": [s["lr"] for s in scores], "tuning_shape": m0["label"], "seed": results[0]["seed"],
            "steps": len(results[0]["curves"]["sds"]), "criterion": SWEEP_CRITERION, "scores": scores,
            "chosen": best["lr"]}


def previous_result(out: Path, fmt: int) -> tuple[dict, dict]:
    """(reproduce.json, reproduce_views.npz) of an earlier run in ``out`` for ``--only`` to merge into; ({}, {})
    where there is none. A file that cannot be read, or of another format than ``fmt`` (the current layout,
    :data:`artdeco_lite.apps.reproduce.FORMAT`), is a ValueError naming it."""
    path, vpath = out / "reproduce.json", out / "reproduce_views.npz"
    if not path.is_file():
        return {}, {}
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict) or not isinstance(old.get("runs", {}), dict):
            raise ValueError("not a reproduce result (no 'runs' table)")
        if old.get("format") != fmt:
            raise ValueError(f"an older result format ({old.get('format', 1)}, this is {fmt})")
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot merge --only into {path}: {e}; move it away or run without --only") from None
    try:
        views = dict(np.load(vpath, allow_pickle=False)) if vpath.is_file() else {}
    except Exception as e:  # truncated zip, ...
        raise ValueError(f"cannot merge --only into {vpath}: {type(e).__name__}: {e}; move it away") from None
    return old, views
