"""GPU smoke test: detailize and a short training run on CUDA match / work like on the CPU. Skips without CUDA.

Run on a GPU machine with ``pytest tests/test_gpu.py -q`` (a few seconds); on a CPU-only machine every test here
reports the skip reason.
"""
import numpy as np
import pytest
import torch

from artdeco_lite.fast import fastpath
from artdeco_lite.guidance import GaussianGuidance
from artdeco_lite.networks import Detailizer
from artdeco_lite.toy.shapes import make_shape
from artdeco_lite.train import TrainConfig, train_detailizer
from artdeco_lite.voxels import structure_mask

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(),
                                reason="no CUDA device (torch.cuda.is_available() is False): GPU smoke test skipped")


@pytest.fixture(scope="module")
def pair():
    torch.manual_seed(0)
    cpu = Detailizer(width=16).eval()  # width 16: the sparse path's auto switch would pick it on a CPU
    for p in cpu.parameters():
        p.data.mul_(3.0)
    gpu = Detailizer(width=16).eval()
    gpu.load_state_dict(cpu.state_dict())
    return cpu, gpu.to("cuda")


@pytest.mark.parametrize("sparse", [None, False, True])
def test_detailize_on_cuda_matches_the_cpu(pair, sparse):
    cpu, gpu = pair
    v = make_shape("chair", 16)
    d0, a0 = cpu.detailize(v, fast=False, crop=False)  # the dense fp32 reference
    d1, a1 = gpu.detailize(v, sparse=sparse)
    assert gpu.last_path == fastpath.FP32_PATH and d1.dtype == np.float32  # bf16 autocast is CPU-only
    m = structure_mask(v)
    np.testing.assert_allclose(d1[m], d0[m], rtol=1e-3, atol=1e-4)  # TF32 convs: ~1e-3 relative
    np.testing.assert_allclose(a1[m], a0[m], rtol=1e-3, atol=1e-4)
    assert (d1[~m] == 0).all()


def test_crop_box_on_a_cuda_mask():
    mask = torch.zeros(1, 1, 64, 64, 64, device="cuda")
    mask[..., 8:12, 40:44, 60:64] = 1
    assert fastpath.crop_box(mask, 4, 3) == ((0, 6), (7, 14), (12, 16))


@pytest.mark.parametrize("device", ["cuda", "auto"])
def test_training_runs_on_cuda_and_resumes(tmp_path, device):
    mu = torch.stack([torch.full((16, 16), 0.6), torch.full((16, 16), -0.4), torch.full((16, 16), -0.6)])
    prior = GaussianGuidance({"a red chair": mu}, std=0.2)
    cfg = TrainConfig.preset("toy", prompt="a red chair", k=8, width=4, render_size=16, n_samples=24, steps=4,
                             stage1_fraction=1.0, guidance_scale=7.5, checkpoint_every=2, device=device,
                             out_dir=str(tmp_path), bf16=False)
    assert cfg.torch_device.type == "cuda"
    shape = make_shape("chair", 8)
    det, hist = train_detailizer(cfg, prior, stage1_shape=shape, progress=False, stop_at=2)
    assert prior.null_cond("cuda").device.type == "cuda"
    det, hist = train_detailizer(cfg, prior, stage1_shape=shape, progress=False, resume=True)
    assert len(hist) == 4 and all(np.isfinite(h["loss"]) for h in hist)
    assert next(det.parameters()).device.type == "cpu"  # the trainer hands the detailizer back on the CPU
