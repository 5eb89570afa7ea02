"""Renderer speed: dense reference path vs empty-space skipping, forward and forward+backward.

A chair-like union of boxes (density 50 inside, random albedo) at 64^3 and 128^3, rendered from the four
canonical views at 64^2 and 128^2 with S = 64 / 128 / 256 samples per ray. Both paths run in the same process
on the same inputs; the table reports the best of ``--repeats`` runs in milliseconds and the speed-up.
By default torch runs on one thread and the time is the process CPU time, which stays meaningful when other
jobs share the cores; ``--threads N`` (N > 1) measures wall-clock time with N threads instead.

A second table gives the cost of the normal map (``render(..., normals=True)``: 6 more density reads per sample,
their compositing and backward) at the training render: k = 16 -> K = 64, one group of 4 views at 64^2, S = 64,
stratified, both paths (training uses the empty-space-skipping one), rgb + opacity vs rgb + opacity + normal.

    python benchmarks/render_speed.py            # full table (a few minutes on 2 cores)
    python benchmarks/render_speed.py --quick    # 64^3, 64^2, S = 64 / 128, one repeat
    python benchmarks/render_speed.py --normals  # only the normal-map cost table
"""
from __future__ import annotations

import argparse
import itertools
import time

import torch

from artdeco_lite.cameras import canonical_views
from artdeco_lite.render import render


def chair_density(K: int, value: float = 50.0) -> torch.Tensor:
    """(1, 1, K, K, K) chair: four legs, a seat and a backrest, about 4 % of the grid occupied."""
    d = torch.zeros(1, 1, K, K, K)
    s = K / 64

    def box(x0, x1, y0, y1, z0, z1):
        d[0, 0, int(x0 * s):int(x1 * s), int(y0 * s):int(y1 * s), int(z0 * s):int(z1 * s)] = value

    for x in (14, 46):
        for y in (14, 46):
            box(x, x + 4, y, y + 4, 4, 30)  # legs
    box(14, 50, 14, 50, 30, 34)  # seat
    box(14, 18, 14, 50, 34, 60)  # backrest
    return d


def time_ms(fn, repeats: int, clock=time.process_time) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best * 1e3


def bench(K: int, res: int, S: int, repeats: int, clock=time.process_time) -> dict:
    density = chair_density(K)
    albedo = torch.rand(1, 3, K, K, K, generator=torch.Generator().manual_seed(0))
    cams = canonical_views()
    row = {"K": K, "views": f"4x{res}^2", "S": S}
    for skip in (False, True):
        tag = "opt" if skip else "naive"

        def fwd():
            with torch.no_grad():
                render(density, albedo, cams, res, res, n_samples=S, skip_empty=skip)

        def fwd_bwd():
            d, a = density.clone().requires_grad_(), albedo.clone().requires_grad_()
            out = render(d, a, cams, res, res, n_samples=S, skip_empty=skip)
            (out.rgb.sum() + out.opacity.sum()).backward()

        row[f"{tag}_fwd"] = time_ms(fwd, repeats, clock)
        row[f"{tag}_fb"] = time_ms(fwd_bwd, repeats, clock)
    row["x_fwd"] = row["naive_fwd"] / row["opt_fwd"]
    row["x_fb"] = row["naive_fb"] / row["opt_fb"]
    return row


def bench_normals(repeats: int, clock=time.process_time, K: int = 64, res: int = 64, S: int = 64) -> list[dict]:
    """rgb vs rgb + normal at the training render size; one row per path, forward and forward + backward (ms)."""
    density = chair_density(K)
    albedo = torch.rand(1, 3, K, K, K, generator=torch.Generator().manual_seed(0))
    cams = canonical_views()
    rows = []
    for skip in (True, False):
        row = {"path": "opt" if skip else "naive"}
        for normals in (False, True):
            tag = "nrm" if normals else "rgb"

            def call(d, a):
                return render(d, a, cams, res, res, n_samples=S, stratified=True, skip_empty=skip, normals=normals,
                              generator=torch.Generator().manual_seed(1))

            def fwd():
                with torch.no_grad():
                    call(density, albedo)

            def fwd_bwd():
                d, a = density.clone().requires_grad_(), albedo.clone().requires_grad_()
                out = call(d, a)
                loss = out.rgb.sum() + out.opacity.sum() + (out.normal.sum() if normals else 0.0)
                loss.backward()

            row[f"{tag}_fwd"] = time_ms(fwd, repeats, clock)
            row[f"{tag}_fb"] = time_ms(fwd_bwd, repeats, clock)
        row["x_fwd"], row["x_fb"] = row["nrm_fwd"] / row["rgb_fwd"], row["nrm_fb"] / row["rgb_fb"]
        rows.append(row)
    return rows


def print_normals_table(repeats: int, clock) -> None:
    print(f"\nnormal-map cost at the training render (K = 64, 4x64^2, S = 64, stratified; x = rgb+normal / rgb)")
    head = f"{'path':>5} | {'rgb fwd':>8} {'+nrm fwd':>9} {'x':>5} | {'rgb f+b':>8} {'+nrm f+b':>9} {'x':>5}"
    print(head)
    print("-" * len(head))
    for r in bench_normals(repeats, clock):
        print(f"{r['path']:>5} | {r['rgb_fwd']:>8.0f} {r['nrm_fwd']:>9.0f} {r['x_fwd']:>5.2f} | {r['rgb_fb']:>8.0f} "
              f"{r['nrm_fb']:>9.0f} {r['x_fb']:>5.2f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64^3, 64^2, S = 64 / 128, one repeat")
    ap.add_argument("--repeats", type=int, default=2, help="best of N runs per cell (default 2)")
    ap.add_argument("--normals", action="store_true", help="only the normal-map cost table")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1: CPU time; >1: wall time)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    clock = time.process_time if args.threads == 1 else time.perf_counter
    if args.normals:
        print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {'CPU' if args.threads == 1 else 'wall'}"
              f" ms, best of {max(args.repeats, 3)}")
        print_normals_table(max(args.repeats, 3), clock)
        return
    if args.quick:
        configs, repeats = [(64, 64, 64), (64, 64, 128)], 1
    else:
        configs, repeats = list(itertools.product((64, 128), (64, 128), (64, 128, 256))), args.repeats
    torch.manual_seed(0)
    kind = "CPU" if args.threads == 1 else "wall"
    print(f"render speed, torch {torch.__version__}, {torch.get_num_threads()} thread(s), {kind} ms, best of "
          f"{repeats} (naive = skip_empty=False, opt = skip_empty=True, x = naive / opt)")
    head = f"{'K':>4} {'views':>9} {'S':>4} | {'naive fwd':>10} {'opt fwd':>8} {'x':>5} | " \
           f"{'naive f+b':>10} {'opt f+b':>8} {'x':>5}"
    print(head)
    print("-" * len(head))
    for K, res, S in configs:
        r = bench(K, res, S, repeats, clock)
        print(f"{r['K']:>4} {r['views']:>9} {r['S']:>4} | {r['naive_fwd']:>10.0f} {r['opt_fwd']:>8.0f} "
              f"{r['x_fwd']:>5.1f} | {r['naive_fb']:>10.0f} {r['opt_fb']:>8.0f} {r['x_fb']:>5.1f}", flush=True)
    print_normals_table(repeats, clock)


if __name__ == "__main__":
    main()
