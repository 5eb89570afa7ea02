"""Interactive modeling (paper §4.3, "Interactive modeling"): edit a coarse voxel grid, see it detailized.

The detailizer is feed-forward, so every edit is one forward pass (the paper: "under one second"). This module
has two layers:

* plain functions, testable without any UI: :func:`add_box`, :func:`remove_box`, the paper's procedural
  editing of an office chair (Fig. "procedural editing": lengthen a leg, add a leg, thicken the seat, ...)
  as :func:`chair_editing_sequence`, and :func:`timed_detailize`;
* :class:`VoxelEditor`, an ipywidgets app. Every control is a public attribute, so a test (or a student)
  can drive it from Python by setting ``.value`` or calling ``button.click()``.

Editing model (departure from ShaDDR's GUI, which ctrl-/shift-clicks single voxels with brushes 1-7): a
box is chosen with three index range sliders (x, y, z; inclusive ends), previewed in red on the coarse
view, then added or removed. Undo steps back through the edit history.
"""
from __future__ import annotations

import html
import logging
import time
from pathlib import Path

import numpy as np

from ..paths import output_dir
from ..voxels import validate_voxels

__all__ = ["UNTRAINED", "add_box", "remove_box", "box_from_ranges", "office_chair", "CHAIR_EDITS",
           "chair_editing_sequence", "detailizer_choices", "make_detailizer", "timed_detailize", "next_free_path",
           "VoxelEditor"]

UNTRAINED = "untrained (w=8)"  # the detailizer choice used when no trained checkpoint is shipped
GIVEN = "(given)"  # the dropdown entry of a Detailizer object passed to VoxelEditor
logger = logging.getLogger(__name__)
OUTPUT_DIR = output_dir()  # outputs/ of the checkout, or $ARTDECO_OUTPUT_DIR (artdeco_lite.paths)


# --------------------------------------------------------------------------- box edits
def _box(v, lo, hi) -> tuple[np.ndarray, tuple[slice, ...]]:
    a = validate_voxels(v, allow_empty=True).copy()
    k = a.shape[0]
    lo, hi = np.asarray(lo, dtype=int).reshape(-1), np.asarray(hi, dtype=int).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"lo and hi must be 3 integer indices (x, y, z); got {lo.tolist()} and {hi.tolist()}")
    if (lo < 0).any() or (hi > k).any() or (lo >= hi).any():
        raise ValueError(f"box lo={lo.tolist()}, hi={hi.tolist()} (hi exclusive) must satisfy 0 <= lo < hi <= k={k}")
    return a, tuple(slice(int(l), int(h)) for l, h in zip(lo, hi))


def add_box(v, lo, hi) -> np.ndarray:
    """A copy of bool grid ``v`` (k, k, k) with the index box ``[lo, hi)`` set (hi exclusive, as bounding_box)."""
    a, s = _box(v, lo, hi)
    a[s] = True
    return a


def remove_box(v, lo, hi) -> np.ndarray:
    """A copy of bool grid ``v`` (k, k, k) with the index box ``[lo, hi)`` cleared."""
    a, s = _box(v, lo, hi)
    a[s] = False
    return a


def box_from_ranges(x, y, z) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Inclusive slider ranges ``(a, b)`` per axis -> ``(lo, hi)`` with hi exclusive."""
    return tuple(int(r[0]) for r in (x, y, z)), tuple(int(r[1]) + 1 for r in (x, y, z))


# --------------------------------------------------------------------------- procedural editing (paper Fig.)
# Boxes are written for k = 16 as (lo, hi) with hi exclusive and scaled by k / 16; the chair stands on z = 0,
# its front faces -y (as artdeco_lite.toy.shapes). An office chair: seat on a post over a star of wheeled legs.
def _scaled(v, lo, hi, add=True):
    s = v.shape[0] / 16
    lo = [int(round(c * s)) for c in lo]
    hi = [max(int(round(c * s)), l + 1) for c, l in zip(hi, lo)]
    return (add_box if add else remove_box)(v, lo, hi)


def _leg(v, lo, hi):
    """A leg arm at z = 1 plus a wheel voxel below its outer end."""
    v = _scaled(v, (*lo, 1), (*hi, 2))
    wx = (hi[0] - 1, hi[0]) if lo[0] >= 9 else (lo[0], lo[0] + 1) if hi[0] <= 7 else (lo[0], hi[0])
    wy = (hi[1] - 1, hi[1]) if lo[1] >= 9 else (lo[1], lo[1] + 1) if hi[1] <= 7 else (lo[1], hi[1])
    return _scaled(v, (wx[0], wy[0], 0), (wx[1], wy[1], 1))


def office_chair(k: int = 16) -> np.ndarray:
    """The starting shape: seat on a post, three legs, one of them short."""
    if int(k) != k or k < 8:
        raise ValueError(f"k must be an integer >= 8; got {k!r}")
    v = np.zeros((int(k),) * 3, dtype=bool)
    v = _scaled(v, (7, 7, 1), (9, 9, 6))  # post
    v = _scaled(v, (4, 4, 6), (12, 12, 7))  # thin seat
    v = _leg(v, (9, 7), (11, 9))  # +x leg, short
    v = _leg(v, (3, 7), (7, 9))  # -x leg
    return _leg(v, (7, 9), (9, 13))  # +y leg


CHAIR_EDITS = (  # the eight edits of the paper's procedural-editing figure, in order
    ("lengthen the leg", lambda v: _leg(_scaled(v, (11, 7, 0), (12, 9, 1), add=False), (9, 7), (13, 9))),
    ("add one more leg", lambda v: _leg(v, (7, 3), (9, 7))),
    ("thicken the seat padding", lambda v: _scaled(v, (4, 4, 7), (12, 12, 8))),
    ("expand the seat, add legs", lambda v: _leg(_leg(_scaled(v, (3, 3, 6), (13, 13, 8)), (10, 10), (12, 12)),
                                                 (4, 4), (6, 6))),
    ("add a small backrest", lambda v: _scaled(v, (5, 11, 8), (11, 13, 11))),
    ("expand the backrest", lambda v: _scaled(v, (3, 11, 8), (13, 13, 15))),
    ("add two armrests", lambda v: _scaled(_scaled(v, (3, 6, 8), (4, 9, 11)), (12, 6, 8), (13, 9, 11))),
    ("lengthen the armrests", lambda v: _scaled(_scaled(v, (3, 3, 10), (4, 11, 11)), (12, 3, 10), (13, 11, 11))),
)


def chair_editing_sequence(k: int = 16) -> list[tuple[str, np.ndarray]]:
    """``[("start", v0), ("lengthen the leg", v1), ...]``: the paper's procedural editing, each grid (k, k, k)."""
    seq = [("start", office_chair(k))]
    for name, edit in CHAIR_EDITS:
        seq.append((name, edit(seq[-1][1])))
    return seq


# --------------------------------------------------------------------------- detailizers
DEFAULT_DETAILIZER = "chair_wooden"  # shown first: the editor starts from a chair


def detailizer_choices() -> list[str]:
    """Names of the shipped detailizers (``data/checkpoints``, :data:`DEFAULT_DETAILIZER` first), then UNTRAINED."""
    from ..api import list_detailizers

    names = list_detailizers(missing_ok=True)  # no data: UNTRAINED only
    names = sorted(names, key=lambda n: n != DEFAULT_DETAILIZER)  # stable: the rest stay alphabetical
    return [*names, UNTRAINED]


def make_detailizer(choice: str = UNTRAINED, seed: int = 0):
    """A shipped detailizer by name, or for :data:`UNTRAINED` a seeded ``Detailizer(width=8)`` (eval mode)."""
    import torch

    from ..networks import Detailizer

    if choice == UNTRAINED:
        torch.manual_seed(seed)
        return Detailizer(width=8).eval()
    from ..api import load_detailizer

    return load_detailizer(choice)


def timed_detailize(detailizer, v) -> tuple[np.ndarray, np.ndarray, float]:
    """``detailizer.detailize(v)`` -> (density (K, K, K), albedo (K, K, K, 3), wall seconds). ``detailizer``: a
    ``Detailizer`` or anything with its ``detailize`` (the editor passes an ``IncrementalDetailizer``)."""
    t0 = time.perf_counter()
    density, albedo = detailizer.detailize(v)
    return density, albedo, time.perf_counter() - t0


# --------------------------------------------------------------------------- the editor
def next_free_path(folder, prefix: str, suffix: str) -> Path:
    """``folder/<prefix><NNN><suffix>`` with NNN one past the highest number already there (001 in an empty one)."""
    taken = [p.name[len(prefix):-len(suffix)] for p in Path(folder).glob(f"{prefix}*{suffix}")]
    n = max([int(t) for t in taken if t.isdigit()], default=0) + 1
    return Path(folder) / f"{prefix}{n:03d}{suffix}"


class VoxelEditor:
    """Edit a coarse grid with ipywidgets; every edit re-runs the detailizer once and redraws both views.

    Parameters
    ----------
    detailizer : a ``Detailizer``, a shipped name, or None (the first of :func:`detailizer_choices`).
    category, seed, k : the starting shape (:func:`artdeco_lite.toy.shapes.make_shape`); k in (16, 32).
    threshold : iso-level of the detailed view and of the export (paper: 30).
    out_dir : where Export writes GLB files (default: the repository's ``outputs/``).
    view_size : (width, height) of each view in pixels.

    Attributes: controls ``detailizer_dd, category_dd, seed_box, k_buttons, start_dd, x_range, y_range, z_range,
    add_button, remove_button, undo_button, export_button, threshold_box``; outputs ``coarse_image,
    detail_image, time_label, status``; state ``voxels, density, albedo, n_detailizations, timings``
    (list of dicts: k, seconds, path, update: "full", "edit" or "unchanged").

    Every edit after the first runs :class:`artdeco_lite.fast.incremental.IncrementalDetailizer`: the network is
    recomputed only within its receptive field of the changed coarse voxels (the same fields as ``detailize``).
    """

    def __init__(self, detailizer=None, category: str = "chair", seed: int = 0, k: int = 16,
                 threshold: float | None = None, out_dir=None, view_size=(360, 300)):
        import ipywidgets as W

        from ..export import EXPORT_THRESHOLD
        from ..toy.shapes import CATEGORIES

        if k not in (16, 32):
            raise ValueError(f"k must be 16 or 32; got {k!r}")
        self.out_dir = Path(out_dir) if out_dir is not None else OUTPUT_DIR
        self.view_size = tuple(view_size)
        self.n_detailizations, self.timings, self.history = 0, [], []
        self.explorers = []  # rotatable 3D views that follow every detailization (explore())
        self.voxels = self.density = self.albedo = None
        self._incremental = None  # fast.incremental.IncrementalDetailizer of self.detailizer (made on first use)
        self.last_export: Path | None = None
        choices = detailizer_choices()
        if detailizer is None or isinstance(detailizer, str):
            name = choices[0] if detailizer is None else detailizer
            if name not in choices:
                raise ValueError(f"unknown detailizer {name!r}; choose from {choices}")
            self.detailizer = make_detailizer(name)
        else:
            name, self.detailizer = GIVEN, detailizer
            choices = [name, *choices]
        self._given = self.detailizer if name == GIVEN else None
        lay = W.Layout(width="350px")
        self.detailizer_dd = W.Dropdown(options=choices, value=name, description="detailizer", layout=lay)
        self.start_dd = W.Dropdown(options=["category shape", "office chair (paper edits)"],
                                   value="category shape", description="start", layout=lay)
        self.category_dd = W.Dropdown(options=list(CATEGORIES), value=category, description="category", layout=lay)
        self.seed_box = W.BoundedIntText(value=seed, min=0, max=10**6, description="seed", layout=lay)
        self.k_buttons = W.ToggleButtons(options=[16, 32], value=k, description="k", style={"button_width": "60px"})
        self.x_range, self.y_range, self.z_range = (
            W.IntRangeSlider(value=(0, 0), min=0, max=k - 1, description=f"{ax} range", layout=lay) for ax in "xyz")
        self.add_button = W.Button(description="Add box", button_style="success", icon="plus")
        self.remove_button = W.Button(description="Remove box", button_style="danger", icon="minus")
        self.undo_button = W.Button(description="Undo", icon="undo")
        self.export_button = W.Button(description="Export GLB", icon="download")
        self.threshold_box = W.BoundedFloatText(value=EXPORT_THRESHOLD if threshold is None else threshold,
                                                min=0.01, max=1e4, step=1.0, description="iso-level", layout=lay)
        self.coarse_image = W.Image(format="png")
        self.detail_image = W.Image(format="png")
        self.time_label = W.Label(value="")
        self.status = W.HTML(value="")
        self._holding = True
        self.detailizer_dd.observe(self._on_detailizer, names="value")
        for w in (self.start_dd, self.category_dd, self.seed_box, self.k_buttons):
            w.observe(self._on_start, names="value")
        for w in (self.x_range, self.y_range, self.z_range):
            w.observe(self._on_range, names="value")
        self.threshold_box.observe(lambda _: self._safe(self._draw_detail), names="value")
        self.add_button.on_click(lambda _: self._safe(self._apply, True))
        self.remove_button.on_click(lambda _: self._safe(self._apply, False))
        self.undo_button.on_click(lambda _: self._safe(self.undo))
        self.export_button.on_click(lambda _: self._safe(self.export))
        self._holding = False
        self._safe(self._load_start)
        views = W.HBox([W.VBox([W.HTML("<b>coarse (red: box to add/remove)</b>"), self.coarse_image]),
                        W.VBox([W.HTML("<b>detailed</b>"), self.detail_image])])
        left = W.VBox([self.detailizer_dd, self.start_dd, self.category_dd, self.seed_box, self.k_buttons,
                       self.x_range, self.y_range, self.z_range,
                       W.HBox([self.add_button, self.remove_button]), W.HBox([self.undo_button, self.export_button]),
                       self.threshold_box], layout=W.Layout(width="370px", flex="0 0 auto"))
        self.widget = W.VBox([W.HBox([left, views]), self.time_label, self.status])

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)

    # ---------------------------------------------------------------- editing API (also used by the buttons)
    @property
    def k(self) -> int:
        return int(self.k_buttons.value)

    @property
    def box(self):
        """The current slider box as ``(lo, hi)``, hi exclusive."""
        return box_from_ranges(self.x_range.value, self.y_range.value, self.z_range.value)

    def set_voxels(self, v, record: bool = True) -> None:
        """Replace the coarse grid (must be (k, k, k) for the current k) and detailize it once."""
        a = validate_voxels(v)
        if a.shape[0] != self.k:
            raise ValueError(f"grid has k={a.shape[0]} but the editor is at k={self.k}; set k_buttons.value first")
        if record and self.voxels is not None:
            self.history.append(self.voxels)
        self.voxels = a
        self._detailize()

    def add(self, lo, hi) -> None:
        self.set_voxels(add_box(self.voxels, lo, hi))

    def remove(self, lo, hi) -> None:
        new = remove_box(self.voxels, lo, hi)
        if not new.any():
            raise ValueError("that box would remove every voxel; nothing would be left to detailize")
        self.set_voxels(new)

    def undo(self) -> None:
        if not self.history:
            self.status.value = "nothing to undo"
            return
        self.set_voxels(self.history.pop(), record=False)

    def explore(self, **kwargs):
        """A rotatable 3D view of the detailed result (:class:`artdeco_lite.ui.explore.FieldExplorer`, its backend
        the current pyvista one) that follows every later edit; ``kwargs`` go to FieldExplorer."""
        from .explore import FieldExplorer

        kwargs.setdefault("level", self.threshold_box.value if self.density.max() > self.threshold_box.value else None)
        ex = FieldExplorer(self.density, self.albedo, coarse=self.voxels, **kwargs)
        self.explorers.append(ex)
        return ex

    def export(self, path=None) -> Path:
        """Write the current detailed mesh as GLB (default ``out_dir/editor_<category>_k<k>_<n>.glb``, ``n`` one
        past the highest number already in ``out_dir``, so nothing is overwritten)."""
        from ..export import export_mesh
        from .fieldviz import display_threshold

        level, note = display_threshold(self.density, self.threshold_box.value)
        if path is None:  # a fresh number: never overwrite an earlier export (of this session or an earlier one)
            path = next_free_path(self.out_dir, f"editor_{self.category_dd.value}_k{self.k}_", ".glb")
        mesh = export_mesh(self.density, self.albedo, path, threshold=level)
        self.last_export = Path(path)
        self.status.value = (f"exported {len(mesh.faces):,} triangles at iso-level {level:.3g} to "
                             f"<code>{path}</code>" + (f"<br><i>{note}</i>" if note else ""))
        return self.last_export

    # ---------------------------------------------------------------- callbacks
    def _safe(self, fn, *args):
        """Run a callback; show an error in ``status`` (red) instead of losing it in the browser console."""
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001  (ValueError, an unwritable folder (OSError), ...: all shown)
            logger.warning("editor: %s: %s", type(e).__name__, e)
            self.status.value = f"<span style='color:#b00'>{type(e).__name__}: {html.escape(str(e), quote=False)}</span>"

    def _on_detailizer(self, change):
        self._safe(self._switch_detailizer, change)

    def _switch_detailizer(self, change):
        """Load the chosen detailizer and detailize; an unreadable checkpoint puts the dropdown back (quietly) to
        the detailizer still in use and raises, for :meth:`_safe` to show."""
        try:
            detailizer = self._given if change["new"] == GIVEN else make_detailizer(change["new"])
        except Exception:
            self.detailizer_dd.unobserve(self._on_detailizer, names="value")
            self.detailizer_dd.value = change["old"]
            self.detailizer_dd.observe(self._on_detailizer, names="value")
            raise
        self.detailizer = detailizer
        self._detailize()

    def _on_start(self, _change):
        if not self._holding:
            self._safe(self._load_start)

    def _on_range(self, _change):
        if not self._holding and self.voxels is not None:
            self._safe(self._draw_coarse)

    def _load_start(self):
        from ..toy.shapes import make_shape

        k = self.k
        self._holding = True  # resizing the sliders must not redraw anything half-way
        try:
            for s, default in zip((self.x_range, self.y_range, self.z_range), (k // 4, k // 4, k // 2)):
                if k - 1 > s.max:
                    s.max = k - 1
                s.value = (default, default + k // 8)
                s.max = k - 1
        finally:
            self._holding = False
        self.category_dd.disabled = self.seed_box.disabled = self.start_dd.value != "category shape"
        if self.start_dd.value == "category shape":
            v = make_shape(self.category_dd.value, k=k, seed=int(self.seed_box.value))
        else:
            v = office_chair(k)
        self.history.clear()
        self.voxels = None
        self.set_voxels(v, record=False)

    def _apply(self, adding: bool):
        lo, hi = self.box
        (self.add if adding else self.remove)(lo, hi)

    # ---------------------------------------------------------------- detailize + draw
    def _detailize(self):
        from ..fast.incremental import IncrementalDetailizer

        if getattr(self._incremental, "model", None) is not self.detailizer:  # a new detailizer: a fresh cache
            self._incremental = IncrementalDetailizer(self.detailizer)
        inc = self._incremental  # an edit recomputes only what the changed coarse voxels reach (same fields)
        self.density, self.albedo, dt = timed_detailize(inc, self.voxels)
        self.n_detailizations += 1
        path = inc.last_path
        self.timings.append({"k": self.k, "seconds": dt, "path": path, "update": inc.last_update})
        path = f"{path}, {inc.last_update}" + (f" of {inc.last_changed} coarse voxels" if inc.last_update == "edit"
                                               else "")
        t0 = time.perf_counter()
        self._draw_coarse()
        self._draw_detail()
        for ex in self.explorers:
            ex.set_fields(self.density, self.albedo, self.voxels)
        self.time_label.value = (f"detailization #{self.n_detailizations}: k={self.k} -> K={self.density.shape[0]} "
                                 f"in {dt:.2f} s ({path or 'default path'}); views {time.perf_counter() - t0:.2f} s; "
                                 f"{int(self.voxels.sum())} coarse voxels")

    def _draw_coarse(self):
        from .fieldviz import png_bytes, screenshot, coarse_plotter

        self.coarse_image.value = png_bytes(screenshot(coarse_plotter(self.voxels, highlight=self.box,
                                                                      window_size=self.view_size)))

    def _draw_detail(self):
        from .fieldviz import display_threshold, isosurface_plotter, png_bytes, screenshot

        level, note = display_threshold(self.density, self.threshold_box.value)
        pl = isosurface_plotter(self.density, self.albedo, thresholds=(level,), window_size=self.view_size)
        self.detail_image.value = png_bytes(screenshot(pl))
        self.status.value = f"<i>{note}</i>" if note else ""
