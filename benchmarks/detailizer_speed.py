"""Feed-forward detailization speed: naive dense fp32 vs the fast path (bf16 + channels_last_3d + exact crop).

    .venv/bin/python benchmarks/detailizer_speed.py            # k in (16, 32), widths 8, 16, 64 (w=64 naive: ~30+ s)
    .venv/bin/python benchmarks/detailizer_speed.py --quick    # skip the w=64, k=32 dense fp32 run
    .venv/bin/python benchmarks/detailizer_speed.py --accuracy # + max |fast - naive| density and Strict-IoU agreement

Each (k, width, path) runs in a fresh subprocess, so the peak-memory column (ru_maxrss of that process) belongs
to that row alone. Times are the median of ``--repeats`` runs after one warm-up (w=64 at k=32 naive: one run, no
warm-up). The input is ``shapes.simple_shape(<category>, k)`` with random (seeded) weights.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

SLOW = (32, 64)  # (k, width) whose dense fp32 run takes tens of seconds on 2 cores


def worker(k: int, width: int, path: str, repeats: int, category: str, accuracy: bool) -> dict:
    import torch

    from artdeco_lite import fastpath
    from artdeco_lite.metrics import OCCUPANCY_THRESHOLD, strict_iou, voxelize_density
    from artdeco_lite.networks import Detailizer
    from artdeco_lite.shapes import simple_shape

    torch.manual_seed(0)
    det = Detailizer(width=width).eval()
    v = simple_shape(category, k)
    kw = dict(fast=False, crop=False) if path == "naive" else dict(fast=None, crop=True)
    slow = path == "naive" and (k, width) == SLOW
    if not slow:
        det.detailize(v, **kw)  # warm-up: allocations, oneDNN kernel selection
    times = []
    for _ in range(1 if slow else repeats):
        t = time.perf_counter()
        density, _ = det.detailize(v, **kw)
        times.append(time.perf_counter() - t)
    row = dict(k=k, width=width, path=path, kernels=det.last_path, crop=det.last_crop, ms=1000 * float(np.median(times)),
               runs=len(times), threads=torch.get_num_threads(), peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               params=det.num_parameters(), describe=fastpath.describe())
    if accuracy and path == "fast":
        ref, _ = det.detailize(v, fast=False, crop=False)
        thr = OCCUPANCY_THRESHOLD
        if ref.max() <= thr:  # untrained weights never reach 30: use the naive density's median inside the mask
            thr = float(np.median(ref[ref > 0]))
        occ_fast, occ_ref = voxelize_density(density, k, thr), voxelize_density(ref, k, thr)
        union = (occ_fast | occ_ref).sum()
        row.update(max_abs_diff=float(np.abs(density - ref).max()), density_max=float(ref.max()), threshold=thr,
                   iou_fast_vs_naive=float((occ_fast & occ_ref).sum() / max(union, 1)),
                   strict_iou_fast=strict_iou(density, v, thr), strict_iou_naive=strict_iou(ref, v, thr))
    return row


def run_row(args, k, width, path) -> dict:
    cmd = [sys.executable, __file__, "--worker", f"{k},{width},{path}", "--repeats", str(args.repeats),
           "--category", args.category] + (["--accuracy"] if args.accuracy else [])
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ks", default="16,32", help="coarse resolutions (comma separated)")
    ap.add_argument("--widths", default="8,16,64", help="network widths w (comma separated)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per row (median reported)")
    ap.add_argument("--category", default="chair", help="shapes.simple_shape category used as input")
    ap.add_argument("--quick", action="store_true", help="skip the w=64, k=32 dense fp32 run (~30+ s)")
    ap.add_argument("--accuracy", action="store_true", help="max |fast - naive| density, IoU agreement")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        k, w, path = args.worker.split(",")
        print(json.dumps(worker(int(k), int(w), path, args.repeats, args.category, args.accuracy)))
        return 0

    rows = []
    for k in map(int, args.ks.split(",")):
        for w in map(int, args.widths.split(",")):
            naive = None if args.quick and (k, w) == SLOW else run_row(args, k, w, "naive")
            fast = run_row(args, k, w, "fast")
            rows.append((naive, fast))
    print(rows[0][1]["describe"])
    print(f"input: simple_shape({args.category!r}, k); random weights (seed 0); median of {args.repeats} runs\n")
    head = f"{'k->K':>8} {'w':>3} {'params':>10} {'naive fp32 ms':>14} {'fast ms':>9} {'speed-up':>8} " \
           f"{'kernels':>18} {'crop (coarse)':>24} {'threads':>7} {'peak MB n/f':>12}"
    if args.accuracy:
        head += f" {'max|diff|':>10} {'IoU f/n':>7} {'S-IoU f':>7} {'S-IoU n':>7}"
    print(head)
    for naive, fast in rows:
        n_ms = f"{naive['ms']:.1f}" + ("*" if naive["runs"] == 1 else "") if naive else "skipped"
        ratio = f"{naive['ms'] / fast['ms']:.1f}x" if naive else "-"
        crop = "full grid" if fast["crop"] is None else "x".join(f"{a}:{b}" for a, b in fast["crop"])
        mem = f"{naive['peak_mb']:.0f}/" if naive else "-/"
        line = (f"{fast['k']:>3}->{4 * fast['k']:<4} {fast['width']:>3} {fast['params']:>10,} {n_ms:>14} "
                f"{fast['ms']:>9.1f} {ratio:>8} {fast['kernels']:>18} {crop:>24} {fast['threads']:>7} "
                f"{mem + format(fast['peak_mb'], '.0f'):>12}")
        if args.accuracy:
            line += (f" {fast['max_abs_diff']:>10.2e} {fast['iou_fast_vs_naive']:>7.3f} "
                     f"{fast['strict_iou_fast']:>7.3f} {fast['strict_iou_naive']:>7.3f}")
        print(line)
    if any(n and n["runs"] == 1 for n, _ in rows):
        print("\n* one run only (dense fp32 at this size takes tens of seconds)")
    print(f"load average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())} (timings are only meaningful on an idle machine)")
    if args.accuracy:
        print(f"IoU f/n: IoU of fast vs naive occupancy after threshold + max-pool to k (threshold 30, or the naive "
              f"density's median inside the mask for untrained weights, thr={rows[0][1]['threshold']:.3g} in row 1); "
              f"S-IoU: Strict-IoU against the input.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
