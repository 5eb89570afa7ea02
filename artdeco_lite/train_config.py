"""The configuration of a training run (:func:`artdeco_lite.train.train_detailizer`), one comment per default.

Official values (threestudio + MVDream fork) are named next to each default; where the toy run departs from them
the comment says so.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path

import torch

from .losses import SDS_FORMS, WEIGHTINGS
from .networks import POS_GRID_MODES
from .voxels import DILATE_MODES

__all__ = ["TrainConfig", "MASK_TARGETS", "PRESETS_DIR", "preset_names", "load_config", "ADDED_WHEN_OFF",
           "NOT_READ"]

MASK_TARGETS = ("coarse", "structure_mask")
# field types _check_types enforces where the default's type does not say it (defaults of None)
_KINDS = {"num_threads": int, "bf16": bool, "out_dir": str, "categories": tuple, "betas": tuple, "tensorboard": bool,
          "t_fixed": tuple, "stage1_sds_form": str}
_OPTIONAL = ("num_threads", "bf16", "out_dir", "categories", "tensorboard", "t_fixed", "stage1_sds_form")  # None allowed
NOT_READ = "not read while the others are off"  # an ADDED_WHEN_OFF value: any value is "off"
# Experiment fields added after runs that are shipped: at these values (NOT_READ: any value, the field is not read
# while the others are off) a run is the same as before the field existed, so a config that does not record them
# was trained with them "off"
ADDED_WHEN_OFF = {"pos_grid_lr_end": 1.0, "target_clip": 0.0, "albedo_logit_bound": 0.0,
                  "albedo_bound_weight": NOT_READ, "stage1_sds_form": None}
DENSITY_ACTIVATIONS = ("softplus", "sigmoid")


@dataclass
class TrainConfig:
    """Everything a training run depends on (the checkpoint stores it; resuming checks it)."""

    prompt: str = "a wooden chair"  # text prompt y (the toy prior knows a small vocabulary)
    category: str = "chair"  # shape category of the coarse training set (paper §3.3)
    categories: tuple[str, ...] | None = None  # several categories, one style (paper Fig. 1 "furniture"); overrides
    k: int = 16  # coarse resolution (paper: 32)
    factor: int = 4  # K / k (paper: 128 / 32); fixed by the network
    width: int = 8  # detailizer width w (paper: 64)
    # ---- the detailizer's heads (DetailizerConfig). The paper's G_d/G_a are plain translation-equivariant CNNs on
    # the binary coarse grid; with the toy prior they paint every shape in the style's mean colour (issue 11): deep
    # inside a part the CNN sees a constant input, and SDS's fresh noise each step averages the texture's random
    # phase away. The departures below, found by measurement (data/README.md, "Detailizers"), fix that at its cause.
    pos_grid: int = 64  # DEPARTURE: learned world-space logit planes added to G_d and G_a (zero init = the plain
    # CNN at step 0), side = K; they give the networks one shared texture phase, like the per-shape grid of the
    # baseline but shared by all shapes (0 = off = paper). Larger grids (k = 32) tile them periodically
    pos_grid_mode: str = "triplane"  # "triplane": three K^2 planes summed (generalises to unseen shapes better than
    # "full", a K^3 grid: 0.72 vs 0.65 of the truth's texture on unseen cakes); "sides": the xz and yz planes only
    # (experiment: the chair's vertical stripes fade, but its texture falls 1.57 -> 0.57 with no grain, and the
    # cake's lattice stays; data/README.md "Vertical streaks")
    pos_grid_cell: int = 2  # DEPARTURE: texels of those planes are 2 fine voxels wide (32^2 planes, bilinearly
    # upsampled to 64^2). With 1-voxel texels (1) the planes random-walk in the 1-2 voxel band, which the prior's 32 px
    # renders cannot see: a per-voxel speckle 2.6-16x the truth's fine-band energy (data/README.md, "Detailizers")
    pos_grid_lr: float = 0.1  # Adam lr of those planes (no weight decay): a grid needs a far larger lr than weights
    pos_grid_lr_end: float = 1.0  # the planes' lr at the last step / pos_grid_lr, linear over stage 2 (1 = constant).
    # Experiment: 0.1 did not stop the 1600-step stripes, which are saturated albedo (data/README.md "Albedo saturation")
    coord_features: int = 6  # DEPARTURE: sin/cos features of the fine-voxel coordinates (6 periods per axis) mixed
    # in after the last upsampling (CoordConv); alone they do not break the symmetry (flat teal), with pos_grid they help
    density_activation: str = "sigmoid"  # DEPARTURE: v_d = density_scale * sigmoid(G_d + bias) * v_m, bounded. The
    # paper's softplus from 0 starts as a haze (density ~0.7) that a mask loss satisfies with low density spread
    # through thick parts, and it runs away (the old shipped set had density p50 68-227 against the truth's 50)
    density_scale: float = 50.0  # the bound: the toy world's truth density (opaque, above the threshold 30)
    density_bias: float = 3.0  # logit bias: density starts at 50 * sigmoid(3) = 47.4, above the threshold 30
    solid_interior: int = 2  # DEPARTURE: fine voxels deeper than 2 inside the upsampled coarse shape are full (50):
    # renders never see them, so nothing pins them and they decayed into hollow shapes (0 = off = paper)
    shell_bias: float = 6.0  # DEPARTURE: logit bias -6 in the dilation shell of v_m (outside the coarse voxels): the
    # shell starts empty instead of at density 47; without it thin parts got fattened
    # (Strict-IoU 0.39 -> 0.65 on unseen chairs); SDS may still grow material there (0 = off = paper)
    mask_dilate: str = "fine"  # structure mask v_m: official stage 1 "fine" (one fine voxel), so Strict-IoU < 1 is
    # possible; paper text "coarse" (one coarse voxel: gave a hazy shell, 13% of the density outside the shape)
    # ---- the run
    steps: int = 800  # both stages (official 50k); ~0.6 s/step on 1 thread with bf16 (AMX) -> ~8 min, ~1.4 s/step fp32 (AVX2) -> ~20 min
    stage1_fraction: float = 0.2  # stage-1 share of the steps (official 15k of 50k = 0.3)
    one_stage: bool = False  # ablation (Fig. "ablation_initialization"): whole set from step 0, same schedules
    render_size: int = 64  # H = W of the renders (official 64 -> 128 -> 256); encode_images resizes to the prior's
    n_samples: int = 64  # samples per ray through the [-1,1]^3 box (~1 per fine voxel at K=64)
    n_groups: int = 1  # camera groups of num_views views per step (official batch 8 = 2 groups of 4)
    lr: float = 1e-3  # AdamW lr of both CNNs. DEPARTURE: official 1e-4 (50k steps); 1e-3 for a ~800-step toy run
    albedo_lr_mult: float = 1.0  # lr of G_a = lr * this (x5 saturated the albedo: CFG's mode seeking)
    betas: tuple[float, float] = (0.9, 0.99)  # AdamW betas (official)
    eps: float = 1e-15  # AdamW eps (official)
    weight_decay: float = 0.01  # AdamW weight decay (torch default, as threestudio leaves it)
    guidance_scale: float = 7.5  # CFG scale s. DEPARTURE: official MVDream 50; with the toy prior CFG 50 gives
    # over-saturated x0_hat (in [-11, 6] instead of [-1, 1]) and black detailizers, CFG 15 emptied thin parts
    sds_form: str = "ism"  # DEPARTURE: "ism" = Interval Score Matching (LucidDreamer; losses.sds_loss_ism): x_t by
    # DDIM inversion of the render instead of fresh noise. With the official "x0" (Eq. (1)) every step's fresh noise
    # re-draws the texture at a random phase and the network learns the mean colour (wood 0.32, brick 0.52 of the
    # truth's texture); ISM sharpens the texture the render already has (2.3 and 4.7; brick's courses at the
    # truth's scale, data/README.md "Detailizers"). "eps" = classic SDS
    stage1_sds_form: str | None = None  # experiment (issue 11): the SDS form of stage 1 only (None = sds_form). "x0"
    # draws the prior's texture on the one simple shape from a flat start, where ISM only sharpens pixel noise
    # (the ladder, data/README.md); stage 2 then keeps and sharpens that phase with ISM. Measured on 4 detailizers:
    # no style or carving target moves reliably (data/README.md "Vertical streaks ... the x0 form in stage 1").
    # With one_stage it follows the schedules' stage 1 steps, like lambda_reg and t (on the whole set)
    ism_interval: float = 0.08  # ISM only: s = t - 0.08 T (LucidDreamer delta_t = 80 of 1000)
    ism_inversion_steps: int = 2  # ISM only: unconditional DDIM steps from the render to x_s (LucidDreamer: <= 5)
    weighting: str = "sds"  # w(t) of the eps form: "sds", "uniform", "fantasia3d", "sigma_over_alpha"
    recon_std_rescale: float = 1.0  # DEPARTURE: x0 and ism forms: blend of the std-rescaled target (official 0.5, x0
    # form only). ISM amplifies CFG's direction (colour drift); the full rescale caps the target's contrast at the
    # text-only target's: style 63 -> 75 (striped cake), 54 -> 79 (mossy table) vs 0.5. No rescale: black-red bricks
    target_clip: float = 0.0  # experiment (issue 11): clip the SDS target to the colours [c, 1 - c] (0 = off = the
    # paper). The ISM target asks for colours beyond [0, 1]; a sigmoid albedo chases them into saturation (losses._finish)
    albedo_logit_bound: float = 0.0  # experiment (issue 11): penalise albedo logits beyond +-bound in the mask
    # (losses.albedo_bound_loss; 0 = off = the paper): the 2x2 pixels behind each of the prior's 32 px are free to
    # drift apart, and a sigmoid albedo drifts into saturation there (data/README.md, "Albedo saturation")
    albedo_bound_weight: float = 100.0  # its weight in the loss (only read with albedo_logit_bound > 0)
    t_fixed: tuple[float, float] | None = (0.02, 0.5)  # DEPARTURE: t ~ U(0.02, 0.5) every step instead of the official
    # ramps from 0.98 (large t re-draws the texture at a new random phase every step); None = the official ramps
    lambda_reg_scale: float = 30.0  # lambda_reg(step) = scale * the official schedule (1e4 -> 10 in stage 1,
    # 1e3 -> 10 in stage 2); the Table 2 ablation varies it (0 = no mask loss). DEPARTURE: 30; at 1 SDS erased
    # thin parts (the golden animal's legs, cake tiers) with the toy prior
    mask_outside_weight: float = 4.0  # DEPARTURE: Eq. (2)'s squared error weighted x4 where the opacity exceeds
    # m_hat (material outside the coarse silhouette); carving (opacity below m_hat) keeps weight 1 (1 = the paper).
    # SDS grew the striped detailizers into the mask's shell (3-58 % of the upsampled coarse voxels' volume,
    # Strict-IoU 0.34 and 0.60). A larger lambda_reg also penalises the truth's carving (on average 60-95 % of a
    # filled shell's mask loss) and stopped the carving before the growth; x4 on growth alone: Strict-IoU 0.93 and
    # 0.90 (data/README.md, "Detailizers")
    mask_target: str = "coarse"  # m_hat from the coarse voxels (paper) or the dilated structure mask (official)
    random_background_p: float = 0.5  # probability of one random background colour per step, else white
    seed: int = 0  # seeds the run's generator (cameras, shapes, jitter, t, noise) and the network init
    device: str = "cpu"  # "cpu", "cuda[:i]" or "auto" (CUDA where torch sees a GPU, else the CPU; see torch_device)
    num_threads: int | None = 1  # torch CPU threads during the run (None: torch's setting). A fixed count makes
    # runs repeatable (bit-identical resume needs one); on a busy 2-core machine 1 thread was 14x faster than 2
    # (OpenMP threads waiting on each other); on an idle many-core laptop None may be faster
    bf16: bool | None = None  # bf16 autocast + channels_last_3d for the CNNs (fp32 render and losses); None: auto,
    # on where the CPU has native bf16 (AVX512-BF16/AMX, see fastpath) or on CUDA; ~2x faster per step there
    preview_every: int = 0  # write out_dir/preview_XXXXXX.png every N steps (0: only at the end)
    checkpoint_every: int = 50  # write out_dir/checkpoint.pt every N steps (0: only at the end)
    out_dir: str | None = None  # previews, checkpoint.pt, detailizer.pt, config.json, metrics.jsonl (runlog);
    # None: write nothing (no resume, no log)
    tensorboard: bool | None = None  # TensorBoard events in out_dir/tb: None = where `tensorboard` is installed

    def __post_init__(self) -> None:
        def bad(name, why):
            raise ValueError(f"TrainConfig.{name} {why}; got {getattr(self, name)!r}")

        self._check_types(bad)  # first: the range checks below compare numbers (a str would raise TypeError)
        for name in ("k", "steps", "render_size", "n_samples", "n_groups", "width"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                bad(name, "must be a positive integer")
        if self.k < 4:
            bad("k", "must be >= 4")
        if self.factor != 4:
            bad("factor", "is fixed to 4 by the network (two x2 transposed convs)")
        if self.render_size < 8:
            bad("render_size", "must be >= 8 pixels")
        if not 0.0 <= self.stage1_fraction <= 1.0:
            bad("stage1_fraction", "must lie in [0, 1]")
        if not self.lr > 0 or not self.eps > 0 or not self.weight_decay >= 0:
            raise ValueError(f"lr and eps must be > 0 and weight_decay >= 0; got {self.lr}, {self.eps}, "
                             f"{self.weight_decay}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            bad("betas", "must be two numbers in [0, 1)")
        if not self.guidance_scale >= 0:
            bad("guidance_scale", "must be >= 0")
        for name, allowed in (("sds_form", SDS_FORMS), ("stage1_sds_form", SDS_FORMS + (None,)),
                              ("weighting", WEIGHTINGS), ("mask_target", MASK_TARGETS), ("mask_dilate", DILATE_MODES),
                              ("density_activation", DENSITY_ACTIVATIONS), ("pos_grid_mode", POS_GRID_MODES)):
            if getattr(self, name) not in allowed:
                bad(name, f"must be one of {allowed}")
        for name in ("pos_grid", "coord_features", "solid_interior"):
            if getattr(self, name) < 0:
                bad(name, "must be an integer >= 0 (0 = off)")
        if self.pos_grid_cell < 1 or (self.pos_grid and self.pos_grid % self.pos_grid_cell):
            bad("pos_grid_cell", f"must be an integer >= 1 that divides pos_grid ({self.pos_grid})")
        if not self.density_scale > 0 or not self.pos_grid_lr > 0 or not self.albedo_lr_mult > 0:
            raise ValueError(f"density_scale, pos_grid_lr and albedo_lr_mult must be > 0; got {self.density_scale}, "
                             f"{self.pos_grid_lr}, {self.albedo_lr_mult}")
        if not 0.0 <= self.pos_grid_lr_end <= 1.0:
            bad("pos_grid_lr_end", "must lie in [0, 1] (1 = a constant plane lr)")
        if not self.mask_outside_weight >= 0:
            bad("mask_outside_weight", "must be >= 0 (1 = the paper's symmetric Eq. (2))")
        if self.shell_bias < 0:
            bad("shell_bias", "must be >= 0 (0 = off)")
        if self.t_fixed is not None:
            self.t_fixed = tuple(float(x) for x in self.t_fixed)
            if len(self.t_fixed) != 2 or not 0.0 < self.t_fixed[0] <= self.t_fixed[1] < 1.0:
                bad("t_fixed", "must be None or (t_min, t_max) with 0 < t_min <= t_max < 1")
        if not 0.0 < self.ism_interval < 1.0 or self.ism_inversion_steps < 1:
            raise ValueError(f"ism_interval must lie in (0, 1) and ism_inversion_steps be >= 1; got "
                             f"{self.ism_interval}, {self.ism_inversion_steps}")
        if not self.albedo_logit_bound >= 0 or not self.albedo_bound_weight >= 0:
            raise ValueError(f"albedo_logit_bound and albedo_bound_weight must be >= 0; got {self.albedo_logit_bound}, "
                             f"{self.albedo_bound_weight}")
        if not 0.0 <= self.target_clip < 0.5:
            bad("target_clip", "must lie in [0, 0.5) (0 = off)")
        if not 0.0 <= self.recon_std_rescale <= 1.0:
            bad("recon_std_rescale", "must lie in [0, 1]")
        if not 0.0 <= self.lambda_reg_scale < float("inf"):
            bad("lambda_reg_scale", "must be a finite number >= 0")
        if not 0.0 <= self.random_background_p <= 1.0:
            bad("random_background_p", "must lie in [0, 1]")
        if not (self.device in ("cpu", "auto") or str(self.device).startswith("cuda")):
            bad("device", 'must be "cpu", "cuda[:i]" or "auto"')
        if str(self.device).startswith("cuda") and not torch.cuda.is_available():
            bad("device", "asks for CUDA but torch.cuda.is_available() is False")
        if self.num_threads is not None and (int(self.num_threads) != self.num_threads or self.num_threads < 1):
            bad("num_threads", "must be a positive integer or None")
        for name in ("preview_every", "checkpoint_every"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                bad(name, "must be a non-negative integer")
        if self.bf16 not in (True, False, None):
            bad("bf16", "must be True, False or None (auto)")
        if not isinstance(self.prompt, str):
            bad("prompt", "must be a string")
        if self.categories is not None:
            self.categories = tuple(self.categories)
            if not self.categories:
                bad("categories", "must name at least one category (or be None)")

    def _check_types(self, bad) -> None:
        """Each field has its annotated type: a --set or config-file value of the wrong kind (``lr="abc"``,
        ``k=[16]``, ``betas=5``) or a non-finite float (``lr=Infinity``, ``guidance_scale=NaN``) is a ValueError."""
        real = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731
        for f in fields(self):
            v, kind = getattr(self, f.name), _KINDS.get(f.name, type(f.default))
            if v is None and f.name in _OPTIONAL:
                continue
            if f.name == "out_dir" and isinstance(v, os.PathLike):
                v = os.fspath(v)
                setattr(self, f.name, v)
            if kind is float:
                if not real(v) or not math.isfinite(v):
                    bad(f.name, "must be a finite number")
                setattr(self, f.name, float(v))
            elif kind is int and (not real(v) or v != int(v)):
                bad(f.name, "must be an integer")
            elif kind is int:
                setattr(self, f.name, int(v))
            elif kind is bool and not isinstance(v, bool):
                bad(f.name, "must be true or false")
            elif kind is str and not isinstance(v, str):
                bad(f.name, "must be a string")
        if not isinstance(self.betas, (tuple, list)) or len(self.betas) != 2 or not all(
                real(b) and math.isfinite(b) for b in self.betas):
            bad("betas", "must be two numbers in [0, 1)")
        self.betas = tuple(float(b) for b in self.betas)
        if self.categories is not None and (isinstance(self.categories, str) or not isinstance(
                self.categories, (tuple, list)) or not all(isinstance(c, str) for c in self.categories)):
            bad("categories", "must be a list of category names (or None)")

    @property
    def torch_device(self) -> torch.device:
        """``device`` resolved: "auto" -> cuda when ``torch.cuda.is_available()``, else cpu."""
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)

    @property
    def stage1_steps(self) -> int:
        """Steps of stage 1 of the schedules (``one_stage`` keeps these schedules and only changes the shapes)."""
        return int(round(self.stage1_fraction * self.steps))

    @property
    def category_list(self) -> tuple[str, ...]:
        return self.categories if self.categories is not None else (self.category,)


# ----------------------------------------------------------------------------------------- config files and presets
PRESETS_DIR = Path(__file__).resolve().parent / "configs"  # named presets shipped with the package: <name>.json


def preset_names() -> list[str]:
    """The shipped presets: ``toy`` (how data/checkpoints were trained) and ``paper`` (the official recipe)."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.json"))


def load_config(name_or_path) -> dict:
    """A preset name (:func:`preset_names`) or a JSON file of TrainConfig fields -> ``{field: value}``.

    The file is one JSON object; keys starting with ``_`` are comments. A run folder's ``config.json`` (written by
    every run, :mod:`artdeco_lite.runlog`) is such a file. ``TrainConfig(**{**load_config("toy"), "steps": 50})``
    applies overrides on top. Unknown fields and unreadable files are one-line ValueErrors naming the file.
    """
    s = os.fspath(name_or_path)
    p = PRESETS_DIR / f"{s}.json" if s in preset_names() else Path(s).expanduser()
    if not p.is_file():
        raise FileNotFoundError(f"config {s!r} not found: give a JSON file or a preset name ({', '.join(preset_names())})")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{p} is not a readable JSON config ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p} must hold one JSON object of TrainConfig fields; got {type(data).__name__}")
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(k for k in data if not k.startswith("_") and k not in known)
    if unknown:
        raise ValueError(f"{p}: unknown TrainConfig field(s) {unknown}")
    return {k: v for k, v in data.items() if not k.startswith("_")}
