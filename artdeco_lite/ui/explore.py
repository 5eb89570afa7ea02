"""Explore a detailizer's fields in 3D: turn them with the mouse, move an iso-level and a slice plane.

Two layers, as :mod:`artdeco_lite.ui.widgets`:

* :class:`FieldScene`, the pyvista scene without any UI: four layers (``coarse`` voxels, structure ``mask``,
  ``detailed`` iso-surface coloured by the albedo, a density or albedo ``slice``) whose meshes are updated in
  place by :meth:`FieldScene.update` (one marching cubes and one slice: ~10 ms at K = 64);
* :class:`FieldExplorer`, an ipywidgets app around it: iso-level, slice axis / position / colour, one check box
  per layer, and the 3D view. Every control is a public attribute (tests drive it from Python).

What the view is depends on the ONE backend setting (:func:`artdeco_lite.ui.viz.set_backend`, from
``$ARTDECO_PYVISTA_BACKEND``; ``make lab`` sets ``html``):

* ``"html"``: a vtk.js scene rendered in the browser (rotate: left drag, zoom: wheel / right drag, pan: shift
  drag); a control change sends a new scene, which starts again from the default camera;
* ``"trame"`` / ``"client"`` / ``"server"``: a live trame viewer served by the kernel; a control change updates it
  in place (the camera stays);
* ``"static"`` (nbval, CI, committed notebooks): a PNG re-rendered on each control change; a reader of the stored
  notebook (GitHub, nbviewer) sees the PNG of the first view.
"""
from __future__ import annotations

import time

import numpy as np

from ..export import EXPORT_THRESHOLD
from ..voxels import structure_mask, validate_voxels
from .fieldviz import WINDOW, COARSE_COLOR, _frame, _plotter, density_grid, display_threshold, voxel_surface

__all__ = ["LAYERS", "AXES", "FieldScene", "FieldExplorer"]

LAYERS = ("coarse", "mask", "detailed", "slice")  # the layers, drawn in this order
AXES = ("x", "y", "z")
DEFAULT_LAYERS = ("detailed", "slice")
MASK_COLOR = "#3070ff"
_LIVE = ("trame", "client", "server")  # backends with a live viewer in the kernel


class FieldScene:
    """A pyvista scene of one detailization: density (K, K, K), albedo (K, K, K, 3) or None, coarse (k, k, k) or None.

    ``level``: iso-level of the ``detailed`` layer (default :func:`fieldviz.display_threshold`); ``axis`` /
    ``position``: the slice plane ``axis = position`` in world units [-1, 1] (default: :meth:`densest_plane`);
    ``slice_color``: "density" (log10(1 + density), magma reversed: empty = light) or "albedo"; ``layers``: the
    layers shown. ``plotter`` is an off-screen ``pyvista.Plotter``; change the view with :meth:`update` or
    :meth:`set_fields`, never by re-creating it.
    """

    def __init__(self, density, albedo=None, coarse=None, level: float | None = None, axis: str = "z",
                 position: float | None = None, slice_color: str = "density", layers=DEFAULT_LAYERS,
                 window_size=WINDOW):
        self.plotter = _plotter(window_size)
        self.level, self.axis, self.position, self.slice_color, self.layers = None, axis, 0.0, slice_color, frozenset()
        self._actors: dict = {}  # layer part -> vtkActor; _meshes: its mesh; _styles: its add_mesh options
        self._meshes: dict = {}
        self._styles: dict = {}
        self.set_fields(density, albedo, coarse, level=level)
        position = self.densest_plane(axis) if position is None else position
        self.update(axis=axis, position=position, slice_color=slice_color, layers=layers)
        _frame(self.plotter)

    # ---------------------------------------------------------------- data
    def set_fields(self, density, albedo=None, coarse=None, level: float | None = None) -> None:
        """New fields (e.g. after an edit); the iso-level becomes ``level`` or the display threshold."""
        self.grid = density_grid(density, albedo)
        d = self.grid.point_data["density"]
        self.grid.point_data["log_density"] = np.log10(1.0 + d)
        self.K, self.dmax, self.has_albedo = int(round(self.grid.dimensions[0])), float(d.max()), albedo is not None
        self.coarse = None if coarse is None else validate_voxels(coarse)
        if self.coarse is not None and self.K % self.coarse.shape[0]:
            raise ValueError(f"coarse grid k={self.coarse.shape[0]} must divide the field's K={self.K}")
        self.note = ""
        if level is None:
            level, self.note = display_threshold(density, EXPORT_THRESHOLD)
        self._build_static_layers()
        self.update(level=level)

    def _add(self, name: str, mesh, **kw):
        """Add (or replace) the actor of one layer part (``kw``: add_mesh options, kept for :meth:`_replace`)."""
        if name in self._actors:
            self.plotter.remove_actor(self._actors.pop(name), render=False)
        if kw:
            self._styles[name] = kw
        self._meshes[name] = mesh
        if mesh.n_points == 0:  # e.g. an iso-level above the maximum: nothing to draw (and no colour range)
            return None
        self._actors[name] = self.plotter.add_mesh(mesh, render=False, reset_camera=False, **self._styles[name])
        return self._actors[name]

    def _build_static_layers(self) -> None:
        """The layers that only change with the fields: coarse voxels and mask (empty without a coarse grid)."""
        import pyvista as pv

        if self.coarse is not None:
            self._add("coarse", voxel_surface(self.coarse), color=COARSE_COLOR, opacity=0.35, show_edges=True,
                      edge_color="#555555", line_width=0.5)
            mask = structure_mask(self.coarse, factor=self.K // self.coarse.shape[0])
            self._add("mask", voxel_surface(mask), color=MASK_COLOR, opacity=0.18)
        else:
            self._drop("coarse", "mask")
        if "box" not in self._actors:
            self._add("box", pv.Box((-1, 1, -1, 1, -1, 1)).outline(), color="grey", line_width=1)
        iso_kw = dict(scalars="albedo", rgb=True) if self.has_albedo else dict(color="#d9c7a7")
        self._add("detailed", self._iso(), smooth_shading=True, ambient=0.3, **iso_kw)
        self._add("slice_density", self._slice(), scalars="log_density", cmap="magma_r", show_scalar_bar=False,
                  clim=(0.0, float(np.log10(1.0 + self.dmax)) or 1.0), opacity=0.9)
        if self.has_albedo:
            self._add("slice_albedo", self._slice(), scalars="albedo", rgb=True)
        else:
            self._drop("slice_albedo")

    def _drop(self, *names: str) -> None:
        for name in names:
            if name in self._actors:
                self.plotter.remove_actor(self._actors.pop(name), render=False)
            self._meshes.pop(name, None)

    def densest_plane(self, axis: str = "z") -> float:
        """World coordinate of the voxel-centre plane ``axis = const`` holding the most density (the default slice)."""
        d = self.grid.point_data["density"].reshape((self.K,) * 3, order="F")
        i = "xyz".index(axis)
        j = int(np.argmax(d.sum(axis=tuple(a for a in range(3) if a != i))))
        return -1.0 + (j + 0.5) * 2.0 / self.K

    # ---------------------------------------------------------------- geometry of the moving layers
    def _iso(self):
        level = self.level if self.level is not None else 0.5 * self.dmax
        return self.grid.contour([float(level)], scalars="density")

    def _slice(self):
        origin = [0.0, 0.0, 0.0]
        origin["xyz".index(self.axis)] = float(np.clip(self.position, -1.0, 1.0))
        return self.grid.slice(normal=self.axis, origin=origin)

    def update(self, level: float | None = None, axis: str | None = None, position: float | None = None,
               slice_color: str | None = None, layers=None) -> None:
        """Change what is shown; only the parts that change are recomputed. Raises ValueError on a bad value."""
        if axis is not None and axis not in AXES:
            raise ValueError(f"axis must be one of {AXES}; got {axis!r}")
        if slice_color is not None and slice_color not in ("density", "albedo"):
            raise ValueError(f"slice_color must be 'density' or 'albedo'; got {slice_color!r}")
        if slice_color == "albedo" and not self.has_albedo:
            raise ValueError("slice_color='albedo' needs an albedo field")
        if layers is not None:
            unknown = set(layers) - set(LAYERS)
            if unknown:
                raise ValueError(f"unknown layers {sorted(unknown)}; choose from {LAYERS}")
            self.layers = frozenset(layers)
        if level is not None:
            if not level > 0:
                raise ValueError(f"iso-level must be > 0; got {level!r}")
            self.level = float(level)
            self._add("detailed", self._iso())
        if axis is not None or position is not None:
            self.axis = axis or self.axis
            self.position = self.position if position is None else float(position)
            for name in ("slice_density", "slice_albedo"):
                if name in self._actors:
                    self._add(name, self._slice())
        self.slice_color = slice_color or self.slice_color
        shown = {"coarse": "coarse" in self.layers, "mask": "mask" in self.layers, "box": True,
                 "detailed": "detailed" in self.layers and self.n_iso_points > 0,
                 "slice_density": "slice" in self.layers and self.slice_color == "density",
                 "slice_albedo": "slice" in self.layers and self.slice_color == "albedo"}
        for name, actor in self._actors.items():
            actor.visibility = shown[name]

    @property
    def n_iso_points(self) -> int:
        """Points of the current iso-surface (0: nothing above the level)."""
        return int(self._meshes["detailed"].n_points)

    def image(self) -> np.ndarray:
        """Render the scene off-screen: an (H, W, 3) uint8 image (the plotter stays open)."""
        self.plotter.render()
        return np.asarray(self.plotter.screenshot(return_img=True))


class FieldExplorer:
    """ipywidgets app: a :class:`FieldScene` view (interactive or PNG, see the module doc) and its controls.

    Parameters: the fields as :class:`FieldScene`; ``backend``: None = pyvista's current one (set by
    :func:`viz.set_backend`), or "static" / "html" / "trame" / "client" / "server". Attributes: controls
    ``level_slider, axis_buttons, position_slider, color_buttons, layer_boxes`` (dict name -> Checkbox);
    ``view`` (the box holding the 3D view), ``info`` (label: iso-level, update time), ``scene``, ``backend``,
    ``n_updates``, ``last_update_s``; ``widget`` is the whole app (CSS class ``artdeco-explorer``).
    """

    def __init__(self, density, albedo=None, coarse=None, level: float | None = None, backend: str | None = None,
                 window_size=(500, 400), layers=DEFAULT_LAYERS):
        import ipywidgets as W
        import pyvista as pv

        self.backend = backend or pv.global_theme.jupyter_backend or "static"
        self.scene = FieldScene(density, albedo, coarse, level=level, layers=layers, window_size=window_size)
        self.window_size, self.n_updates, self.last_update_s = tuple(window_size), 0, 0.0
        lay = W.Layout(width="320px")
        self.level_slider = W.FloatLogSlider(description="iso-level", base=10, layout=lay, continuous_update=False,
                                             readout_format=".3g")
        self._set_level_range()
        self.axis_buttons = W.ToggleButtons(options=list(AXES), value=self.scene.axis, description="slice axis",
                                            style={"button_width": "44px"})
        self.position_slider = W.FloatSlider(value=self.scene.position, min=-1.0, max=1.0, step=2.0 / self.scene.K,
                                             description="slice at", continuous_update=False, layout=lay,
                                             readout_format=".2f")
        self.color_buttons = W.ToggleButtons(options=["density", "albedo"] if self.scene.has_albedo else ["density"],
                                             value="density", description="slice colour",
                                             style={"button_width": "70px"})
        self.layer_boxes = {n: W.Checkbox(value=n in self.scene.layers, description=n, indent=False,
                                          layout=W.Layout(width="80px")) for n in LAYERS}
        self._enable_coarse_layers()
        self.info = W.HTML(value="")
        self.view = W.Box(layout=W.Layout(width=f"{window_size[0] + 4}px", min_height=f"{window_size[1] + 4}px",
                                          flex="0 0 auto"))
        for w in (self.level_slider, self.axis_buttons, self.position_slider, self.color_buttons,
                  *self.layer_boxes.values()):
            w.observe(self._on_control, names="value")
        controls = W.VBox([self.level_slider, self.axis_buttons, self.position_slider, self.color_buttons,
                           W.HTML("<b>layers</b>"), W.HBox(list(self.layer_boxes.values())), self.info],
                          layout=W.Layout(width="340px", flex="0 0 auto"))
        self.widget = W.HBox([controls, self.view])
        self.widget.add_class("artdeco-explorer")
        self._live = None  # the live trame widget (trame backends), updated in place
        self._show()

    # ---------------------------------------------------------------- display
    def _repr_mimebundle_(self, **kwargs):
        """The widget for JupyterLab, plus a PNG of the current view for readers without a kernel."""
        import base64

        from .fieldviz import png_bytes

        bundle = self.widget._repr_mimebundle_(**kwargs)
        bundle["image/png"] = base64.b64encode(png_bytes(self.scene.image())).decode("ascii")
        return bundle

    # ---------------------------------------------------------------- updates
    def set_fields(self, density, albedo=None, coarse=None) -> None:
        """New fields (the linked editor calls this after every detailization); keeps the slice and layers."""
        self.scene.set_fields(density, albedo, coarse)
        self.scene.update(layers=self.scene.layers)
        self._holding = True
        try:
            self._set_level_range()
            self._enable_coarse_layers()
        finally:
            self._holding = False
        self._show()

    def _set_level_range(self) -> None:
        top = np.log10(max(self.scene.dmax, 1e-6))
        s = self.level_slider
        s.min, s.max = -10.0, 10.0  # widen first: the new value must stay inside while min/max move
        s.value = float(np.clip(self.scene.level, 10 ** (top - 3), 10 ** top))
        s.min, s.max, s.step = float(top - 3), float(top), 0.01

    def _enable_coarse_layers(self) -> None:
        for n in ("coarse", "mask"):
            self.layer_boxes[n].disabled = self.scene.coarse is None

    _holding = False

    def _on_control(self, _change) -> None:
        if self._holding:
            return
        try:
            self.scene.update(level=self.level_slider.value, axis=self.axis_buttons.value,
                              position=self.position_slider.value, slice_color=self.color_buttons.value,
                              layers=[n for n, b in self.layer_boxes.items() if b.value])
        except ValueError as e:
            self.info.value = f"<span style='color:#b00'>{e}</span>"
            return
        self._show()

    def _show(self) -> None:
        """Put the current scene into ``view``: a new PNG, a new html scene, or a live-viewer update."""
        import ipywidgets as W

        from .fieldviz import png_bytes

        t0 = time.perf_counter()
        if self.backend == "static" or self.backend == "none":
            img = self.view.children[0] if self.view.children else W.Image(format="png")
            img.value = png_bytes(self.scene.image())
            self.view.children = (img,)
        elif self.backend in _LIVE and self._live is not None:
            self._live.viewer.update()
        else:
            from pyvista.jupyter.notebook import handle_plotter

            w, h = self.window_size
            new = handle_plotter(self.scene.plotter, backend=self.backend, width=f"{w}px", height=f"{h}px")
            if hasattr(new, "layout"):  # a fixed size: inside a flex box the iframe's "width: 100%" would collapse
                new.layout = W.Layout(width=f"{w + 2}px", height=f"{h + 2}px")
            old, self.view.children = self.view.children, (new,)
            for o in old:
                o.close()
            if self.backend in _LIVE:
                self._live = new
        self.last_update_s = time.perf_counter() - t0
        self.n_updates += 1
        s = self.scene
        iso = (f"iso-level {s.level:.3g}" + ("" if s.n_iso_points else " (empty: nothing above it)"))
        self.info.value = (f"{iso}; max density {s.dmax:.3g}<br>view #{self.n_updates} ({self.backend}) "
                           f"in {self.last_update_s:.2f} s" + (f"<br><i>{s.note}</i>" if s.note else ""))
