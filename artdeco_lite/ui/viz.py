"""Plotting helpers shared by the notebooks; safe on a machine with no display.

Importing this module calls :func:`setup_headless` (EGL off-screen rendering for VTK when there is
no ``DISPLAY``). Nothing here calls ``show()``: functions return a ``pv.Plotter`` or a matplotlib
``Figure``/``Axes`` and the caller shows it (in a notebook: ``plotter.show()`` with the static
backend stores a PNG in the notebook).

Coordinates: pyvista pictures are drawn in world coordinates, the grid spanning [-1, 1]^3 with z up
(:mod:`artdeco_lite.voxels`); matplotlib pictures use voxel indices [x, y, z].
"""
from __future__ import annotations

import os

import numpy as np


def setup_headless() -> bool:
    """Without a ``DISPLAY``, make VTK render off-screen through EGL. Returns True if it did.

    Sets ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` and ``PYVISTA_OFF_SCREEN=true`` (only if
    unset), and ``pyvista.OFF_SCREEN`` when pyvista is already imported.
    """
    if os.environ.get("DISPLAY"):
        return False
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    import sys
    if "pyvista" in sys.modules:
        sys.modules["pyvista"].OFF_SCREEN = True
    return True


setup_headless()

import matplotlib.pyplot as plt  # noqa: E402  (after setup_headless on purpose)
import pyvista as pv  # noqa: E402

from ..voxels import validate_voxels  # noqa: E402

JUPYTER_BACKENDS = ("static", "trame", "html", "client", "server", "none")
# Default camera: front-left, above, z up (the front of furniture faces -y).
CAMERA = [(2.9, -3.9, 2.6), (0.0, 0.0, -0.15), (0.0, 0.0, 1.0)]


BACKEND_ENV = "ARTDECO_PYVISTA_BACKEND"  # the ONE setting for pyvista's notebook backend (default "static")
_NEEDS_TRAME = ("trame", "html", "client", "server")  # interactive backends: need the optional trame packages


def set_backend(backend: str | None = None) -> str:
    """Set pyvista's Jupyter backend explicitly: "static" (PNG, stored in the notebook; default),
    "trame" or "html" for interactive use in a live JupyterLab. None: ``$ARTDECO_PYVISTA_BACKEND`` or
    "static". Called on import, so pyvista's own default (trame when installed) is never used silently.
    Returns the backend set; ImportError when an interactive one is asked for without trame installed."""
    import importlib.util

    backend = backend if backend is not None else os.environ.get(BACKEND_ENV, "static")
    if backend not in JUPYTER_BACKENDS:
        raise ValueError(f"backend must be one of {JUPYTER_BACKENDS}; got {backend!r}")
    if backend in _NEEDS_TRAME and importlib.util.find_spec("trame") is None:
        raise ImportError(f"pyvista backend {backend!r} needs the optional trame packages "
                          f"(pip install -e '.[lab]', which `make setup` does); use 'static' (PNG) instead")
    if backend in _NEEDS_TRAME:
        _no_wasm_download()
    pv.set_jupyter_backend(backend)
    return backend


def _no_wasm_download() -> None:
    """No network at run time: pyvista's trame setup registers trame-vtklocal (installed with the lab extra),
    which otherwise downloads VTK's WebAssembly build from gitlab.kitware.com in a background task. Offline,
    that task fails and prints its traceback to the kernel's stderr. None of our backends uses it (html/client
    are vtk.js, server is remote rendering), so point it at an empty local folder unless the user set one."""
    if not os.environ.get("VTK_WASM_DIR_OVERRIDE"):
        import tempfile

        os.environ["VTK_WASM_DIR_OVERRIDE"] = tempfile.mkdtemp(prefix="artdeco_no_vtk_wasm_")


try:
    set_backend()
except (ImportError, ValueError) as _e:  # a bad $ARTDECO_PYVISTA_BACKEND must not break the import
    import warnings

    warnings.warn(f"{_e}; using the static backend", stacklevel=1)
    set_backend("static")


def voxel_mesh(v) -> pv.UnstructuredGrid:
    """The occupied voxels of a (k, k, k) grid as hexahedral cells in world coordinates [-1, 1]^3."""
    a = validate_voxels(v)
    k = a.shape[0]
    grid = pv.ImageData(dimensions=(k + 1,) * 3, spacing=(2.0 / k,) * 3, origin=(-1.0, -1.0, -1.0))
    grid.cell_data["occupied"] = a.ravel(order="F").astype(np.uint8)   # VTK cells are x-fastest
    return grid.threshold(0.5, scalars="occupied")


def new_plotter(shape=(1, 1), window_size=(400, 400), plotter=None) -> pv.Plotter:
    """A pyvista Plotter with ``shape`` = (rows, cols) subplots (or ``plotter`` itself if given)."""
    if plotter is not None:
        return plotter
    return pv.Plotter(shape=shape, window_size=list(window_size))


def voxel_plotter(v, color="tan", plotter: pv.Plotter | None = None, opacity: float = 1.0,
                  show_edges: bool = True, window_size=(400, 400), title: str | None = None,
                  box: bool = True) -> pv.Plotter:
    """Draw a (k, k, k) grid as cubes in [-1, 1]^3 (z up) and return the plotter (not shown).

    Pass ``plotter`` to draw into an existing one (e.g. overlay a mask with ``opacity=0.3``).
    ``box`` draws the outline of the [-1, 1]^3 grid.
    """
    p = new_plotter(window_size=window_size, plotter=plotter)
    p.add_mesh(voxel_mesh(v), color=color, opacity=opacity, show_edges=show_edges,
               edge_color="#333333", line_width=0.5)
    if box:
        p.add_mesh(pv.Box((-1, 1, -1, 1, -1, 1)).outline(), color="grey", line_width=1)
    if title:
        p.add_text(title, font_size=10)
    p.camera_position = CAMERA
    return p


def voxels_side_by_side(grids, titles=None, colors=None, window_size=(300, 300)) -> pv.Plotter:
    """One row of pyvista views, one per grid (each (k, k, k), k may differ). Returns the plotter."""
    grids = list(grids)
    n = len(grids)
    p = new_plotter(shape=(1, n), window_size=(window_size[0] * n, window_size[1]))
    for i, v in enumerate(grids):
        p.subplot(0, i)
        color = colors[i] if colors is not None else "tan"
        voxel_plotter(v, color=color, plotter=p, title=titles[i] if titles else None)
    return p


def plot_voxels_mpl(v, ax=None, color="tab:blue", title: str | None = None, edgecolor="k"):
    """Matplotlib ``ax.voxels`` picture of a (k, k, k) grid in voxel-index axes. Returns the Axes."""
    a = validate_voxels(v, allow_empty=True)
    if ax is None:
        ax = plt.figure(figsize=(3, 3)).add_subplot(projection="3d")
    ax.voxels(a, facecolors=color, edgecolor=edgecolor, linewidth=0.15)
    k = a.shape[0]
    ax.set_xlim(0, k); ax.set_ylim(0, k); ax.set_zlim(0, k)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=20, azim=-60)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    return ax


def voxel_grid_figure(grids, titles=None, ncols: int = 5, size: float = 2.4, color="tab:blue"):
    """A matplotlib figure with one ``ax.voxels`` panel per grid, ``ncols`` per row. Returns the Figure."""
    grids = list(grids)
    nrows = (len(grids) + ncols - 1) // ncols
    fig = plt.figure(figsize=(size * ncols, size * nrows))
    for i, v in enumerate(grids):
        plot_voxels_mpl(v, fig.add_subplot(nrows, ncols, i + 1, projection="3d"), color=color,
                        title=titles[i] if titles else None)
    fig.tight_layout()
    return fig


def plot_mask_slices(coarse, masks: dict, axis: int = 1, index: int | None = None, figsize_per=3.0):
    """Compare structure masks on one slice: for each mask (K, K, K), show the nearest-upsampled
    input (dark), the rest of the mask (light) and the outside (white), with voxel counts.

    Parameters
    ----------
    coarse : bool (k, k, k), the input grid.
    masks : {name: bool (K, K, K)} with K a multiple of k.
    axis : slicing axis (0 = x, 1 = y, 2 = z); index: fine slice index (default: the middle).

    Returns
    -------
    matplotlib Figure.
    """
    from matplotlib.colors import ListedColormap
    from ..voxels import upsample_nearest
    c = validate_voxels(coarse)
    masks = {n: validate_voxels(m, n) for n, m in masks.items()}
    K = next(iter(masks.values())).shape[0]
    up = upsample_nearest(c, K // c.shape[0])
    index = K // 2 if index is None else index
    cmap = ListedColormap(["white", "#9ecae1", "#08306b", "red"])
    fig, axes = plt.subplots(1, len(masks), figsize=(figsize_per * len(masks), figsize_per + 0.4))
    for ax, (name, m) in zip(np.atleast_1d(axes), masks.items()):
        code = np.take(m, index, axis) * 1 + np.take(up, index, axis) * 1
        code[np.take(up & ~m, index, axis)] = 3                      # input outside the mask: an error
        other = [d for d in range(3) if d != axis]
        ax.imshow(code.T if other[0] < other[1] else code, origin="lower", cmap=cmap, vmin=0, vmax=3,
                  interpolation="nearest")
        ax.set_title(f"{name}\n|mask| = {int(m.sum())}", fontsize=9)
        ax.set_xticks([]); ax.set_yticks([])
        ax.set_xlabel("xyz"[other[0]]); ax.set_ylabel("xyz"[other[1]])
    fig.suptitle(f"slice {'xyz'[axis]} = {index} of {K}: dark = upsampled input, light = mask only", fontsize=9)
    fig.tight_layout()
    return fig


def cameras_plotter(cameras, voxels=None, plotter: pv.Plotter | None = None, frustum_depth: float = 0.6,
                    rays_per_side: int = 0, ray_length: float | None = None, colors=None,
                    window_size=(560, 440), camera_position=None, labels: bool = True) -> pv.Plotter:
    """Draw pinhole cameras (:class:`artdeco_lite.cameras.Cameras`) as frustums, optionally with a few of
    their rays and a voxel grid, in world coordinates. Returns the plotter (not shown).

    Each frustum is the pyramid from the camera centre to its image plane at ``frustum_depth`` in front of
    it (a square image, vertical field of view ``fovy``), with a small triangle on the top edge marking the
    image's "up". ``rays_per_side > 0`` draws ``rays_per_side^2`` rays per camera through evenly spaced
    pixel centres, ``ray_length`` long (default: the camera distance + 1.5, past the [-1, 1]^3 box).
    ``camera_position``: a pyvista camera position; default a view from front-left-above fitted to everything.
    """
    from ..cameras import get_rays

    p = voxel_plotter(voxels, plotter=plotter, window_size=window_size) if voxels is not None else \
        new_plotter(window_size=window_size, plotter=plotter)
    if voxels is None:
        p.add_mesh(pv.Box((-1, 1, -1, 1, -1, 1)).outline(), color="grey", line_width=1)
    c2w = cameras.c2w.detach().cpu().double().numpy()
    tan = np.tan(cameras.fovy.detach().cpu().double().numpy() / 2)
    palette = colors or ["tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown"]
    for v in range(len(c2w)):
        R, eye, col = c2w[v, :3, :3], c2w[v, :3, 3], palette[v % len(palette)]
        s = frustum_depth * tan[v]
        corners = np.array([[-s, s, -frustum_depth], [s, s, -frustum_depth], [s, -s, -frustum_depth],
                            [-s, -s, -frustum_depth]]) @ R.T + eye  # camera looks along -z_cam
        tip = np.array([0.0, 1.6 * s, -frustum_depth]) @ R.T + eye
        seg = [eye, corners[0], eye, corners[1], eye, corners[2], eye, corners[3],
               corners[0], corners[1], corners[1], corners[2], corners[2], corners[3], corners[3], corners[0],
               corners[0], tip, tip, corners[1]]
        p.add_mesh(pv.line_segments_from_points(np.array(seg)), color=col, line_width=2)
        if labels:
            p.add_point_labels(eye[None], [f"{v}"], font_size=12, text_color=col, shape=None,
                               show_points=False, always_visible=True)
        if rays_per_side > 0:
            n = int(rays_per_side)
            o, d = get_rays(cameras[v], n, n)
            length = ray_length if ray_length is not None else float(np.linalg.norm(eye)) + 1.5
            o, d = o.reshape(-1, 3).double().numpy(), d.reshape(-1, 3).double().numpy()
            ends = np.stack([o, o + length * d], 1).reshape(-1, 3)
            p.add_mesh(pv.line_segments_from_points(ends), color=col, line_width=1, opacity=0.6)
    if camera_position is not None:
        p.camera_position = camera_position
    else:
        p.camera_position = [(6.5, -7.5, 5.5), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)]
        p.reset_camera()  # keep the direction, fit the cameras and the box
    return p


class _Diagram:
    """Box-and-arrow drawing helpers on one matplotlib Axes (used by :func:`pipeline_figure`)."""

    colours = {"data": "#e8e8e8", "net": "#cfe2ff", "fixed": "#fde2c4", "prior": "#f8d0d0", "loss": "#d4f0d4"}
    toy, blue, fs = "#7b2fa8", "tab:blue", 8  # the toy preset's colour; the backward pass; the font size (>= 8 pt)

    def __init__(self, ax):
        self.ax = ax

    def box(self, x, y, text, kind, w=1.7, h=0.72, ls="-", ec="0.3"):
        """A rounded box centred at (x, y); returns (x, y, w, h) for :meth:`arrow`."""
        from matplotlib.patches import FancyBboxPatch

        self.ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.04",
                                         fc=self.colours[kind], ec=ec, lw=1.2 if ls != "-" else 1, ls=ls))
        self.ax.text(x, y, text, ha="center", va="center", fontsize=self.fs)
        return x, y, w, h

    def arrow(self, a, b, text=None, ls="-", rad=0.0, dy=0.12, colour="0.2", horizontal=None, dx=0.0):
        """An arrow from box ``a`` to box ``b``, leaving each on the side facing the other (or as told)."""
        from matplotlib.patches import FancyArrowPatch

        (xa, ya, wa, ha), (xb, yb, wb, hb) = a, b
        if horizontal if horizontal is not None else abs(xb - xa) * 0.72 >= abs(yb - ya) * 1.7:
            p, q = (xa + np.sign(xb - xa) * wa / 2, ya), (xb - np.sign(xb - xa) * wb / 2, yb)
        else:
            p, q = (xa, ya + np.sign(yb - ya) * ha / 2), (xb, yb - np.sign(yb - ya) * hb / 2)
        self.ax.add_patch(FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=11, lw=1, ls=ls, color=colour,
                                          connectionstyle=f"arc3,rad={rad}"))
        if text:
            self.ax.text((p[0] + q[0]) / 2 + dx, (p[1] + q[1]) / 2 + dy, text, ha="center", va="bottom",
                         fontsize=self.fs, color=colour)

    def note(self, x, y, text, **kw):
        """A toy-preset departure, in purple."""
        self.ax.text(x, y, text, ha="center", va="center", fontsize=self.fs, color=self.toy, **kw)


def pipeline_figure(figsize=(13.5, 6.0)):
    """The ART-DECO training step as a box-and-arrow diagram (paper §3.1-3.2, Eq. (1)-(3)); returns the Figure.

    coarse voxels v -> G_d, G_a and the structure mask v_m -> fields v_d, v_a -> renderer R (one group of 4 cameras)
    -> images x_i and masks m_i. The images reach the frozen prior (CFG) by one of two branches: the paper's Eq. (1)
    (x0-form SDS: x_t = alpha_t x_i + sigma_t eps with fresh noise, loss ||x_i - sg(x0_hat_i)||^2) or the toy
    preset's Interval Score Matching (x_t by DDIM inversion of the render, no fresh noise; dashed purple). m_i vs the
    coarse masks m_hat_i -> L_reg (Eq. (2)); L = L_SDS + lambda_reg L_reg (Eq. (3)); gradients flow back to the CNNs.
    Purple notes name the toy preset's other departures (configs/toy.json).
    """
    fig, ax = plt.subplots(figsize=figsize)
    ax.set_xlim(0, 14.95); ax.set_ylim(-0.35, 5.75); ax.axis("off")
    d = _Diagram(ax)
    _pipeline_arrows(d, _pipeline_nodes(d))
    _pipeline_backward(d)
    fig.tight_layout()
    return fig


def _pipeline_nodes(d: _Diagram) -> dict:
    """The boxes and notes of :func:`pipeline_figure` -> {name: (x, y, w, h)}."""
    # ---- the detailizer
    v = d.box(0.95, 3.0, "coarse voxels $v$\n$k^3$, binary", "data", w=1.6)
    vm = d.box(3.2, 5.05, "mask $v_m$: paper (§3.1) $\\uparrow\\!\\mathrm{dil}(v)$, one coarse voxel;\n"
             "official code, default, toy: $\\mathrm{dil}^{(K)}(\\uparrow\\! v)$, one fine voxel", "fixed", w=3.3,
             h=0.72)
    gd = d.box(3.05, 3.45, r"$G_d$ (3D CNN)" "\n" r"softplus $\cdot\, v_m$ = $v_d$", "net")
    ga = d.box(3.05, 2.5, r"$G_a$ (3D CNN)" "\n" r"sigmoid = $v_a$", "net")
    d.note(5.05, 1.8, "toy: $v_d = 50\\,\\sigma(G_d + P_d + 3)\\cdot v_m$,\nposition planes $P$, coord. features,\n"
         "solid interior, shell bias 6")
    rend = d.box(5.75, 3.0, "renderer $\\mathbf{R}$\none group of 4\nMVDream cameras $\\mathbf{c}_i$", "fixed",
               w=1.9, h=1.0)
    # ---- the two SDS branches into one frozen prior
    sds_x0 = d.box(8.2, 4.85, "paper, Eq. (1): fresh noise $\\epsilon$\n$x_t = \\alpha_t x_i + \\sigma_t \\epsilon$,\n"
                 "$t$ ramps from $0.98$ to $U(0.02, 0.5)$", "fixed", w=2.4, h=0.95)
    ism = d.box(8.2, 3.05, "toy preset: ISM (no fresh noise)\n$x_t$ = DDIM inversion of $x_i$ with $\\varnothing$\n"
              "$0 \\to s = t - \\delta \\to t$;  $t \\sim U(0.02, 0.5)$", "fixed", w=2.4, h=0.95,
              ls="--", ec=d.toy)
    prior = d.box(10.75, 3.95, "frozen prior\n$\\epsilon_\\theta(x_t; y, \\mathbf{c}_i, t)$ with CFG\n"
                "scale $s$: paper 50, toy 7.5", "prior", w=2.05, h=0.95)
    l_x0 = d.box(13.3, 4.85, r"$\mathcal{L}_{SDS} = \|x_i - \mathrm{sg}(\hat x_i)\|^2$" "\n"
               "Eq. (1) (x0-form SDS)", "loss", w=2.2)
    l_ism = d.box(13.3, 3.05, "$\\mathcal{L}_{ISM}$ (LucidDreamer), not Eq. (1):\ngrad $= (\\sigma_t/\\alpha_t)\\,"
                "(\\hat\\epsilon^{cfg}(x_t)$\n$- \\,\\hat\\epsilon(x_s; \\varnothing, s))$", "loss", w=2.3, h=0.95,
                ls="--", ec=d.toy)
    # ---- the mask loss and the total
    coarse = d.box(5.75, 0.8, "coarse masks $\\hat m_i$ = $\\mathbf{R}$(coarse voxels\nat density 100): paper, toy;\n"
                 "official code, default: $\\mathbf{R}(v_m)$", "fixed", w=2.45, h=0.85)
    reg = d.box(10.75, 1.5, r"$\mathcal{L}_{reg} = \|m_i - \hat m_i\|^2$" "\n" "Eq. (2)", "loss", w=1.9)
    d.note(10.75, 0.85, "toy: growth ($m_i > \\hat m_i$) $\\times 4$")
    total = d.box(13.3, 1.5, r"$\mathcal{L} = \mathcal{L}_{SDS} + \lambda_{reg}\mathcal{L}_{reg}$" "\n"
                r"Eq. (3), $\lambda_{reg}: 10^4 \to 10$", "loss", w=2.2, h=0.85)
    d.note(13.5, 0.85, "toy: $\\mathcal{L}_{ISM}$ for $\\mathcal{L}_{SDS}$, $\\lambda_{reg} \\times 30$")

    return {"v": v, "vm": vm, "gd": gd, "ga": ga, "rend": rend, "sds_x0": sds_x0, "ism": ism, "prior": prior,
            "l_x0": l_x0, "l_ism": l_ism, "coarse": coarse, "reg": reg, "total": total}


def _pipeline_arrows(d: _Diagram, b: dict) -> None:
    """The forward arrows of :func:`pipeline_figure` between the boxes ``b``."""
    from matplotlib.patches import FancyArrowPatch

    v, vm, gd, ga, rend, sds_x0, ism, prior = (b[n] for n in ("v", "vm", "gd", "ga", "rend", "sds_x0", "ism", "prior"))
    l_x0, l_ism, coarse, reg, total = (b[n] for n in ("l_x0", "l_ism", "coarse", "reg", "total"))
    d.arrow(v, gd); d.arrow(v, ga); d.arrow(v, vm); d.arrow(vm, gd)
    d.arrow(gd, rend, "$v_d$"); d.arrow(ga, rend, "$v_a$", dy=-0.35)
    d.arrow(rend, sds_x0, "images $x_i$", dx=-0.45, dy=0.0, horizontal=True)
    d.arrow(rend, ism, ls="--", colour=d.toy, horizontal=True)
    d.arrow(sds_x0, prior, horizontal=True); d.arrow(ism, prior, ls="--", colour=d.toy, horizontal=True)
    d.arrow(prior, l_x0, "$\\hat x_i$", horizontal=True, dy=0.0, dx=-0.22)
    d.arrow(prior, l_ism, ls="--", colour=d.toy, horizontal=True)
    d.arrow(rend, reg, "opacity $m_i$", dy=0.02, dx=0.4)
    d.arrow(v, coarse, rad=0.3, horizontal=True); d.arrow(coarse, reg, r"$\hat m_i$", dy=0.02)
    d.arrow(l_ism, total, ls="--", colour=d.toy)
    d.ax.add_patch(FancyArrowPatch((14.4, 4.85), (14.4, 1.5), arrowstyle="-|>", mutation_scale=11, lw=1,
                                   color="0.2", connectionstyle="arc3,rad=-0.12"))
    d.arrow(reg, total)


def _pipeline_backward(d: _Diagram) -> None:
    """The backward pass, the detailizer frame, the legend and the title of :func:`pipeline_figure`."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    # ---- the backward pass
    d.ax.plot([12.45, 12.45, 3.75], [1.07, -0.05, -0.05], ls="--", lw=1, color=d.blue)  # back to the CNNs
    d.ax.add_patch(FancyArrowPatch((3.75, -0.05), (3.75, 2.05), arrowstyle="-|>", mutation_scale=11, lw=1,
                                   ls="--", color=d.blue))
    d.ax.text(9.3, 0.02, "backprop through $\\mathbf{R}$ into $G_d$, $G_a$ only (prior frozen; targets and "
              "$\\hat m_i$ detached); optimiser step", ha="center", va="bottom", fontsize=d.fs, color=d.blue)
    d.ax.add_patch(FancyBboxPatch((2.05, 2.1), 2.0, 1.8, boxstyle="round,pad=0.05", fc="none", ec=d.blue,
                                     lw=0.8, ls=":"))
    d.ax.text(3.05, 4.02, "the detailizer (trained)", ha="center", va="bottom", fontsize=d.fs, color=d.blue)
    d.ax.legend(handles=[Line2D([], [], color="0.2", label="the paper's method (package defaults)"),
                         Line2D([], [], color=d.toy, ls="--",
                                label="toy preset (configs/toy.json): ISM, notes in purple")],
                loc="upper center", bbox_to_anchor=(0.5, 1.0), ncol=2, fontsize=d.fs, frameon=False)
    d.ax.set_title("ART-DECO training: one step (paper §3.1-3.2) and the toy preset's departures", fontsize=10,
                   pad=16)
