"""The paper's claims checked against a ``reproduce`` payload: each with its figure/table, numbers and a verdict.

A claim compares two rows of the table on one figure (per-seed means over the evaluation shapes). The rule, the
same for every claim (thresholds below):

* **inconclusive** -- a row is missing or has fewer than 2 seeds (no spread to judge a difference by); a row the
  claim rests on is an *empty grid* (mean density p99 < 30 = the occupancy threshold in some seed: an optimisation
  failure, not the paper's effect); or every value of both rows sits at the metric's ceiling (e.g. IoU 1 by
  construction with an undilated structure mask: the metric cannot show a difference);
* **reproduced** -- in some comparison the paper's row is better by more than ``SPREAD x`` the pooled seed std
  (and more than the figure's ``MIN_EFFECT``), and in none is it worse by as much;
* **not reproduced** -- otherwise (worse beyond the threshold, or every difference within it).

C5 (speed) is a ratio of times: reproduced when the feed-forward pass is at least ``SPEEDUP`` x faster than one
per-shape optimisation and under a second per shape (§3.4).
"""
from __future__ import annotations

import math

import numpy as np

from ..metrics import OCCUPANCY_THRESHOLD

__all__ = ["claims", "compare", "SPREAD", "MIN_EFFECT", "SPEEDUP", "VERDICTS", "CLAIMS"]

SPREAD = 2.0  # a difference counts when it exceeds SPREAD x the pooled seed std ...
MIN_EFFECT = {"strict_iou": 0.01, "loose_iou": 0.01, "style": 2.0, "view_cv_gap": 0.02, "texture_gap": 0.05}
# ... and this floor (two seeds that agree exactly would otherwise make any 1e-6 a difference)
CEILING = {"strict_iou": 0.999, "loose_iou": 0.999}  # all values at or above: the metric cannot tell rows apart
SPEEDUP = 10.0  # C5: feed-forward at least 10x faster than one per-shape optimisation
LAMBDA_ROWS = ("ours", "lambda_1e3", "lambda_1e2", "lambda_0")  # Table 2: lambda_reg 10^4, 10^3, 10^2, 0
VERDICTS = ("reproduced", "not reproduced", "inconclusive")

# name -> (paper reference, statement, [(paper's row, other row, set, figure, "higher"|"lower" is better)])
CLAIMS = {
    "C1": ("Table 2", "a larger lambda_reg keeps more structure (Strict/Loose-IoU, lambda_reg 10^4 vs 0)",
           [("ours", "lambda_0", "test", "strict_iou", "higher"), ("ours", "lambda_0", "test", "loose_iou", "higher")]),
    "C2": ("Fig. 'ablation_initialization' (two-stage training, §3.4)",
           "two stages keep complex / OOD structure better than one (Strict-IoU)",
           [("ours", "one_stage", "test", "strict_iou", "higher"), ("ours", "one_stage", "ood", "strict_iou", "higher")]),
    "C3": ("Fig. 8 (masked per-shape baseline)", "the distilled network keeps OOD structure better than masked "
           "per-shape optimisation at a matched budget (OOD Strict/Loose-IoU)",
           [("ours", "baseline", "ood", "strict_iou", "higher"), ("ours", "baseline", "ood", "loose_iou", "higher")]),
    "C4a": ("Fig. 7 'ablation_diffusion_model'", "a multi-view prior paints a texture more consistent across the 4 "
            "canonical views than a single-view one (the gap of the view-CV of texture energy to the truth's, lower is better)",
            [("ours", "single_view", "test", "view_cv_gap", "lower"),
             ("ours", "single_view", "ood", "view_cv_gap", "lower")]),
    "C4b": ("Fig. 7 'ablation_diffusion_model'", "a multi-view prior gives a texture closer to the truth's than a "
            "single-view one (the texture figure's distance from 1, lower is better)",
            [("ours", "single_view", "test", "texture_gap", "lower"),
             ("ours", "single_view", "ood", "texture_gap", "lower")]),
}


def _seed_values(payload: dict, run: str, set_name: str, key: str) -> list[float]:
    """Per-seed means of ``key`` (None -> nan) of one row on one set; [] where the row or set is absent."""
    e = payload.get("runs", {}).get(run)
    if e is None:
        return []
    vals = [p["summary"].get(set_name, {}).get(key) for p in e.get("per_seed", {}).values()
            if set_name in p["summary"]]
    return [math.nan if v is None else float(v) for v in vals]


def _ms(xs: list[float]) -> tuple[float, float]:
    a = np.asarray(xs, float)
    return float(np.nanmean(a)) if np.isfinite(a).any() else math.nan, (
        float(np.nanstd(a, ddof=1)) if np.isfinite(a).sum() > 1 else math.nan)


def compare(payload: dict, a: str, b: str, set_name: str, key: str, better: str = "higher") -> dict:
    """Row ``a`` vs row ``b`` on one figure: means, seed stds, the difference in a's favour (> 0: a better), the
    threshold max(SPREAD x pooled std, MIN_EFFECT) and the outcome: "a better", "b better", "within noise",
    "ceiling", "too few seeds" or "missing"."""
    xa, xb = _seed_values(payload, a, set_name, key), _seed_values(payload, b, set_name, key)
    (ma, sa), (mb, sb) = _ms(xa or [math.nan]), _ms(xb or [math.nan])
    diff = (ma - mb) * (1 if better == "higher" else -1)
    pooled = math.sqrt((sa ** 2 + sb ** 2) / 2) if np.isfinite([sa, sb]).all() else math.nan
    thr = max(SPREAD * pooled, MIN_EFFECT.get(key, 0.0)) if np.isfinite(pooled) else math.nan
    if not np.isfinite([ma, mb]).all():
        outcome = "missing"
    elif min(len(xa), len(xb)) < 2:
        outcome = "too few seeds"
    elif key in CEILING and min(xa + xb) >= CEILING[key]:
        outcome = "ceiling"
    else:
        outcome = "a better" if diff > thr else "b better" if -diff > thr else "within noise"
    return {"a": a, "b": b, "set": set_name, "key": key, "better": better, "mean_a": ma, "std_a": sa, "mean_b": mb,
            "std_b": sb, "n_a": len(xa), "n_b": len(xb), "diff": diff, "threshold": thr, "outcome": outcome}


def _empty(payload: dict, run: str, sets) -> str | None:
    """Why ``run`` is an empty grid in some seed (mean density p99 < the occupancy threshold), else None."""
    for s in sets:
        p99 = [v for v in _seed_values(payload, run, s, "density_p99") if np.isfinite(v)]
        if p99 and min(p99) < OCCUPANCY_THRESHOLD:
            return f"{run} is an empty grid on {s} (density p99 {min(p99):.1f} < {OCCUPANCY_THRESHOLD:g} in a seed)"
    return None


def _fmt(c: dict) -> str:
    return (f"{c['a']} {c['mean_a']:.3f}±{c['std_a']:.3f} vs {c['b']} {c['mean_b']:.3f}±{c['std_b']:.3f} "
            f"({c['set']} {c['key']}, {c['outcome']}, threshold {c['threshold']:.3f})")


def _verdict(payload: dict, comps: list[tuple]) -> tuple[str, str, list[dict]]:
    cs = [compare(payload, *c) for c in comps]
    rows = sorted({c[0] for c in comps} | {c[1] for c in comps})
    absent = [r for r in rows if r not in payload.get("runs", {})]
    if absent:
        return "inconclusive", f"row(s) {absent} not in the table ({payload.get('skipped', {})})", cs
    for r in rows:
        why = _empty(payload, r, sorted({c[2] for c in comps}))
        if why:
            return "inconclusive", f"optimisation failure: {why}, not the paper's effect", cs
    if any(c["outcome"] in ("missing", "too few seeds") for c in cs):
        return "inconclusive", "fewer than 2 seeds (or no value): no spread to judge a difference by", cs
    if all(c["outcome"] == "ceiling" for c in cs):
        return "inconclusive", "every value at the metric's ceiling: it cannot show a difference here", cs
    detail = "; ".join(_fmt(c) for c in cs)
    if any(c["outcome"] == "b better" for c in cs):
        return "not reproduced", f"the other way beyond {SPREAD:g}x the pooled seed std: {detail}", cs
    if any(c["outcome"] == "a better" for c in cs):
        return "reproduced", f"beyond {SPREAD:g}x the pooled seed std: {detail}", cs
    return "not reproduced", f"every difference within {SPREAD:g}x the pooled seed std: {detail}", cs


def _speed(payload: dict) -> dict:
    """C5: feed-forward time per OOD shape (ours) vs one per-shape optimisation (baseline)."""
    ours, base = _seed_values(payload, "ours", "ood", "ms"), _seed_values(payload, "baseline", "ood", "ms")
    (mo, so), (mb, sb) = _ms(ours or [math.nan]), _ms(base or [math.nan])
    train = payload.get("runs", {}).get("ours", {}).get("train_s", {}).get("mean", math.nan)
    nums = {"ours_ms": mo, "ours_ms_std": so, "baseline_ms": mb, "baseline_ms_std": sb, "speedup": mb / mo if mo else
            math.nan, "ours_train_s": train, "break_even_shapes": train / ((mb - mo) / 1e3) if mb > mo else math.nan}
    st = {"name": "C5", "paper_ref": "§3.4 / Fig. 8 (feed-forward vs per-shape optimisation)",
          "statement": f"one feed-forward detailization takes under a second and is >= {SPEEDUP:g}x faster than one "
                       "per-shape optimisation", "numbers": nums}
    if not np.isfinite([mo, mb]).all():
        return {**st, "verdict": "inconclusive", "reason": "ours or baseline not in the table"}
    ok = nums["speedup"] >= SPEEDUP and mo < 1e3
    why = (f"{mo:.0f} ms per shape vs {mb / 1e3:.1f} s per shape ({nums['speedup']:.0f}x); training once took "
           f"{train:.0f} s (break-even after {nums['break_even_shapes']:.1f} shapes)")
    return {**st, "verdict": "reproduced" if ok else "not reproduced", "reason": why}


def claims(payload: dict) -> list[dict]:
    """The claims C1-C5 of the paper on ``payload`` (a reproduce result, format 2): one dict each with name,
    paper_ref, statement, numbers (per comparison: means, seed stds, difference, threshold, outcome), verdict
    (one of :data:`VERDICTS`) and reason. Works on hand-made payloads: only runs/<row>/per_seed/<seed>/summary/
    <set>/<key> (and runs/ours/train_s/mean for C5) are read."""
    out = []
    for name, (ref, statement, comps) in CLAIMS.items():
        verdict, reason, cs = _verdict(payload, comps)
        if name == "C1":  # IoU against every lambda row of Table 2, for the record
            cs = cs + [{"row": r, "set": "test", "key": k, **dict(zip(("mean", "std"), _ms(
                _seed_values(payload, r, "test", k) or [math.nan])))} for r in LAMBDA_ROWS
                for k in ("strict_iou", "loose_iou")]
        if name == "C3":
            reason += f" [baseline lr {payload.get('baseline_lr', {}).get('chosen', 'given')}]"
        out.append({"name": name, "paper_ref": ref, "statement": statement, "numbers": cs, "verdict": verdict,
                    "reason": reason})
    return out + [_speed(payload)]
