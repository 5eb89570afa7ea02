"""Plumbing tests of the MVDream adapter (artdeco_lite.adapters.mvdream_guidance) with a *fake* MVDream model.

No real weights are available here: these tests check input validation, shapes, the camera condition and
the CFG batch layout, not the quality of a real model.
"""
import sys

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

from artdeco_lite.cameras import canonical_views
from artdeco_lite.losses import SDSConfig, sds_loss_x0
from artdeco_lite.adapters.mvdream_guidance import MVDreamGuidance


class FakeMVDream(nn.Module):
    """Mimics mvdream's LatentDiffusionInterface: 8x VAE (avg-pool / upsample), a fake text encoder, and an
    "UNet" whose output depends on the prompt embedding and the camera, recording what it was called with."""

    parameterization = "eps"
    num_timesteps, linear_start, linear_end = 1000, 0.00085, 0.012
    scale_factor = 0.18215

    def __init__(self):
        super().__init__()
        self.mix = nn.Conv2d(3, 4, 1)
        self.calls = []

    def get_learned_conditioning(self, prompts):
        return torch.stack([torch.full((77, 1024), float(len(p))) for p in prompts])

    def encode_first_stage(self, x):
        return self.mix(F.avg_pool2d(x, 8))

    def get_first_stage_encoding(self, z):
        return self.scale_factor * z

    def decode_first_stage(self, z):
        return F.interpolate(z[:, :3] / self.scale_factor, scale_factor=8.0)

    def apply_model(self, x, t, cond):
        assert isinstance(cond, dict)
        self.calls.append({k: (v.clone() if torch.is_tensor(v) else v) for k, v in cond.items()} | {"t": t.clone()})
        cam = cond["camera"][:, :4].sum(1)[:, None, None, None]
        return 0.1 * x + cond["context"].mean((1, 2))[:, None, None, None] * 1e-2 + cam * 1e-3


def _group(n_groups=1):
    return canonical_views().c2w.repeat(n_groups, 1, 1)  # (4 G, 4, 4)


def test_constructor_errors():
    with pytest.raises(ValueError, match="pass an MVDream model"):
        MVDreamGuidance(None)
    with pytest.raises(ValueError, match="lacks get_learned_conditioning, apply_model"):
        MVDreamGuidance(nn.Linear(2, 2))
    fake = FakeMVDream()
    fake.parameterization = "v"
    with pytest.raises(ValueError, match="epsilon-prediction"):
        MVDreamGuidance(fake)


def test_from_pretrained_without_mvdream_is_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "mvdream", None)  # simulate "not installed"
    monkeypatch.setitem(sys.modules, "mvdream.model_zoo", None)
    with pytest.raises(ImportError, match="pip install git\\+https://github.com/bytedance/MVDream"):
        MVDreamGuidance.from_pretrained()


def test_shapes_schedule_camera_and_cfg_batch():
    fake = FakeMVDream()
    g = MVDreamGuidance(fake)
    assert (g.num_views, g.image_size, g.schedule.num_steps) == (4, 256, 1000)
    rgb = torch.rand(8, 3, 64, 64, requires_grad=True)
    z = g.encode_images(rgb)
    assert z.shape == (8, 4, 32, 32)
    z.sum().backward()  # SDS backpropagates through the VAE encoder
    assert rgb.grad is not None and rgb.grad.abs().sum() > 0
    assert g.decode_images(z.detach()).shape == (8, 3, 256, 256)
    cond = g.encode_prompt(["a wooden chair"]).expand(8, -1, -1)
    c2w = _group(2)
    eps_cfg, eps_text, eps_u = g.predict_noise_cfg(z.detach(), torch.full((8,), 500), cond, c2w, 7.5)
    assert eps_cfg.shape == eps_text.shape == (8, 4, 32, 32)
    call = fake.calls[-1]
    assert call["num_frames"] == 4 and call["camera"].shape == (16, 16) and call["t"].shape == (16,)
    cam = call["camera"].reshape(16, 4, 4)
    assert torch.allclose(cam[:, :3, 3].norm(dim=-1), torch.ones(16), atol=1e-5)  # unit-normalised translation
    assert torch.allclose(cam[:, :3, :3], c2w.repeat(2, 1, 1)[:, :3, :3])  # rotation passed unchanged
    assert torch.equal(call["context"][8:], g.encode_prompt([""]).expand(8, -1, -1))  # text first, then null
    assert not torch.allclose(eps_text, eps_u)


def test_predict_noise_validates_inputs():
    g = MVDreamGuidance(FakeMVDream())
    z, t = torch.zeros(4, 4, 32, 32), torch.full((4,), 10)
    cond = g.encode_prompt(["a"]).expand(4, -1, -1)
    with pytest.raises(ValueError, match="camera-conditioned"):
        g.predict_noise(z, t, cond, None)
    with pytest.raises(ValueError, match=r"c2w must be \(4, 4, 4\)"):
        g.predict_noise(z, t, cond, _group(2))
    with pytest.raises(ValueError, match="latents"):
        g.predict_noise(torch.zeros(4, 3, 32, 32), t, cond, _group())
    with pytest.raises(ValueError, match="whole number of 4-view groups"):
        g.predict_noise(torch.zeros(3, 4, 32, 32), t[:3], cond[:3], _group()[:3])
    with pytest.raises(ValueError, match="one row per image"):
        g.predict_noise(z, t, cond[:1], _group())
    with pytest.raises(ValueError, match="list of prompts"):
        g.encode_prompt("a wooden chair")


def test_sds_x0_loss_runs_through_the_adapter():
    g = MVDreamGuidance(FakeMVDream()).eval().requires_grad_(False)
    rgb = torch.rand(4, 3, 64, 64, requires_grad=True)
    out = sds_loss_x0(g, rgb, g.encode_prompt(["a wooden chair"]), _group(), SDSConfig(guidance_scale=50.0), (0.02, 0.98),
                      generator=torch.Generator().manual_seed(0))
    out.loss.backward()
    assert out.grad.shape == (4, 4, 32, 32) and rgb.grad.shape == rgb.shape and torch.isfinite(rgb.grad).all()
