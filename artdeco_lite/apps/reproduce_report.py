"""The ``reproduce`` result as text: the table (mean ± std over seeds) and the claims with their verdicts."""
from __future__ import annotations

import math

__all__ = ["COLUMNS", "LEGEND", "table_rows", "format_table", "format_markdown", "claims_table"]

# (key "<set>_<figure>" or a row field, header, format spec of the mean); the std over seeds is appended
COLUMNS = [("run", "run", ""), ("test_strict_iou", "S-IoU", ".3f"), ("test_loose_iou", "L-IoU", ".3f"),
           ("test_style", "style", ".1f"), ("test_texture", "texture", ".2f"), ("test_scale", "scale", ".2f"),
           ("test_carved", "carved", ".2f"), ("test_detail", "detail", ".2f"),
           ("test_texture_view_cv", "view-CV", ".2f"), ("test_density_p99", "p99", ".0f"),
           ("test_render_fid", "FID", ".1f"), ("ood_strict_iou", "OOD S-IoU", ".3f"),
           ("ood_loose_iou", "OOD L-IoU", ".3f"), ("ood_style", "OOD style", ".1f"),
           ("ood_texture", "OOD texture", ".2f"), ("ood_density_p99", "OOD p99", ".0f"),
           ("s_per_shape", "s/shape", ".3f"), ("train_s", "train s", ".0f")]
LEGEND = ("mean±std over seeds (each seed: the mean over shapes). test = complex test chairs; OOD = chairs with 3, 6 "
          "or 8 legs (never trained on). S-/L-IoU = Strict-/Loose-IoU; style = the toy judge's CLIP-score analogue "
          "(chance 9.1; palette twins and an 'untextured' class, so a flat colour scores low); texture / scale / "
          "carved / detail = output / toy truth of the same shape (1 = as the truth; n/a where the truth has none); "
          "view-CV = std/mean of the texture energy over the 4 canonical views (truth: the toy_world_gt row); "
          "p99 = 99th percentile of the density inside the mask (< 30: an empty grid); FID = Render-FID analogue "
          "against the truth's views (lower is better); s/shape = one feed-forward detailization (OOD set), for the "
          "baseline its whole per-shape optimisation.")


def table_rows(payload: dict) -> list[dict]:
    """Flat rows for :data:`COLUMNS`: per key the mean (float, nan where missing) and ``<key>_std``."""
    rows = []
    for name, e in payload["runs"].items():
        row = {"run": name, "train_s": e["train_s"]["mean"], "train_s_std": e["train_s"]["std"]}
        for s, d in e["summary"].items():
            for k, st in d.items():
                row[f"{s}_{k}"], row[f"{s}_{k}_std"] = st["mean"], st["std"]
        ms, sd = row.get("ood_ms"), row.get("ood_ms_std")
        row["s_per_shape"] = None if ms is None else ms / 1e3
        row["s_per_shape_std"] = None if sd is None else sd / 1e3
        rows.append({k: (math.nan if v is None else v) for k, v in row.items()})
    return rows


def _cell(row: dict, key: str, spec: str) -> str:
    m, s = row.get(key, math.nan), row.get(f"{key}_std", math.nan)
    if not spec:
        return str(m)
    if m is None or (isinstance(m, float) and math.isnan(m)):
        return "n/a"
    return format(m, spec) + ("" if s is None or math.isnan(s) else "±" + format(s, spec))


def format_table(rows: list[dict], columns=COLUMNS) -> str:
    """Plain-text table of :func:`table_rows` with mean±std cells (:func:`artdeco_lite.toy.evaluation.format_table`)."""
    from ..toy.evaluation import format_table as plain

    return plain([{k: _cell(r, k, f) for k, _, f in columns} for r in rows], [(k, h, "") for k, h, _ in columns])


def claims_table(payload: dict) -> str:
    """The claims as a markdown table: claim, paper, verdict, why."""
    lines = ["| claim | paper | statement | verdict | why (numbers) |", "|---|---|---|---|---|"]
    for c in payload["claims"]:
        lines.append(f"| {c['name']} | {c['paper_ref']} | {c['statement']} | **{c['verdict']}** | {c['reason']} |")
    return "\n".join(lines)


def format_markdown(payload: dict) -> str:
    """The result file as markdown: settings, the table (plain text in a code block), legend, claims, runs."""
    st, pre, lr = payload["settings"], payload["preset"], payload.get("baseline_lr", {})
    ours = payload["runs"].get("ours", {}).get("config") or {}
    sweep = (f"baseline lr {lr['chosen']:g} from the sweep {lr['grid']} on {lr['tuning_shape']} ({lr['criterion']})"
             if "chosen" in lr else f"baseline lr {lr.get('given')} (given)")
    lines = [f"# reproduce: the paper's claims in the toy world, {payload['prompt']!r}", "",
             f"`{payload['command']}` -- finished {payload['finished_utc']}, {payload['machine']}; run time "
             f"{payload['wall_s'] / 60:.1f} min ({payload['wall_s']:.0f} s)", "",
             f"Every row: the preset `{pre['name']}` ({pre['file']}) plus the row's change; resolved (ours): "
             f"{ours.get('steps')} steps, lr {ours.get('lr')}, lambda_reg x{ours.get('lambda_reg_scale')}, "
             f"CFG {ours.get('guidance_scale')}, mask_dilate {ours.get('mask_dilate')!r}, mask_target "
             f"{ours.get('mask_target')!r}, width {ours.get('width')}; seeds {list(st['seeds'])}; {sweep}; "
             f"{st['n_test']} test + {st['n_ood']} OOD shapes.", "",
             "```", format_table(table_rows(payload)), "```", "", LEGEND, "", "## Claims", "",
             claims_table(payload), "", "## Runs", "", "| run | what |", "|---|---|"]
    lines += [f"| {n} | {e['what']} |" for n, e in payload["runs"].items()]
    lines += [f"| {n} | {why} |" for n, why in payload["skipped"].items()]
    return "\n".join(lines) + "\n"
