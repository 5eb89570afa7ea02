"""The configuration of a training run (:func:`artdeco_lite.train.train_detailizer`), in sections owned where read.

``TrainConfig`` holds the run (data, curriculum, rendering, system) and four sections, each owned by the module
that reads it:

* ``detailizer``: :class:`artdeco_lite.networks.DetailizerConfig` (§3.1, the networks and their heads);
* ``sds``: :class:`artdeco_lite.losses.SDSConfig` (Eq. (1));
* ``mask_loss``: :class:`artdeco_lite.losses.MaskLossConfig` (Eq. (2), lambda_reg of Eq. (3));
* ``optim``: :class:`OptimConfig` (AdamW).

**Defaults = the paper's method** (the official code where the paper is silent) **at a CPU scale**: the fields
marked SCALE (:data:`SCALE_FIELDS`) stay laptop-sized; ``configs/paper.json`` sets them to the official scale.
The toy recipe that trained ``data/checkpoints`` is the preset ``configs/toy.json``, which lists every departure
with its reason: ``TrainConfig.preset("toy")``.

:meth:`TrainConfig.from_dict` reads nested dicts (``{"sds": {"guidance_scale": 7.5}}``), dotted keys
(``"sds.guidance_scale"``) and the flat field names of older configs and checkpoints (:data:`LEGACY_KEYS`);
:meth:`TrainConfig.to_dict` writes the nested form.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .config_checks import ANY, check_types, drop_retired, fail
from .losses import MaskLossConfig, SDSConfig
from .networks import DetailizerConfig

__all__ = ["TrainConfig", "OptimConfig", "SECTIONS", "LEGACY_KEYS", "RETIRED", "SCALE_FIELDS", "SYSTEM_FIELDS",
           "PRESETS_DIR", "preset_names", "load_config", "dotted"]


@dataclass
class OptimConfig:
    """AdamW over G_d, G_a and the position planes (:func:`artdeco_lite.train.make_optimizer`); official values but
    the SCALE lr."""

    lr: float = 1e-3  # SCALE: AdamW lr of both CNNs (official 1e-4 over 50k steps; 1e-3 for a ~800-step run)
    betas: tuple[float, float] = (0.9, 0.99)  # AdamW betas (official)
    eps: float = 1e-15  # AdamW eps (official)
    weight_decay: float = 0.01  # AdamW weight decay (torch's default, as threestudio leaves it)
    pos_grid_lr: float = 0.1  # lr of the position planes (no weight decay; only with detailizer.pos_grid > 0):
    # a grid needs a far larger lr than network weights

    def __post_init__(self):
        check_types(self)
        if len(self.betas) != 2 or not all(isinstance(b, (int, float)) and not isinstance(b, bool)
                                           and 0.0 <= b < 1.0 for b in self.betas):
            fail(self, "betas", "must be two numbers in [0, 1)")
        self.betas = tuple(float(b) for b in self.betas)
        for name in ("lr", "eps", "pos_grid_lr"):
            if not getattr(self, name) > 0:
                fail(self, name, "must be > 0")
        if not self.weight_decay >= 0:
            fail(self, "weight_decay", "must be >= 0")


SECTIONS = {"detailizer": DetailizerConfig, "sds": SDSConfig, "mask_loss": MaskLossConfig, "optim": OptimConfig}
_RENAMED = {"sds_form": "sds.form", "t_fixed": "sds.t_range", "mask_outside_weight": "mask_loss.outside_weight",
            "mask_target": "mask_loss.target"}  # flat names of configs before the sections -> the new ones
# every other section field also answers to its bare name (``--set guidance_scale=7.5``); old configs' pos_grid_mode
# goes to its section, which drops it (DetailizerConfig.from_dict)
LEGACY_KEYS = {**{f.name: f"{s}.{f.name}" for s, c in SECTIONS.items() for f in dataclasses.fields(c)},
               **_RENAMED, "pos_grid_mode": "detailizer.pos_grid_mode"}
RETIRED = {"pos_grid_lr_end": 1.0, "target_clip": 0.0, "albedo_logit_bound": 0.0, "albedo_bound_weight": ANY,
           "stage1_sds_form": None, "albedo_lr_mult": 1.0}  # retired experiments -> their off value (drop_retired)
SCALE_FIELDS = ("k", "steps", "render_size", "n_samples", "n_groups", "detailizer.width", "optim.lr")  # CPU-sized
SYSTEM_FIELDS = ("prompt", "category", "categories", "seed", "device", "num_threads", "bf16", "preview_every",
                 "checkpoint_every", "out_dir", "tensorboard")  # what and where, not the method
_KINDS = {"num_threads": int, "bf16": bool, "out_dir": str, "categories": tuple, "tensorboard": bool}
_OPTIONAL = tuple(_KINDS)  # None allowed


@dataclass
class TrainConfig:
    """Everything a training run depends on (the checkpoint stores it; resuming checks it)."""

    prompt: str = "a wooden chair"  # text prompt y (the toy prior knows a small vocabulary)
    category: str = "chair"  # shape category of the coarse training set (paper §3.3)
    categories: tuple[str, ...] | None = None  # several categories, one style (paper Fig. 1 "furniture"); overrides
    k: int = 16  # SCALE: coarse resolution (paper 32)
    steps: int = 800  # SCALE: both stages (official 50k)
    stage1_fraction: float = 0.3  # stage-1 share of the steps (official 15k of 50k)
    one_stage: bool = False  # ablation (Fig. "ablation_initialization"): whole set from step 0, same schedules
    render_size: int = 64  # SCALE: H = W of the renders (official 64 -> 128 -> 256); the prior resizes
    n_samples: int = 64  # SCALE: samples per ray through the [-1,1]^3 box (official ~2.3 per 128^3 voxel: 256)
    n_groups: int = 1  # SCALE: camera groups of num_views views per step (official batch 8 = 2 groups of 4)
    zoom_p: float = 0.0  # DEPARTURE, 0 = off = the paper: probability that a step's camera group is a
    # zoom-in group (cameras.sample_zoom_group: 2-3x narrower fovy around a random surface voxel of the coarse
    # shape), so the prior's 32 px see the fine voxels its 2x2-averaged full views hide; needs a prior with a view
    # condition (the toy prior v2)
    zoom_range: tuple[float, float] = (2.0, 3.0)  # zoom factor range of those groups (tan(fovy / 2) / z)
    random_background_p: float = 0.5  # probability of one random background colour per step, else white (official)
    seed: int = 0  # seeds the run's generator (cameras, shapes, jitter, t, noise) and the network init
    device: str = "cpu"  # "cpu", "cuda[:i]" or "auto" (CUDA where torch sees a GPU, else the CPU; see torch_device)
    num_threads: int | None = 1  # torch CPU threads during the run (None: torch's setting). A fixed count makes
    # runs repeatable (bit-identical resume needs one); on a busy 2-core machine 1 thread was 14x faster than 2
    bf16: bool | None = None  # bf16 autocast + channels_last_3d for the CNNs (fp32 render and losses); None: auto,
    # on where the CPU has native bf16 (AVX512-BF16/AMX, see fastpath) or on CUDA; ~2x faster per step there
    preview_every: int = 0  # write out_dir/preview_XXXXXX.png every N steps (0: only at the end)
    checkpoint_every: int = 50  # write out_dir/checkpoint.pt every N steps (0: only at the end)
    out_dir: str | None = None  # previews, checkpoint.pt, detailizer.pt, config.json, metrics.jsonl (runlog);
    # None: write nothing (no resume, no log)
    tensorboard: bool | None = None  # TensorBoard events in out_dir/tb: None = where `tensorboard` is installed
    detailizer: DetailizerConfig = field(default_factory=DetailizerConfig)  # §3.1: G_d, G_a and their heads
    sds: SDSConfig = field(default_factory=SDSConfig)  # Eq. (1)
    mask_loss: MaskLossConfig = field(default_factory=MaskLossConfig)  # Eq. (2) and lambda_reg of Eq. (3)
    optim: OptimConfig = field(default_factory=OptimConfig)  # AdamW

    def __post_init__(self) -> None:
        for name, cls in SECTIONS.items():  # a dict (e.g. from JSON) becomes its section
            if isinstance(getattr(self, name), dict):
                setattr(self, name, _section(name, getattr(self, name)))
            elif not isinstance(getattr(self, name), cls):
                fail(self, name, f"must be a {cls.__name__}")
        check_types(self, _KINDS, _OPTIONAL)  # first: the range checks below compare numbers
        self._check_run()
        self._check_system()

    def _check_run(self) -> None:
        for name in ("k", "steps", "render_size", "n_samples", "n_groups"):
            if getattr(self, name) < 1:
                fail(self, name, "must be a positive integer")
        if self.k < 4:
            fail(self, "k", "must be >= 4")
        if self.render_size < 8:
            fail(self, "render_size", "must be >= 8 pixels")
        if not 0.0 <= self.stage1_fraction <= 1.0:
            fail(self, "stage1_fraction", "must lie in [0, 1]")
        if not 0.0 <= self.random_background_p <= 1.0:
            fail(self, "random_background_p", "must lie in [0, 1]")
        if not 0.0 <= self.zoom_p <= 1.0:
            fail(self, "zoom_p", "must lie in [0, 1] (0 = off, the paper)")
        self.zoom_range = tuple(self.zoom_range)
        if len(self.zoom_range) != 2 or not all(isinstance(z, (int, float)) for z in self.zoom_range) or \
                not 1.0 <= self.zoom_range[0] <= self.zoom_range[1]:
            fail(self, "zoom_range", "must be two numbers 1 <= low <= high")
        self.zoom_range = tuple(float(z) for z in self.zoom_range)
        if self.categories is not None:
            if not self.categories or not all(isinstance(c, str) for c in self.categories):
                fail(self, "categories", "must be a list of category names, at least one (or None)")

    def _check_system(self) -> None:
        if not (self.device in ("cpu", "auto") or self.device.startswith("cuda")):
            fail(self, "device", 'must be "cpu", "cuda[:i]" or "auto"')
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            fail(self, "device", "asks for CUDA but torch.cuda.is_available() is False")
        if self.num_threads is not None and self.num_threads < 1:
            fail(self, "num_threads", "must be a positive integer or None")
        for name in ("preview_every", "checkpoint_every"):
            if getattr(self, name) < 0:
                fail(self, name, "must be a non-negative integer")

    # ------------------------------------------------------------------ reading and writing
    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """A config from nested sections, dotted keys and/or the flat names of older configs (:data:`LEGACY_KEYS`),
        later keys winning; retired experiment keys only at their off value (:data:`RETIRED`). Missing fields
        take the defaults. Unknown keys and bad values are one-line ValueErrors."""
        top, parts = {}, {name: {} for name in SECTIONS}
        for key, value in dotted(d).items():
            section, _, name = key.rpartition(".")
            (parts[section] if section else top)[name] = value
        return cls(**top, **{name: _section(name, values) for name, values in parts.items()})

    def to_dict(self) -> dict:
        """The nested dict of every field (JSON-able; :meth:`from_dict` reads it back)."""
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "TrainConfig":
        """A copy with ``changes`` applied; keys as in :meth:`from_dict` (``replace(guidance_scale=7.5)``,
        ``replace(**{"sds.guidance_scale": 7.5})``, ``replace(sds={"form": "x0"})``)."""
        return TrainConfig.from_dict({**dotted(self.to_dict()), **dotted(changes)})

    @classmethod
    def preset(cls, name: str = "toy", **overrides) -> "TrainConfig":
        """The named preset (:func:`preset_names`: ``toy`` trained data/checkpoints, ``paper`` the official scale) or
        a JSON config file, with ``overrides`` (keys as in :meth:`from_dict`) on top."""
        return cls.from_dict({**dotted(load_config(name)), **dotted(overrides)})

    @classmethod
    def accepts(cls, key: str) -> bool:
        """Whether ``key`` names a field (top-level, dotted ``section.field`` or a legacy flat name)."""
        try:
            dotted({key: None})
        except ValueError:
            return False
        return True

    # ------------------------------------------------------------------ derived values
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


def _section(name: str, values: dict):
    cls = SECTIONS[name]
    return cls.from_dict(values) if hasattr(cls, "from_dict") else cls(**values)


_TOP = {f.name for f in dataclasses.fields(TrainConfig)} - set(SECTIONS)


def dotted(d: dict) -> dict:
    """Any accepted config dict -> ``{"field" or "section.field": value}`` in order; ``_`` keys (comments) and
    retired keys at their off value are dropped. Raises ValueError on unknown keys and on-valued retired ones."""
    out, unknown = {}, []
    for key, value in drop_retired(dict(d), RETIRED, "TrainConfig").items():
        if key.startswith("_"):
            continue
        if key in SECTIONS and isinstance(value, dict):
            for sub, v in value.items():
                if sub.startswith("_"):
                    continue
                if sub in {f.name for f in dataclasses.fields(SECTIONS[key])} or sub in getattr(
                        SECTIONS[key], "RETIRED", {}):
                    out[f"{key}.{sub}"] = v
                else:
                    unknown.append(f"{key}.{sub}")
        elif key in SECTIONS and dataclasses.is_dataclass(value):
            out.update(dotted({key: dataclasses.asdict(value)}))
        elif key in _TOP:
            out[key] = value
        elif "." in key and key.partition(".")[0] in SECTIONS:
            out.update(dotted({key.partition(".")[0]: {key.partition(".")[2]: value}}))
        elif key in LEGACY_KEYS:
            out[LEGACY_KEYS[key]] = value
        else:
            unknown.append(key)
    if unknown:
        raise ValueError(f"unknown TrainConfig field(s) {unknown}")
    return out


# ----------------------------------------------------------------------------------------- config files and presets
PRESETS_DIR = Path(__file__).resolve().parent / "configs"  # named presets shipped with the package: <name>.json


def preset_names() -> list[str]:
    """The shipped presets: ``toy`` (how data/checkpoints were trained), ``toy_v2`` (toy + the geometry-v2 fields,
    for the next retrain with the toy prior v2) and ``paper`` (the official scale)."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.json"))


def load_config(name_or_path, _seen: tuple = ()) -> dict:
    """A preset name (:func:`preset_names`) or a JSON file of TrainConfig fields -> the dict, comments dropped.

    The file is one JSON object, nested by section or flat (the older form); keys starting with ``_`` are
    comments. A run folder's ``config.json`` (written by every run, :mod:`artdeco_lite.runlog`) is such a file.
    ``TrainConfig.preset("toy", steps=50)`` applies overrides on top. A file with ``"extends": "<preset or file>"``
    is that config with the file's fields on top, section by section (``configs/toy_v2.json`` extends ``toy``).
    Unknown fields and unreadable files are one-line ValueErrors naming the file.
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
    base = data.pop("extends", None)
    try:
        dotted(data)
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None
    own = {k: ({s: x for s, x in v.items() if not s.startswith("_")} if isinstance(v, dict) else v)
           for k, v in data.items() if not k.startswith("_")}
    if base is None:
        return own
    if not isinstance(base, str) or p.resolve() in _seen:
        raise ValueError(f"{p}: 'extends' must name another preset or JSON file, without a loop; got {base!r}")
    parent = load_config(base if base in preset_names() else p.parent / base, _seen + (p.resolve(),))
    return {**parent, **{k: ({**parent[k], **v} if isinstance(v, dict) and isinstance(parent.get(k), dict) else v)
                         for k, v in own.items()}}
