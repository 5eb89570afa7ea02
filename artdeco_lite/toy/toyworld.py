"""The toy world: styled coarse shapes rendered from MVDream-style 4-view camera groups.

It replaces the image data MVDream was trained on (Objaverse renders + LAION): the toy multi-view prior
(:mod:`artdeco_lite.toy.toy_prior`) is trained on it, and the judge (:mod:`artdeco_lite.toy.judge`) that scores the
detailizer is trained on it. One *group* = one coarse shape (from the category's train or test split,
augmented by a random rotation about z and a mirror), detailed in one style (:mod:`artdeco_lite.toy.styles`),
rendered with the project renderer (:func:`artdeco_lite.render.render`, no shading, like the official
albedo-only renders) from one random camera group (:func:`artdeco_lite.cameras.sample_camera_group`) at
``render_res`` and area-downsampled to ``size`` (anti-aliasing; ``Guidance.encode_images`` does the same),
on white (half the groups, like the trainer's renders) or on one random uniform colour per view.

**Version 2** (``ToyWorldConfig(version=2)``, DEPARTURE: the prior must see the geometry and the fine
scale the albedo-only 32 px renders hide). Every group is also rendered as a **camera-space normal map** from the
same truth density with the renderer's normals (``render(..., normals=True)``: n = -grad sigma, (n + 1) / 2, on
white), and each style x category gets ``zoom_groups_per_prompt`` extra **zoom-in groups**
(:func:`artdeco_lite.cameras.sample_zoom_group`: 2-3x narrower fovy around a random surface voxel of the coarse
shape; the look-at point is stored for the prior's view condition). Version 1 (the default) is what the shipped
prior was trained on and renders exactly as before (same draws, same arrays).

This module also re-exports the styles and the prompt/tokenizer API, so ``artdeco_lite.toy.toyworld`` is the
one import for everything about the toy world.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..checkpointing import atomic_savez  # never a partial file (temporary file + os.replace)
from ..cameras import sample_camera_group, sample_zoom_group, surface_points
from ..render import render
from .shapes import CATEGORIES
from .styles import (ALL_STYLES, DENSITY, DISTRACTOR_STYLES, GEOMETRY_STYLES, STYLE_INFO, STYLES,  # noqa: F401
                     apply_style, style_palette)
from .text import (CATEGORY_GROUPS, VOCAB, Tokenizer, all_prompts, make_prompt, parse_prompt,  # noqa: F401
                   prompt_categories)

__all__ = ["STYLES", "STYLE_INFO", "GEOMETRY_STYLES", "apply_style", "style_palette", "VOCAB", "Tokenizer",
           "all_prompts", "make_prompt", "parse_prompt", "prompt_categories", "ToyWorldConfig", "ToyWorld",
           "augment_coarse", "render_styled", "make_toy_world", "save_toy_world", "load_toy_world",
           "style_swatches"]

DEFAULT_DIR = "outputs/toyworld"
_ARRAYS = ("images", "opacity", "c2w", "fovy", "prompts", "styles", "categories")  # stored as-is (coarse: packed)
_V2_ARRAYS = ("normals", "look_at", "zoomed")  # version 2 only
_V2_FIELDS = {"version": 1, "zoom_groups_per_prompt": 0, "zoom_range": (2.0, 3.0)}  # their v1 values


@dataclass
class ToyWorldConfig:
    groups_per_prompt: int = 60  # camera groups per prompt (48 prompts; furniture prompts reuse chair/table renders)
    k: int = 16  # coarse resolution (toy config)
    factor: int = 4  # styles detail k^3 -> (factor k)^3 = 64^3
    size: int = 32  # stored image side (the toy prior's resolution)
    render_res: int = 48  # render side before area downsampling to `size` (48 ~ 64 visually, half the cost)
    n_samples: int = 64  # ray samples across the [-1, 1]^3 box (~1 per fine voxel at 64^3)
    split: str = "train"  # coarse-shape split: "train" (prior / judge training) or "test" (held out)
    seed: int = 0  # seeds shape choice, augmentation, style phases, cameras and backgrounds
    white_background_p: float = 0.5  # share of groups on white (like the trainer); others: random colour per view
    camera: dict = field(default_factory=dict)  # extra kwargs for sample_camera_group (default = official)
    styles: tuple = STYLES  # subset of ALL_STYLES to render (default: the prior's 8; the judge adds DISTRACTOR_STYLES)
    categories: tuple = CATEGORIES  # subset of categories to render (default: all)
    version: int = 1  # 1: albedo renders (the shipped prior's data); 2: + normal maps and zoom-in groups
    zoom_groups_per_prompt: int = 0  # v2: extra zoom-in groups per style x category (a v2 world's fine scale)
    zoom_range: tuple = (2.0, 3.0)  # v2: zoom factor range (tan(fovy / 2) divided by z ~ U(range))

    def __post_init__(self):
        self.zoom_range = tuple(float(z) for z in self.zoom_range)
        if self.version not in (1, 2):
            raise ValueError(f"version must be 1 or 2; got {self.version}")
        if self.version == 1 and self.zoom_groups_per_prompt:
            raise ValueError("zoom-in groups are version 2: set version=2 or zoom_groups_per_prompt=0")
        if self.zoom_groups_per_prompt < 0 or len(self.zoom_range) != 2 or not 1.0 <= self.zoom_range[0] <= \
                self.zoom_range[1]:
            raise ValueError(f"need zoom_groups_per_prompt >= 0 and 1 <= zoom_range[0] <= zoom_range[1]; got "
                             f"{self.zoom_groups_per_prompt}, {self.zoom_range}")

    def to_dict(self) -> dict:
        """The fields as a dict, without the version-2 fields in a version-1 config (its meta stays as before)."""
        d = asdict(self)
        return {k: v for k, v in d.items() if k not in _V2_FIELDS} if self.version == 1 else d


@dataclass
class ToyWorld:
    """A rendered toy world. ``G`` groups of ``V = 4`` views.

    images : (G, V, S, S, 3) uint8 (composited on the background); opacity : (G, V, S, S) uint8 (alpha x 255,
    for re-compositing on another background); c2w : (G, V, 4, 4) float32 (OpenGL, :mod:`artdeco_lite.cameras`);
    fovy : (G, V) float32 radians; prompts, styles, categories : (G,) str (category = the shape's real
    category, also for "piece of furniture" prompts); coarse : (G, k, k, k) bool (after augmentation).
    Version 2 only (else None): normals (G, V, S, S, 3) uint8, the camera-space normal maps (n + 1) / 2 x 255 on
    white; look_at (G, V, 3) float32, the point each view looks at (0 but in zoom-in groups); zoomed (G,) bool,
    whether the group is a zoom-in group.
    """

    images: np.ndarray
    opacity: np.ndarray
    c2w: np.ndarray
    fovy: np.ndarray
    prompts: np.ndarray
    styles: np.ndarray
    categories: np.ndarray
    coarse: np.ndarray
    meta: dict = field(default_factory=dict)
    normals: np.ndarray | None = None
    look_at: np.ndarray | None = None
    zoomed: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.images)

    def images_float(self, idx=slice(None)) -> torch.Tensor:
        """Images as float in [0, 1], model layout (G', V, 3, S, S)."""
        return torch.from_numpy(self.images[idx]).permute(0, 1, 4, 2, 3).float() / 255.0

    def normals_float(self, idx=slice(None)) -> torch.Tensor:
        """Normal maps as float in [0, 1], model layout (G', V, 3, S, S) (version 2 worlds only)."""
        if self.normals is None:
            raise ValueError("this toy world has no normal maps (version 1); make one with version=2")
        return torch.from_numpy(self.normals[idx]).permute(0, 1, 4, 2, 3).float() / 255.0


def augment_coarse(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random rotation by a multiple of 90 deg about z (up) and a random mirror in y (DECOLLAGE-style
    rotation augmentation, reference notes). Keeps the shape standing on z = 0. (k, k, k) -> (k, k, k)."""
    v = np.rot90(v, k=int(rng.integers(4)), axes=(0, 1))
    if rng.random() < 0.5:
        v = v[:, ::-1]
    return np.ascontiguousarray(v)


def render_styled(density: np.ndarray, albedo: np.ndarray, cameras, generator: torch.Generator,
                  size: int = 32, render_res: int = 64, n_samples: int = 64,
                  background="random", normals: bool = False) -> tuple[torch.Tensor, ...]:
    """Render one styled shape from ``cameras`` and area-downsample.

    Returns rgb (V, 3, size, size) and opacity (V, 1, size, size), both in [0, 1]; with ``normals`` also the
    camera-space normal map (V, 3, size, size) in [0, 1] on white (the renderer's ``normals=True``).
    """
    with torch.no_grad():
        out = render(density, albedo, cameras, render_res, render_res, n_samples=n_samples,
                     background=background, generator=generator, skip_empty=False,  # dense (as the shipped data)
                     normals=normals)
    maps = (out.rgb, out.opacity) + ((out.normal,) if normals else ())
    if render_res != size:
        maps = tuple(F.interpolate(m, size=(size, size), mode="area") for m in maps)
    return tuple(m.clamp(0, 1) for m in maps)


def _coarse_pool(category: str, k: int, split: str) -> np.ndarray:
    from .datasets import load_coarse_dataset  # helper A's dataset (train/test splits of coarse shapes)

    pool = np.asarray(load_coarse_dataset(category, k=k, split=split)).astype(bool)
    if pool.ndim != 4 or len(pool) == 0:
        raise ValueError(f"load_coarse_dataset({category!r}, split={split!r}) gave shape {pool.shape}")
    return pool


def _to_uint8(x: torch.Tensor) -> np.ndarray:
    """(V, C, S, S) in [0, 1] -> (V, S, S, C) uint8 (C = 1: (V, S, S))."""
    a = (x.permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8)
    return a[..., 0] if a.shape[-1] == 1 else a


def _render_group(cfg: ToyWorldConfig, style: str, cat: str, pool: np.ndarray, rng: np.random.Generator,
                  gen: torch.Generator, zoom: bool) -> dict:
    """One group's records: a random augmented shape of ``pool`` in ``style``, one camera group (a zoom-in group
    around a random coarse surface voxel if ``zoom``), the background, the renders."""
    v = augment_coarse(pool[rng.integers(len(pool))], rng)
    dens, alb = apply_style(style, v, cfg.factor, seed=int(rng.integers(2**31)))
    if zoom:
        pts = surface_points(torch.from_numpy(v))
        cams = sample_zoom_group(gen, pts[int(torch.randint(len(pts), (), generator=gen))], 4, cfg.zoom_range,
                                 **cfg.camera)
    else:
        cams = sample_camera_group(gen, n_views=4, **cfg.camera)
    white = float(torch.rand((), generator=gen)) < cfg.white_background_p
    bg = torch.ones(3) if white else torch.rand(4, 3, generator=gen)
    maps = render_styled(dens, alb, cams, gen, cfg.size, cfg.render_res, cfg.n_samples, bg, normals=cfg.version >= 2)
    rec = dict(images=_to_uint8(maps[0]), opacity=_to_uint8(maps[1]), c2w=cams.c2w.numpy().astype(np.float32),
               fovy=cams.fovy.numpy().astype(np.float32), styles=style, categories=cat, coarse=v,
               # distractors (judge-only) have no prompt in the vocabulary: a plain label, never tokenized
               prompts=make_prompt(style, cat) if style in STYLES else f"a {style} {cat}")
    if cfg.version >= 2:
        rec.update(normals=_to_uint8(maps[2]), look_at=cams.targets.numpy().astype(np.float32), zoomed=zoom)
    return rec


def _relabel_furniture(rec: dict, cfg: ToyWorldConfig, rng: np.random.Generator) -> None:
    """Cross-category prompts: append, relabelled, a random half-chair / half-table subset of each style's groups."""
    base = {n: list(a) for n, a in rec.items()}
    for group, members in CATEGORY_GROUPS.items():
        if not set(members) <= set(cfg.categories):
            continue
        for style in (s for s in cfg.styles if s in STYLES):
            picks = []
            for j, cat in enumerate(members):
                n_take = cfg.groups_per_prompt // len(members) + (j < cfg.groups_per_prompt % len(members))
                idx = [i for i, (s, c) in enumerate(zip(base["styles"], base["categories"])) if s == style and c == cat]
                picks += list(rng.choice(idx, size=min(n_take, len(idx)), replace=False))
            for i in picks:
                for n in rec:
                    rec[n].append(base[n][i])
                rec["prompts"][-1] = make_prompt(style, group)


def make_toy_world(cfg: ToyWorldConfig = ToyWorldConfig(), progress: bool = False) -> ToyWorld:
    """Render the toy world: ``groups_per_prompt`` groups for each of the 48 prompts of :func:`all_prompts`
    (or of the ``cfg.styles`` x ``cfg.categories`` subset), plus ``zoom_groups_per_prompt`` zoom-in groups (v2).

    Style x category prompts get freshly rendered groups; each "a {style} piece of furniture" prompt reuses
    ``groups_per_prompt`` of that style's chair and table groups (half each, zoom-in groups among them), relabelled.
    """
    if cfg.groups_per_prompt < 2:
        raise ValueError(f"groups_per_prompt must be >= 2; got {cfg.groups_per_prompt}")
    rng = np.random.default_rng([cfg.seed, 0 if cfg.split == "train" else 1])
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    bad = [s for s in cfg.styles if s not in ALL_STYLES] + [c for c in cfg.categories if c not in CATEGORIES]
    if bad or not cfg.styles or not cfg.categories:
        raise ValueError(f"styles/categories must be non-empty subsets of {ALL_STYLES} / {CATEGORIES}; bad: {bad}")
    pools = {c: _coarse_pool(c, cfg.k, cfg.split) for c in cfg.categories}
    names = _ARRAYS + ("coarse",) + (_V2_ARRAYS if cfg.version >= 2 else ())
    rec = {n: [] for n in names}
    t0 = time.time()
    combos = [(s, c) for s in cfg.styles for c in cfg.categories]
    it = combos
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(combos, desc=f"toy world ({cfg.split})")
    for style, cat in it:
        for g in range(cfg.groups_per_prompt + cfg.zoom_groups_per_prompt):
            one = _render_group(cfg, style, cat, pools[cat], rng, gen, zoom=g >= cfg.groups_per_prompt)
            for n in names:
                rec[n].append(one[n])
    _relabel_furniture(rec, cfg, rng)
    meta = dict(config=cfg.to_dict(), seconds=round(time.time() - t0, 1), groups=len(rec["images"]),
                rendered_groups=len(combos) * (cfg.groups_per_prompt + cfg.zoom_groups_per_prompt))
    return ToyWorld(**{n: np.stack(rec[n]) for n in names}, meta=meta)


def save_toy_world(world: ToyWorld, path) -> Path:
    """Write ``world`` to an ``.npz`` file (coarse grids bit-packed). Returns the path."""
    v2 = {n: getattr(world, n) for n in _V2_ARRAYS if getattr(world, n) is not None}
    return atomic_savez(path, **{n: getattr(world, n) for n in _ARRAYS}, **v2,
                        coarse=np.packbits(world.coarse.reshape(len(world), -1), axis=1),
                        k=np.int64(world.coarse.shape[-1]), meta=json.dumps(world.meta))


def load_toy_world(path=DEFAULT_DIR, split: str = "train") -> ToyWorld:
    """Load a toy world written by ``scripts/make_toy_world.py``.

    ``path`` is an ``.npz`` file, or the output directory (then ``{path}/{split}.npz`` is read;
    ``split`` is "train" or "heldout").
    """
    if split not in ("train", "heldout"):
        raise ValueError(f"split must be 'train' or 'heldout'; got {split!r}")
    p = Path(path)
    out_dir = p.parent if p.suffix == ".npz" else p
    if p.suffix != ".npz":
        p = p / f"{split}.npz"
    if not p.exists():
        raise FileNotFoundError(f"no toy world at {p}; generate it with "
                                f"`python scripts/make_toy_world.py --seed 0 --out {out_dir}`")
    z = np.load(p, allow_pickle=False)
    k = int(z["k"])
    coarse = np.unpackbits(z["coarse"], axis=1, count=k**3).reshape(-1, k, k, k).astype(bool)
    v2 = {n: z[n] for n in _V2_ARRAYS if n in z.files}  # version 2 worlds
    return ToyWorld(**{n: z[n] for n in _ARRAYS}, coarse=coarse, meta=json.loads(str(z["meta"])), **v2)


def style_swatches(coarse=None, factor: int = 4, size: int = 64, seed: int = 0, elevation: float = 20.0,
                   azimuth: float = 30.0) -> dict[str, np.ndarray]:
    """One render per style of a shape (default: a 4x4x4-voxel cube in a 8^3 grid), for galleries.

    Returns ``{style: (size, size, 3) float in [0, 1]}`` on a white background.
    """
    from ..cameras import cameras_from_spherical

    if coarse is None:
        coarse = np.zeros((8, 8, 8), bool)
        coarse[2:6, 2:6, 2:6] = True
    cams = cameras_from_spherical(elevation, azimuth, 3.0, 40.0)
    gen = torch.Generator().manual_seed(seed)
    out = {}
    for s in STYLES:
        d, a = apply_style(s, coarse, factor, seed)
        out[s] = render_styled(d, a, cams, gen, size, size, 96, background=None)[0][0].permute(1, 2, 0).numpy()
    return out
