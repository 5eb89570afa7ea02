"""One SDS training step at the toy preset: naive path vs the trainer's fast path, in the same run.

    .venv/bin/python benchmarks/train_step.py                 # 1 thread, 5 timed steps per path (~1 min)
    .venv/bin/python benchmarks/train_step.py --threads 2     # two torch threads (wall time is the headline)
    .venv/bin/python benchmarks/train_step.py --steps 9 --no-memory

The step is the trainer's (:mod:`artdeco_lite.train`): coarse chair (k=16) -> Detailizer (w=8, both CNNs) ->
K=64 density/albedo -> ``render_losses`` (4 MVDream-style views at 64x64, 64 samples per ray, coarse-mask
render, the recipe's SDS (``TrainConfig.preset("toy").sds.form``: ISM = 3 unconditional prior passes on 4 images for the DDIM
inversion + one CFG pass on 2 x 4 images) + mask loss, Eq. (3)) -> backward -> AdamW step.
The prior is the shipped toy prior when ``data/toy_prior/toy_prior.pt`` exists, else an untrained
``ToyMVDiffusion`` of the same architecture (same cost; the table says which).

Paths (same shape, seeds, cameras, t and noise):

* ``naive``  -- dense fp32 CNNs in the default layout, dense renderer (``skip_empty=False``: every sample of
  every ray through the [-1,1]^3 box);
* ``fast``   -- what ``train_detailizer`` does: channels_last_3d weights/input (``cnn_layout``), bf16 autocast
  where the CPU has native bf16 (``use_bf16_for``; see ``fastpath.describe()``), renderer with empty-space
  skipping (default).

Phases (CPU seconds): ``cnn_fwd`` both CNNs + mask; ``render_fwd`` the renderer calls (fields + coarse mask);
``prior_fwd`` every prior forward (``predict_noise``, identical in both paths); ``loss_rest`` the rest of
``render_losses`` (cameras, encoding, SDS and mask losses); ``render_bwd`` the backward down to the renderer's
float inputs (renderer + losses); ``cnn_bwd`` the rest of the backward (both CNNs); ``optimizer`` AdamW.

The two paths' steps are interleaved (naive, fast, naive, ...) after warm-up so that load changes on a shared
machine hit both alike. Reported: medians of process CPU time (``time.process_time``; with one thread this is the
work done, independent of other jobs) and of wall time, a per-phase breakdown, and the peak resident memory of
each path measured in a fresh subprocess (peak RSS over two steps, reset after setup; minus the RSS after setup).

The trainer has no ``train_step`` function to call (the step lives inline in ``train._train``), so
:func:`train_step` below composes the same pieces (``Detailizer``, ``coarse_target``, ``render_losses``, AdamW).
``render_losses`` always renders with ``skip_empty=True``; the naive path swaps in the dense renderer by
patching ``artdeco_lite.train.render`` / ``render_coarse_opacity`` for the duration of its steps (both paths go
through timing wrappers there, see :func:`instrumented`).
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import json
import os
import subprocess
import sys
import time
from unittest import mock

import numpy as np
import torch

from artdeco_lite.fast import fastpath
from artdeco_lite.fast.sparse_cnn import layer_macs
from artdeco_lite.networks import Detailizer, DetailizerConfig
from artdeco_lite.schedules import CurriculumSchedules
from artdeco_lite.toy.shapes import simple_shape
from artdeco_lite.toy.toy_prior import DEFAULT_PRIOR_PATH, ToyMVDiffusion, load_toy_prior
from artdeco_lite.train import TrainConfig, cnn_layout, coarse_target, render_losses, use_bf16_for

# the modules themselves (``artdeco_lite.render`` is also the name of a function the package re-exports)
render_mod = importlib.import_module("artdeco_lite.render")
train_mod = importlib.import_module("artdeco_lite.train")

PATHS = ("naive", "fast")
PHASES = ("cnn_fwd", "render_fwd", "prior_fwd", "loss_rest", "render_bwd", "cnn_bwd", "optimizer")
TARGET = 5.0  # issue goal: fast >= 5x faster than naive


def load_prior():
    """(guidance, description): the shipped toy prior if its weights exist, else an untrained one."""
    if DEFAULT_PRIOR_PATH.is_file():
        return load_toy_prior(), f"toy prior ({DEFAULT_PRIOR_PATH.name}, trained)"
    torch.manual_seed(0)
    g = ToyMVDiffusion().eval().requires_grad_(False)
    return g, "UNTRAINED ToyMVDiffusion (same architecture; weights not shipped yet)"


@contextlib.contextmanager
def instrumented(path: str, guidance, clock, spent: dict):
    """Patch what the trainer's ``render_losses`` calls: the naive path renders densely (``skip_empty=False``);
    both paths add the ``clock`` time of the renderer calls to ``spent["render_fwd"]`` and of every prior
    forward (``predict_noise``: the CFG pair, and ISM's unconditional inversion passes) to ``spent["prior_fwd"]``."""
    def timed(fn, key):
        def wrapper(*a, **kw):
            t0 = clock()
            try:
                return fn(*a, **kw)
            finally:
                spent[key] += clock() - t0
        return wrapper

    dense = path == "naive"
    rend = functools.partial(render_mod.render, skip_empty=False) if dense else render_mod.render
    coarse = (functools.partial(render_mod.render_coarse_opacity, skip_empty=False) if dense
              else render_mod.render_coarse_opacity)
    with mock.patch.object(train_mod, "render", timed(rend, "render_fwd")), \
            mock.patch.object(train_mod, "render_coarse_opacity", timed(coarse, "render_fwd")), \
            mock.patch.object(guidance, "predict_noise", timed(guidance.predict_noise, "prior_fwd")):
        yield


class Run:
    """One path's model, optimiser and generator (both paths start from the same seeds)."""

    def __init__(self, path: str, cfg: TrainConfig, guidance, seed: int = 0):
        self.path, self.cfg, self.guidance = path, cfg, guidance
        self.bf16 = path == "fast" and use_bf16_for(cfg, torch.device("cpu"))
        self.layout = cnn_layout(torch.device("cpu")) if path == "fast" else torch.contiguous_format
        torch.manual_seed(seed)
        d, o = cfg.detailizer, cfg.optim  # the plain heads at the preset's width and mask
        self.model = Detailizer(DetailizerConfig(width=d.width, factor=d.factor,
                                                 mask_dilate=d.mask_dilate)).to(memory_format=self.layout).train()
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=o.lr, betas=tuple(o.betas), eps=o.eps,
                                     weight_decay=o.weight_decay)
        self.gen = torch.Generator().manual_seed(seed)
        v = torch.from_numpy(simple_shape(cfg.category, cfg.k).astype(np.float32))[None, None]
        self.v = v.contiguous(memory_format=self.layout)
        self.cond = guidance.encode_prompt([cfg.prompt])
        self.sched = CurriculumSchedules(cfg.steps, cfg.stage1_steps)
        self.kernels = fastpath.BF16_PATH if self.bf16 else fastpath.FP32_PATH

    def train_step(self, step: int, clock) -> dict:
        """One trainer step (as in ``train._train``); returns the per-phase times of ``clock`` (see PHASES).

        The backward runs in two passes, split at the renderer's float inputs: ``loss.backward(inputs=...)`` (render +
        losses backward; the graph is retained) and then from those inputs into both CNNs. Same total work as one
        ``loss.backward()``; one-pass timing by tensor hooks on the CNN outputs attributed ~half of the CNN
        backward to the renderer (measured: 0.12 / 0.06 s vs 0.07 / 0.13 s two-pass).
        """
        spent = {"render_fwd": 0.0, "prior_fwd": 0.0}
        t0 = clock()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            fields = self.model(self.v)
        t1 = clock()
        with instrumented(self.path, self.guidance, clock, spent):
            density, albedo = fields.density.float(), fields.albedo.float()
            loss, info, *_ = render_losses(density, albedo, fields.mask,
                                           coarse_target(self.v, fields.mask, self.cfg.mask_loss), self.guidance,
                                           self.cond,
                                           self.cfg, self.sched, step, self.gen)
        t2 = clock()
        self.opt.zero_grad(set_to_none=True)
        loss.backward(inputs=[density, albedo], retain_graph=True)  # render + losses
        t_cnn = clock()
        torch.autograd.backward([density, albedo], [density.grad, albedo.grad])  # both CNNs
        del loss
        t3 = clock()
        self.opt.step()
        t4 = clock()
        return {"cnn_fwd": t1 - t0, "render_fwd": spent["render_fwd"], "prior_fwd": spent["prior_fwd"],
                "loss_rest": t2 - t1 - spent["render_fwd"] - spent["prior_fwd"], "render_bwd": t_cnn - t2,
                "cnn_bwd": t3 - t_cnn, "optimizer": t4 - t3, "loss": info["loss"]}


def timed_step(run: Run, step: int) -> dict:
    w0, c0 = time.perf_counter(), time.process_time()
    phases = run.train_step(step, time.process_time)
    return {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0, **phases}


def _rss_mb(field: str) -> float:
    """``VmRSS`` / ``VmHWM`` (peak) of this process from /proc/self/status, in MB."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(field + ":")) / 1024


def memory_worker(path: str, steps: int, threads: int) -> dict:
    """Memory of one path in this (fresh) process: the peak RSS during ``steps`` steps, and that peak minus the
    RSS after setup. The peak is reset after setup (``/proc/self/clear_refs`` = 5, Linux), so imports and setup
    do not hide the steps' own peak."""
    torch.set_num_threads(threads)
    guidance, _ = load_prior()
    run = Run(path, TrainConfig.preset("toy"), guidance)
    base_mb = _rss_mb("VmRSS")
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:  # not Linux / not allowed: the peak then includes setup
        pass
    for s in range(steps):
        run.train_step(s, time.process_time)
    peak_mb = max(_rss_mb("VmHWM"), base_mb)
    return {"path": path, "peak_mb": peak_mb, "step_mb": peak_mb - base_mb}


def measure_memory(threads: int) -> dict:
    out = {}
    for path in PATHS:
        cmd = [sys.executable, __file__, "--memory-worker", path, "--threads", str(threads)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        out[path] = json.loads(res.strip().splitlines()[-1])
    return out


def print_cnn_roofline(run, cfg: TrainConfig, med: dict) -> None:
    """How far the CNNs, the largest phase, are from this CPU's measured peak, and what that caps the ratio at.

    Both CNNs' dense forward MACs at the step's grid (``sparse_cnn.layer_macs`` + the coordinate mix), x3 for a training step (forward,
    gradient of the input, gradient of the weights), against ``fastpath.measured_peak`` (the fast path's dtype)."""
    peak = fastpath.measured_peak()
    nets = (run.model.G_d, run.model.G_a)
    fwd = sum(sum(layer_macs(net, (cfg.k,) * 3)) for net in nets)  # the nine convs of each
    fwd += sum((cfg.detailizer.factor * cfg.k) ** 3 * n.mix.in_channels * n.mix.out_channels for n in nets if n.mix is not None)
    fwd /= 1e9  # + the coordinate mix (a 1^3 conv at K^3)
    t_cnn = med["fast"]["cnn_fwd"] + med["fast"]["cnn_bwd"]
    at_peak = 3 * fwd / peak["peak"]
    floor = med["fast"]["cpu"] - t_cnn + at_peak
    print(f"CNN roofline: both CNNs {fwd:.2f} GMAC forward, ~{3 * fwd:.1f} GMAC per training step (x3: forward and "
          f"both gradients); measured {peak['dtype']} peak {peak['peak']:.0f} GMAC/s per core (GEMM {peak['gemm']:.0f}, "
          f"conv {peak['conv']:.0f}); the fast path's CNN phases take {t_cnn:.3f} s = "
          f"{3 * fwd / max(t_cnn, 1e-9):.0f} GMAC/s ({100 * 3 * fwd / max(t_cnn, 1e-9) / peak['peak']:.0f} % of peak). "
          f"With the CNNs at peak and the rest as measured the fast step would take {floor:.3f} s: at most "
          f"{med['naive']['cpu'] / floor:.1f}x naive without fewer MACs (sparse fine layers) or lower precision")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1: CPU time is the headline)")
    ap.add_argument("--steps", type=int, default=5, help="timed steps per path (medians reported)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed steps per path first")
    ap.add_argument("--no-memory", action="store_true", help="skip the peak-memory subprocesses")
    ap.add_argument("--memory-worker", choices=PATHS, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.threads < 1 or args.steps < 1 or args.warmup < 0:
        ap.error("--threads and --steps must be >= 1, --warmup >= 0")
    if args.memory_worker:
        print(json.dumps(memory_worker(args.memory_worker, 2, args.threads)))
        return 0

    load0 = os.getloadavg()
    torch.set_num_threads(args.threads)
    guidance, prior_desc = load_prior()
    cfg = TrainConfig.preset("toy")
    runs = {p: Run(p, cfg, guidance) for p in PATHS}
    for s in range(args.warmup):
        for p in PATHS:
            runs[p].train_step(s, time.process_time)
    rows = {p: [] for p in PATHS}
    for s in range(args.warmup, args.warmup + args.steps):  # interleaved: load drift hits both paths alike
        for p in PATHS:
            rows[p].append(timed_step(runs[p], s))
    med = {p: {k: float(np.median([r[k] for r in rows[p]])) for k in ("wall", "cpu") + PHASES} for p in PATHS}
    mem = None if args.no_memory else measure_memory(args.threads)

    print(fastpath.describe())
    print(f"config (toy preset): k={cfg.k} -> K={cfg.k * cfg.detailizer.factor}, width {cfg.detailizer.width}, "
          f"{guidance.num_views} views at {cfg.render_size}x{cfg.render_size}, {cfg.n_samples} samples/ray, CFG "
          f"{cfg.sds.guidance_scale}, SDS form {cfg.sds.form!r}, AdamW; input simple_shape({cfg.category!r}, {cfg.k})")
    print(f"prior: {prior_desc}; {sum(p.numel() for p in guidance.parameters()):,} params, "
          f"{guidance.image_size}x{guidance.image_size} pixel space")
    print(f"threads: {torch.get_num_threads()}; medians of {args.steps} interleaved steps after {args.warmup} "
          f"warm-up step(s) per path\n")
    print(f"{'path':>6} {'kernels':>18} {'render':>10} {'CPU s/step':>10} {'wall s/step':>11} "
          + " ".join(f"{ph:>10}" for ph in PHASES) + f" {'peak MB':>8} {'step MB':>8}")
    for p in PATHS:
        r, m = med[p], (mem or {}).get(p)
        rend = "dense" if p == "naive" else "skip_empty"
        print(f"{p:>6} {runs[p].kernels:>18} {rend:>10} {r['cpu']:>10.3f} {r['wall']:>11.3f} "
              + " ".join(f"{r[ph]:>10.3f}" for ph in PHASES)
              + (f" {m['peak_mb']:>8.0f} {m['step_mb']:>8.0f}" if m else f" {'-':>8} {'-':>8}"))
    ratio_cpu = med["naive"]["cpu"] / med["fast"]["cpu"]
    ratio_wall = med["naive"]["wall"] / med["fast"]["wall"]
    print(f"\nspeed-up fast vs naive: {ratio_cpu:.1f}x CPU time, {ratio_wall:.1f}x wall time "
          f"(per phase, CPU: " + ", ".join(f"{ph} {med['naive'][ph] / max(med['fast'][ph], 1e-9):.1f}x"
                                          for ph in PHASES) + ")")
    total = sum(med["fast"][ph] for ph in PHASES)
    print("fast step by phase: " + ", ".join(f"{ph} {100 * med['fast'][ph] / total:.0f}%" for ph in PHASES)
          + f"; the prior forward alone (same in both paths) caps the ratio at "
          f"{med['naive']['cpu'] / max(med['fast']['prior_fwd'], 1e-9):.0f}x")
    print_cnn_roofline(runs["fast"], cfg, med)
    headline = ratio_cpu if args.threads == 1 else ratio_wall
    print(f"target fast >= {TARGET:.0f}x naive ({'CPU' if args.threads == 1 else 'wall'} time): "
          f"{'MET' if headline >= TARGET else 'NOT MET'} ({headline:.1f}x)")
    print("phase times are CPU seconds; 'step MB' = peak RSS minus RSS after setup, each path in a fresh process")
    print(f"load average before / after: {' '.join(f'{x:.1f}' for x in load0)} / "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
