"""Procedural coarse shapes: the training data of paper §3.3 made in code.

The paper voxelizes ShapeNet / Objaverse shapes or augments 16-32 downloaded ones (§3.3, supp. "Data").
artdeco-lite ships no 3D dataset, so each category is a small parametric generator with
*structural knobs* (number of legs, armrests, towers, tiers, ...) and *proportion knobs*
(widths, heights, thicknesses, as fractions of the grid). Departure from the paper: these are
toy stand-ins for real shapes, built from boxes, cylinders, ellipsoids and cones.

* ``complexity="simple"`` keeps every structural knob at its canonical value (a four-legged chair
  with a backrest, ...) and only varies proportions; ``"complex"`` changes at least one structural
  knob. The tag of a shape is computed from its final knobs, so it stays honest under overrides.
* Out-of-distribution values (6 chair legs, 2 animal heads, ...) are never drawn at random but can
  be passed as knobs, to test generalisation (see :func:`knob_space`).
* Grids follow :mod:`artdeco_lite.voxels`: ``[x, y, z]``, z up, the shape stands on z index 0,
  centred in x and y; the front of furniture faces -y, animals face -x.
"""
from __future__ import annotations

import numpy as np

__all__ = ["CATEGORIES", "make_shape", "shape_info", "simple_shape", "knob_space"]

CATEGORIES = ("chair", "table", "animal", "building", "cake")
_TOP = 0.92   # highest z (grid fraction) a part may reach: the top layer stays free at k = 16

# Per category: structural knob -> (canonical value, values drawn for "complex", OOD examples),
# proportion knob -> (low, high, value used by simple_shape). Proportions are fractions of the grid.
_SPEC = {
    "chair": dict(
        structural=dict(base=("legs", ("pedestal", "star"), ()), n_legs=(4, (4,), (3, 6, 8)),
                        backrest=("solid", ("slats", "frame", "tall", "none"), ()),
                        armrests=(False, (True,), ()), stretchers=(False, (True,), ())),
        proportions=dict(width=(0.5, 0.7, 0.6), depth=(0.5, 0.7, 0.6), seat_height=(0.35, 0.48, 0.42),
                         seat_thickness=(0.06, 0.12, 0.08), back_height=(0.3, 0.42, 0.38),
                         leg_thickness=(0.06, 0.1, 0.07))),
    "table": dict(
        structural=dict(base=("legs", ("pedestal", "trestle"), ()), n_legs=(4, (4,), (3, 6, 8)),
                        round_top=(False, (True,), ()), shelf=(False, (True,), ()),
                        stretchers=(False, (True,), ())),
        proportions=dict(width=(0.65, 0.9, 0.8), depth=(0.45, 0.8, 0.6), height=(0.4, 0.65, 0.5),
                         top_thickness=(0.06, 0.12, 0.08), leg_thickness=(0.06, 0.12, 0.08))),
    "animal": dict(
        structural=dict(n_legs=(4, (4,), (2, 6, 8)), heads=(1, (1,), (2, 3)), tail=(False, (True,), ()),
                        neck=("short", ("long",), ()), ears=(False, (True,), ())),
        proportions=dict(body_length=(0.45, 0.65, 0.55), body_height=(0.18, 0.28, 0.22),
                         body_width=(0.2, 0.3, 0.25), leg_length=(0.18, 0.35, 0.25),
                         leg_thickness=(0.06, 0.1, 0.07), head_size=(0.14, 0.22, 0.18))),
    "building": dict(
        structural=dict(towers=(0, (1, 2, 4), (3, 6)), tiers=(1, (2, 3), (4, 5)),
                        roof=("flat", ("gable", "pyramid", "dome"), ()), spire=(False, (True,), ()),
                        arches=(0, (1, 2, 3), (5,))),
        proportions=dict(width=(0.5, 0.75, 0.65), depth=(0.4, 0.65, 0.5), height=(0.3, 0.5, 0.4),
                         tower_radius=(0.07, 0.12, 0.09), tower_height=(1.15, 1.6, 1.3))),
    "cake": dict(
        structural=dict(tiers=(1, (2, 3), (4, 5)), square=(False, (True,), ()), cut=(False, (True,), ()),
                        candles=(0, (3, 4, 6), (12,))),
        proportions=dict(radius=(0.3, 0.42, 0.36), tier_height=(0.16, 0.26, 0.2),
                         shrink=(0.6, 0.8, 0.7), cut_angle=(50.0, 100.0, 70.0))),
}


def knob_space(category: str) -> dict:
    """The knobs of a category: ``{"structural": {name: (canonical, complex_values, ood_examples)},
    "proportions": {name: (low, high, simple_value)}}``."""
    return _SPEC[_check_category(category)]


def _check_category(category: str) -> str:
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    return category


# --------------------------------------------------------------------------- a tiny rasteriser
class _Canvas:
    """Primitives in grid fractions (x, y in [0, 1], z in [0, 1] from the ground) drawn on voxel centres.
    Boxes round their ends to the nearest voxel boundary and are at least one voxel thick."""

    def __init__(self, k: int):
        self.k = k
        self.v = np.zeros((k, k, k), bool)
        c = (np.arange(k) + 0.5) / k
        self.X, self.Y, self.Z = np.meshgrid(c, c, c, indexing="ij")

    def _span(self, lo: float, hi: float) -> slice:
        i0 = int(np.clip(np.floor(lo * self.k + 0.5), 0, self.k - 1))
        i1 = int(np.clip(np.floor(hi * self.k + 0.5), i0 + 1, self.k))
        return slice(i0, i1)

    def box(self, x, y, z, value=True):
        self.v[self._span(*x), self._span(*y), self._span(*z)] = value

    def fill(self, mask: np.ndarray, at=(0.5, 0.5, 0.0), value=True):
        """Set voxels where ``mask`` (k, k, k) is true; if it hits no voxel centre, set the voxel at ``at``."""
        if not mask.any():
            mask = np.zeros_like(mask)
            mask[tuple(min(int(a * self.k), self.k - 1) for a in at)] = True
        self.v[mask] = value

    def cylinder(self, cx, cy, r, z, value=True):
        """Vertical cylinder of radius r between heights z = (z0, z1)."""
        zs = self._span(*z)
        disc = (self.X[:, :, 0] - cx) ** 2 + (self.Y[:, :, 0] - cy) ** 2 <= r * r
        if not disc.any():
            disc[min(int(cx * self.k), self.k - 1), min(int(cy * self.k), self.k - 1)] = True
        self.v[disc, zs] = value

    def cone(self, cx, cy, r, z, square=False):
        """Cone (or square pyramid) from radius r at z0 to a point at z1; every layer keeps its centre voxel."""
        zs = self._span(*z)
        n = zs.stop - zs.start
        for j, iz in enumerate(range(zs.start, zs.stop)):
            rj = r * (1.0 - j / n)
            dx, dy = np.abs(self.X[:, :, 0] - cx), np.abs(self.Y[:, :, 0] - cy)
            layer = np.maximum(dx, dy) <= rj if square else dx * dx + dy * dy <= rj * rj
            layer[min(int(cx * self.k), self.k - 1), min(int(cy * self.k), self.k - 1)] = True
            self.v[layer, iz] = True

    def ellipsoid(self, c, r, value=True):
        m = sum(((g - ci) / ri) ** 2 for g, ci, ri in zip((self.X, self.Y, self.Z), c, r)) <= 1.0
        self.fill(m, at=c, value=value)

    def grounded(self) -> np.ndarray:
        """The grid shifted down so its lowest voxel is on z index 0."""
        z = np.flatnonzero(self.v.any(axis=(0, 1)))
        return np.roll(self.v, -int(z[0]), axis=2) if z[0] > 0 else self.v


def _leg_positions(n: int, x0, x1, y0, y1):
    """n leg centres on a rectangle: corners first, then side midpoints; 3 legs = 2 front + 1 back."""
    if n == 3:
        return [(x0, y0), (x1, y0), ((x0 + x1) / 2, y1)]
    pts = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)][: max(n, 1)]
    mids = [(x0, (y0 + y1) / 2), (x1, (y0 + y1) / 2), ((x0 + x1) / 2, y0), ((x0 + x1) / 2, y1)]
    return pts + mids[: max(n - 4, 0)]


def _legs(cv, n, x, y, t, z):
    """Square legs of thickness t from z0 to z1, inset inside the rectangle x = (x0, x1), y = (y0, y1)."""
    for px, py in _leg_positions(n, x[0] + t / 2, x[1] - t / 2, y[0] + t / 2, y[1] - t / 2):
        cv.box((px - t / 2, px + t / 2), (py - t / 2, py + t / 2), z)


def _star_base(cv, cx, cy, reach, t, n=5):
    """Office-chair base: n feet radiating from the centre on the ground."""
    for a in np.linspace(0, 2 * np.pi, n, endpoint=False) + np.pi / 2:
        for s in np.linspace(0, reach, 8):
            px, py = cx + s * np.cos(a), cy + s * np.sin(a)
            cv.box((px - t / 2, px + t / 2), (py - t / 2, py + t / 2), (0.0, t))


# --------------------------------------------------------------------------- categories
def _chair(cv, p):
    w, d, sh, st, t = p["width"], p["depth"], p["seat_height"], p["seat_thickness"], p["leg_thickness"]
    x, y = (0.5 - w / 2, 0.5 + w / 2), (0.5 - d / 2, 0.5 + d / 2)
    cv.box(x, y, (sh, sh + st))                                   # seat
    if p["base"] == "legs":
        _legs(cv, p["n_legs"], x, y, t, (0.0, sh))
        if p["stretchers"]:
            zs = (sh * 0.3, sh * 0.3 + t)
            cv.box((x[0], x[0] + t), y, zs); cv.box((x[1] - t, x[1]), y, zs)
            cv.box(x, (0.5 - t / 2, 0.5 + t / 2), zs)
    else:
        cv.cylinder(0.5, 0.5, t * 0.75, (0.0, sh))                # column
        if p["base"] == "pedestal":
            cv.cylinder(0.5, 0.5, min(w, d) * 0.35, (0.0, t))
        else:
            _star_base(cv, 0.5, 0.5, min(w, d) * 0.45, t)
    top = sh + st + p["back_height"] * (1.35 if p["backrest"] == "tall" else 1.0)
    by, zb = (y[1] - t, y[1]), (sh + st, min(top, _TOP))
    if p["backrest"] in ("solid", "tall"):
        cv.box(x, by, zb)
    elif p["backrest"] == "slats":
        for px in np.linspace(x[0] + t / 2, x[1] - t / 2, 4):
            cv.box((px - t / 2, px + t / 2), by, zb)
        cv.box(x, by, (zb[1] - t, zb[1]))
    elif p["backrest"] == "frame":
        cv.box(x, by, zb)
        cv.box((x[0] + t, x[1] - t), by, (zb[0] + t, zb[1] - t), value=False)
    if p["armrests"]:
        za = sh + st + p["back_height"] * 0.4
        for ax in ((x[0], x[0] + t), (x[1] - t, x[1])):
            cv.box(ax, y, (za, za + t)); cv.box(ax, (y[0], y[0] + t), (sh + st, za))


def _table(cv, p):
    w, d, h, tt, t = p["width"], p["depth"], p["height"], p["top_thickness"], p["leg_thickness"]
    x, y = (0.5 - w / 2, 0.5 + w / 2), (0.5 - d / 2, 0.5 + d / 2)
    if p["round_top"]:
        disc = ((cv.X - 0.5) / (w / 2)) ** 2 + ((cv.Y - 0.5) / (d / 2)) ** 2 <= 1.0
        cv.fill(disc & (cv.Z >= h - tt) & (cv.Z < h), at=(0.5, 0.5, h - tt / 2))
        x, y = (0.5 - w * 0.36, 0.5 + w * 0.36), (0.5 - d * 0.36, 0.5 + d * 0.36)   # legs inside the ellipse
    else:
        cv.box(x, y, (h - tt, h))
    inner_x, inner_y = (x[0] + 0.04, x[1] - 0.04), (y[0] + 0.04, y[1] - 0.04)
    if p["base"] == "legs":
        _legs(cv, p["n_legs"], inner_x, inner_y, t, (0.0, h - tt))
    elif p["base"] == "pedestal":
        cv.cylinder(0.5, 0.5, t, (0.0, h - tt))
        cv.cylinder(0.5, 0.5, min(w, d) * 0.3, (0.0, t))
    else:                                                         # trestle: two end panels + a beam
        for ex in ((inner_x[0], inner_x[0] + t), (inner_x[1] - t, inner_x[1])):
            cv.box(ex, inner_y, (0.0, t)); cv.box(ex, (0.5 - t / 2, 0.5 + t / 2), (0.0, h - tt))
        cv.box(inner_x, (0.5 - t / 2, 0.5 + t / 2), (h * 0.55, h * 0.55 + t))
    if p["shelf"]:
        cv.box(inner_x, inner_y, (h * 0.3, h * 0.3 + t))
    if p["stretchers"]:
        zs = (h * 0.15, h * 0.15 + t)
        cv.box(inner_x, (inner_y[0], inner_y[0] + t), zs); cv.box(inner_x, (inner_y[1] - t, inner_y[1]), zs)


def _animal(cv, p):
    L, H, W, ll, t, hs = (p[n] for n in ("body_length", "body_height", "body_width", "leg_length",
                                         "leg_thickness", "head_size"))
    x0, x1, zc = 0.5 - L / 2 + hs * 0.4, 0.5 + L / 2, ll + H / 2  # body leaves room for the head at -x
    cv.ellipsoid(((x0 + x1) / 2, 0.5, zc), ((x1 - x0) / 2, W / 2, H / 2))
    n = p["n_legs"]
    xs = np.linspace(x0 + t + 0.03, x1 - t - 0.03, max(n // 2, 1))
    ys = (0.5 - W / 4, 0.5 + W / 4) if n > 1 else (0.5,)          # pairs of legs left/right
    for px in xs:
        for py in ys:
            cv.box((px - t / 2, px + t / 2), (py - t / 2, py + t / 2), (0.0, zc))
    heads = p["heads"]
    for j, hy in enumerate(np.linspace(0.5 - W * 0.45, 0.5 + W * 0.45, heads) if heads > 1 else [0.5]):
        rise = 0.22 if p["neck"] == "long" else 0.06
        hx, hz = x0 - hs * 0.2, min(zc + H / 2 + rise, _TOP - hs / 2)
        for s in np.linspace(0.0, 1.0, 6):                        # neck: a chain of boxes body -> head
            nx, nz = x0 + 0.04 + s * (hx - x0 - 0.04), zc + s * (hz - zc)
            cv.box((nx - t, nx + t), (hy - t, hy + t), (nz - t, nz + t))
        cv.ellipsoid((hx, hy, hz), (hs / 2, hs / 2.4, hs / 2.4))
        if p["ears"]:
            for ey in (hy - hs / 4, hy + hs / 4):
                cv.box((hx - t / 2, hx + t / 2), (ey - t / 2, ey + t / 2), (hz + hs / 2.4 - t / 2, hz + hs / 2.4 + t))
    if p["tail"]:
        for s in np.linspace(0.0, 1.0, 6):
            cv.box((x1 - t + s * 0.12, x1 + s * 0.12), (0.5 - t / 2, 0.5 + t / 2), (zc + s * H * 0.8, zc + s * H * 0.8 + t))


def _building(cv, p):
    w, d, h = p["width"], p["depth"], p["height"]
    zt, n = 0.0, p["tiers"]
    fit = min(1.0, 0.72 / (h * (1 + 0.45 * (n - 1))))            # all tiers fit below 0.72 of the grid
    for i in range(n):                                            # stacked, shrinking blocks
        s = 0.75 ** i
        th = (h if i == 0 else h * 0.45) * fit
        x, y = (0.5 - w * s / 2, 0.5 + w * s / 2), (0.5 - d * s / 2, 0.5 + d * s / 2)
        cv.box(x, y, (zt, zt + th))
        zt += th
    rs, roof = w * s / 2, p["roof"]
    rh = min(_TOP - zt, h * 0.5)
    if roof == "gable":
        for j in range(8):
            f = 1 - j / 8
            cv.box(x, (0.5 - d * s / 2 * f, 0.5 + d * s / 2 * f), (zt + rh * j / 8, zt + rh * (j + 1) / 8))
    elif roof == "pyramid":
        cv.cone(0.5, 0.5, min(rs, d * s / 2), (zt, zt + rh), square=True)
    elif roof == "dome":
        cv.ellipsoid((0.5, 0.5, zt), (min(rs, d * s / 2) * 0.9,) * 2 + (rh,))
    if p["spire"]:
        cv.cone(0.5, 0.5, 0.06, (zt, _TOP))
    r = p["tower_radius"]
    corners = [(0.5 - w / 2, 0.5 - d / 2), (0.5 + w / 2, 0.5 + d / 2), (0.5 + w / 2, 0.5 - d / 2), (0.5 - w / 2, 0.5 + d / 2)]
    n_t = p["towers"]
    pts = corners[:n_t] if n_t <= 4 else corners + [(0.5, 0.5 - d / 2), (0.5, 0.5 + d / 2)][: n_t - 4]
    tz = min(h * p["tower_height"], 0.8)
    for cx, cy in pts:
        cx, cy = np.clip(cx, r + 0.07, 0.93 - r), np.clip(cy, r + 0.07, 0.93 - r)   # keep a free border
        cv.cylinder(cx, cy, r, (0.0, tz))
        cv.cone(cx, cy, r * 1.2, (tz, min(tz + 0.15, _TOP)))
    n_a = p["arches"]                                             # arched passages through the first tier
    aw, ah = w / (2 * n_a + 1), h * fit * 0.6
    for i in range(n_a):
        ax0 = 0.5 - w / 2 + aw * (2 * i + 1)
        cv.box((ax0, ax0 + aw), (0.0, 1.0), (0.0, ah - aw / 2), value=False)
        top = ((cv.X - ax0 - aw / 2) ** 2 + (cv.Z - ah + aw / 2) ** 2 <= (aw / 2) ** 2) & (cv.Z < h * fit)
        cv.v[top & (np.abs(cv.Y - 0.5) < d / 2 + 0.01)] = False


def _cake(cv, p):
    r, th, z = p["radius"], min(p["tier_height"], 0.78 / p["tiers"]), 0.0   # tiers fit below 0.78
    for i in range(p["tiers"]):
        ri = r * p["shrink"] ** i
        if p["square"]:
            cv.box((0.5 - ri, 0.5 + ri), (0.5 - ri, 0.5 + ri), (z, z + th))
        else:
            cv.cylinder(0.5, 0.5, ri, (z, z + th))
        z += th
    if p["cut"]:                                                  # a slice removed, facing the front (-y)
        ang = np.degrees(np.arctan2(cv.X - 0.5, -(cv.Y - 0.5)))
        cv.v[np.abs(ang) < p["cut_angle"] / 2] = False
    n_c = p["candles"]
    rc = ri * 0.6
    for a in np.linspace(0, 2 * np.pi, n_c, endpoint=False) + np.pi:
        cx, cy = 0.5 + rc * np.sin(a), 0.5 - rc * np.cos(a)
        cv.box((cx - 0.5 / cv.k, cx + 0.5 / cv.k), (cy - 0.5 / cv.k, cy + 0.5 / cv.k), (z, min(z + 0.12, _TOP)))


_BUILDERS = {"chair": _chair, "table": _table, "animal": _animal, "building": _building, "cake": _cake}


# --------------------------------------------------------------------------- public API
def _resolve(category, seed, complexity, overrides) -> tuple[str, dict]:
    spec = _SPEC[_check_category(category)]
    if complexity not in (None, "simple", "complex"):
        raise ValueError(f"complexity must be 'simple', 'complex' or None; got {complexity!r}")
    unknown = set(overrides) - set(spec["structural"]) - set(spec["proportions"])
    if unknown:
        raise ValueError(f"unknown knob(s) {sorted(unknown)} for {category!r}; valid knobs: "
                         f"{sorted(spec['structural']) + sorted(spec['proportions'])}")
    rng = np.random.default_rng(seed)
    if complexity is None:
        complexity = "complex" if rng.random() < 0.5 else "simple"
    knobs = {n: float(rng.uniform(lo, hi)) for n, (lo, hi, _) in spec["proportions"].items()}
    struct = {n: canon for n, (canon, _, _) in spec["structural"].items()}
    if complexity == "complex":
        names = [n for n, (c, alts, _) in spec["structural"].items() if any(a != c for a in alts)]
        forced = names[rng.integers(len(names))]                 # at least one structural change
        for n, (canon, alts, _) in spec["structural"].items():
            if n == forced or rng.random() < 0.35:
                choices = [a for a in alts if a != canon] if n == forced else list(alts)
                struct[n] = choices[rng.integers(len(choices))]
    knobs.update(struct)
    knobs.update(overrides)
    knobs = {n: (v.item() if isinstance(v, np.generic) else v) for n, v in knobs.items()}
    simple = all(knobs[n] == c for n, (c, _, _) in spec["structural"].items())
    return ("simple" if simple else "complex"), knobs


def _check_k(k) -> int:
    if int(k) != k or k < 8:
        raise ValueError(f"k must be an integer >= 8 (parts need at least one voxel); got {k!r}")
    return int(k)


def shape_info(category: str, k: int = 16, seed: int = 0, complexity=None, **knobs) -> dict:
    """The tag and knobs that :func:`make_shape` with the same arguments uses.

    Returns
    -------
    dict with keys ``category``, ``k``, ``seed``, ``tag`` ("simple" | "complex") and ``knobs``.
    """
    tag, kn = _resolve(category, seed, complexity, knobs)
    return {"category": category, "k": _check_k(k), "seed": seed, "tag": tag, "knobs": kn}


def _build(category: str, k: int, knobs: dict) -> np.ndarray:
    cv = _Canvas(_check_k(k))
    _BUILDERS[category](cv, knobs)
    return cv.grounded()


def make_shape(category: str, k: int = 16, seed: int = 0, complexity=None, **knobs) -> np.ndarray:
    """A coarse shape of ``category`` as a bool grid (k, k, k), deterministic in ``seed``.

    Parameters
    ----------
    category : one of :data:`CATEGORIES`.
    k : grid resolution (16 = toy config, 32 = paper).
    seed : seeds the random knobs (the same seed gives the same knobs at every k).
    complexity : "simple", "complex" or None (drawn 50/50 from the seed).
    **knobs : override any knob of :func:`knob_space`, e.g. ``n_legs=6`` (out of distribution).
    """
    info = shape_info(category, k, seed, complexity, **knobs)
    return _build(category, info["k"], info["knobs"])


def simple_shape(category: str, k: int = 16) -> np.ndarray:
    """The one canonical simple shape of a category: stage 1 of the two-stage curriculum (paper §3.4)."""
    spec = _SPEC[_check_category(category)]
    knobs = {n: c for n, (c, _, _) in spec["structural"].items()}
    knobs.update({n: mid for n, (_, _, mid) in spec["proportions"].items()})
    return _build(category, k, knobs)
