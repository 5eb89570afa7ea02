"""Train the toy judge (artdeco_lite.toy.judge) on single toy-world renders; ship the weights in data/judge/.

    python scripts/make_toy_world.py --seed 0 --out outputs/judgeworld --styles judge --groups-per-prompt 40
    python scripts/train_judge.py --seed 0 --epochs 10 --data outputs/judgeworld   # -> data/judge/judge.pt + report

The judge world holds the 8 prompt styles and the judge-only palette twins (DISTRACTOR_STYLES). Negatives
(class "untextured"): each batch is extended by 50 % flat mean-colour and blurred copies of its views (the
silhouette kept, the texture removed), so that a style's probability needs its texture, not its palette.

Augmentation (so the judge also reads the evaluation renders -- canonical views at distance 3 on a white
background -- and not only the prior's training distribution): each view is un-composited with its stored
opacity, randomly zoomed (0.7-1.15), shifted and mirrored, and re-composited on a random uniform colour,
white, or its own background. Reports held-out (coarse *test* split) accuracy per class, on the stored
renders and on white-background, zoomed-out copies, and the held-out views' style probability when flattened
or blurred.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from artdeco_lite.toy.judge import (JUDGE_CLASSES, JUDGE_PATH, UNTEXTURED, JudgeConfig, JudgeNet, blurred_views,
                                    flat_views, save_judge)
from artdeco_lite.toy.shapes import CATEGORIES
from artdeco_lite.toy.toyworld import load_toy_world

NEG = JUDGE_CLASSES.index(UNTEXTURED)


def views_of(world, drop_group_prompts: bool = True):
    """Flatten groups to single views: premultiplied rgb (N,3,S,S), alpha (N,1,S,S), bg (N,3), labels."""
    keep = np.array(["furniture" not in p for p in world.prompts]) if drop_group_prompts else np.ones(len(world), bool)
    rgb = torch.from_numpy(world.images[keep]).flatten(0, 1).permute(0, 3, 1, 2).float() / 255
    alpha = torch.from_numpy(world.opacity[keep]).flatten(0, 1)[:, None].float() / 255
    # the background is one uniform colour per view: read it where nothing is hit
    empty = (alpha < 0.01).float()
    bg = (rgb * empty).sum((2, 3)) / empty.sum((2, 3)).clamp(min=1)
    bg[empty.sum((1, 2, 3)) == 0] = 1.0  # (view fully covered: never re-composited visibly)
    fg = rgb - (1 - alpha) * bg[..., None, None]  # premultiplied foreground
    sty = torch.tensor([JUDGE_CLASSES.index(s) for s in world.styles[keep]]).repeat_interleave(world.images.shape[1])
    cat = torch.tensor([CATEGORIES.index(c) for c in world.categories[keep]]).repeat_interleave(world.images.shape[1])
    return fg, alpha, bg, sty, cat


def untextured(fg, alpha, gen, blur_sigma=(1.5, 3.0)):
    """Negatives: the first half of the views flattened, the second half blurred (sigma ~ U(blur_sigma) px)."""
    h = len(fg) // 2
    sigma = blur_sigma[0] + (blur_sigma[1] - blur_sigma[0]) * torch.rand(len(fg) - h, generator=gen)
    return torch.cat([flat_views(fg[:h], alpha[:h]), blurred_views(fg[h:], alpha[h:], sigma)])


def augment(fg, alpha, bg, gen, zoom=(0.7, 1.15), shift=0.1, white_p=0.3, random_p=0.4):
    """Random zoom/shift/mirror of the premultiplied foreground, composited on a new background."""
    n = fg.shape[0]
    s = zoom[0] + (zoom[1] - zoom[0]) * torch.rand(n, generator=gen)
    flip = torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    t = (torch.rand(n, 2, generator=gen) * 2 - 1) * shift
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0], theta[:, 1, 1], theta[:, :, 2] = flip / s, 1 / s, t
    grid = F.affine_grid(theta, list(fg.shape), align_corners=False)
    both = F.grid_sample(torch.cat([fg, alpha], 1), grid, align_corners=False, padding_mode="zeros")
    fg, alpha = both[:, :3], both[:, 3:]
    u = torch.rand(n, 1, generator=gen)
    rand_bg = torch.rand(n, 3, generator=gen)
    new_bg = torch.where(u < white_p, torch.ones(n, 3), torch.where(u < white_p + random_p, rand_bg, bg))
    return (fg + (1 - alpha) * new_bg[..., None, None]).clamp(0, 1)


@torch.no_grad()
def evaluate(net, x, sty, cat, batch=512):
    ps, pc = [], []
    for i in range(0, len(x), batch):
        _, ls, lc = net(x[i:i + batch])
        ps.append(ls.argmax(-1)), pc.append(lc.argmax(-1))
    ps, pc = torch.cat(ps), torch.cat(pc)
    per_style = {s: float((ps[sty == i] == i).float().mean()) for i, s in enumerate(JUDGE_CLASSES) if (sty == i).any()}
    return dict(style_acc=float((ps == sty).float().mean()), category_acc=float((pc == cat).float().mean()),
                per_style=per_style)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="outputs/judgeworld",
                    help="toy world directory (train.npz, heldout.npz; made with make_toy_world.py --styles judge)")
    ap.add_argument("--neg-frac", type=float, default=0.5, help="untextured negatives added per batch (share)")
    ap.add_argument("--out", default=str(JUDGE_PATH), help="weights file")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    train, held = load_toy_world(args.data, "train"), load_toy_world(args.data, "heldout")
    fg, alpha, bg, sty, cat = views_of(train)
    net = JudgeNet(JudgeConfig())
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    steps = args.epochs * math.ceil(len(fg) / args.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=steps, pct_start=0.15)
    print(f"training on {len(fg)} single views (of {len(train)} groups, relabelled furniture groups dropped), "
          f"{steps} steps, {sum(p.numel() for p in net.parameters())} parameters")
    t0 = time.time()
    for ep in range(args.epochs):
        net.train()
        perm = torch.randperm(len(fg), generator=gen)
        tot = 0.0
        for i in range(0, len(fg), args.batch):
            b = perm[i:i + args.batch]
            nb = b[torch.randperm(len(b), generator=gen)[:max(2, int(args.neg_frac * len(b)))]]
            x = augment(torch.cat([fg[b], untextured(fg[nb], alpha[nb], gen)]), alpha[torch.cat([b, nb])],
                        bg[torch.cat([b, nb])], gen)
            _, ls, lc = net(x)
            labels = torch.cat([sty[b], torch.full((len(nb),), NEG)])
            loss = F.cross_entropy(ls, labels) + 0.5 * F.cross_entropy(lc, cat[torch.cat([b, nb])])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            tot += float(loss.detach()) * len(b)
        print(f"epoch {ep + 1}/{args.epochs}: loss {tot / len(fg):.3f} ({time.time() - t0:.0f} s)")
    seconds = time.time() - t0
    net.eval()
    hfg, ha, hbg, hs, hc = views_of(held)
    clean = (hfg + (1 - ha) * hbg[..., None, None]).clamp(0, 1)
    g2 = torch.Generator().manual_seed(args.seed + 1)
    white_small = augment(hfg, ha, hbg, g2, zoom=(0.8, 0.8), shift=0.0, white_p=1.0, random_p=0.0)
    flat_w, blur_w = ((x + (1 - ha)).clamp(0, 1) for x in (flat_views(hfg, ha), blurred_views(hfg, ha, 2.0)))
    with torch.no_grad():
        p_flat, p_blur = (net(x)[1].softmax(-1).gather(1, hs[:, None])[:, 0] for x in (flat_w, blur_w))
    report = dict(train_seconds=round(seconds, 1), epochs=args.epochs, train_views=len(fg), heldout_views=len(hfg),
                  classes=list(JUDGE_CLASSES), neg_frac=args.neg_frac,
                  heldout=evaluate(net, clean, hs, hc), heldout_white_zoomed_out=evaluate(net, white_small, hs, hc),
                  heldout_flat_untextured_acc=evaluate(net, flat_w, torch.full_like(hs, NEG), hc)["style_acc"],
                  heldout_blurred_untextured_acc=evaluate(net, blur_w, torch.full_like(hs, NEG), hc)["style_acc"],
                  heldout_flat_true_style_score=round(100 * float(p_flat.mean()), 2),  # on white, blur sigma 2 px
                  heldout_blurred_true_style_score=round(100 * float(p_blur.mean()), 2),
                  seed=args.seed)
    path = save_judge(net, args.out, meta=report)
    Path(path).with_name("judge_report.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    print(f"saved {path} ({Path(path).stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
