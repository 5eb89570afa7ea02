"""A thin adapter: a real MVDream model behind the :class:`~artdeco_lite.guidance.Guidance` interface.

The SDS losses (:mod:`artdeco_lite.losses`) and the trainer only call ``schedule``, ``num_views``,
``encode_images``, ``encode_prompt`` and ``predict_noise`` / ``predict_noise_cfg``. This class maps those onto
the public MVDream inference interface (``bytedance/MVDream``, ``mvdream/ldm/interface.py``,
``LatentDiffusionInterface``), as the official ART-DECO guidance (``multiview_diffusion_guidance.py``) does:

* images: RGB in [0, 1] -> bilinear resize to 256x256 -> ``2 x - 1`` -> VAE encoder -> latents
  ``scale_factor * z``, (N, 4, 32, 32). Gradients flow through the VAE encoder (SDS is applied in latent space,
  and ``d loss / d rgb`` is backpropagated through the encoder, as in threestudio);
* prompts: ``model.get_learned_conditioning(prompts)`` (OpenCLIP ViT-H, (B, 77, 1024)); ``""`` is the null prompt;
* cameras: :func:`artdeco_lite.cameras.mvdream_camera_condition` -- c2w with unit-normalised translation,
  flattened to 16 numbers (MVDream ``normalize_camera``, the official "rotation" condition). Our c2w are already
  in the frame MVDream was trained with (z up, OpenGL camera axes: threestudio's convention, which the
  official guidance feeds in unchanged, without ``convert_opengl_to_blender``);
* noise: ``model.apply_model(x_t, t, {"context": cond, "camera": cam, "num_frames": V})`` (eps parameterisation).

``mvdream`` is never imported at module import time. **Untested against real weights here** (they cannot be
downloaded on the machine this project is developed on); ``tests/test_mvdream_guidance.py`` only checks the
plumbing with a fake model.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

from ..diffusion import NoiseSchedule
from ..guidance import Guidance
from ..cameras import mvdream_camera_condition  # c2w (N, 4, 4) -> MVDream's (N, 16) condition

__all__ = ["MVDreamGuidance", "REQUIRED_METHODS"]

REQUIRED_METHODS = ("get_learned_conditioning", "apply_model", "encode_first_stage", "get_first_stage_encoding",
                    "decode_first_stage")
_INSTALL_HINT = ("MVDreamGuidance needs the `mvdream` package and its weights: "
                 "`pip install git+https://github.com/bytedance/MVDream` (plus its requirements: omegaconf, "
                 "open_clip_torch, huggingface_hub), a CUDA GPU with >= 16 GB, and network access to the "
                 "Hugging Face Hub (MVDream/MVDream, sd-v2.1-base-4view.pt) or a local checkpoint path")


class MVDreamGuidance(Guidance):
    """MVDream (``sd-v2.1-base-4view``) as a :class:`Guidance`.

    Parameters
    ----------
    model : an MVDream ``LatentDiffusionInterface`` (``mvdream.model_zoo.build_model(...)``), on its device, eval
        mode. Anything with the methods in :data:`REQUIRED_METHODS` works (duck typing).
    num_views : int
        Views denoised jointly (``num_frames``; MVDream 4view checkpoints: 4).
    image_size : int
        RGB side fed to the VAE (MVDream: 256 -> 32x32 latents).
    schedule : NoiseSchedule, optional
        Default: rebuilt from the model's own ``num_timesteps`` / ``linear_start`` / ``linear_end``
        (MVDream: 1000, 0.00085, 0.012 -- the project default).
    """

    latent_channels: int = 4

    def __init__(self, model, num_views: int = 4, image_size: int = 256,
                 schedule: NoiseSchedule | None = None) -> None:
        if model is None:
            raise ValueError("MVDreamGuidance(model): pass an MVDream model object, e.g. "
                             "MVDreamGuidance.from_pretrained() or mvdream.model_zoo.build_model('sd-v2.1-base-4view'). "
                             + _INSTALL_HINT)
        missing = [m for m in REQUIRED_METHODS if not callable(getattr(model, m, None))]
        if missing:
            raise ValueError(f"{type(model).__name__} is not an MVDream LatentDiffusionInterface: it lacks "
                             f"{', '.join(missing)} (need {', '.join(REQUIRED_METHODS)})")
        if getattr(model, "parameterization", "eps") != "eps":
            raise ValueError(f"MVDreamGuidance expects an epsilon-prediction model; this one predicts "
                             f"{model.parameterization!r}")
        if schedule is None:
            schedule = NoiseSchedule(int(getattr(model, "num_timesteps", 1000)),
                                     float(getattr(model, "linear_start", 0.00085)),
                                     float(getattr(model, "linear_end", 0.012)))
        super().__init__(schedule)
        if int(num_views) < 1 or int(image_size) < 8:
            raise ValueError(f"num_views must be >= 1 and image_size >= 8; got {num_views}, {image_size}")
        self.model = model  # registered as a submodule when it is an nn.Module (so .to(device) moves it)
        self.num_views, self.image_size = int(num_views), int(image_size)

    @classmethod
    def from_pretrained(cls, name: str = "sd-v2.1-base-4view", ckpt_path: str | None = None,
                        device: str = "cuda", half: bool = True, **kwargs) -> "MVDreamGuidance":
        """Build the official model (``mvdream.model_zoo.build_model``) and wrap it. Imports mvdream lazily."""
        try:
            from mvdream.model_zoo import build_model
        except ImportError as exc:  # also raised when sys.modules["mvdream"] is None
            raise ImportError(_INSTALL_HINT) from exc
        model = build_model(name, ckpt_path=ckpt_path)
        model = (model.half() if half else model).to(device).eval().requires_grad_(False)
        model.device = device  # MVDream's samplers read model.device
        return cls(model, **kwargs)

    # -- helpers ------------------------------------------------------------------------------
    def _param(self) -> torch.Tensor | None:
        return next(iter(self.model.parameters()), None) if hasattr(self.model, "parameters") else None

    # -- images -------------------------------------------------------------------------------
    def encode_images(self, rgb: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) in [0, 1] -> latents (N, 4, image_size / 8, image_size / 8); differentiable in rgb."""
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"expected rgb of shape (N, 3, H, W) in [0, 1]; got {tuple(rgb.shape)}")
        x = rgb
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        p = self._param()
        x = (x * 2.0 - 1.0).to(p.dtype if p is not None else x.dtype)
        z = self.model.get_first_stage_encoding(self.model.encode_first_stage(x))
        return z.to(rgb.dtype)

    def decode_images(self, z: torch.Tensor) -> torch.Tensor:
        """Latents (N, 4, h, w) -> RGB (N, 3, 8h, 8w) in [0, 1] (VAE decoder)."""
        p = self._param()
        x = self.model.decode_first_stage(z.to(p.dtype if p is not None else z.dtype))
        return ((x.float() + 1.0) * 0.5).clamp(0.0, 1.0)

    # -- conditioning -------------------------------------------------------------------------
    def encode_prompt(self, prompts: Sequence[str]) -> torch.Tensor:
        """B prompts -> text embeddings (B, 77, 1024); ``""`` = the null prompt (MVDream's own uncond)."""
        if isinstance(prompts, str):
            raise ValueError("encode_prompt takes a list of prompts; wrap a single prompt in a list")
        return self.model.get_learned_conditioning(list(prompts))

    def predict_noise(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                      c2w: torch.Tensor | None = None) -> torch.Tensor:
        """eps_theta: x_t (N, 4, h, w) latents, t (N,) long, cond (N, 77, D), c2w (N, 4, 4) -> (N, 4, h, w)."""
        n = x_t.shape[0]
        if x_t.dim() != 4 or x_t.shape[1] != self.latent_channels:
            raise ValueError(f"x_t must be latents (N, {self.latent_channels}, h, w) (use encode_images); "
                             f"got {tuple(x_t.shape)}")
        if n % self.num_views:
            raise ValueError(f"N = {n} latents is not a whole number of {self.num_views}-view groups")
        if c2w is None:
            raise ValueError("MVDream is camera-conditioned: pass c2w (N, 4, 4) (artdeco_lite.cameras convention)")
        if tuple(c2w.shape) != (n, 4, 4):
            raise ValueError(f"c2w must be ({n}, 4, 4); got {tuple(c2w.shape)}")
        if cond.shape[0] != n:
            raise ValueError(f"cond must have one row per image (N = {n}); got {tuple(cond.shape)}")
        t = torch.as_tensor(t, dtype=torch.long, device=x_t.device).reshape(-1).expand(n)
        cam = mvdream_camera_condition(c2w)  # unit-normalised translation, (N, 16)
        p = self._param()
        dtype = p.dtype if p is not None else x_t.dtype
        ctx = {"context": cond.to(dtype), "camera": cam.to(x_t.device, dtype), "num_frames": self.num_views}
        return self.model.apply_model(x_t.to(dtype), t, ctx).to(x_t.dtype)
