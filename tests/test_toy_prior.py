"""Tests of the toy multi-view prior (artdeco_lite.toy.toy_prior) and the schedule it is trained with."""
from __future__ import annotations

import dataclasses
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
def _tiny_world(path, version: int = 1):
    """A random 4-group world at the prior's 32 px (version 2: with random normal maps and two zoom-in groups)."""
    import numpy as np

    from artdeco_lite.toy.toyworld import ToyWorld, save_toy_world

    rng = np.random.default_rng(0)
    g = 4
    v2 = {} if version == 1 else dict(normals=rng.integers(0, 256, (g, 4, 32, 32, 3), dtype=np.uint8),
                                      look_at=np.repeat([[0.0] * 3, [0.0] * 3, [0.2] * 3, [-0.3] * 3], 4, 0).reshape(
                                          g, 4, 3).astype(np.float32), zoomed=np.array([False, False, True, True]))
    world = ToyWorld(images=rng.integers(0, 256, (g, 4, 32, 32, 3), dtype=np.uint8),
                     opacity=np.full((g, 4, 32, 32), 255, np.uint8),
                     c2w=np.repeat(canonical_views().c2w.numpy()[None], g, 0), fovy=np.full((g, 4), 0.7, np.float32),
                     prompts=np.array(["a brick chair", "a mossy cake"] * 2), styles=np.array(["brick", "mossy"] * 2),
                     categories=np.array(["chair", "cake"] * 2), coarse=np.zeros((g, 4, 4, 4), bool), **v2)
    return save_toy_world(world, path)


def _script():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "train_toy_prior", Path(__file__).resolve().parent.parent / "scripts" / "train_toy_prior.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def test_training_script_exports_and_resumes_bit_identically(tmp_path):
    script = _script()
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


# ------------------------------------------------------------------ v2 (issue 28): render kinds and the view condition
V2 = dict(kinds=("albedo", "normal"), view_condition=True)


def test_v1_weights_predict_as_before_through_every_new_path():
    """The shipped (v1) prior: kind="albedo" and conditioned() change nothing; a v2 network initialised from it
    (zero-initialised kind embedding and view MLP) predicts bit-identically, for either kind and any view."""
    from artdeco_lite.cameras import view_condition
    from artdeco_lite.toy.prior_training import init_from

    if not DEFAULT_PRIOR_PATH.is_file():
        pytest.skip("no shipped toy prior")
    v1 = load_toy_prior()
    assert v1.render_kinds == ("albedo",) and not v1.view_condition
    x, t, c2w = inputs()
    ids = v1.encode_prompt(["a brick chair"] * 8)
    with torch.no_grad():
        ref = v1.predict_noise(x, t, ids, c2w)
        assert torch.equal(v1.predict_noise(x, t, ids, c2w, kind="albedo"), ref)
        view = view_condition(canonical_views()).repeat(2, 1)
        assert v1.conditioned("albedo", view) is v1
        v2 = ToyMVDiffusion(ToyPriorConfig(**{**dataclasses.asdict(v1.config), **V2}))
        assert sorted(init_from(v2, DEFAULT_PRIOR_PATH)) == ["kind_embed.weight", "view_mlp.0.bias",
                                                             "view_mlp.0.weight", "view_mlp.2.bias",
                                                             "view_mlp.2.weight"]
        v2.eval()
        for kind in ("albedo", "normal"):
            assert torch.equal(v2.predict_noise(x, t, ids, c2w, kind=kind, view=view + 0.3), ref)
    with pytest.raises(ValueError, match="render kinds"):
        v1.predict_noise(x, t, ids, c2w, kind="normal")
    with pytest.raises(ValueError, match="render kinds"):
        v1.conditioned("normal")
    with pytest.raises(ValueError, match="view condition"):
        v2.predict_noise(x, t, ids, c2w, kind="normal")


def test_v2_kind_and_view_condition_the_prediction_and_pass_through_conditioned():
    torch.manual_seed(0)
    m = ToyMVDiffusion(ToyPriorConfig(vocab_size=Tokenizer().vocab_size, **SMALL, **V2))
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.2 * torch.randn_like(p))
    m.eval()
    x, t, c2w = inputs()
    ids = m.encode_prompt(["a brick chair"] * 8)
    view = torch.tensor([[0.7, 0.0, 0.0, 0.0]]).repeat(8, 1)
    with torch.no_grad():
        a = m.predict_noise(x, t, ids, c2w, kind="albedo", view=view)
        n = m.predict_noise(x, t, ids, c2w, kind="normal", view=view)
        z = m.predict_noise(x, t, ids, c2w, kind="albedo", view=view + torch.tensor([0.0, 0.3, 0.1, 0.0]))
        mixed = m.predict_noise(x, t, ids, c2w, kind=torch.tensor([0] * 4 + [1] * 4), view=view)  # one kind a group
        wrapped = m.conditioned("normal", view).predict_noise_cfg(x, t, ids, c2w, 5.0)[0]
    assert not torch.allclose(a, n) and not torch.allclose(a, z)
    assert torch.allclose(mixed[:4], a[:4], atol=1e-6) and torch.allclose(mixed[4:], n[4:], atol=1e-6)
    null = m.encode_prompt([""]).expand(8, -1)
    expect = m.predict_noise(x, t, null, c2w, kind="normal", view=view) + 5.0 * (
        n - m.predict_noise(x, t, null, c2w, kind="normal", view=view))
    assert torch.allclose(wrapped, expect, atol=1e-5)  # CFG through the wrapper: kind and view on both halves


def test_v2_prior_trains_on_a_tiny_v2_world_and_its_loss_decreases():
    from artdeco_lite.toy.prior_training import quick_train, world_data
    from artdeco_lite.toy.toyworld import ToyWorldConfig, make_toy_world

    w = make_toy_world(ToyWorldConfig(groups_per_prompt=2, zoom_groups_per_prompt=1, size=16, render_res=16,
                                      n_samples=32, styles=("brick",), categories=("chair",), seed=3, version=2))
    cfg = ToyPriorConfig(vocab_size=Tokenizer().vocab_size, image_size=16, **SMALL, **V2)
    data = world_data(w, 4, cfg.kinds, cfg.view_condition)
    assert data.x0.shape == (6, 4, 3, 16, 16) and data.kind.tolist() == [0, 0, 0, 1, 1, 1]
    assert data.view.shape == (6, 4, 4) and torch.equal(data.x0[3:], w.normals_float() * 2 - 1)
    torch.manual_seed(0)
    losses = quick_train(ToyMVDiffusion(cfg), data.x0, data.c2w, data.ids, steps=30, batch_groups=4, lr=3e-3,
                         kind=data.kind, view=data.view)
    assert sum(losses[-5:]) / 5 < 0.7 * sum(losses[:5]) / 5, losses


def test_training_script_trains_a_v2_prior_from_v1_weights(tmp_path):
    """--kinds albedo,normal --view-condition on a version-2 world, started (--init) from an exported v1 prior; the
    held-out eps-MSE is reported per kind."""
    script = _script()
    v1_world, v2_world = _tiny_world(tmp_path / "v1" / "train.npz"), _tiny_world(tmp_path / "v2" / "train.npz", 2)
    _tiny_world(tmp_path / "v2" / "heldout.npz", 2)
    common = ["--batch-groups", "2", "--warmup", "2", "--no-progress", "--no-samples", "--steps", "1"]
    threads = torch.get_num_threads()
    try:
        script.main(common + ["--data", str(v1_world), "--out", str(tmp_path / "v1.pt"),
                              "--ckpt", str(tmp_path / "1.ckpt")])
        script.main(common + ["--data", str(v2_world), "--kinds", "albedo,normal", "--view-condition", "--init",
                              str(tmp_path / "v1.pt"), "--out", str(tmp_path / "v2.pt"),
                              "--ckpt", str(tmp_path / "2.ckpt")])
        with pytest.raises(SystemExit, match="normal maps"):
            script.main(common + ["--data", str(v1_world), "--kinds", "albedo,normal", "--out", str(tmp_path / "x.pt"),
                                  "--ckpt", str(tmp_path / "x.ckpt")])
    finally:
        torch.set_num_threads(threads)
    v2 = load_toy_prior(tmp_path / "v2.pt")
    assert v2.render_kinds == ("albedo", "normal") and v2.view_condition
    assert set(v2.meta["eval_heldout"]) == {"albedo", "normal"} and "500" in v2.meta["eval_heldout"]["normal"]
