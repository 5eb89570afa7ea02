"""The "toy MVDream": a small multi-view, text- and camera-conditioned epsilon-prediction diffusion model.

Real MVDream (Shi et al. 2023; the guidance of paper §3.2) is a 1.3B-parameter latent model that cannot be
downloaded or run on a laptop CPU. This module is a ~1.4M-parameter *pixel-space* stand-in, trained on the toy
world (:mod:`artdeco_lite.toy.toyworld`) by ``scripts/train_toy_prior.py``, that keeps the three ingredients SDS
relies on:

* **text conditioning** -- learned token embeddings + one transformer layer; a pooled prompt vector is added to
  the time embedding, and the 8x8 features cross-attend to the tokens. The null prompt ``""`` (all padding)
  has its own learned embedding, so classifier-free guidance works (prompt dropped ~10% in training);
* **camera conditioning** -- MVDream's camera input: c2w with unit-normalised translation, flattened to 16
  numbers (:func:`artdeco_lite.cameras.mvdream_camera_condition`) -> MLP added to the time embedding;
* **multi-view attention** -- at 8x8 the ``num_views`` views of a group attend to each other jointly
  (MVDream's "3D self-attention": ``(B*V, C, 8, 8) -> (B, V*64, C)``). ``num_views=1`` gives the
  single-view prior of the "Ours + SD" ablation (paper Fig. "single-view vs. multi-view").

The network (a 1.39M-parameter UNet, FiLM-modulated by ``emb = time + prompt + camera``) is in
:mod:`artdeco_lite.toy.toy_unet`. The **v2 prior** (config ``kinds = ("albedo", "normal")``,
``view_condition = True``) also learns camera-space normal maps (a render-kind embedding) and zoom-in views (an MLP
on each view's fovy and look-at point); ``predict_noise(..., kind="normal", view=...)``, or through
``prior.conditioned(kind, view)`` for the SDS code. The shipped prior is v1 and predicts exactly as before.
Departures from MVDream: pixel space (no VAE), 32x32 instead of 256x256, our own tiny text encoder
instead of OpenCLIP, attention only at 8x8 (two blocks), FiLM instead of additive time conditioning.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import torch

from ..cameras import canonical_views, view_condition
from ..checkpointing import atomic_torch_save, torch_load
from ..diffusion import NoiseSchedule
from ..guidance import Guidance
from ..paths import data_path, missing_data_error
from .text import Tokenizer
from .toy_unet import (RENDER_KINDS, MultiViewAttention, ResBlock, TextEncoder, ToyMVUNet,  # noqa: F401 (re-exported)
                       ToyPriorConfig, camera_condition, timestep_embedding)

__all__ = ["ToyPriorConfig", "ToyMVUNet", "ToyMVDiffusion", "load_toy_prior", "DEFAULT_PRIOR_PATH",
           "camera_condition", "sample_checksum", "RENDER_KINDS"]

DEFAULT_PRIOR_PATH = data_path("toy_prior", "toy_prior.pt")  # artdeco_lite.paths (ARTDECO_DATA_DIR overrides)
FORMAT_VERSION = 1  # bump when the checkpoint layout changes (v2's config fields default to v1: still format 1)


class ToyMVDiffusion(Guidance):
    """The toy prior behind the :class:`~artdeco_lite.guidance.Guidance` interface SDS uses.

    ``encode_prompt`` -> token ids (B, max_tokens); ``predict_noise(x_t, t, cond, c2w)`` on N = B * num_views
    images (group-major) with per-image ids (N, max_tokens) and cameras (N, 4, 4) (ignored by a camera-agnostic
    prior). ``predict_noise_cfg`` is the base-class CFG. Images live in [-1, 1] at 32x32 (pixel space).
    ``render_kinds`` and ``view_condition`` come from the config (v1: ``("albedo",)``, False).
    """

    def __init__(self, config: ToyPriorConfig | None = None, schedule: NoiseSchedule | None = None) -> None:
        super().__init__(schedule)
        self.tokenizer = Tokenizer()
        if config is None:
            config = ToyPriorConfig(vocab_size=self.tokenizer.vocab_size)
        if config.vocab_size != self.tokenizer.vocab_size:
            raise ValueError(f"config.vocab_size = {config.vocab_size} but the toy tokenizer has "
                             f"{self.tokenizer.vocab_size} ids; build the config with vocab_size=Tokenizer().vocab_size")
        self.config = config
        self.num_views, self.image_size = config.num_views, config.image_size
        self.render_kinds, self.view_condition = tuple(config.kinds), bool(config.view_condition)
        self.net = ToyMVUNet(config).to(memory_format=torch.channels_last)

    def encode_prompt(self, prompts: Sequence[str]) -> torch.Tensor:
        """B prompts -> LongTensor (B, max_tokens) of token ids, 0-padded; ``""`` = null prompt (all zeros).
        Unknown words raise ValueError listing the vocabulary."""
        return self.tokenizer.encode(list(prompts) if not isinstance(prompts, str) else prompts,
                                     max_len=self.config.max_tokens).to(self.net.stem.weight.device)

    def predict_noise(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, c2w: torch.Tensor | None = None,
                      kind="albedo", view: torch.Tensor | None = None) -> torch.Tensor:
        """Epsilon prediction. x_t (N, 3, 32, 32); t (N,) or scalar long; cond (N, L) ids; c2w (N, 4, 4);
        kind: a name of ``render_kinds`` or (N,) long indices into it (v2); view (N, 4) (fovy, look-at), needed by a
        ``view_condition`` prior (v2), refused by others."""
        n = x_t.shape[0]
        t = torch.as_tensor(t, dtype=torch.long, device=x_t.device)
        t = t.expand(n) if t.dim() == 0 else t
        if (t < 0).any() or (t >= self.schedule.num_steps).any():
            raise ValueError(f"timesteps must lie in [0, {self.schedule.num_steps - 1}]")
        cam = None
        if self.config.use_camera:
            if c2w is None:
                raise ValueError("this toy prior is camera-conditioned: pass c2w (N, 4, 4)")
            if c2w.shape[0] != n:
                raise ValueError(f"c2w has {c2w.shape[0]} cameras for {n} images")
            cam = camera_condition(c2w).to(x_t)
        return self.net(x_t, t, cond.long(), cam, self._kind_index(kind, n, x_t.device), self._view(view, n, x_t))

    def _kind_index(self, kind, n: int, device) -> torch.Tensor | None:
        """kind (a name or (N,) indices) -> (N,) long indices, or None for a one-kind (v1) prior asked for albedo."""
        if isinstance(kind, str):
            if kind not in self.render_kinds:
                raise ValueError(f"this toy prior has learned the render kinds {self.render_kinds}, not {kind!r}")
            kind = torch.full((n,), self.render_kinds.index(kind), dtype=torch.long, device=device)
        kind = torch.as_tensor(kind, dtype=torch.long, device=device).reshape(-1)
        if kind.shape != (n,) or (kind < 0).any() or (kind >= len(self.render_kinds)).any():
            raise ValueError(f"kind must be a name or (N,) = ({n},) indices into {self.render_kinds}")
        return kind if len(self.render_kinds) > 1 else None

    def _view(self, view, n: int, like: torch.Tensor) -> torch.Tensor | None:
        if not self.view_condition:
            if view is not None:
                raise ValueError("this toy prior has no view condition (v1): pass view=None")
            return None
        if view is None or tuple(view.shape) != (n, 4):
            raise ValueError(f"this toy prior reads a view condition (fovy, look-at): pass view ({n}, 4) "
                             "(artdeco_lite.cameras.view_condition)")
        return view.to(like)

    # -- persistence ------------------------------------------------------------------------
    def checkpoint_payload(self, state_dict: dict | None = None, half: bool = False, **meta) -> dict:
        """The dict :meth:`save` writes: tensors and plain containers only (loads with weights_only=True)."""
        sd = state_dict if state_dict is not None else self.net.state_dict()
        sd = {k: (v.half() if half and v.is_floating_point() else v).contiguous() for k, v in sd.items()}
        sched = self.schedule
        return {"format": FORMAT_VERSION, "kind": "ToyMVDiffusion", "config": dataclasses.asdict(self.config),
                "schedule": {"num_steps": sched.num_steps, "beta_start": sched.beta_start, "beta_end": sched.beta_end},
                "vocab": dict(self.tokenizer.word_to_id), "state_dict": sd, "meta": dict(meta)}

    def save(self, path, half: bool = False, **meta) -> Path:
        """Write config + weights + vocabulary (+ ``meta``, plain values) atomically. ``half`` stores the
        floating-point weights as float16 (half the file size; :meth:`load` casts back to float32)."""
        return atomic_torch_save(self.checkpoint_payload(half=half, **meta), path)

    @classmethod
    def load(cls, path, map_location="cpu") -> "ToyMVDiffusion":
        """Rebuild a prior written by :meth:`save` (``torch.load(weights_only=True)``: no pickled code runs)."""
        payload = torch_load(path, map_location=map_location)  # torch's warnings kept quiet: one error line
        if not isinstance(payload, dict) or payload.get("kind") != "ToyMVDiffusion":
            raise ValueError(f"{path} is not a ToyMVDiffusion file (written by ToyMVDiffusion.save)")
        if payload.get("format") != FORMAT_VERSION:
            raise ValueError(f"{path} has format {payload.get('format')}; this code reads format {FORMAT_VERSION}")
        if payload["vocab"] != Tokenizer().word_to_id:
            raise ValueError(f"{path} was trained with a different toy vocabulary than artdeco_lite.toy.text has now; "
                             "retrain it with scripts/train_toy_prior.py")
        model = cls(ToyPriorConfig(**payload["config"]), NoiseSchedule(**payload["schedule"]))
        model.net.load_state_dict({k: v.float() if v.is_floating_point() else v
                                   for k, v in payload["state_dict"].items()})
        model.meta = payload["meta"]
        return model


def load_toy_prior(path=None) -> ToyMVDiffusion:
    """The shipped toy prior (``data/toy_prior/toy_prior.pt`` by default), in eval mode, frozen."""
    hint = "train one with `python scripts/train_toy_prior.py` (see data/README.md for the exact command)"
    if path is None and not DEFAULT_PRIOR_PATH.is_file():
        raise missing_data_error(DEFAULT_PRIOR_PATH, "toy_prior/toy_prior.pt", hint)
    path = Path(path) if path is not None else DEFAULT_PRIOR_PATH
    if not path.is_file():
        raise FileNotFoundError(f"no toy prior at {path}; {hint}")
    try:
        model = ToyMVDiffusion.load(path).eval()
    except ValueError:
        raise
    except Exception as e:  # truncated / foreign file: torch raises RuntimeError, UnpicklingError, KeyError, ...
        raise ValueError(f"{path} is not a readable toy prior ({type(e).__name__}: {_first_line(e)})") from None
    model.requires_grad_(False)
    return model


def _first_line(e: Exception) -> str:
    return (str(e).strip().splitlines() or [""])[0][:200]


def sample_checksum(model: Guidance, n_steps: int = 10, seed: int = 0) -> dict:
    """A reproducibility fingerprint of a prior: statistics of a fixed DDIM sample (CFG 5, one thread).

    Two prompts x ``num_views`` canonical views; returns plain numbers (``mean``, ``abs_dev``, ``view_means``)
    that ``scripts/train_toy_prior.py`` stores next to the shipped weights and the tests compare against.
    """
    from ..sampling import ddim_sample

    prompts = ["a brick chair", "a striped cake"]
    views = canonical_views()[: model.num_views]
    cams = views.c2w.repeat(len(prompts), 1, 1)
    model = model.conditioned("albedo", view_condition(views).repeat(len(prompts), 1))  # v1: the model itself
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # CPU reductions depend on the thread split
    try:
        img = ddim_sample(model, prompts, cams, n_steps=n_steps, guidance_scale=5.0,
                          generator=torch.Generator().manual_seed(seed))
    finally:
        torch.set_num_threads(threads)
    return {"prompts": prompts, "n_steps": n_steps, "seed": seed, "mean": float(img.mean()),
            "abs_dev": float((img - img.mean()).abs().mean()),
            "view_means": [round(float(m), 6) for m in img.mean(dim=(1, 2, 3))]}
