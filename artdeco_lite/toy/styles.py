"""Procedural styles of the toy world: a coarse voxel shape -> a detailed, textured high-resolution shape.

Real ART-DECO distils "style" from MVDream, which learned it from Objaverse. Here the toy multi-view prior
(:mod:`artdeco_lite.toy.toy_prior`) learns it from renders of shapes detailed by the rules below, so the rules
*are* the ground truth of what "a brick chair" looks like in this toy world.

Every style maps a coarse occupancy ``v`` (k, k, k) to ``(density (K, K, K), albedo (K, K, K, 3))`` with
``K = factor * k`` (project convention, :mod:`artdeco_lite.voxels`):

* **density** is ``DENSITY`` (= 50, in 1/length units; opaque at 64^3 and above the paper's occupancy
  threshold 30) inside the detailed shape and 0 outside;
* the detailed shape is obtained by *carving only* (grooves, rounded edges, pits between bumps), so it lies
  inside the nearest-upsampled coarse occupancy, hence inside every variant of the structure mask
  (:func:`artdeco_lite.voxels.structure_mask`, §3.1), and every coarse voxel keeps some material
  (Loose-IoU = Strict-IoU = 1 after binarising at 30 and max-pooling back to k^3);
* **albedo** is a *solid* texture (a function of the fine-voxel coordinates, defined on the whole grid),
  with a small random phase / colour jitter drawn from ``seed``; features are a few fine voxels wide
  (periods of 6-12 fine voxels = 3-6 pixels in a 32x32 render of the whole shape).

Deliberate departure: real styles are open-ended text; here there are eight closed-form styles.

**Distractor styles** (:data:`DISTRACTOR_STYLES`, judge-only): each takes the *palette* of one style and the
*pattern and geometry rule* of another ("tiled" = brick's red / cream as checkered's tiles; "mottled" =
striped's teal / orange as mossy's patches and bumps), so palette alone does not identify a style and a judge trained
with them must read texture. They are not in :data:`STYLES`, so not in the prompt vocabulary
(:mod:`artdeco_lite.toy.text`) nor in the toy prior's training data: the shipped prior is unaffected.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..voxels import upsample_nearest, validate_voxels

__all__ = ["STYLES", "STYLE_INFO", "GEOMETRY_STYLES", "DISTRACTOR_STYLES", "DISTRACTOR_INFO", "ALL_STYLES",
           "DENSITY", "apply_style", "style_palette"]

DENSITY = 50.0  # density inside the detailed shape (1/length); paper's occupancy threshold is 30

# name -> (one-line description, changes density geometry?)
STYLE_INFO: dict[str, tuple[str, bool]] = {
    "wooden": ("brown planks with dark wavy grain; 1-2 voxel grooves between planks", True),
    "marble": ("polished white stone with thin grey turbulent veins; plain geometry", False),
    "brick": ("red bricks in offset courses, light mortar joints cut in as grooves", True),
    "checkered": ("navy / cream 3D checkerboard tiles (6-voxel cells); plain geometry", False),
    "striped": ("horizontal teal / orange bands, the teal bands recessed (corrugated)", True),
    "dotted": ("pink with a lattice of white polka dots (3D balls); plain geometry", False),
    "golden": ("polished gold with darker tint at edges, strongly rounded edges and corners", True),
    "mossy": ("mottled two-tone green moss over a bumpy surface (pits between bumps)", True),
}
STYLES: tuple[str, ...] = tuple(STYLE_INFO)
GEOMETRY_STYLES: tuple[str, ...] = tuple(s for s, (_, geo) in STYLE_INFO.items() if geo)

# Judge-only palette twins: name -> (one-line description, palette of, pattern + geometry rule of).
DISTRACTOR_INFO: dict[str, tuple[str, str, str]] = {
    "tiled": ("brick's red / cream as a 3D checkerboard of tiles (6-voxel cells); plain geometry", "brick", "checkered"),
    "mottled": ("striped's teal / orange in mossy's two-tone patches over a bumpy surface", "striped", "mossy"),
}
DISTRACTOR_STYLES: tuple[str, ...] = tuple(DISTRACTOR_INFO)
ALL_STYLES: tuple[str, ...] = STYLES + DISTRACTOR_STYLES  # what apply_style accepts (and the judge knows)

# Base colours (RGB in [0, 1]); each style mixes two of them with its pattern.
_PALETTE = {
    "wooden": ((0.62, 0.40, 0.20), (0.36, 0.20, 0.08)),
    "marble": ((0.93, 0.93, 0.91), (0.42, 0.43, 0.48)),
    "brick": ((0.66, 0.17, 0.10), (0.86, 0.83, 0.76)),
    "checkered": ((0.10, 0.14, 0.45), (0.96, 0.91, 0.72)),
    "striped": ((0.05, 0.58, 0.55), (0.98, 0.55, 0.08)),
    "dotted": ((0.95, 0.42, 0.64), (1.00, 1.00, 1.00)),
    "golden": ((1.00, 0.80, 0.22), (0.55, 0.33, 0.02)),
    "mossy": ((0.20, 0.42, 0.10), (0.52, 0.70, 0.20)),
}


def _palette_and_rule(style: str) -> tuple[str, str]:
    """(palette owner, rule owner) of a style or distractor: a style is its own palette and rule."""
    _check_style(style)
    return DISTRACTOR_INFO[style][1:] if style in DISTRACTOR_INFO else (style, style)


def style_palette(style: str) -> np.ndarray:
    """The two base colours of a style (or distractor), (2, 3) float32 (e.g. for a legend)."""
    return np.asarray(_PALETTE[_palette_and_rule(style)[0]], dtype=np.float32)


def _check_style(style: str) -> None:
    if style not in ALL_STYLES:
        raise ValueError(f"unknown style {style!r}; known styles: {', '.join(STYLES)} "
                         f"(judge-only distractors: {', '.join(DISTRACTOR_STYLES)})")


# --------------------------------------------------------------------------- small voxel tools
def _erode6(a: np.ndarray) -> np.ndarray:
    """Binary erosion with the 6-neighbourhood (a voxel survives if its 6 face neighbours are set)."""
    p = np.pad(a, 1)
    return (a & p[:-2, 1:-1, 1:-1] & p[2:, 1:-1, 1:-1] & p[1:-1, :-2, 1:-1]
            & p[1:-1, 2:, 1:-1] & p[1:-1, 1:-1, :-2] & p[1:-1, 1:-1, 2:])


def _depth(a: np.ndarray, max_depth: int = 3) -> np.ndarray:
    """Layer index from the surface: 1 for surface voxels, 2 below them, ..., capped at max_depth; 0 outside."""
    d = a.astype(np.int8)
    cur = a
    for _ in range(max_depth - 1):
        cur = _erode6(cur)
        d += cur
    return d


def _carvable(a: np.ndarray) -> np.ndarray:
    """Voxels that may be carved without cutting a part: the surface layer everywhere, and the second
    layer where the part is thick (a depth-3 voxel within 2 voxels), so a 4-voxel-thick leg keeps >= 2."""
    d = _depth(a, 3)
    thick = F.max_pool3d(torch.from_numpy((d >= 3).astype(np.float32))[None, None], 5, 1, 2)[0, 0].numpy() > 0
    return (d == 1) | ((d == 2) & thick)


def _blur(a: np.ndarray, width: int) -> np.ndarray:
    """Two passes of a (width)^3 box filter (zero padding), ~ a Gaussian of sigma sqrt((width^2 - 1) / 6)."""
    t = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None, None]
    for _ in range(2):
        t = F.avg_pool3d(t, width, stride=1, padding=width // 2, count_include_pad=True)
    return t[0, 0].numpy()


def _value_noise(K: int, cell: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] with feature size ~``cell`` fine voxels, random offset. (K, K, K)."""
    n = K // cell + 3
    g = torch.from_numpy(rng.random((1, 1, n, n, n), dtype=np.float32))
    up = F.interpolate(g, size=(n * cell,) * 3, mode="trilinear", align_corners=False)[0, 0]
    o = rng.integers(0, cell, size=3)
    return up[o[0]:o[0] + K, o[1]:o[1] + K, o[2]:o[2] + K].numpy()


def _keep_every_coarse_voxel(detail: np.ndarray, occ: np.ndarray, factor: int) -> np.ndarray:
    """Restore the whole fine block of a coarse voxel that carving emptied (a guard: carving keeps >= 2
    voxels of every 4-voxel-thick part, so this only triggers on unusual thin configurations)."""
    k = occ.shape[0] // factor
    blocks = detail.reshape(k, factor, k, factor, k, factor).any(axis=(1, 3, 5))
    lost = upsample_nearest(~blocks, factor) & occ
    return detail | lost


def _mix(c0, c1, t: np.ndarray) -> np.ndarray:
    """Per-voxel blend (K, K, K, 3) = (1 - t) c0 + t c1 for a weight field t (K, K, K)."""
    c0, c1 = np.asarray(c0, np.float32), np.asarray(c1, np.float32)
    return c0 + (c1 - c0) * t[..., None].astype(np.float32)


# --------------------------------------------------------------------------- the styles
# Each rule: (occ fine bool (K,K,K), coords (3,K,K,K) float, colours c0/c1, rng) -> (shape bool, albedo).
def _wooden(occ, X, c0, c1, rng):
    a = rng.integers(0, 2)  # planks run along x or y; grain rings around that axis
    b, c = [i for i in range(3) if i != a][0], 2
    turb = _value_noise(occ.shape[0], 8, rng)
    cb, cc = rng.uniform(-40, 40, size=2)
    r = np.sqrt((X[b] - cb) ** 2 + (X[c] - cc) ** 2) + 3.0 * turb
    grain = 0.5 + 0.5 * np.cos(2 * np.pi * r / rng.uniform(5.0, 6.5))
    grain = grain**3  # thin dark lines on a lighter body
    groove = ((X[b] + rng.integers(0, 8)) % 8) < 1  # plank joints every 8 voxels
    albedo = _mix(c0, c1, np.clip(0.85 * grain + 0.6 * groove, 0, 1))
    return occ & ~(groove & _carvable(occ)), albedo


def _marble(occ, X, c0, c1, rng):
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    turb = _value_noise(occ.shape[0], 12, rng) + 0.5 * _value_noise(occ.shape[0], 5, rng)
    s = np.einsum("i,i...->...", d, X) / rng.uniform(9.0, 12.0) + 1.6 * turb
    vein = np.clip(1.0 - np.abs(np.sin(np.pi * s)) / 0.28, 0, 1)
    return occ.copy(), _mix(c0, c1, 0.9 * vein)


def _brick(occ, X, c0, c1, rng):
    h, length = 5, 10  # course height and brick length in fine voxels (+ 1-voxel mortar)
    z = X[2] + rng.integers(0, h)
    course = np.floor(z / h)
    shift = (course % 2) * (length // 2) + rng.integers(0, length)
    joint_x = ((X[0] + shift) % length) < 1
    joint_y = ((X[1] + shift) % length) < 1
    mortar = ((z % h) < 1) | joint_x | joint_y
    # per-brick colour jitter: a hash of the brick index
    bid = (course * 7919 + np.floor((X[0] + shift) / length) * 104729 + np.floor((X[1] + shift) / length) * 31)
    jitter = (np.sin(bid * 12.9898 + rng.uniform(0, 10)) * 43758.5453) % 1.0
    body = _mix(c0, np.asarray(c0) * 0.7, jitter)
    albedo = np.where(mortar[..., None], np.asarray(c1, np.float32), body)
    return occ & ~(mortar & _carvable(occ)), albedo


def _checkered(occ, X, c0, c1, rng):
    cell = 6
    o = rng.integers(0, cell, size=3)[:, None, None, None]
    parity = np.floor((X + o) / cell).sum(0) % 2
    return occ.copy(), _mix(c0, c1, parity)


def _striped(occ, X, c0, c1, rng):
    period = 8
    band = ((X[2] + rng.integers(0, period)) % period) < period // 2  # True = c0 (teal, recessed)
    albedo = _mix(c0, c1, (~band).astype(np.float32))
    return occ & ~(band & (_depth(occ, 2) == 1)), albedo


def _dotted(occ, X, c0, c1, rng):
    spacing, radius = 8, 2.4
    o = rng.uniform(0, spacing, size=3)[:, None, None, None]
    q = (X + o) % spacing - spacing / 2  # offset from the nearest lattice centre
    # stagger alternate layers so the dots do not line up into stripes
    q[0] = (X[0] + o[0, 0] + (np.floor((X[2] + o[2, 0]) / spacing) % 2) * spacing / 2) % spacing - spacing / 2
    dot = (q**2).sum(0) < radius**2
    return occ.copy(), _mix(c0, c1, dot.astype(np.float32))


def _golden(occ, X, c0, c1, rng):
    soft = _blur(occ.astype(np.float32), 5)  # sigma 2
    shape = occ & ((soft > 0.5) | (_depth(occ, 3) >= 3))  # round convex edges and corners by carving
    edge = np.clip((0.8 - _blur(shape.astype(np.float32), 3)) / 0.45, 0, 1)  # low near edges/corners
    hammer = _value_noise(occ.shape[0], 4, rng)
    albedo = _mix(c0, c1, np.clip(0.9 * edge + 0.25 * hammer, 0, 1))
    return shape, albedo


def _mossy(occ, X, c0, c1, rng):
    K = occ.shape[0]
    n1, n2 = _value_noise(K, 6, rng), _value_noise(K, 3, rng)
    tone = np.clip((0.65 * n1 + 0.35 * n2 - 0.35) / 0.3, 0, 1)
    tone = (tone > 0.5).astype(np.float32) * 0.8 + 0.2 * tone  # two-tone patches
    bumps = _value_noise(K, 4, rng)
    pits = (bumps < 0.5) & _carvable(occ)
    return occ & ~pits, _mix(c0, c1, tone)


_RULES = {"wooden": _wooden, "marble": _marble, "brick": _brick, "checkered": _checkered,
          "striped": _striped, "dotted": _dotted, "golden": _golden, "mossy": _mossy}


def apply_style(style: str, coarse, factor: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Detail a coarse shape in a style.

    Parameters
    ----------
    style : str
        One of :data:`STYLES`, or a judge-only distractor of :data:`DISTRACTOR_STYLES`.
    coarse : array_like bool, shape (k, k, k)
        Coarse occupancy (project convention: [x, y, z], z up).
    factor : int
        Upsampling factor, K = factor * k (toy default 4: 16^3 -> 64^3). Texture scales are in fine voxels.
    seed : int
        Seeds the random phase, offsets and colour jitter (same seed -> identical output).

    Returns
    -------
    density : np.ndarray float32, shape (K, K, K)
        ``DENSITY`` inside the detailed shape, 0 outside; inside ``upsample_nearest(coarse, factor)``.
    albedo : np.ndarray float32, shape (K, K, K, 3)
        Solid texture in [0, 1] defined on the whole grid.
    """
    palette, rule = _palette_and_rule(style)
    v = validate_voxels(coarse, name="coarse")
    if int(factor) != factor or factor < 2:
        raise ValueError(f"factor must be an integer >= 2 (styles need fine voxels); got {factor!r}")
    rng = np.random.default_rng([int(seed), ALL_STYLES.index(style)])  # STYLES keep their indices
    occ = upsample_nearest(v, int(factor))
    X = np.indices(occ.shape, dtype=np.float32)  # (3, K, K, K) fine-voxel coordinates
    jitter = rng.uniform(-0.04, 0.04, size=3)  # per-sample colour variation
    c0, c1 = (np.clip(np.asarray(c) + jitter, 0, 1) for c in _PALETTE[palette])
    shape, albedo = _RULES[rule](occ, X, c0, c1, rng)
    shape = _keep_every_coarse_voxel(shape & occ, occ, int(factor))
    density = shape.astype(np.float32) * np.float32(DENSITY)
    return density, np.clip(albedo, 0.0, 1.0).astype(np.float32)
