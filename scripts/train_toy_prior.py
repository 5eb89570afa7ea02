"""Train the toy multi-view prior (artdeco_lite.toy.toy_prior) on the toy world; ship its EMA weights.

    python scripts/make_toy_world.py --seed 0 --out outputs/toyworld          # once (done here if missing)
    python scripts/train_toy_prior.py --seed 0 --steps 8000 --max-minutes 60   # -> data/toy_prior/toy_prior.pt
    python scripts/train_toy_prior.py --seed 0 --steps 8000 --num-views 1      # single-view ablation prior
    python scripts/train_toy_prior.py --init data/toy_prior/toy_prior.pt --seed 1 --steps 5890 --threads 2 \
        --out outputs/prior_long/toy_prior.pt                                  # train the shipped prior on
    python scripts/train_toy_prior.py --data outputs/toyworld_v2/train.npz --kinds albedo,normal \
        --view-condition --init data/toy_prior/toy_prior.pt --out outputs/toy_prior_v2/toy_prior_v2.pt   # v2

The **v2 prior** (issue 28) learns albedo renders and camera-space normal maps (``--kinds albedo,normal``: a
render-kind embedding) and zoom-in views (``--view-condition``: each view's fovy and look-at) from a version-2
toy world (``scripts/make_toy_world.py --version 2``); ``--init`` may start it from the v1 prior's weights (its new,
zero-initialised modules then predict exactly what v1 does at step 0).

Objective (DDPM, Ho et al. 2020; MVDream §3): ``|| eps - eps_theta(alpha_t x0 + sigma_t eps, t, y, c) ||^2``
with one t per 4-view group (the views are denoised jointly), the prompt replaced by the null prompt with
probability ``--p-uncond`` (classifier-free guidance), AdamW, linear warm-up then a constant learning rate
(or ``--lr-schedule cosine``), gradient clipping and an EMA of the weights (the EMA is what ships). No flips
or other augmentation: the cameras are part of the condition, and a mirrored image would no longer match its
camera.

Reproducibility: with the constant schedule a run is a *prefix* of any longer run with the same seed, so a
run that ``--max-minutes`` stopped at step N is reproduced exactly by ``--steps N`` (same ``--threads``;
the exported metadata records N). Threads: 1 is the default because a 2-thread run on a busy 2-core machine
is up to 10x slower (OpenMP threads wait for each other); on an idle machine ``--threads 2`` is faster.

A checkpoint (model, EMA, optimiser, step, RNG states) is written atomically every ``--ckpt-every`` steps and
when ``--max-minutes`` runs out; ``--resume`` continues from it exactly (same thread count). At the end the
EMA weights are exported (float16, ~3 MB) with the command, seed and loss history in their metadata, a
sample-checksum file next to them (used by tests/test_toy_prior.py) and a sample grid PNG.
"""
from __future__ import annotations

import argparse
import json
import math
import shlex
import subprocess
import sys
import time
from pathlib import Path

import torch

from artdeco_lite.checkpointing import atomic_torch_save, capture_rng_state, load_checkpoint, restore_rng_state
from artdeco_lite.toy.prior_training import PriorData, init_from, train_step, world_data
from artdeco_lite.toy.text import Tokenizer
from artdeco_lite.toy.toy_prior import DEFAULT_PRIOR_PATH, ToyMVDiffusion, ToyPriorConfig, sample_checksum
from artdeco_lite.toy.toyworld import load_toy_world

ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="outputs/toyworld/train.npz", help="toy-world .npz (generated if missing)")
    ap.add_argument("--out", default=None, help="exported prior (default data/toy_prior/toy_prior.pt, "
                                                "toy_prior_1view.pt for --num-views 1)")
    ap.add_argument("--ckpt", default=None, help="training checkpoint (default outputs/toy_prior/<out name>.ckpt)")
    ap.add_argument("--resume", action="store_true", help="continue from --ckpt")
    ap.add_argument("--init", default=None,
                    help="start model and EMA from an exported prior (e.g. data/toy_prior/toy_prior.pt) with a fresh "
                         "optimiser and warm-up: 'train longer' without its checkpoint. Not a prefix-exact "
                         "continuation; --steps counts the new steps only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=8000, help="optimiser steps")
    ap.add_argument("--batch-groups", type=int, default=None,
                    help="groups per step (default 32 images: 8 groups of 4 views, or 32 single views)")
    ap.add_argument("--lr", type=float, default=4e-4, help="peak learning rate")
    ap.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                    help="after warm-up; cosine decays to 10%% at --steps")
    ap.add_argument("--warmup", type=int, default=200, help="linear warm-up steps")
    ap.add_argument("--weight-decay", type=float, default=0.01)
    ap.add_argument("--ema", type=float, default=0.999, help="EMA decay (with the 1+n / 10+n warm-up)")
    ap.add_argument("--p-uncond", type=float, default=0.1, help="probability of the null prompt (CFG)")
    ap.add_argument("--num-views", type=int, default=4, help="4 = multi-view prior, 1 = single-view ablation")
    ap.add_argument("--camera", choices=("auto", "on", "off"), default="auto",
                    help="camera conditioning; auto = on for multi-view, off for single-view (like SD)")
    ap.add_argument("--kinds", default="albedo", help="render kinds to learn: albedo (v1) or albedo,normal (v2, "
                    "needs a --version 2 toy world)")
    ap.add_argument("--view-condition", action="store_true", help="v2: condition on each view's fovy and look-at "
                    "point (zoom-in groups)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (see the docstring)")
    ap.add_argument("--max-minutes", type=float, default=60.0, help="wall-clock budget; checkpoint and stop")
    ap.add_argument("--ckpt-every", type=int, default=200, help="checkpoint period (steps)")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm bar (print every 100 steps)")
    ap.add_argument("--no-samples", action="store_true", help="skip the sample-grid PNG at the end")
    return ap.parse_args(argv)


def load_data(path: Path, num_views: int, kinds=("albedo",), view_condition: bool = False) -> PriorData:
    """-> PriorData: x0 (G, V, 3, S, S) in [-1, 1], c2w (G, V, 4, 4), token ids (G, L) (V = 1: views become groups);
    v2: the groups once per kind, with kind and view (prior_training.world_data)."""
    if not path.exists():
        out = path.parent
        print(f"[train_toy_prior] no toy world at {path}; generating it into {out} (scripts/make_toy_world.py)")
        subprocess.run([sys.executable, str(ROOT / "scripts" / "make_toy_world.py"), "--seed", "0", "--out", str(out)],
                       check=True)  # train + heldout splits (heldout: the end-of-run evaluation)
    try:
        return world_data(load_toy_world(path), num_views, kinds, view_condition)
    except ValueError as exc:
        raise SystemExit(str(exc).replace("num_views", "--num-views"))


def lr_at(step: int, args) -> float:
    """Linear warm-up to --lr, then constant or cosine down to 10% of it at --steps."""
    if step < args.warmup:
        return args.lr * (step + 1) / args.warmup
    if args.lr_schedule == "constant":
        return args.lr
    p = min(1.0, (step - args.warmup) / max(1, args.steps - args.warmup))
    return args.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p)))


@torch.no_grad()
def evaluate(model, data: PriorData, max_groups: int = 48, seed: int = 1234) -> dict:
    """Denoising eps-MSE at fixed t with the true prompt vs the null prompt (fixed noise, EMA weights).

    ``null - text`` > 0 means the prompt helps denoising, i.e. the prior *uses* the text (what SDS relies on).
    v1: ``{t: {"text", "null"}}``; v2: ``{kind: {t: ...}}``, ``max_groups`` groups per kind.
    """
    if data.kind is None:
        return _evaluate(model, data, max_groups, seed)
    return {name: _evaluate(model, data.take(data.kind == i), max_groups, seed)
            for i, name in enumerate(model.config.kinds)}


def _evaluate(model, data: PriorData, max_groups: int, seed: int) -> dict:
    gen = torch.Generator().manual_seed(seed)
    d = data.take(torch.randperm(len(data.x0), generator=gen)[:max_groups])
    v = d.x0.shape[1]
    x, c, tok = d.x0.flatten(0, 1), d.c2w.flatten(0, 1), d.ids.repeat_interleave(v, 0)
    extra = {} if d.kind is None else {"kind": d.kind.repeat_interleave(v)}
    if d.view is not None:
        extra["view"] = d.view.flatten(0, 1)
    out = {}
    for t in (100, 300, 500, 700, 900):
        tt = torch.full((len(x),), t, dtype=torch.long)
        eps = torch.randn(x.shape, generator=gen)
        xt = model.schedule.add_noise(x, eps, tt)
        mse = [(model.predict_noise(xt, tt, cond, c, **extra) - eps).pow(2).mean().item()
               for cond in (tok, torch.zeros_like(tok))]
        out[str(t)] = {"text": round(mse[0], 5), "null": round(mse[1], 5)}
    return out


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    use_camera = args.num_views > 1 if args.camera == "auto" else args.camera == "on"
    if args.batch_groups is None:
        args.batch_groups = 32 // args.num_views
    default_out = DEFAULT_PRIOR_PATH if args.num_views > 1 else DEFAULT_PRIOR_PATH.with_name("toy_prior_1view.pt")
    out = Path(args.out) if args.out else default_out
    ckpt = Path(args.ckpt) if args.ckpt else ROOT / "outputs" / "toy_prior" / (out.stem + ".ckpt")
    argv = list(argv) if argv is not None else sys.argv[1:]
    command = "python scripts/train_toy_prior.py " + " ".join(shlex.quote(a) for a in argv)
    print(f"[train_toy_prior] command: {command}\n[train_toy_prior] seed: {args.seed}  threads: {args.threads}")

    if args.resume and args.init:
        raise SystemExit("--resume continues a checkpoint, --init starts from an exported prior: give one of them")
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    kinds = tuple(args.kinds.split(","))
    model = ToyMVDiffusion(ToyPriorConfig(vocab_size=Tokenizer().vocab_size, num_views=args.num_views,
                                          use_camera=use_camera, kinds=kinds, view_condition=args.view_condition))
    data = load_data(Path(args.data), args.num_views, kinds, args.view_condition)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, betas=(0.9, 0.99), weight_decay=args.weight_decay)
    ema = {k: p.detach().clone() for k, p in model.net.named_parameters()}
    step, history, smooth = 0, [], None
    if args.resume:
        state = load_checkpoint(ckpt, required=("model", "ema", "optimizer", "step", "rng", "history", "config"))
        model.net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        ema = state["ema"]
        step, history, smooth = state["step"], state["history"], state.get("smooth")
        restore_rng_state(state["rng"], gen)
        print(f"[train_toy_prior] resumed {ckpt} at step {step}")
    elif args.init:  # not combined with --resume (refused above)
        try:
            new = init_from(model, args.init)  # v1 -> v2: the new zero-initialised modules keep their init
        except ValueError as exc:
            raise SystemExit(f"--init {exc}")
        ema = {k: p.detach().clone() for k, p in model.net.named_parameters()}
        print(f"[train_toy_prior] initialised from {args.init}" + (f" (new: {', '.join(new)})" if new else ""))
    n_params = sum(p.numel() for p in model.parameters())
    print(f"[train_toy_prior] {len(data.x0)} groups x {data.x0.shape[1]} views, {n_params / 1e6:.2f}M parameters, "
          f"{args.steps} steps x {args.batch_groups} groups")

    def save_ckpt():
        atomic_torch_save({"model": model.net.state_dict(), "ema": ema, "optimizer": opt.state_dict(), "step": step,
                           "rng": capture_rng_state(gen), "history": history, "smooth": smooth,
                           "config": vars(args)}, ckpt)

    t_start, step0 = time.time(), step
    bar = None
    if not args.no_progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=args.steps, initial=step, desc="toy prior", dynamic_ncols=True)
    stopped_early = False
    while step < args.steps:
        if (time.time() - t_start) / 60 > args.max_minutes:
            stopped_early = True
            break
        for group in opt.param_groups:
            group["lr"] = lr_at(step, args)
        idx = torch.randint(0, len(data.x0), (args.batch_groups,), generator=gen)
        loss = train_step(model, ema, opt, data.take(idx), gen, args.p_uncond,
                          ema_decay=min(args.ema, (1 + step) / (10 + step)))
        smooth = loss if smooth is None else 0.98 * smooth + 0.02 * loss
        step += 1
        if step % 50 == 0:
            history.append([step, round(smooth, 5)])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{smooth:.4f}", lr=f"{group['lr']:.1e}")
        elif step % 100 == 0:
            print(f"step {step}/{args.steps} loss {smooth:.4f} ({(time.time() - t_start) / (step - step0):.2f} s/step)")
        if step % args.ckpt_every == 0:
            save_ckpt()
    if bar is not None:
        bar.close()
    if smooth is not None and (not history or history[-1][0] != step):
        history.append([step, round(smooth, 5)])
    save_ckpt()
    minutes = (time.time() - t_start) / 60
    if stopped_early:
        print(f"[train_toy_prior] --max-minutes {args.max_minutes} reached at step {step}/{args.steps}; "
              f"exporting the current EMA anyway (continue with --resume)")

    final = ToyMVDiffusion(model.config)
    final.net.load_state_dict({**model.net.state_dict(), **ema})
    meta = dict(command=command, seed=args.seed, steps=step, target_steps=args.steps, batch_groups=args.batch_groups,
                minutes_this_run=round(minutes, 1), final_loss=history[-1][1] if history else None,
                loss_history=history, data=str(args.data), threads=args.threads, init=args.init)
    final.save(out, half=True, **meta)
    final = ToyMVDiffusion.load(out).eval()  # what ships (float16-rounded weights)
    heldout = Path(args.data).with_name("heldout.npz")
    if heldout.exists():  # coarse test-split shapes the prior never saw
        meta["eval_heldout"] = evaluate(final, load_data(heldout, args.num_views, kinds, args.view_condition))
        per_kind = meta["eval_heldout"] if len(kinds) > 1 else {"albedo": meta["eval_heldout"]}
        for kind, res in per_kind.items():
            print(f"[train_toy_prior] held-out eps-MSE by t ({kind}; text / null prompt): " +
                  ", ".join(f"{t}: {d['text']:.4f} / {d['null']:.4f}" for t, d in res.items()))
        final.save(out, half=True, **meta)
        final = ToyMVDiffusion.load(out).eval()
    checksum = sample_checksum(final)
    out.with_name(out.stem + "_checksum.json").write_text(json.dumps(checksum, indent=2))
    print(f"[train_toy_prior] wrote {out} ({out.stat().st_size / 2**20:.2f} MB), step {step}, "
          f"loss {meta['final_loss']}, {minutes:.1f} min; checksum {checksum['mean']:.6f}")
    if args.no_samples:
        return
    try:
        write_sample_grid(final, ckpt.with_suffix(".samples.png"), gen_seed=args.seed)
    except Exception as exc:  # the figure is a convenience; never lose the weights over it
        print(f"[train_toy_prior] sample grid skipped: {exc}")


def write_sample_grid(model, path: Path, gen_seed: int = 0, guidance_scale: float = 5.0) -> None:
    """DDIM samples: one 4-view group for each style (category chair) and render kind -> PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from artdeco_lite.cameras import canonical_views, view_condition
    from artdeco_lite.sampling import ddim_sample
    from artdeco_lite.toy.styles import STYLES

    prompts = [f"a {s} chair" for s in STYLES]
    v = model.num_views
    views = canonical_views(distance=2.0)[:v]
    cams, view = views.c2w.repeat(len(prompts), 1, 1), view_condition(views).repeat(len(prompts), 1)
    imgs = {kind: ddim_sample(model.conditioned(kind, view), prompts, cams, guidance_scale=guidance_scale,
                              generator=torch.Generator().manual_seed(gen_seed)) for kind in model.render_kinds}
    cols = v * len(imgs)
    fig, axes = plt.subplots(len(prompts), cols, figsize=(1.3 * cols, 1.3 * len(prompts)), squeeze=False)
    for j, (kind, im) in enumerate(imgs.items()):
        for i in range(len(im)):
            ax = axes[i // v, j * v + i % v]
            ax.imshow(im[i].permute(1, 2, 0).numpy())
            ax.set_xticks([]), ax.set_yticks([])
            if i % v == 0 and j == 0:
                ax.set_ylabel(prompts[i // v].replace("a ", "", 1), fontsize=7)
            if i < v:
                ax.set_title(kind, fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    print(f"[train_toy_prior] samples -> {path}")


if __name__ == "__main__":
    main()
