"""Tests of the toy multi-view prior (artdeco_lite.toy.toy_prior) and the schedule it is trained with."""
from __future__ import annotations

import json

import pytest
import torch

from artdeco_lite.cameras import canonical_views
from artdeco_lite.diffusion import NoiseSchedule
from artdeco_lite.toy.text import Tokenizer
from artdeco_lite.toy.toy_prior import (DEFAULT_PRIOR_PATH, ToyMVDiffusion, ToyPriorConfig, camera_condition,
                                    load_toy_prior, sample_checksum)

SMALL = dict(channels=(8, 16, 16), emb_dim=32, text_dim=16, heads=2, groups=4)  # fast test-sized network


def make_model(num_views: int = 4, use_camera: bool = True, seed: int = 0) -> ToyMVDiffusion:
    """A small prior with *all* weights random (the real init zeroes the output layers -> eps = 0)."""
    torch.manual_seed(seed)
    cfg = ToyPriorConfig(vocab_size=Tokenizer().vocab_size, num_views=num_views, use_camera=use_camera, **SMALL)
    model = ToyMVDiffusion(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return model.eval()


def inputs(groups: int = 2, views: int = 4, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    n = groups * views
    x = torch.randn(n, 3, 32, 32, generator=g)
    t = torch.full((n,), 500, dtype=torch.long)
    c2w = canonical_views().c2w[:views].repeat(groups, 1, 1)
    return x, t, c2w


# ------------------------------------------------------------------ schedule
def test_schedule_matches_closed_form():
    s = NoiseSchedule()
    i = torch.arange(1000, dtype=torch.float64)
    betas = (0.00085**0.5 + i / 999 * (0.012**0.5 - 0.00085**0.5)) ** 2  # ldm "linear" = sqrt-linear
    assert torch.allclose(s.betas, betas, rtol=1e-12)
    abar = torch.tensor([torch.prod(1 - betas[: k + 1]).item() for k in (0, 1, 499, 999)], dtype=torch.float64)
    assert torch.allclose(s.alphas_cumprod[[0, 1, 499, 999]], abar, rtol=1e-10)
    a, sig = s.alpha_sigma(torch.tensor([0, 999]))
    assert torch.allclose(a**2 + sig**2, torch.ones_like(a))
    assert abs(s.alphas_cumprod[-1].item() - 0.0047) < 2e-4  # SD's terminal abar (not zero: "flawed" schedule)


# ------------------------------------------------------------------ model
def test_output_shape_and_default_size():
    model = ToyMVDiffusion()
    assert (model.num_views, model.image_size) == (4, 32)
    n_params = sum(p.numel() for p in model.parameters())
    assert 0.5e6 < n_params < 3e6
    x, t, c2w = inputs()
    cond = model.encode_prompt(["a brick chair", "a dotted cake"]).repeat_interleave(4, 0)
    assert cond.shape == (8, model.config.max_tokens) and cond.dtype == torch.long
    with torch.no_grad():
        assert model.predict_noise(x, t, cond, c2w).shape == x.shape


def test_output_depends_on_prompt_camera_and_time():
    model = make_model()
    x, t, c2w = inputs(groups=1)
    cond = model.encode_prompt(["a brick chair"]).repeat(4, 1)
    with torch.no_grad():
        base = model.predict_noise(x, t, cond, c2w)
        other_prompt = model.predict_noise(x, t, model.encode_prompt(["a mossy chair"]).repeat(4, 1), c2w)
        turned = canonical_views(elevation=30.0).c2w
        other_cam = model.predict_noise(x, t, cond, turned)
        other_t = model.predict_noise(x, t - 400, cond, c2w)
    for changed in (other_prompt, other_cam, other_t):
        assert (changed - base).abs().max() > 1e-3


def test_cross_view_attention_is_live_for_4_views():
    model = make_model(num_views=4)
    x, t, c2w = inputs(groups=1)
    cond = model.encode_prompt(["a striped table"]).repeat(4, 1)
    x2 = x.clone()
    x2[1] += torch.randn_like(x2[1])  # perturb only view 1
    with torch.no_grad():
        a, b = model.predict_noise(x, t, cond, c2w), model.predict_noise(x2, t, cond, c2w)
    assert (a[0] - b[0]).abs().max() > 1e-4  # view 0 saw view 1 through the 3D attention


def test_groups_do_not_leak_and_single_view_prior_is_per_image():
    model4 = make_model(num_views=4)
    x, t, c2w = inputs(groups=2)
    cond = model4.encode_prompt(["a golden chair"]).repeat(8, 1)
    x2 = x.clone()
    x2[5] += torch.randn_like(x2[5])  # a view of group 1
    with torch.no_grad():
        a, b = model4.predict_noise(x, t, cond, c2w), model4.predict_noise(x2, t, cond, c2w)
    assert torch.allclose(a[:4], b[:4], atol=1e-5)  # group 0 untouched
    model1 = make_model(num_views=1, use_camera=False)
    with torch.no_grad():
        a, b = model1.predict_noise(x, t, cond, None), model1.predict_noise(x2, t, cond, None)
    assert torch.allclose(a[:5], b[:5], atol=1e-5) and torch.allclose(a[6:], b[6:], atol=1e-5)
    assert (a[5] - b[5]).abs().max() > 1e-4


def test_null_prompt_and_cfg():
    model = make_model()
    null = model.encode_prompt([""])
    assert null.shape == (1, model.config.max_tokens) and (null == 0).all()
    x, t, c2w = inputs(groups=1)
    cond = model.encode_prompt(["a marble building"]).repeat(4, 1)
    with torch.no_grad():
        eps, eps_c, eps_u = model.predict_noise_cfg(x, t, cond, c2w, guidance_scale=7.5)
        direct_u = model.predict_noise(x, t, null.repeat(4, 1), c2w)
    assert torch.isfinite(eps_u).all() and torch.allclose(eps_u, direct_u, atol=1e-5)
    assert torch.allclose(eps, eps_u + 7.5 * (eps_c - eps_u), atol=1e-5)
    assert (eps_c - eps_u).abs().max() > 1e-3
    # the null embedding is a learned parameter of its own
    pooled, _, _ = model.net.text(null)
    assert torch.allclose(pooled[0], model.net.text.null)


def test_synonyms_condition_identically_and_unknown_words_raise():
    model = make_model()
    assert torch.equal(model.encode_prompt(["a wood stool"]), model.encode_prompt(["a wooden chair"]))
    with pytest.raises(ValueError, match="vocabulary"):
        model.encode_prompt(["a plaid chair"])


def test_bad_inputs_raise():
    model = make_model()
    x, t, c2w = inputs(groups=1)
    cond = model.encode_prompt(["a brick chair"]).repeat(4, 1)
    with pytest.raises(ValueError, match="camera"):
        model.predict_noise(x, t, cond, None)
    with pytest.raises(ValueError, match="4-view groups"):
        model.predict_noise(x[:3], t[:3], cond[:3], c2w[:3])
    with pytest.raises(ValueError, match="timesteps"):
        model.predict_noise(x, t + 600, cond, c2w)
    with pytest.raises(ValueError, match="channels"):
        ToyPriorConfig(channels=(8, 12, 16), groups=8)


def test_camera_condition_normalises_translation():
    c2w = canonical_views(distance=3.0).c2w
    cond = camera_condition(c2w).reshape(-1, 4, 4)
    assert torch.allclose(cond[:, :3, 3].norm(dim=-1), torch.ones(4), atol=1e-6)
    assert torch.allclose(cond[:, :3, :3], c2w[:, :3, :3])  # rotation untouched


def test_save_load_round_trip(tmp_path):
    model = make_model()
    x, t, c2w = inputs(groups=1)
    cond = model.encode_prompt(["a checkered animal"]).repeat(4, 1)
    path = model.save(tmp_path / "p.pt", note="test", steps=3)
    payload = torch.load(path, weights_only=True)  # plain data only
    assert payload["meta"] == {"note": "test", "steps": 3}
    loaded = load_toy_prior(path)
    assert not any(p.requires_grad for p in loaded.parameters()) and not loaded.training
    with torch.no_grad():
        assert torch.allclose(model.predict_noise(x, t, cond, c2w), loaded.predict_noise(x, t, cond, c2w), atol=1e-6)
    half = ToyMVDiffusion.load(model.save(tmp_path / "h.pt", half=True))  # float16 storage, float32 compute
    assert half.net.stem.weight.dtype == torch.float32
    with torch.no_grad():
        assert torch.allclose(model.predict_noise(x, t, cond, c2w), half.predict_noise(x, t, cond, c2w), atol=0.05)


def test_load_rejects_other_files(tmp_path):
    torch.save({"state_dict": {}}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="not a ToyMVDiffusion"):
        ToyMVDiffusion.load(tmp_path / "x.pt")
    with pytest.raises(FileNotFoundError, match="train_toy_prior"):
        load_toy_prior(tmp_path / "missing.pt")


# ------------------------------------------------------------------ the shipped prior
@pytest.mark.skipif(not DEFAULT_PRIOR_PATH.is_file(),
                    reason=f"shipped toy prior {DEFAULT_PRIOR_PATH} absent: train it with scripts/train_toy_prior.py")
def test_shipped_prior_reproduces_stored_sample_checksum():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    expected_path = DEFAULT_PRIOR_PATH.with_name(DEFAULT_PRIOR_PATH.stem + "_checksum.json")
    assert expected_path.is_file(), f"{expected_path} missing: it is written with the weights by train_toy_prior.py"
    expected = json.loads(expected_path.read_text())
    prior = load_toy_prior()
    got = sample_checksum(prior, n_steps=expected["n_steps"], seed=expected["seed"])
    assert got["prompts"] == expected["prompts"]
    assert abs(got["mean"] - expected["mean"]) < 1e-4
    assert abs(got["abs_dev"] - expected["abs_dev"]) < 1e-4
    assert torch.allclose(torch.tensor(got["view_means"]), torch.tensor(expected["view_means"]), atol=1e-4)


def test_sample_checksum_is_deterministic():
    model = make_model()
    a, b = sample_checksum(model, n_steps=2), sample_checksum(model, n_steps=2)
    assert a == b and 0.0 <= a["mean"] <= 1.0 and len(a["view_means"]) == 8


# ------------------------------------------------------------------ the training script
def _tiny_world(path):
    import numpy as np

    from artdeco_lite.toy.toyworld import ToyWorld, save_toy_world

    rng = np.random.default_rng(0)
    g = 4
    world = ToyWorld(images=rng.integers(0, 256, (g, 4, 32, 32, 3), dtype=np.uint8),
                     opacity=np.full((g, 4, 32, 32), 255, np.uint8),
                     c2w=np.repeat(canonical_views().c2w.numpy()[None], g, 0), fovy=np.full((g, 4), 0.7, np.float32),
                     prompts=np.array(["a brick chair", "a mossy cake"] * 2), styles=np.array(["brick", "mossy"] * 2),
                     categories=np.array(["chair", "cake"] * 2), coarse=np.zeros((g, 4, 4, 4), bool))
    return save_toy_world(world, path)


def test_training_script_exports_and_resumes_bit_identically(tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "train_toy_prior", Path(__file__).resolve().parent.parent / "scripts" / "train_toy_prior.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    data = _tiny_world(tmp_path / "world.npz")
    common = ["--data", str(data), "--batch-groups", "2", "--warmup", "2", "--no-progress", "--no-samples"]
    threads = torch.get_num_threads()
    try:
        script.main(common + ["--steps", "3", "--out", str(tmp_path / "a.pt"), "--ckpt", str(tmp_path / "a.ckpt")])
        script.main(common + ["--steps", "1", "--out", str(tmp_path / "b.pt"), "--ckpt", str(tmp_path / "b.ckpt")])
        script.main(common + ["--steps", "3", "--out", str(tmp_path / "b.pt"), "--ckpt", str(tmp_path / "b.ckpt"),
                              "--resume"])
    finally:
        torch.set_num_threads(threads)
    a, b = (torch.load(tmp_path / f"{n}.ckpt", weights_only=True) for n in "ab")
    assert a["step"] == b["step"] == 3
    assert all(torch.equal(a["ema"][k], b["ema"][k]) for k in a["ema"])  # resume == uninterrupted run
    prior = load_toy_prior(tmp_path / "a.pt")
    assert prior.meta["steps"] == 3 and "train_toy_prior.py" in prior.meta["command"]
    assert (tmp_path / "a_checksum.json").is_file()
