"""The editor's cost per edit (paper §4.3 "Interactive modeling": under one second), by part, at k = 16 / 32.

    .venv/bin/python benchmarks/editor_speed.py               # the shipped default detailizer, k=16 and 32
    .venv/bin/python benchmarks/editor_speed.py --threads 2   # both cores (the user's number is wall time)

One edit of :class:`artdeco_lite.ui.widgets.VoxelEditor` = ``_detailize``: the network (the editor's
:class:`~artdeco_lite.fast.incremental.IncrementalDetailizer`, which recomputes only what the edit reaches), then the
two pictures: the coarse view (voxel surface + highlight box -> off-screen pyvista screenshot -> PNG) and the
detail view (VTK marching cubes at the display threshold + albedo at the vertices -> screenshot -> PNG). This
script times those parts with the editor's own functions (no widgets), on a box edit of the shipped office chair,
as wall and process CPU time (medians of ``--repeats`` edits after one warm-up). The column "full net" is the
whole forward (``Detailizer.detailize``) on the same grids, what every edit cost before the incremental update.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

from artdeco_lite.fast.incremental import IncrementalDetailizer
from artdeco_lite.ui import fieldviz
from artdeco_lite.ui.widgets import add_box, detailizer_choices, make_detailizer, office_chair, remove_box

GOAL_S = 1.0
PARTS = ("network", "coarse_view", "marching_cubes", "detail_plot", "detail_shot", "png")


def one_edit(det, v, box, size) -> dict:
    """The editor's ``_detailize`` + both ``_draw_*`` split into parts; returns {part: (wall, cpu)}."""
    out, clock = {}, lambda: (time.perf_counter(), time.process_time())

    def lap(name, t0):
        t1 = clock()
        out[name] = (t1[0] - t0[0], t1[1] - t0[1])
        return t1

    t = clock()
    density, albedo = det.detailize(v)
    t = lap("network", t)
    out["_update"] = getattr(det, "last_update", None)  # IncrementalDetailizer: "edit" after the first call
    fieldviz.png_bytes(fieldviz.screenshot(fieldviz.coarse_plotter(v, highlight=box, window_size=size)))
    t = lap("coarse_view", t)
    level, _ = fieldviz.display_threshold(density)  # the editor default (EXPORT_THRESHOLD)
    surf = fieldviz.isosurface(density, albedo, level)
    t = lap("marching_cubes", t)
    pl = fieldviz.isosurface_plotter(density, albedo, thresholds=(level,), window_size=size)  # (contours again)
    t = lap("detail_plot", t)
    img = fieldviz.screenshot(pl)
    t = lap("detail_shot", t)
    fieldviz.png_bytes(img)
    lap("png", t)
    out["_faces"] = surf.n_cells
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--detailizer", default=None, help="shipped name (default: the editor's default)")
    ap.add_argument("--ks", default="16,32")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--size", default=None, help="view width, height: the editor default (360x300)")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    torch.set_num_threads(args.threads)
    name = args.detailizer or detailizer_choices()[0]
    det = make_detailizer(name)
    size = (360, 300) if args.size is None else tuple(map(int, args.size.split(",")))  # VoxelEditor's view_size
    print(f"detailizer {name!r}: width {det.config.width}, {det.num_parameters():,} params; {args.threads} thread(s);"
          f" views {size[0]}x{size[1]}; medians of {args.repeats} edits after a warm-up")
    print(f"{'k':>3} {'faces':>7} | " + " ".join(f"{p:>14}" for p in PARTS) + f" | {'edit wall s':>11} {'CPU s':>6}"
          f" | {'full net':>14}")
    for k in map(int, args.ks.split(",")):
        base = office_chair(k)
        lo, hi = (k // 4, k // 4, k // 2), (k // 4 + k // 8, k // 4 + k // 8, k // 2 + k // 8)
        edits = [add_box(base, lo, hi), remove_box(add_box(base, lo, hi), lo, hi)]
        inc = IncrementalDetailizer(det)  # the editor's: its first call runs the whole forward
        inc.detailize(base)
        one_edit(inc, edits[0], (lo, hi), size)  # warm-up
        rows = [one_edit(inc, edits[(i + 1) % 2], (lo, hi), size) for i in range(args.repeats)]
        assert all(r["_update"] == "edit" for r in rows), [r["_update"] for r in rows]
        full = []
        for i in range(args.repeats):
            t = (time.perf_counter(), time.process_time())
            det.detailize(edits[i % 2])
            full.append((time.perf_counter() - t[0], time.process_time() - t[1]))
        full = [float(np.median([f[j] for f in full])) for j in (0, 1)]
        med = {p: tuple(float(np.median([r[p][j] for r in rows])) for j in (0, 1)) for p in PARTS}
        edit = [m for p, m in med.items() if p != "marching_cubes"]  # (inside detail_plot already)
        wall, cpu = sum(m[0] for m in edit), sum(m[1] for m in edit)
        print(f"{k:>3} {rows[-1]['_faces']:>7} | " + " ".join(f"{med[p][0]:>7.3f}/{med[p][1]:<6.3f}" for p in PARTS)
              + f" | {wall:>11.3f} {cpu:>6.3f} | {full[0]:>7.3f}/{full[1]:<6.3f}"
              + f"  {'MET' if wall < GOAL_S else 'NOT MET'} (< {GOAL_S:.0f} s)")
    print("parts: wall/CPU seconds; marching_cubes = the detail view's VTK contour + vertex albedo, timed alone "
          "(the edit sums the other parts: detail_plot contains it, as in the editor)")
    print(f"load average before / after: {' '.join(f'{x:.1f}' for x in load0)} / "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
