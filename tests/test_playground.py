"""The 2D SDS playground (artdeco_lite.ui.playground) under the closed-form Gaussian guidance."""
import pytest
import torch

from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.losses import sds_weight
from artdeco_lite.ui.playground import (gaussian_demo_guidance, image_grid, mc_sds_grad, optimize_images,
                                     t_schedule_fn)
from artdeco_lite.schedules import CurriculumSchedules

PROMPT = "a red disc"


def mean_of(guid, prompt):
    return guid.mu[guid.prompts.index(prompt)]


@pytest.mark.parametrize("form", ["eps", "x0"])
def test_iterate_moves_to_the_prior_mean(form):
    guid = gaussian_demo_guidance(size=16, std=0.1)
    mu = mean_of(guid, PROMPT)
    res = optimize_images(guid, PROMPT, steps=150, lr=0.1, form=form, guidance_scale=1.0,
                          t_schedule=(0.02, 0.98), recon_std_rescale=0.0, reference=mu, seed=0)
    rmse = res.series("rmse")
    final = float((guid.encode_images(res.final) - mu).pow(2).mean().sqrt())
    assert rmse[0] > 0.5 and final < 0.03, (rmse[0], final)
    assert res.images.shape == (5, 1, 3, 16, 16) and res.snapshot_steps == [0, 38, 75, 112, 150]
    assert len(res.history) == 150 and res.x0_hat.shape == (1, 3, 16, 16)


def test_mc_gradient_matches_expected_sds_grad():
    guid = gaussian_demo_guidance(size=16, std=0.1, num_views=4)
    rgb = torch.rand(8, 3, 16, 16, generator=torch.Generator().manual_seed(1))
    x = guid.encode_images(rgb)
    cond = guid.encode_prompt([PROMPT]).expand(8)
    for t in (100, 600):
        mean, se = mc_sds_grad(guid, rgb, PROMPT, t, n_samples=200, form="eps", weighting="sds", seed=3)
        t_img = torch.full((8,), t)
        exact = guid.expected_sds_grad(x, t_img, cond, weight=sds_weight("sds", guid, t_img, x))
        z = (mean - exact) / (se + 1e-12)
        assert float(z.abs().max()) < 5.0 and float(z.pow(2).mean()) < 1.3, (t, float(z.abs().max()))
        assert float(exact.abs().max()) > 20 * float(se.max())  # the signal dwarfs the MC error


def test_mode_seeking_gives_the_mean_not_a_sample():
    """SDS converges to the prior's mean mu for every seed; samples of the prior sit ~std away from it."""
    std = 0.1
    guid = gaussian_demo_guidance(size=16, std=std)
    mu = mean_of(guid, PROMPT)
    finals = torch.stack([guid.encode_images(optimize_images(
        guid, PROMPT, steps=150, lr=0.1, form="eps", guidance_scale=1.0, t_schedule=(0.02, 0.98),
        seed=s).final)[0] for s in range(3)])
    dist = (finals - mu).pow(2).mean(dim=(1, 2, 3)).sqrt()
    spread = finals.std(0).mean()
    assert float(dist.max()) < 0.3 * std  # a prior sample would be ~std from mu
    assert float(spread) < 0.3 * std  # no diversity across seeds (a sampler's spread would be ~std)


def test_cfg_pulls_to_the_extrapolated_mean():
    """With CFG s the Gaussian CFG estimate is exact for mean mu_u + s (mu_c - mu_u): SDS seeks that mode."""
    g = torch.Generator().manual_seed(0)
    mu_c = 0.15 * (torch.rand(3, 8, 8, generator=g) * 2 - 1)
    mu_u = torch.full((3, 8, 8), 0.05)
    guid = GaussianGuidance({"c": mu_c, "": mu_u}, std=0.1, num_views=1)
    target = mu_u + 3.0 * (mu_c - mu_u)
    res = optimize_images(guid, "c", steps=150, lr=0.1, form="eps", guidance_scale=3.0,
                          t_schedule=(0.02, 0.98), reference=target)
    assert res.series("rmse")[-1] < 0.03
    assert float((guid.encode_images(res.final) - mu_c).pow(2).mean().sqrt()) > 0.1  # not the conditional mean


def test_deterministic_with_a_seed():
    guid = gaussian_demo_guidance(size=8, std=0.1, num_views=4)
    kw = dict(steps=10, lr=0.1, form="x0", guidance_scale=7.5)
    a = optimize_images(guid, PROMPT, seed=5, **kw)
    b = optimize_images(guid, PROMPT, seed=5, **kw)
    c = optimize_images(guid, PROMPT, seed=6, **kw)
    assert torch.equal(a.images, b.images) and a.history == b.history
    assert not torch.equal(a.images, c.images)
    assert all(len(h["t"]) == 1 for h in a.history)  # one t per 4-view group


def test_default_schedule_is_the_official_annealing():
    steps = 30
    res = optimize_images(gaussian_demo_guidance(size=8), PROMPT, steps=steps, lr=0.05)
    sched = CurriculumSchedules(steps, steps)
    assert [(h["t_min"], h["t_max"]) for h in res.history] == [sched.t_range(s) for s in range(steps)]
    assert res.history[0]["t_min"] == pytest.approx(0.98) and res.history[-1]["t_max"] == pytest.approx(0.5)
    assert t_schedule_fn((0.2, 0.4), 10)(7) == (0.2, 0.4)
    assert all(200 <= t <= 400 for h in optimize_images(gaussian_demo_guidance(size=8), PROMPT, steps=5,
                                                        t_schedule=(0.2, 0.4)).history for t in h["t"])


def test_image_grid_and_bad_inputs():
    imgs = torch.zeros(6, 3, 4, 5)
    grid = image_grid(imgs, nrow=3, pad=1)
    assert grid.shape == (9, 17, 3) and float(grid[4, 0, 0]) == 1.0 and float(grid[0, 0, 0]) == 0.0
    guid = gaussian_demo_guidance(size=8, num_views=4)
    with pytest.raises(ValueError, match="multiple of guidance.num_views"):
        optimize_images(guid, PROMPT, n_views=3)
    with pytest.raises(ValueError, match="init must have shape"):
        optimize_images(guid, PROMPT, init=torch.rand(4, 3, 9, 9))
    with pytest.raises(ValueError, match="t_min <= t_max"):
        optimize_images(guid, PROMPT, t_schedule=(0.9, 0.1))
    with pytest.raises(ValueError, match="unknown prompt"):
        optimize_images(guid, "a blue cat")


def test_fixed_silhouette_keeps_the_background_white_and_paints_only_the_object():
    """``silhouette`` composites the optimised images on white ("2D SDS on a fixed silhouette"): pixels
    outside stay exactly 1, pixels inside move toward the prior's mean; a wrong shape is a clear error."""
    g = gaussian_demo_guidance(size=16)
    sil = torch.zeros(1, 1, 16, 16)
    sil[..., 4:12, 4:12] = 1.0
    res = optimize_images(g, "a red disc", steps=40, lr=0.1, form="eps", guidance_scale=1.0, t_schedule=(0.02, 0.5),
                          seed=0, silhouette=sil)
    out = res.final
    assert torch.equal(out[..., sil[0, 0] == 0], torch.ones_like(out[..., sil[0, 0] == 0]))
    target = (mean_of(g, "a red disc") + 1) / 2  # the prior's mean image, in [0, 1]
    inside, t_in = out[0][:, sil[0, 0] == 1], target[:, sil[0, 0] == 1]
    start = res.images[0, 0][:, sil[0, 0] == 1]
    assert (inside - t_in).abs().mean() < 0.5 * (start - t_in).abs().mean()  # the object moved to the mean
    with pytest.raises(ValueError, match="silhouette"):
        optimize_images(g, "a red disc", steps=1, silhouette=torch.ones(1, 1, 8, 8))
