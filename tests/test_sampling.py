"""Tests of the DDIM sampler (artdeco_lite.sampling) against the closed-form Gaussian guidance."""
from __future__ import annotations

import pytest
import torch

from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.sampling import ddim_sample, ddim_timesteps

MU_A = torch.full((3, 4, 4), 0.3)
MU_B = torch.linspace(-0.4, 0.4, 16).reshape(1, 4, 4).repeat(3, 1, 1)


def gaussian(std: float = 0.1) -> GaussianGuidance:
    return GaussianGuidance({"a": MU_A, "b": MU_B}, std=std, num_views=4)  # null prompt "" -> mean 0


def sample(guidance, n_groups=16, **kw):
    x = ddim_sample(guidance, ["a"] * n_groups + ["b"] * n_groups, None,
                    generator=torch.Generator().manual_seed(0), clip_x0=False, **kw)
    x = x * 2 - 1  # back to model space
    return x[: 4 * n_groups], x[4 * n_groups:]


def test_timesteps_span_the_schedule():
    ts = ddim_timesteps(1000, 50)
    assert ts.shape == (50,) and ts[0] == 999 and ts[-1] == 0
    assert (ts[:-1] > ts[1:]).all()
    with pytest.raises(ValueError):
        ddim_timesteps(1000, 1)


@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_samples_approach_the_prompt_mean(eta):
    xa, xb = sample(gaussian(), guidance_scale=1.0, eta=eta)
    assert (xa.mean(0) - MU_A).abs().mean() < 0.02
    assert (xb.mean(0) - MU_B).abs().mean() < 0.02
    # started from N(0, I): the sampler contracted the spread toward the prior's (std 0.1)
    assert 0.03 < xa.std(0).mean() < 0.12


def test_cfg_scales_the_mean_away_from_the_null_prompt():
    # equal variances: eps_u + s (eps_c - eps_u) is the exact eps of mean mu_null + s (mu_y - mu_null) = s mu_y
    xa, xb = sample(gaussian(), guidance_scale=2.0)
    assert (xa.mean(0) - 2 * MU_A).abs().mean() < 0.03
    assert (xb.mean(0) - 2 * MU_B).abs().mean() < 0.03


def test_more_steps_recover_the_prior_variance():
    # DDIM with few steps under-disperses a tight Gaussian; with many it converges to the true std
    std = [sample(gaussian(0.3), n_groups=8, n_steps=n, guidance_scale=1.0)[0].std(0).mean() for n in (10, 200)]
    assert std[0] < std[1] and abs(std[1] - 0.3) < 0.03


def test_deterministic_for_eta_zero_and_clipped_range():
    g = gaussian()
    a = ddim_sample(g, ["a", "b"], None, n_steps=5, generator=torch.Generator().manual_seed(3))
    b = ddim_sample(g, ["a", "b"], None, n_steps=5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and a.shape == (8, 3, 4, 4)
    assert a.min() >= 0 and a.max() <= 1


def test_bad_inputs_raise():
    g = gaussian()
    with pytest.raises(ValueError, match="list"):
        ddim_sample(g, "a", None)
    with pytest.raises(ValueError, match="c2w"):
        ddim_sample(g, ["a"], torch.eye(4).repeat(3, 1, 1))
    with pytest.raises(ValueError, match="eta"):
        ddim_sample(g, ["a"], None, eta=-1.0)
    with pytest.raises(ValueError, match="unknown prompt"):
        ddim_sample(g, ["zebra"], None)
