"""Feed-forward detailization speed: the naive dense fp32 forward vs the fast path, in one run (goal: w=64, 32^3 in < 1 s).

    .venv/bin/python benchmarks/detailizer_speed.py              # 16^3 and 32^3 at w=8, 32^3 at w=64 (~3-5 min)
    .venv/bin/python benchmarks/detailizer_speed.py --quick      # no w=64 naive timing, no w=64 accuracy (~1 min)
    .venv/bin/python benchmarks/detailizer_speed.py --threads 2 --configs 32:64 --no-accuracy
    .venv/bin/python benchmarks/detailizer_speed.py --threads 2 --configs 32:64 --quick   # goal row + roofline

Roofline (w=64, k=32 rows): the measured peak per core of this machine in the fast path's dtype (bf16, or fp32 on
a CPU without native bf16; a 2048^3 GEMM and a 256 -> 256 3^3 conv, oneDNN, GMAC per CPU second on one thread),
the MACs each layer really needs -- naive = dense everywhere, fast = coarse convs on the crop + the
sparse fine layers' rows (mask occupancy counted) -- and the fast path's time per layer (``lap`` hook of
``sparse_forward``, CPU time), hence the fraction of peak achieved and the time the MACs alone take at peak.

``naive`` = ``det.detailize(v, fast=False, crop=False, sparse=False)``: both CNNs dense in fp32 on the whole grid.
``dense`` = ``det.detailize(v, sparse=False)``: the fast kernels and crop, but dense fine layers (the lever
before this one; shows what the sparse fine layers add). ``fast`` = ``det.detailize(v)`` (all automatic):
bf16 kernels + channels_last_3d where the CPU has native bf16
(else fp32, see ``fastpath.describe()``), the CNNs on the mask's bounding box + receptive field, and at widths
>= ``fastpath.SPARSE_MIN_WIDTH`` the four fine layers evaluated only where the mask's outputs depend on them.
The timed call is the whole public call (numpy in, masking, both networks, numpy out).

Each (config, path) row runs in a fresh subprocess, so its peak-memory column (``ru_maxrss``: weights, imports
and activations) belongs to it alone. Times are medians of ``--repeats`` calls after one warm-up, reported as
process CPU time (with one thread: the work done, robust to other jobs on the machine) and wall time. The
dense fp32 forward at w=64, 32^3 takes ~30 s: it runs once, without warm-up.

Accuracy (fast vs naive, same weights): max |density difference| (absolute and relative to the density's max),
max |albedo difference| inside the mask, and Strict-IoU (metrics.strict_iou) of both against the input. The
weights are random (``torch.manual_seed(0)``, PyTorch's default init), so the density is ~softplus(0) = 0.69 and
never reaches the paper's threshold 30; Strict-IoU is taken at the naive density's median inside the mask
instead, where half the mask's voxels are occupied; ``flips`` counts the fine voxels whose occupancy differs.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

GOAL_S = 1.0  # the speed goal of the fast path: w=64, 32^3 -> 128^3 under one second
NAIVE = dict(fast=False, crop=False, sparse=False)
PATHS = {"naive": NAIVE, "dense": dict(sparse=False), "fast": {}}  # dense: auto kernels + crop, no sparse layers
CATEGORIES = ("chair", "table", "animal", "building", "cake")


def _setup(width: int, threads: int):
    import torch

    from artdeco_lite.networks import Detailizer

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    return Detailizer(width=width).eval()


def _compare(density, albedo, ref_d, ref_a, v) -> dict:
    """Fast (density, albedo) vs the naive ones on input v."""
    from artdeco_lite.metrics import strict_iou
    from artdeco_lite.voxels import structure_mask

    mask = structure_mask(v)
    thr = float(np.median(ref_d[mask]))
    flips = float(((density > thr) != (ref_d > thr))[mask].mean())  # fine voxels whose occupancy changes
    return dict(max_abs_diff=float(np.abs(density - ref_d).max()), density_max=float(ref_d.max()), flips=flips,
                albedo_diff=float(np.abs(albedo - ref_a)[mask].max()), threshold=thr,
                siou_naive=strict_iou(ref_d, v, thr), siou_fast=strict_iou(density, v, thr))


def worker(k: int, width: int, path: str, repeats: int, threads: int, category: str, ref: str) -> dict:
    """Time one (k, width, path) row; the naive row saves its output to ``ref``, the fast row compares with it."""
    import torch

    from artdeco_lite.fast import fastpath
    from artdeco_lite.toy.shapes import simple_shape

    det = _setup(width, threads)
    v = simple_shape(category, k)
    kw = PATHS[path]
    slow = path != "fast" and width >= 32 and k >= 32
    if not slow:
        det.detailize(v, **kw)  # warm-up: allocations, oneDNN kernel selection, the fast path's weight cache
    wall, cpu = [], []
    for _ in range(1 if slow else repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        density, albedo = det.detailize(v, **kw)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    row = dict(k=k, width=width, path=path, kernels=det.last_path, sparse=det.last_sparse, crop=det.last_crop,
               wall_ms=1e3 * float(np.median(wall)), cpu_ms=1e3 * float(np.median(cpu)), runs=len(wall),
               threads=torch.get_num_threads(), params=det.num_parameters(), describe=fastpath.describe(),
               peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    if path == "naive":
        np.savez(ref, density=density, albedo=albedo)
    elif path == "fast" and os.path.exists(ref):
        with np.load(ref) as f:
            row.update(_compare(density, albedo, f["density"], f["albedo"], v))
    return row


def accuracy_worker(width: int, k: int, threads: int) -> list[dict]:
    """Fast vs naive on the first test shape of every category."""
    from artdeco_lite.toy.datasets import load_coarse_dataset

    det = _setup(width, threads)
    rows = []
    for cat in CATEGORIES:
        v = load_coarse_dataset(cat, k, "test")[0]
        ref_d, ref_a = det.detailize(v, **NAIVE)
        density, albedo = det.detailize(v)
        rows.append(dict(category=cat, width=width, k=k, kernels=det.last_path, sparse=det.last_sparse,
                         **_compare(density, albedo, ref_d, ref_a, v)))
    return rows


def peak_worker(threads: int) -> dict:
    """``fastpath.measured_peak`` on ``threads`` threads: GMAC per CPU second of a 2048^3 GEMM and a 256 -> 256 3^3
    conv in the dtype the fast path runs on this CPU (bf16 with native bf16, else fp32: a bf16 peak on an fp32-only
    CPU would be an emulated one, not the fast path's)."""
    import torch

    from artdeco_lite.fast import fastpath

    torch.set_num_threads(threads)
    return dict(threads=threads, **fastpath.measured_peak())


def roofline_worker(k: int, width: int, threads: int, category: str, repeats: int) -> dict:
    """Per-layer MACs (naive dense vs the fast path's, mask occupancy counted) and the fast path's per-layer time."""
    import torch

    from artdeco_lite.fast import fastpath, sparse_cnn
    from artdeco_lite.toy.shapes import simple_shape

    det = _setup(width, threads)
    v = torch.from_numpy(simple_shape(category, k).astype(np.float32))[None, None]
    f = det.config.factor
    dtype = torch.bfloat16 if fastpath.choose_path(None) == fastpath.BF16_PATH else torch.float32
    with torch.inference_mode():
        mask = det.mask(v)
        (x0, x1), (y0, y1), (z0, z1) = fastpath.crop_box(mask, f, det.receptive_field())
        v_in, m_in = v[..., x0:x1, y0:y1, z0:z1], mask[..., f * x0:f * x1, f * y0:f * y1, f * z0:f * z1]
        t0 = time.process_time()
        plan = sparse_cnn.sparse_plan(m_in[0, 0] > 0)
        t_plan = time.process_time() - t0
        nets = (det.G_d, det.G_a)
        naive = [sum(x) for x in zip(*(sparse_cnn.layer_macs(n, v.shape[2:]) for n in nets))]
        fast = [sum(x) for x in zip(*(sparse_cnn.layer_macs(n, v_in.shape[2:], plan) for n in nets))]
        runs = []
        for r in range(repeats + 1):  # the first is a warm-up (weight cache, oneDNN primitives)
            lap_t = [0.0] * 9
            for net in nets:
                last = [time.process_time()]

                def lap(i):
                    now = time.process_time()
                    lap_t[i] += now - last[0]
                    last[0] = now

                sparse_cnn.sparse_forward(net, v_in, plan, dtype, lap)
            if r:
                runs.append(lap_t)
    return dict(naive=naive, fast=fast, secs=[float(np.median(c)) for c in zip(*runs)], plan_s=t_plan,
                rows=[len(plan.idx5), len(plan.idx6), len(plan.idx7), len(plan.out)],
                fill=float(m_in.mean()), crop=[x1 - x0, y1 - y0, z1 - z0], threads=threads)


def print_roofline(roof: dict, peak: dict, fast_row: dict) -> None:
    """The roofline table: per layer, MACs needed (naive / fast), CPU time, GMAC per CPU second, % of peak."""
    top = peak["peak"]  # the measured per-core peak (the larger of GEMM and conv)
    names = [f"conv{i + 1} (coarse)" for i in range(5)] + ["convT5 (x2)", "conv6", "convT7 (x2)", "conv8 (last)"]
    print(f"\nroofline, w={fast_row['width']} k={fast_row['k']}, both CNNs, CPU time ({roof['threads']} thread(s)); "
          f"measured {peak['dtype']} peak per core: GEMM 2048^3 {peak['gemm']:.0f}, conv3d 256->256 {peak['conv']:.0f} GMAC/s; "
          f"crop {'x'.join(map(str, roof['crop']))} coarse voxels, mask fills {100 * roof['fill']:.0f} % of it; "
          f"sparse rows L5/L6/L7/out {'/'.join(f'{r:,}' for r in roof['rows'])}")
    print(f"{'layer':>14} {'naive GMAC':>10} {'fast GMAC':>9} {'fast CPU ms':>11} {'GMAC/s':>7} {'% of peak':>9} "
          f"{'at peak ms':>10}")
    for i, name in enumerate(names):
        g, t = roof["fast"][i] / 1e9, max(roof["secs"][i], 1e-6)
        print(f"{name:>14} {roof['naive'][i] / 1e9:>10.1f} {g:>9.1f} {1e3 * t:>11.0f} {g / t:>7.0f} "
              f"{100 * g / t / top:>8.0f}% {1e3 * g / top:>10.0f}")
    G, T = sum(roof["fast"]) / 1e9, sum(roof["secs"])
    print(f"{'total':>14} {sum(roof['naive']) / 1e9:>10.1f} {G:>9.1f} {1e3 * T:>11.0f} {G / T:>7.0f} "
          f"{100 * G / T / top:>8.0f}% {1e3 * G / top:>10.0f}")
    print(f"plan {roof['plan_s']:.2f} s CPU; whole public call (fast row above) {fast_row['cpu_ms'] / 1e3:.2f} s CPU, "
          f"{fast_row['wall_ms'] / 1e3:.2f} s wall. At the measured peak the fast path's MACs alone take "
          f"{G / top:.2f} CPU s, i.e. >= {G / top / 2:.2f} s wall on 2 cores with perfect scaling and no other jobs "
          f"(goal {GOAL_S:.0f} s; naive MACs at peak: {sum(roof['naive']) / 1e9 / top:.1f} CPU s)")


def _sub(args, *worker_args) -> dict | list:
    cmd = [sys.executable, os.path.abspath(__file__), "--threads", str(args.threads), *worker_args]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        sys.exit(f"worker {worker_args} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _fmt_crop(row) -> str:
    crop = "full grid" if row["crop"] is None else "x".join(f"{a}:{b}" for a, b in row["crop"])
    return crop + (" +sparse" if row["sparse"] else "")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default="16:8,32:8,32:64", help="k:width pairs, comma separated")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per row (median reported)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads in every worker (default 1)")
    ap.add_argument("--category", default="chair", help="shapes.simple_shape category timed")
    ap.add_argument("--quick", action="store_true", help="skip the w>=32, k>=32 naive timing and the w=64 accuracy")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the accuracy table on test shapes")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--accuracy-worker", help=argparse.SUPPRESS)
    ap.add_argument("--no-roofline", action="store_true", help="skip the roofline table (w=64, k=32 rows)")
    ap.add_argument("--ref", help=argparse.SUPPRESS)
    ap.add_argument("--peak-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--roofline-worker", help=argparse.SUPPRESS)
    return ap


def _as_worker(args) -> bool:
    """Run the one worker the arguments name (in this subprocess), printing its JSON; False where none is named."""
    if args.worker:
        k, w, path = args.worker.split(",")
        out = worker(int(k), int(w), path, args.repeats, args.threads, args.category, args.ref)
    elif args.peak_worker:
        out = peak_worker(args.threads)
    elif args.roofline_worker:
        k, w = map(int, args.roofline_worker.split(","))
        out = roofline_worker(k, w, args.threads, args.category, args.repeats)
    elif args.accuracy_worker:
        w, k = map(int, args.accuracy_worker.split(","))
        out = accuracy_worker(w, k, args.threads)
    else:
        return False
    print(json.dumps(out))
    return True


def print_speed(rows: list, args, clock: str, key: str) -> None:
    """The speed table: per (k, w), the naive / dense / fast rows' times, speed-up, kernels, crop, memory."""
    print(rows[0][-1]["describe"])
    print(f"input: simple_shape({args.category!r}, k); random weights (seed 0); median of {args.repeats} calls "
          f"after one warm-up; {args.threads} thread(s); headline = {clock} time\n")
    print(f"{'k->K':>8} {'w':>3} {'params':>10} | {'naive fp32 ms':>13} {'(wall)':>8} | {'dense ms':>8} | "
          f"{'fast ms':>8} {'(wall)':>8} "
          f"{'speed-up':>8} | {'fast kernels':>18} {'fast crop':>22} | {'peak MB n/f':>11} {'max|dd|/max':>11}")
    for naive, dense, fast in rows:
        d_ms = f"{dense[key]:.0f}" + ("*" if dense["runs"] == 1 else "") if dense else "-"
        n_ms = f"{naive[key]:.0f}" + ("*" if naive["runs"] == 1 else "") if naive else "skipped"
        n_wall = f"{naive['wall_ms']:.0f}" if naive else "-"
        ratio = f"{naive[key] / fast[key]:.1f}x" if naive else "-"
        mem = (f"{naive['peak_mb']:.0f}" if naive else "-") + f"/{fast['peak_mb']:.0f}"
        diff = f"{fast['max_abs_diff'] / fast['density_max']:.1e}" if "max_abs_diff" in fast else "-"
        print(f"{fast['k']:>3}->{4 * fast['k']:<4} {fast['width']:>3} {fast['params']:>10,} | {n_ms:>13} {n_wall:>8} | "
              f"{d_ms:>8} | {fast[key]:>8.1f} {fast['wall_ms']:>8.1f} {ratio:>8} | {fast['kernels']:>18} "
              f"{_fmt_crop(fast):>22} | "
              f"{mem:>11} {diff:>11}")
    print("dense = fast kernels + crop but dense fine layers ('-': same as fast below w=16); speed-up = naive / fast")
    if any(r and r["runs"] == 1 for n, d, _ in rows for r in (n, d)):
        print("* one call only, no warm-up (tens of seconds at this size)")


def print_accuracy(acc: list) -> None:
    """The accuracy table: fast vs naive density / albedo differences and Strict-IoU, per shape."""
    print(f"\naccuracy, fast vs naive: the timed inputs, then the first test shape of each category at k=16 "
          f"(Strict-IoU at the naive density's median inside the mask):")
    print(f"{'shape':>9} {'k':>3} {'w':>3} {'kernels':>18} {'sparse':>6} {'max|dd|':>9} {'/max':>8} "
          f"{'max|da| in mask':>15} "
          f"{'S-IoU naive':>11} {'S-IoU fast':>10} {'equal':>5} {'flips':>8}")
    for r in acc:
        print(f"{r['category']:>9} {r['k']:>3} {r['width']:>3} {r['kernels']:>18} {str(r['sparse']):>6} "
              f"{r['max_abs_diff']:>9.2e} {r['max_abs_diff'] / r['density_max']:>8.1e} {r['albedo_diff']:>15.2e} "
              f"{r['siou_naive']:>11.4f} {r['siou_fast']:>10.4f} {str(r['siou_naive'] == r['siou_fast']):>5} "
              f"{r['flips']:>8.1e}")
    print("flips: fraction of the mask's fine voxels whose occupancy (density > threshold) differs, fast vs naive")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if _as_worker(args):
        return 0
    load0 = os.getloadavg()
    configs = [tuple(map(int, c.split(":"))) for c in args.configs.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, w in configs:
            ref = os.path.join(tmp, f"naive_{k}_{w}.npz")
            base = [f"--repeats={args.repeats}", f"--category={args.category}", f"--ref={ref}"]
            skip = args.quick and w >= 32 and k >= 32
            naive = None if skip else _sub(args, f"--worker={k},{w},naive", *base)
            dense = None if skip or w < 16 else _sub(args, f"--worker={k},{w},dense", *base)  # w < 16: = fast
            rows.append((naive, dense, _sub(args, f"--worker={k},{w},fast", *base)))
    acc = [dict(f, category=f"{args.category}", k=f["k"]) for *_, f in rows if "max_abs_diff" in f]  # timed inputs
    if not args.no_accuracy:
        for w in sorted({w for _, w in configs} - ({64} if args.quick else set())):
            acc += _sub(args, f"--accuracy-worker={w},16")

    clock = "CPU" if args.threads == 1 else "wall"
    key = "cpu_ms" if args.threads == 1 else "wall_ms"
    print_speed(rows, args, clock, key)
    if acc:
        print_accuracy(acc)
    goal = [f for *_, f in rows if f["width"] == 64 and f["k"] == 32]
    if goal and not args.no_roofline and goal[0]["sparse"]:
        peak = _sub(argparse.Namespace(threads=1), "--peak-worker")
        roof = _sub(args, "--roofline-worker=32,64", f"--repeats={args.repeats}", f"--category={args.category}")
        print_roofline(roof, peak, goal[0])
    if goal:
        t = goal[0][key] / 1e3
        print(f"\ngoal: w=64, 32^3 -> 128^3 in < {GOAL_S:.0f} s ({clock} time, {args.threads} thread(s)): "
              f"{'MET' if t < GOAL_S else 'NOT MET'} ({t:.2f} s)")
    print(f"load average before / after: {' '.join(f'{x:.1f}' for x in load0)} / "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores "
          f"(other jobs inflate wall time; with 1 thread the CPU-time ratio is the robust number)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
