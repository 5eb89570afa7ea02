"""The judge's style score of a toy prior's own DDIM samples: does the prior draw what each prompt names?

    python lab/scripts/judge_prior_samples.py                                   # the shipped prior (~2 min, 1 thread)
    python lab/scripts/judge_prior_samples.py outputs/prior_long/toy_prior.pt   # another prior file
    python lab/scripts/judge_prior_samples.py --untrained                       # a random prior: the floor

For each shipped detailizer's prompt: ``--seeds`` 4-view DDIM sample groups (20 steps, CFG 5, the canonical
cameras, seeds 0..n-1), each scored by ``judge.style_score`` (100 x p(prompt's style)); prints the mean per prompt.
This measures the prior alone (rung 1 of the ladder, ``scripts/make_ladder.py``), not what SDS gets from it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))  # train_detailizers

import numpy as np  # noqa: E402
import torch  # noqa: E402

from train_detailizers import SHIPPED  # noqa: E402

PROMPTS = tuple(SHIPPED.values())  # the shipped detailizers' prompts


def judged_samples(prior, prompts=PROMPTS, seeds: int = 8, steps: int = 20, guidance_scale: float = 5.0) -> dict:
    """{prompt: mean style score over ``seeds`` DDIM sample groups} for ``prior`` (a 4-view toy prior)."""
    from artdeco_lite.cameras import canonical_views
    from artdeco_lite.sampling import ddim_sample
    from artdeco_lite.toy.judge import load_judge, style_score

    judge, c2w = load_judge(), canonical_views(distance=2.0).c2w[:prior.num_views]
    out = {}
    for p in prompts:
        scores = [style_score(ddim_sample(prior, [p], c2w, n_steps=steps, guidance_scale=guidance_scale,
                                          generator=torch.Generator().manual_seed(s)).clamp(0, 1), p, judge)
                  for s in range(seeds)]
        out[p] = float(np.mean(scores))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("prior", nargs="?", default=None, help="toy prior file (default: the shipped one)")
    ap.add_argument("--untrained", action="store_true", help="a randomly initialised prior (seed 0) instead")
    ap.add_argument("--seeds", type=int, default=8, help="sample groups per prompt")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from artdeco_lite.toy.toy_prior import ToyMVDiffusion, load_toy_prior
    if args.untrained:
        torch.manual_seed(0)
        prior, name = ToyMVDiffusion().eval(), "untrained"  # the default config, as the shipped prior's
    else:
        prior, name = load_toy_prior(args.prior), args.prior or "shipped"
    scores = judged_samples(prior, seeds=args.seeds)
    print(f"| prior | " + " | ".join(scores) + " |")
    print("|---" * (len(scores) + 1) + "|")
    print(f"| {name} | " + " | ".join(f"{s:.1f}" for s in scores.values()) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
