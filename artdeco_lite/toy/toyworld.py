"""The toy world: styled coarse shapes rendered from MVDream-style 4-view camera groups.

It replaces the image data MVDream was trained on (Objaverse renders + LAION): the toy multi-view prior
(:mod:`artdeco_lite.toy.toy_prior`) is trained on it, and the judge (:mod:`artdeco_lite.toy.judge`) that scores the
detailizer is trained on it. One *group* = one coarse shape (from the category's train or test split,
augmented by a random rotation about z and a mirror), detailed in one style (:mod:`artdeco_lite.toy.styles`),
rendered with the project renderer (:func:`artdeco_lite.render.render`, no shading, like the official
albedo-only renders) from one random camera group (:func:`artdeco_lite.cameras.sample_camera_group`) at
``render_res`` and area-downsampled to ``size`` (anti-aliasing; ``Guidance.encode_images`` does the same),
on white (half the groups, like the trainer's renders) or on one random uniform colour per view.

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
from ..cameras import sample_camera_group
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


@dataclass
class ToyWorld:
    """A rendered toy world. ``G`` groups of ``V = 4`` views.

    images : (G, V, S, S, 3) uint8 (composited on the background); opacity : (G, V, S, S) uint8 (alpha x 255,
    for re-compositing on another background); c2w : (G, V, 4, 4) float32 (OpenGL, :mod:`artdeco_lite.cameras`);
    fovy : (G, V) float32 radians; prompts, styles, categories : (G,) str (category = the shape's real
    category, also for "piece of furniture" prompts); coarse : (G, k, k, k) bool (after augmentation).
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

    def __len__(self) -> int:
        return len(self.images)

    def images_float(self, idx=slice(None)) -> torch.Tensor:
        """Images as float in [0, 1], model layout (G', V, 3, S, S)."""
        return torch.from_numpy(self.images[idx]).permute(0, 1, 4, 2, 3).float() / 255.0


def augment_coarse(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random rotation by a multiple of 90 deg about z (up) and a random mirror in y (DECOLLAGE-style
    rotation augmentation, reference notes). Keeps the shape standing on z = 0. (k, k, k) -> (k, k, k)."""
    v = np.rot90(v, k=int(rng.integers(4)), axes=(0, 1))
    if rng.random() < 0.5:
        v = v[:, ::-1]
    return np.ascontiguousarray(v)


def render_styled(density: np.ndarray, albedo: np.ndarray, cameras, generator: torch.Generator,
                  size: int = 32, render_res: int = 64, n_samples: int = 64,
                  background="random") -> tuple[torch.Tensor, torch.Tensor]:
    """Render one styled shape from ``cameras`` and area-downsample.

    Returns rgb (V, 3, size, size) and opacity (V, 1, size, size), both in [0, 1].
    """
    with torch.no_grad():
        out = render(density, albedo, cameras, render_res, render_res, n_samples=n_samples,
                     background=background, generator=generator, skip_empty=False)  # dense (as the shipped data)
    rgb, opacity = out.rgb, out.opacity
    if render_res != size:
        rgb = F.interpolate(rgb, size=(size, size), mode="area")
        opacity = F.interpolate(opacity, size=(size, size), mode="area")
    return rgb.clamp(0, 1), opacity.clamp(0, 1)


def _coarse_pool(category: str, k: int, split: str) -> np.ndarray:
    from .datasets import load_coarse_dataset  # helper A's dataset (train/test splits of coarse shapes)

    pool = np.asarray(load_coarse_dataset(category, k=k, split=split)).astype(bool)
    if pool.ndim != 4 or len(pool) == 0:
        raise ValueError(f"load_coarse_dataset({category!r}, split={split!r}) gave shape {pool.shape}")
    return pool


def make_toy_world(cfg: ToyWorldConfig = ToyWorldConfig(), progress: bool = False) -> ToyWorld:
    """Render the toy world: ``groups_per_prompt`` groups for each of the 48 prompts of :func:`all_prompts`
    (or of the ``cfg.styles`` x ``cfg.categories`` subset).

    Style x category prompts get freshly rendered groups; each "a {style} piece of furniture" prompt reuses
    ``groups_per_prompt`` of that style's chair and table groups (half each), relabelled.
    """
    if cfg.groups_per_prompt < 2:
        raise ValueError(f"groups_per_prompt must be >= 2; got {cfg.groups_per_prompt}")
    rng = np.random.default_rng([cfg.seed, 0 if cfg.split == "train" else 1])
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    bad = [s for s in cfg.styles if s not in ALL_STYLES] + [c for c in cfg.categories if c not in CATEGORIES]
    if bad or not cfg.styles or not cfg.categories:
        raise ValueError(f"styles/categories must be non-empty subsets of {ALL_STYLES} / {CATEGORIES}; bad: {bad}")
    pools = {c: _coarse_pool(c, cfg.k, cfg.split) for c in cfg.categories}
    rec = {n: [] for n in ("images", "opacity", "c2w", "fovy", "prompts", "styles", "categories", "coarse")}
    t0 = time.time()
    combos = [(s, c) for s in cfg.styles for c in cfg.categories]
    it = combos
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(combos, desc=f"toy world ({cfg.split})")
    for style, cat in it:
        for _ in range(cfg.groups_per_prompt):
            v = augment_coarse(pools[cat][rng.integers(len(pools[cat]))], rng)
            dens, alb = apply_style(style, v, cfg.factor, seed=int(rng.integers(2**31)))
            cams = sample_camera_group(gen, n_views=4, **cfg.camera)
            white = float(torch.rand((), generator=gen)) < cfg.white_background_p
            bg = torch.ones(3) if white else torch.rand(4, 3, generator=gen)
            rgb, alpha = render_styled(dens, alb, cams, gen, cfg.size, cfg.render_res, cfg.n_samples, bg)
            rec["images"].append((rgb.permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8))
            rec["opacity"].append((alpha[:, 0].numpy() * 255 + 0.5).astype(np.uint8))
            rec["c2w"].append(cams.c2w.numpy().astype(np.float32))
            rec["fovy"].append(cams.fovy.numpy().astype(np.float32))
            # distractors (judge-only) have no prompt in the vocabulary: a plain label, never tokenized
            rec["prompts"].append(make_prompt(style, cat) if style in STYLES else f"a {style} {cat}")
            rec["styles"].append(style)
            rec["categories"].append(cat)
            rec["coarse"].append(v)
    # cross-category prompts: relabel a random half-chair / half-table subset of the style's groups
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
    meta = dict(config=asdict(cfg), seconds=round(time.time() - t0, 1), groups=len(rec["images"]),
                rendered_groups=len(combos) * cfg.groups_per_prompt)
    return ToyWorld(**{n: np.stack(rec[n]) for n in _ARRAYS + ("coarse",)}, meta=meta)


def save_toy_world(world: ToyWorld, path) -> Path:
    """Write ``world`` to an ``.npz`` file (coarse grids bit-packed). Returns the path."""
    return atomic_savez(path, **{n: getattr(world, n) for n in _ARRAYS},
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
    return ToyWorld(**{n: z[n] for n in _ARRAYS}, coarse=coarse, meta=json.loads(str(z["meta"])))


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
