"""SDS and mask losses (paper §3.2) against the closed form of a Gaussian prior."""
import pytest
import torch
import torch.nn as nn

from artdeco_lite.guidance import GaussianGuidance, Guidance
from artdeco_lite.losses import (SDSConfig, ddim_invert, mask_loss, sample_timesteps, sds_loss, sds_loss_eps,
                                 sds_loss_ism, sds_loss_x0, sds_weight, total_loss)

PROMPT = "a red chair"
S0 = 0.1  # prior std


def make_guidance(size=16):
    g = torch.Generator().manual_seed(0)
    mu = torch.rand(3, size, size, generator=g) * 1.6 - 0.8  # prompt mean in [-0.8, 0.8]
    return GaussianGuidance({PROMPT: mu}, std=S0, num_views=4)


def make_rgb(n=8, size=16, seed=1):
    return torch.rand(n, 3, size, size, generator=torch.Generator().manual_seed(seed)).requires_grad_(True)


def closed_form(guid, x, t_img, scale, form):
    """E_eps of the per-image SDS gradient with CFG: the CFG estimate of a Gaussian prior is the exact estimate of
    a Gaussian with mean mu_u + s (mu_c - mu_u), so the DreamFusion closed form applies with that mean.
    Returns (mean, std of one sample) per element."""
    a, s = guid.schedule.alpha_sigma(t_img, like=x)
    mu_c = guid.mu[guid.prompts.index(PROMPT)]
    mu_u = guid.mu[guid.prompts.index("")]
    mu = mu_u + scale * (mu_c - mu_u)
    d = a**2 * S0**2 + s**2
    if form == "eps":  # w = 1 - abar = sigma^2 ("sds" weighting)
        w = s**2
        return w * s * a * (x - mu) / d, (w * a**2 * S0**2 / d).expand_as(x)
    # x0 form: x - E[x0_hat] = (sigma/alpha) E[eps_hat - eps] = sigma^2 (x - mu) / d
    return s**2 * (x - mu) / d, (s * a * S0**2 / d).expand_as(x)


@pytest.mark.parametrize("form,scale", [("eps", 1.0), ("eps", 7.5), ("x0", 1.0), ("x0", 7.5)])
def test_sds_gradient_matches_gaussian_closed_form(form, scale):
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    gen = torch.Generator().manual_seed(123)
    rgb = make_rgb()
    x = (rgb.detach() * 2 - 1)  # encode_images at native size: [0,1] -> [-1,1]
    reps, diff, sd = 64, 0.0, None
    for _ in range(reps):
        if form == "eps":
            out = sds_loss_eps(guid, rgb, cond, None, SDSConfig(guidance_scale=scale), (0.02, 0.98), gen)
        else:
            out = sds_loss_x0(guid, rgb, cond, None, SDSConfig(guidance_scale=scale, recon_std_rescale=0.0),
                              (0.02, 0.98), gen)
        mean, sd = closed_form(guid, x, out.t.repeat_interleave(4), scale, form)
        diff = diff + (out.grad - mean) / reps
        assert out.t.shape == (2,) and out.t.dtype == torch.long
    # Monte-Carlo tolerance from the exact per-sample std (t varies between reps: bound by the largest std)
    tol = 5 * float(sd.max()) / reps**0.5 + 1e-5
    assert diff.abs().max() < max(tol, 1e-4), (float(diff.abs().max()), tol)
    # a wrong prior mean would be far off: the signal is much larger than the tolerance
    assert float(mean.abs().max()) > 20 * tol


def test_loss_gradient_is_grad_over_n():
    guid = make_guidance()
    rgb = make_rgb()
    out = sds_loss_eps(guid, rgb, guid.encode_prompt([PROMPT]), None, SDSConfig(), (0.2, 0.8),
                       torch.Generator().manual_seed(0))
    out.loss.backward()
    # d loss / d x = grad / N, and x = 2 rgb - 1
    torch.testing.assert_close(rgb.grad, 2 * out.grad / rgb.shape[0], rtol=1e-5, atol=1e-7)
    assert out.grad_norm == pytest.approx(float(out.grad.norm()))


def test_x0_form_equals_eps_form_with_sigma_over_alpha_weight():
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    rgb = make_rgb()
    t = torch.tensor([150, 700])
    a = sds_loss_x0(guid, rgb, cond, None, SDSConfig(guidance_scale=50.0, recon_std_rescale=0.0),
                    generator=torch.Generator().manual_seed(5), t=t)
    b = sds_loss_eps(guid, rgb, cond, None, SDSConfig(guidance_scale=50.0, weighting="sigma_over_alpha"),
                     generator=torch.Generator().manual_seed(5), t=t)
    torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(a.loss, b.loss, rtol=1e-4, atol=1e-4)


def test_recon_std_rescale_matches_text_branch_std_per_group():
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    rgb = make_rgb()
    t = torch.tensor([300, 800])

    def run(scale, r):
        return sds_loss_x0(guid, rgb, cond, None, SDSConfig(guidance_scale=scale, recon_std_rescale=r),
                           generator=torch.Generator().manual_seed(9), t=t).x0_hat

    text_only = run(1.0, 0.0)  # same eps: x0_hat from eps_text
    raw, full, half = run(50.0, 0.0), run(50.0, 1.0), run(50.0, 0.5)
    std = lambda z: z.reshape(2, -1).std(dim=1)  # noqa: E731  per 4-view group
    torch.testing.assert_close(std(full), std(text_only), rtol=1e-4, atol=1e-6)
    assert not torch.allclose(std(raw), std(text_only), rtol=1e-2)
    torch.testing.assert_close(half, 0.5 * (raw + full), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(run(1.0, 1.0), text_only, rtol=1e-5, atol=1e-5)  # scale 1: factor 1


class TinyLearnedPrior(Guidance):
    """A guidance with trainable-looking parameters, to show none of them receives a gradient."""

    num_views, image_size = 4, 16

    def __init__(self):
        super().__init__()
        self.net = nn.Conv2d(3, 3, 3, padding=1)
        self.embed = nn.Embedding(2, 3)

    def encode_prompt(self, prompts):
        return torch.tensor([0 if p == "" else 1 for p in prompts])

    def predict_noise(self, x_t, t, cond, c2w=None):
        return self.net(x_t) + self.embed(cond)[:, :, None, None]


@pytest.mark.parametrize("form", ["x0", "eps", "ism"])
def test_gradient_reaches_generator_not_prior(form):
    torch.manual_seed(0)
    prior = TinyLearnedPrior()
    gen_net = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.ReLU(), nn.Conv2d(8, 3, 3, padding=1))
    z = torch.randn(4, 3, 16, 16)
    rgb = torch.sigmoid(gen_net(z))
    out = sds_loss(prior, rgb, prior.encode_prompt(["a chair"]), torch.eye(4).expand(4, 4, 4), SDSConfig(form=form),
                   (0.1, 0.9), torch.Generator().manual_seed(0))
    out.loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in gen_net.parameters())
    assert all(p.grad is None for p in prior.parameters())


def test_one_t_per_group_and_range():
    t = sample_timesteps((0.02, 0.5), 1000, 1000, torch.Generator().manual_seed(0))
    assert t.shape == (1000,) and int(t.min()) >= 20 and int(t.max()) <= 500
    assert int(t.min()) < 40 and int(t.max()) > 480  # covers the range
    assert set(sample_timesteps((0.98, 0.98), 5, 1000).tolist()) == {980}


def test_weightings():
    guid = make_guidance()
    t = torch.tensor([10, 500, 990])
    x = torch.zeros(3, 3, 4, 4)
    a, s = guid.schedule.alpha_sigma(t, like=x)
    torch.testing.assert_close(sds_weight("sds", guid, t, x), 1 - a**2)
    torch.testing.assert_close(sds_weight("uniform", guid, t, x), torch.ones_like(a))
    torch.testing.assert_close(sds_weight("fantasia3d", guid, t, x), a * (1 - a**2))
    torch.testing.assert_close(sds_weight("sigma_over_alpha", guid, t, x), s / a)


def test_mask_loss_and_total():
    op = torch.rand(4, 1, 16, 16, generator=torch.Generator().manual_seed(0))
    assert float(mask_loss(op, op.clone())) == 0.0
    other = torch.zeros_like(op)
    assert float(mask_loss(op, other)) == pytest.approx(float((op**2).mean()))
    assert float(total_loss(torch.tensor(2.0), torch.tensor(0.5), 10.0)) == 7.0
    with pytest.raises(ValueError, match="same shape"):
        mask_loss(op, op[:2])
    with pytest.raises(ValueError, match="lambda_reg"):
        total_loss(torch.tensor(1.0), torch.tensor(1.0), -1.0)


def test_mask_loss_outside_weight_scales_only_growth():
    """Material outside the coarse silhouette (m > m_hat) is weighted; carving (m < m_hat) is not."""
    m_hat = torch.zeros(1, 1, 4, 4)
    m_hat[..., :2] = 1.0  # left half covered by the coarse shape
    grown = m_hat.clone()
    grown[..., 2] = 0.5  # half-opaque material in one column outside it: error 0.25 on 4 of 16 pixels
    carved = m_hat.clone()
    carved[..., 0] = 0.5  # the same amount removed inside it
    for w in (0.0, 1.0, 4.0):
        assert float(mask_loss(grown, m_hat, w)) == pytest.approx(w * 4 * 0.25 / 16)
        assert float(mask_loss(carved, m_hat, w)) == pytest.approx(4 * 0.25 / 16)
    op = torch.rand(4, 1, 4, 4, generator=torch.Generator().manual_seed(1))  # weight 1 = the paper's Eq. (2)
    assert float(mask_loss(op, m_hat.expand_as(op), 1.0)) == pytest.approx(float(((op - m_hat) ** 2).mean()))
    g = torch.zeros(1, 1, 4, 4, requires_grad=True)  # gradient of the growth term is w * 2 * err / n
    mask_loss(g + grown, m_hat, 4.0).backward()
    assert float(g.grad[0, 0, 0, 2]) == pytest.approx(4.0 * 2 * 0.5 / 16)
    assert float(g.grad[0, 0, 0, 0]) == 0.0
    with pytest.raises(ValueError, match="outside_weight"):
        mask_loss(grown, m_hat, -1.0)


def test_bad_inputs_raise_clear_errors():
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    rgb = make_rgb(n=8)
    with pytest.raises(ValueError, match="multiple of the prior's num_views"):
        sds_loss_eps(guid, make_rgb(n=6), cond, None, t_range=(0.1, 0.9))
    with pytest.raises(ValueError, match="t_range"):
        sds_loss_eps(guid, rgb, cond, None, t_range=(0.8, 0.2))
    with pytest.raises(ValueError, match="t_range"):  # no range: the schedule's, SDSConfig.t_range or t
        sds_loss_eps(guid, rgb, cond, None)
    with pytest.raises(ValueError, match="weighting"):
        SDSConfig(weighting="bogus")
    with pytest.raises(ValueError, match="recon_std_rescale"):
        SDSConfig(recon_std_rescale=1.5)
    with pytest.raises(ValueError, match="SDSConfig.t_range"):
        SDSConfig(t_range=(0.0, 0.5))
    with pytest.raises(TypeError, match="SDSConfig"):
        sds_loss(guid, rgb, cond, None, "x0", (0.1, 0.9))
    with pytest.raises(ValueError, match="cond must have"):
        sds_loss_x0(guid, rgb, cond.repeat(3), None, t_range=(0.1, 0.9))
    with pytest.raises(ValueError, match="c2w"):
        sds_loss_x0(guid, rgb, cond, torch.eye(4).expand(3, 4, 4), t_range=(0.1, 0.9))
    with pytest.raises(ValueError, match="one entry per view group"):
        sds_loss_x0(guid, rgb, cond, None, t=torch.tensor([1, 2, 3]))
    with pytest.raises(ValueError, match="SDSConfig.form must be one of"):
        SDSConfig(form="v")
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        sds_loss_x0(guid, rgb[:, :2], cond, None, t_range=(0.1, 0.9))


def test_null_prompt_is_encoded_once_not_every_sds_step():
    """One text-encoder forward per run for the null prompt (a real MVDream pays an OpenCLIP forward per encode)."""
    from artdeco_lite.guidance import GaussianGuidance

    class Counting(GaussianGuidance):
        def encode_prompt(self, prompts):
            self.__dict__.setdefault("calls", []).append(tuple(prompts))
            return super().encode_prompt(prompts)

    def run(g, forget):
        gen, out = torch.Generator().manual_seed(0), []
        for _ in range(5):
            if forget:  # the old behaviour: encode the null prompt at every step
                g.__dict__.pop("_null_cache", None)
            out.append(sds_loss(g, rgb, cond, None, SDSConfig(guidance_scale=7.5), (0.1, 0.9), gen).loss)
        return torch.stack(out)

    means = {"a chair": torch.full((3, 16, 16), 0.5)}
    g, uncached = Counting(means, std=0.2), Counting(means, std=0.2)
    cond, rgb = g.encode_prompt(["a chair"]), torch.rand(4, 3, 16, 16)
    cached = run(g, forget=False)
    assert g.calls == [("a chair",), ("",)]  # the null prompt: encoded at the first step, then cached
    assert torch.equal(cached, run(uncached, forget=True)) and uncached.calls.count(("",)) == 5
    assert not any("null" in k for k in g.state_dict())  # a plain attribute, not a buffer: checkpoints unchanged


# ---------------------------------------------------------------------------------------- ISM (LucidDreamer)
def test_ddim_inversion_follows_the_exact_gaussian_flow():
    """For x_0 ~ N(mu, s^2) the probability-flow ODE keeps the standardised value of x_t ~ N(alpha_t mu,
    alpha_t^2 s^2 + sigma_t^2). The inversion starts at t = 0 (sigma_0 = 0.029, not 0), so
    x_t = alpha_t mu + d_t (x - alpha_0 mu) / d_0 with d_t = sqrt(alpha_t^2 s^2 + sigma_t^2).
    Many small DDIM inversion steps must land there."""
    guid = make_guidance()
    null = guid.encode_prompt([PROMPT]).expand(8)
    x0 = make_rgb().detach() * 2 - 1
    t0, t1 = torch.zeros(8, dtype=torch.long), torch.full((8,), 400)
    x_t, _ = ddim_invert(guid, x0, t0, t1, null, None, 400)
    a, s = guid.schedule.alpha_sigma(t1, like=x0)
    mu = guid.mu[guid.prompts.index(PROMPT)]
    a0, s0 = guid.schedule.alpha_sigma(t0, like=x0)
    exact = a * mu + (a**2 * S0**2 + s**2).sqrt() * (x0 - a0 * mu) / (a0**2 * S0**2 + s0**2).sqrt()
    assert (x_t - exact).abs().max() < 0.02 * exact.abs().max()
    coarse, _ = ddim_invert(guid, x0, t0, t1, null, None, 1)  # one step is a different (worse) answer
    assert (coarse - exact).abs().max() > 5 * (x_t - exact).abs().max()
    same, _ = ddim_invert(guid, x0, t1, t1, null, None, 2)  # zero interval: x unchanged
    assert torch.allclose(same, x0, atol=1e-6)


def test_ism_uses_no_fresh_noise_and_seeks_the_mode():
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    rgb = make_rgb()
    t = torch.tensor([300, 120])
    g1, g2 = (sds_loss_ism(guid, rgb, cond, None, SDSConfig(guidance_scale=1.0), t=t,
                           generator=torch.Generator().manual_seed(s)).grad for s in (0, 1))
    assert torch.equal(g1, g2)  # the same render and t give the same gradient, whatever the generator
    x0_1, x0_2 = (sds_loss_x0(guid, rgb, cond, None, SDSConfig(guidance_scale=1.0), t=t,
                              generator=torch.Generator().manual_seed(s)).grad for s in (0, 1))
    assert not torch.allclose(x0_1, x0_2)  # the x0 form draws fresh noise
    # gradient descent on the image under ISM (a wide Gaussian, std 0.5: few DDIM steps follow its flow closely).
    # With the null prompt the fixed point is the mode 0; with a prompt, ISM follows eps_c - eps_null: the image
    # turns exactly toward the prompt's mean, and overshoots its length (the interval term is a weak restoring
    # force of order `interval`). Plain SDS would stop at the mean.
    wide = GaussianGuidance({PROMPT: guid.mu[guid.prompts.index(PROMPT)]}, std=0.5, num_views=4)
    mu = wide.mu[wide.prompts.index(PROMPT)]
    for prompt in ("", PROMPT):
        x = rgb.detach() * 2 - 1
        gen = torch.Generator().manual_seed(0)
        for _ in range(150):
            x = x - 2.0 * sds_loss_ism(wide, (x + 1) / 2, wide.encode_prompt([prompt]), None,
                                       SDSConfig(guidance_scale=1.0, recon_std_rescale=0.0), (0.02, 0.5),
                                       gen).grad  # lr 1, d x / d rgb = 2
        if prompt == "":
            assert float(x.norm()) < 1e-3 * float(rgb.detach().norm())
        else:
            assert float(torch.cosine_similarity(x.flatten(1), mu.flatten()[None]).min()) > 0.99
            assert float(x.flatten(1).norm(dim=1).min()) > float(mu.norm())


def test_ism_std_rescale_matches_text_target_std_per_group():
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    rgb = make_rgb()
    t = torch.tensor([300, 450])
    x = rgb.detach() * 2 - 1

    def target(scale, r):  # the target the loss pulls x toward: x - grad
        return x - sds_loss_ism(guid, rgb, cond, None, SDSConfig(guidance_scale=scale, recon_std_rescale=r), t=t).grad

    std = lambda z: z.reshape(2, -1).std(dim=1)  # noqa: E731  per 4-view group
    text_only, raw, full, half = target(1.0, 0.0), target(7.5, 0.0), target(7.5, 1.0), target(7.5, 0.5)
    torch.testing.assert_close(std(full), std(text_only), rtol=1e-4, atol=1e-6)
    assert not torch.allclose(std(raw), std(text_only), rtol=1e-2)
    torch.testing.assert_close(half, 0.5 * (raw + full), rtol=1e-5, atol=1e-5)
    via_dispatch = sds_loss(guid, rgb, cond, None, SDSConfig(form="ism", guidance_scale=7.5, recon_std_rescale=0.5),
                            (0.02, 0.5), t=t).grad
    torch.testing.assert_close(x - via_dispatch, half, rtol=1e-5, atol=1e-5)


def test_ism_bad_arguments():
    guid = make_guidance()
    cond = guid.encode_prompt([PROMPT])
    for kw in (dict(ism_interval=0.0), dict(ism_interval=1.0), dict(ism_inversion_steps=0)):
        with pytest.raises(ValueError, match="ism_interval must lie in"):
            SDSConfig(form="ism", **kw)
