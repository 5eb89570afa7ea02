"""The trainer (paper §3.4) and the per-shape baseline, on tiny configs with a Gaussian prior."""
import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn as nn

from artdeco_lite.baseline import optimize_per_shape
from artdeco_lite.cameras import canonical_views
from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.losses import MaskLossConfig, SDSConfig, mask_loss, sds_loss
from artdeco_lite.networks import Detailizer, DetailizerConfig
from artdeco_lite.render import render, render_coarse_opacity
from artdeco_lite.toy.shapes import make_shape, simple_shape
from artdeco_lite.toy.training import train_detailizer
from artdeco_lite.train import TrainConfig, coarse_target

PROMPT = "a red chair"
K8 = 8


class GainGaussian(GaussianGuidance):
    """A Gaussian prior with one (pointless) parameter, to check that the prior never gets a gradient."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.gain = nn.Parameter(torch.ones(()))

    def predict_noise(self, x_t, t, cond, c2w=None):
        return self.gain * super().predict_noise(x_t, t, cond, c2w)


def prior(size=16, cls=GainGaussian):
    mu = torch.stack([torch.full((size, size), 0.6), torch.full((size, size), -0.4), torch.full((size, size), -0.6)])
    return cls({PROMPT: mu}, std=0.2, num_views=4)


def tiny(preset="toy", **kw):
    """A tiny run of the toy preset (the shipped recipe; ``preset=None``: the defaults, the paper's method)."""
    base = dict(prompt=PROMPT, k=K8, width=4, render_size=16, n_samples=24, steps=4, guidance_scale=7.5,
                checkpoint_every=0, seed=0, bf16=False)
    base.update(kw)
    return TrainConfig.preset(preset, **base) if preset else TrainConfig.from_dict(base)


SHAPES = [make_shape("chair", K8, seed=i) for i in range(4)]


def eval_mask_loss(det, v):
    """Mask loss from 4 fixed cameras, no jitter (deterministic)."""
    cams = canonical_views()
    with torch.no_grad():
        out = det(v)
        r = render(out.density, out.albedo, cams, 16, 16, n_samples=24, occupancy=out.mask)
        m_hat = render_coarse_opacity(coarse_target(v, out.mask, MaskLossConfig(target="coarse")), cams, 16, 16,
                                      n_samples=24)
    return float(mask_loss(r.opacity, m_hat))


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def test_stage1_run_lowers_mask_loss():
    # official stage-1 mask (one *fine* voxel of dilation): at k = 8 a coarse-voxel shell would be most of the shape
    cfg = tiny(None, steps=25, stage1_fraction=1.0, lr=1e-2, guidance_scale=1.0, mask_target="coarse")  # the paper
    v = torch.from_numpy(simple_shape("chair", K8).astype(np.float32))[None, None]
    torch.manual_seed(cfg.seed)  # the trainer initialises the network from the same seed
    before = eval_mask_loss(Detailizer(DetailizerConfig(width=4, mask_dilate="fine")), v)
    det, hist = train_detailizer(cfg, prior(), progress=False)
    after = eval_mask_loss(det, v)
    assert len(hist) == 25 and all(h["stage"] == 1 and h["shape"] == -1 for h in hist)
    assert after < 0.5 * before, (before, after)
    keys = {"step", "stage", "loss", "sds", "reg", "lambda_reg", "t_min", "t_max", "t", "grad_norm", "time_s"}
    assert keys <= hist[0].keys() and hist[0]["lambda_reg"] == 1e4


def test_sds_gradient_reaches_cnn_weights_and_not_the_prior():
    guid = prior()
    cfg = tiny(steps=1)
    train_detailizer(cfg, guid, shapes=SHAPES, progress=False)  # freezes the prior
    assert not guid.gain.requires_grad and guid.gain.grad is None
    torch.manual_seed(0)
    det = Detailizer(width=4)
    v = torch.from_numpy(simple_shape("chair", K8).astype(np.float32))[None, None]
    out = det(v)
    cams = canonical_views()
    r = render(out.density, out.albedo, cams, 16, 16, n_samples=24, stratified=True,
               generator=torch.Generator().manual_seed(0), occupancy=out.mask)
    sds = sds_loss(guid, r.rgb, guid.encode_prompt([PROMPT]), cams.c2w, SDSConfig(guidance_scale=7.5), (0.2, 0.8),
                   torch.Generator().manual_seed(0))
    sds.loss.backward()  # SDS alone, no mask loss
    for name, p in det.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert guid.gain.grad is None


def test_two_stages_and_one_stage_ablation():
    _, hist = train_detailizer(tiny(steps=4, stage1_fraction=0.5), prior(), shapes=SHAPES, progress=False)
    assert [h["stage"] for h in hist] == [1, 1, 2, 2]
    assert hist[0]["shape"] == -1 and all(0 <= h["shape"] < len(SHAPES) for h in hist[2:])
    scale = tiny().mask_loss.lambda_reg_scale
    assert hist[2]["lambda_reg"] == pytest.approx(1000.0 * scale)  # stage 2 restarts lambda at the official 1000
    _, one = train_detailizer(tiny(steps=4, stage1_fraction=0.5, one_stage=True), prior(), shapes=SHAPES,
                              progress=False)
    assert all(h["shape"] >= 0 for h in one)  # the whole set from step 0 ...
    assert [h["lambda_reg"] for h in one] == [h["lambda_reg"] for h in hist]  # ... with the same schedules


@pytest.mark.parametrize("bf16", [False, True])
def test_resume_is_bit_identical(tmp_path, bf16):
    base = tiny(steps=6, stage1_fraction=0.5, checkpoint_every=2, bf16=bf16)
    straight, hist_a = train_detailizer(dataclasses.replace(base, out_dir=str(tmp_path / "a")), prior(),
                                        shapes=SHAPES, progress=False)
    cfg_b = dataclasses.replace(base, out_dir=str(tmp_path / "b"))
    _, part = train_detailizer(cfg_b, prior(), shapes=SHAPES, progress=False, stop_at=3)  # "killed" at step 3
    assert len(part) == 3 and not (tmp_path / "b" / "detailizer.pt").exists()
    ck = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert ck["step"] == 3
    # perturb every global RNG: resume must restore them from the checkpoint
    torch.manual_seed(999), np.random.seed(999)
    resumed, hist_b = train_detailizer(cfg_b, prior(), shapes=SHAPES, progress=False, resume=True)
    sa, sb = straight.state_dict(), resumed.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    strip = lambda h: [{k: v for k, v in d.items() if k != "time_s"} for d in h]  # noqa: E731
    assert strip(hist_a) == strip(hist_b)
    assert (tmp_path / "b" / "detailizer.pt").exists() and (tmp_path / "a" / "preview_000006.png").exists()
    assert not list((tmp_path / "b").glob(".tmp_*"))  # atomic writes leave no temporary file
    # the shipped weights file loads
    assert torch.equal(Detailizer.load(tmp_path / "b" / "detailizer.pt").state_dict()["G_d.layers.0.weight"],
                       sa["G_d.layers.0.weight"])
    with pytest.raises(ValueError, match="config differs"):
        train_detailizer(cfg_b.replace(lr=5e-3), prior(), shapes=SHAPES, progress=False, resume=True)


def test_per_shape_baseline():
    coarse = simple_shape("chair", K8)
    res = optimize_per_shape(coarse, prior(), PROMPT, steps=12, lr=5e-2, config=tiny())
    K = 4 * K8
    assert res.density.shape == (K,) * 3 and res.albedo.shape == (K,) * 3 + (3,)
    from artdeco_lite.voxels import structure_mask

    outside = ~structure_mask(coarse)
    assert (res.density[outside] == 0).all() and res.density.min() >= 0
    assert 0 <= res.albedo.min() and res.albedo.max() <= 1
    assert len(res.history) == 12 and res.history[-1]["reg"] < res.history[0]["reg"]
    with pytest.raises(ValueError, match="config.k"):
        optimize_per_shape(make_shape("chair", 12, seed=0), prior(), PROMPT, steps=1, config=tiny())


@pytest.mark.parametrize("bad,match", [
    (dict(steps=0), "steps"), (dict(lr=-1.0), "lr"), (dict(sds_form="v"), "SDSConfig.form"),
    (dict(factor=2), "factor"), (dict(device="tpu"), "device"), (dict(stage1_fraction=1.5), "stage1_fraction"),
    (dict(render_size=4), "render_size"), (dict(weighting="x"), "weighting"), (dict(betas=(0.9, 1.2)), "betas"),
    (dict(recon_std_rescale=2.0), "recon_std_rescale"), (dict(mask_target="box"), "MaskLossConfig.target"),
    (dict(random_background_p=-0.1), "random_background_p"), (dict(k=3), "k"), (dict(categories=()), "categories"),
    (dict(num_threads=0), "num_threads"), (dict(bf16="yes"), "bf16"),
    (dict(ism_interval=0.0), "ism_interval"), (dict(ism_inversion_steps=0), "ism_interval"),
    (dict(mask_outside_weight=-1.0), "outside_weight"), (dict(shell_bias=-1.0), "shell_bias"),
    (dict(density_activation="sigmod"), "density_activation"), (dict(pos_grid_mode="full"), "d9900e6"),
    # retired experiments: only their off value loads
    (dict(pos_grid_lr_end=0.5), "d9900e6"), (dict(target_clip=0.1), "d9900e6"),
    (dict(albedo_logit_bound=4.0), "d9900e6"), (dict(stage1_sds_form="x0"), "d9900e6"),
    (dict(albedo_lr_mult=5.0), "d9900e6"), (dict(nope=1), "unknown TrainConfig field"),
    (dict(**{"sds.nope": 1}), "unknown TrainConfig field"),
    # wrong kinds (a --set or config-file value): a ValueError naming the field, never a TypeError
    (dict(lr="abc"), "lr must be a finite number"), (dict(k=[16]), "k must be an integer"),
    (dict(betas=5), "betas"), (dict(categories="chair"), "categories"), (dict(prompt=3), "prompt"),
    # non-finite floats (json.loads reads Infinity and NaN)
    (dict(lr=float("inf")), "lr must be a finite number"), (dict(guidance_scale=float("inf")), "guidance_scale"),
    (dict(eps=float("nan")), "eps"), (dict(betas=(0.9, float("nan"))), "betas"),
])
def test_bad_config_raises(bad, match):
    with pytest.raises(ValueError, match=match):
        tiny(**bad)


def test_bad_run_arguments_raise(tmp_path):
    with pytest.raises(ValueError, match="out_dir"):
        train_detailizer(tiny(), prior(), shapes=SHAPES, progress=False, resume=True)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_detailizer(tiny(out_dir=str(tmp_path)), prior(), shapes=SHAPES, progress=False, resume=True)
    with pytest.raises(ValueError, match="match TrainConfig.k"):
        train_detailizer(tiny(stage1_fraction=0.5), prior(), shapes=[make_shape("chair", 12)], progress=False)


def test_threads_restored_and_bf16_switch(monkeypatch):
    from artdeco_lite.train import use_bf16_for

    torch.set_num_threads(1)
    train_detailizer(tiny(steps=1, stage1_fraction=1.0, num_threads=2), prior(), progress=False)
    assert torch.get_num_threads() == 1  # the run's thread count does not leak out
    monkeypatch.setenv("ARTDECO_DISABLE_BF16", "1")  # the fast path's off switch also turns training bf16 off
    assert use_bf16_for(tiny(bf16=None), torch.device("cpu")) is False
    assert use_bf16_for(tiny(bf16=True), torch.device("cpu")) is True


def test_a_training_run_encodes_each_prompt_once(monkeypatch):
    """The trainer encodes its prompt once and the null prompt once (cached), not once per SDS step."""
    g, calls = prior(), []
    encode = g.encode_prompt
    monkeypatch.setattr(g, "encode_prompt", lambda prompts: calls.append(tuple(prompts)) or encode(prompts))
    train_detailizer(tiny(steps=3, stage1_fraction=1.0), g, progress=False)
    assert calls == [(PROMPT,), ("",)]


def test_device_auto_resolves_to_what_torch_sees():
    cfg = tiny(device="auto")
    assert cfg.torch_device == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    det, hist = train_detailizer(tiny(steps=1, stage1_fraction=1.0, device="auto"), prior(), progress=False)
    assert next(det.parameters()).device.type == "cpu" and np.isfinite(hist[0]["loss"])  # returned on the CPU


class SignalAt(GainGaussian):
    """Sends this process ``signum`` during its ``at``-th noise prediction (as if the user pressed Ctrl-C)."""

    def __init__(self, at, signum, *a, **kw):
        super().__init__(*a, **kw)
        self.calls, self.at, self.signum = 0, at, signum

    def predict_noise(self, x_t, t, cond, c2w=None):
        self.calls += 1
        if self.calls == self.at:
            import os

            os.kill(os.getpid(), self.signum)
        return super().predict_noise(x_t, t, cond, c2w)


@pytest.mark.parametrize("signum", ["SIGTERM", "SIGINT"])
def test_signal_checkpoints_after_the_step_and_resume_is_bit_identical(tmp_path, signum):
    """SIGTERM / Ctrl-C mid-run: the step finishes, checkpoint.pt + metrics.jsonl hold it, resume = a straight run."""
    import signal

    from artdeco_lite.runlog import TrainingInterrupted, read_metrics

    base = tiny(steps=6, stage1_fraction=0.5, checkpoint_every=0)
    straight, hist_a = train_detailizer(dataclasses.replace(base, out_dir=str(tmp_path / "a")), prior(),
                                        shapes=SHAPES, progress=False)
    cfg_b = dataclasses.replace(base, out_dir=str(tmp_path / "b"))
    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(TrainingInterrupted) as stopped:
        train_detailizer(cfg_b, prior(cls=lambda *a, **kw: SignalAt(3, getattr(signal, signum), *a, **kw)),
                         shapes=SHAPES, progress=False)
    assert signal.getsignal(signal.SIGINT) is handler  # handlers restored
    done = stopped.value.step
    assert 1 <= done < 6 and stopped.value.checkpoint == tmp_path / "b" / "checkpoint.pt"
    assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["step"] == done
    assert len(read_metrics(tmp_path / "b")) == done
    with open(tmp_path / "b" / "metrics.jsonl", "a") as f:  # a step the checkpoint does not hold (killed later)
        f.write('{"step": 99}\n')
    resumed, hist_b = train_detailizer(cfg_b, prior(), shapes=SHAPES, progress=False, resume=True)
    sa, sb = straight.state_dict(), resumed.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    strip = lambda h: [{k: v for k, v in d.items() if k != "time_s"} for d in h]  # noqa: E731
    assert strip(read_metrics(tmp_path / "b")) == strip(hist_b) == strip(hist_a)  # the stray line is gone


def test_run_folder_has_config_and_metrics(tmp_path):
    from artdeco_lite.runlog import read_metrics

    cfg = tiny(steps=3, out_dir=str(tmp_path))
    _, hist = train_detailizer(cfg, prior(), shapes=SHAPES, progress=False)
    import json

    saved = json.loads((tmp_path / "config.json").read_text())
    assert TrainConfig.from_dict(saved) == cfg and "sds" in saved  # the resolved (nested) config reads back
    rows = read_metrics(tmp_path)
    assert [r["step"] for r in rows] == [0, 1, 2] and rows[-1]["loss"] == hist[-1]["loss"]
    assert {"loss", "sds", "reg", "lambda_reg", "t_min", "t_max", "time_s"} <= rows[0].keys()


def test_tensorboard_true_without_the_package_is_one_clear_error(tmp_path):
    try:
        import torch.utils.tensorboard  # noqa: F401
        pytest.skip("tensorboard is installed here: the events are written to out_dir/tb")
    except ImportError:
        pass
    with pytest.raises(ValueError, match="tensorboard package is not installed"):
        train_detailizer(tiny(steps=1, out_dir=str(tmp_path), tensorboard=True), prior(), shapes=SHAPES,
                         progress=False)


def test_old_flat_configs_load_and_retired_keys_at_their_off_value_are_dropped():
    flat = dict(prompt=PROMPT, k=K8, width=4, guidance_scale=7.5, sds_form="ism", t_fixed=[0.02, 0.5], lr=2e-3,
                mask_outside_weight=4.0, mask_target="coarse", lambda_reg_scale=30.0, pos_grid_mode="triplane",
                pos_grid_lr_end=1.0, target_clip=0.0, albedo_logit_bound=0.0, albedo_bound_weight=100.0,
                stage1_sds_form=None, albedo_lr_mult=1.0)
    cfg = TrainConfig.from_dict(flat)
    assert cfg.sds == SDSConfig(form="ism", guidance_scale=7.5, t_range=(0.02, 0.5))
    assert cfg.mask_loss == MaskLossConfig(lambda_reg_scale=30.0, outside_weight=4.0, target="coarse")
    assert cfg.optim.lr == 2e-3 and cfg.detailizer.width == 4
    same = [TrainConfig.from_dict({"sds": {"guidance_scale": 7.5}}), TrainConfig.from_dict({"sds.guidance_scale": 7.5}),
            TrainConfig.from_dict({"guidance_scale": 7.5}), TrainConfig().replace(guidance_scale=7.5)]
    assert all(c == same[0] for c in same) and same[0].sds.guidance_scale == 7.5
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert TrainConfig.accepts("sds.form") and TrainConfig.accepts("mask_outside_weight")
    assert not TrainConfig.accepts("nope") and not TrainConfig.accepts("sds.nope")
    with pytest.raises(ValueError, match="SDSConfig.guidance_scale must be a finite number"):
        TrainConfig.from_dict({"guidance_scale": "abc"})


def test_defaults_are_the_paper_method():
    """Every method field of ``TrainConfig()`` equals the official recipe's (configs/paper.json), scale aside."""
    from artdeco_lite.train_config import SCALE_FIELDS, SYSTEM_FIELDS, dotted

    ours, paper = dotted(TrainConfig().to_dict()), dotted(TrainConfig.preset("paper").to_dict())
    diff = {k: (ours[k], paper[k]) for k in ours if k not in SCALE_FIELDS + SYSTEM_FIELDS and ours[k] != paper[k]}
    assert not diff, diff
    assert [k for k in SCALE_FIELDS if ours[k] == paper[k]] == ["render_size"]  # the rest is CPU-sized


def test_train_step_is_one_step_of_the_trainer():
    """train_step = what train_detailizer does per step (same weights and log after one step)."""
    from artdeco_lite.schedules import CurriculumSchedules
    from artdeco_lite.train import make_optimizer, train_step, training_shapes

    cfg = tiny(steps=2, stage1_fraction=0.5)
    ref = train_detailizer(cfg, prior(), shapes=SHAPES, progress=False, stop_at=1)
    g = prior()
    sched = CurriculumSchedules(cfg.steps, cfg.stage1_steps)
    data = training_shapes(cfg, sched, SHAPES, simple_shape("chair", K8))
    torch.manual_seed(cfg.seed)
    model = Detailizer(cfg.detailizer).to(memory_format=torch.channels_last_3d)
    opt, gen = make_optimizer(model, cfg), torch.Generator().manual_seed(cfg.seed)
    out = train_step(model, opt, data, g, g.encode_prompt([cfg.prompt]), cfg, sched, 0, gen)
    assert out.info["loss"] == ref.history[0]["loss"] and out.info["shape"] == -1
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), ref.detailizer.state_dict().values()))


# ------------------------------------------------------------------ geometry v2 (issue 28): normal SDS, zoom groups
class KindGaussian(GaussianGuidance):
    """A Gaussian prior that has "learned" normal maps (mean: every pixel facing the camera, (0, 0, 1)) and reads a
    view condition; it records the kind and view of every call."""

    render_kinds, view_condition = ("albedo", "normal"), True

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.calls = []

    def predict_noise(self, x_t, t, cond, c2w=None, kind="albedo", view=None):
        self.calls.append((kind, view))
        a, s = self.schedule.alpha_sigma(t, like=x_t)
        mu = self.mean_for(cond).to(x_t) if kind == "albedo" else torch.tensor([0.0, 0.0, 1.0]).view(1, 3, 1, 1)
        return s * (x_t - a * mu) / (a**2 * self.std**2 + s**2)


def one_step(cfg, g, step=0):
    from artdeco_lite.schedules import CurriculumSchedules
    from artdeco_lite.train import make_optimizer, train_step, training_shapes

    sched = CurriculumSchedules(cfg.steps, cfg.stage1_steps)
    data = training_shapes(cfg, sched, SHAPES, simple_shape("chair", K8))
    torch.manual_seed(cfg.seed)
    model = Detailizer(cfg.detailizer).to(memory_format=torch.channels_last_3d)
    opt, gen = make_optimizer(model, cfg), torch.Generator().manual_seed(cfg.seed)
    return model, train_step(model, opt, data, g, g.encode_prompt([cfg.prompt]), cfg, sched, step, gen)


def test_fields_off_the_step_is_the_one_before_geometry_v2():
    """With the new fields at their defaults (off), train_step is the step of main@53ffdf0 (before they existed):
    these numbers were printed by that commit's code for the same call (bit-identical there)."""
    for step, loss, weights in ((0, 11489.67578125, 3364.184331953351), (3, 299.5004577636719, 3350.5467797645833)):
        model, out = one_step(tiny(steps=4, stage1_fraction=0.5), prior(), step)
        assert out.info["loss"] == pytest.approx(loss, rel=1e-6) and "sds_normal" not in out.info
        assert sum(float(p.detach().double().abs().sum()) for p in model.parameters()) == pytest.approx(weights,
                                                                                                       rel=1e-9)


def test_normal_sds_reaches_the_density_net_only():
    """The normal-map SDS term's gradient flows to G_d (normals depend on density only), never to G_a."""
    from artdeco_lite.cameras import sample_camera_groups, view_condition

    cfg = tiny(preset=None)
    torch.manual_seed(0)
    det, g = Detailizer(cfg.detailizer), KindGaussian({PROMPT: prior().mu[0]}, std=0.2)
    v = torch.from_numpy(SHAPES[0].astype("float32"))[None, None]
    f = det(v)
    cams = sample_camera_groups(torch.Generator().manual_seed(0), 1)
    out = render(f.density, f.albedo, cams, 16, 16, n_samples=24, occupancy=f.mask, normals=True)
    sds = sds_loss(g.conditioned("normal", view_condition(cams)), out.normal, g.encode_prompt([PROMPT]), cams.c2w,
                   SDSConfig(form="eps", guidance_scale=1.0), (0.2, 0.5), torch.Generator().manual_seed(1))
    sds.loss.backward()
    grad = lambda net: sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)  # noqa: E731
    assert grad(det.G_d) > 0 and grad(det.G_a) == 0
    assert {k for k, _ in g.calls} == {"normal"} and all(vw is not None and vw.shape[1] == 4 for _, vw in g.calls)


def test_train_step_with_normal_sds_and_zoom_groups():
    g = KindGaussian({PROMPT: prior().mu[0]}, std=0.2)
    cfg = tiny(steps=4, stage1_fraction=0.5, **{"sds.normal_weight": 1.0, "sds.normal_every": 2, "zoom_p": 1.0})
    _, out = one_step(cfg, g, step=0)
    kinds = [k for k, _ in g.calls]
    assert "normal" in kinds and "albedo" in kinds
    assert out.info["sds_normal"] > 0 and len(out.info["t_normal"]) == 1
    assert out.info["loss"] == pytest.approx(out.info["sds"] + out.info["lambda_reg"] * out.info["reg"] +
                                             out.info["sds_normal"], rel=1e-5)
    view = g.calls[-1][1]
    assert view.shape[1] == 4 and (view[:, 1:].abs() > 0).all()  # zoom_p = 1: every group looks at a surface point
    assert (torch.tan(view[:, 0] / 2) <= math.tan(math.radians(30)) / 2 + 1e-6).all()  # 2-3x narrower
    g.calls.clear()
    _, out = one_step(cfg, g, step=1)  # normal_every = 2: no normal term on odd steps
    assert "sds_normal" not in out.info and {k for k, _ in g.calls} == {"albedo"}


def test_geometry_v2_fields_refuse_a_prior_that_has_not_learned_them():
    with pytest.raises(ValueError, match="learned normal maps"):
        one_step(tiny(**{"sds.normal_weight": 1.0}), prior())
    with pytest.raises(ValueError, match="view condition"):
        one_step(tiny(zoom_p=0.5), prior())
    for bad in ({"sds.normal_weight": -1.0}, {"sds.normal_every": 0}, {"zoom_p": 2.0}, {"zoom_range": [0.5, 2.0]}):
        with pytest.raises(ValueError):
            tiny(**bad)


def test_toy_v2_preset_is_toy_plus_the_geometry_fields():
    """configs/toy.json still describes the shipped checkpoints (tests/test_train_detailizers.py); toy_v2 extends it
    with the new fields only, each with its reason."""
    import json

    from artdeco_lite.train_config import PRESETS_DIR, dotted

    toy, v2 = dotted(TrainConfig.preset("toy").to_dict()), dotted(TrainConfig.preset("toy_v2").to_dict())
    assert {k for k in toy if toy[k] != v2[k]} == {"sds.normal_weight", "zoom_p"}
    assert toy["sds.normal_weight"] == 0 and toy["zoom_p"] == 0  # off in toy (and by default: the paper)
    raw = json.loads((PRESETS_DIR / "toy_v2.json").read_text())
    assert raw["extends"] == "toy"
    for section, fields in (("sds", raw["sds"]), ("", raw)):
        for k in (k for k in fields if not k.startswith("_") and k not in ("extends", "sds")):
            assert f"_{k}" in fields, f"{section}.{k} has no reason"
