"""The detailizer of paper §3.1: two upsampling 3D CNNs, G_d (density) and G_a (albedo), plus the structure mask.

Layout (supplementary "Network architecture"; official ``threestudio/models/networks.py``, class ``DECORGAN``)::

    coarse k^3, 1 ch
      conv 3^3 dil 1 -> w     conv 3^3 dil 2 -> 2w    conv 3^3 dil 2 -> 4w
      conv 3^3 dil 1 -> 4w    conv 3^3 dil 1 -> 8w                         (all at k^3, padding = dilation)
      convT 4^3 s2 p1 -> 4w   (2k)^3     conv 3^3 -> 4w
      convT 4^3 s2 p1 -> 2w   (4k)^3     conv 3^3 -> out_channels         (K = 4k)
    LeakyReLU(0.02) after every layer but the last.

The official code uses w = 64 (about 18.7M parameters per network, ~1.5 TMAC per forward at 32^3 -> 128^3);
the toy default here is w = 8 (k = 16 -> K = 64), which trains on a laptop CPU.

The heads (§3.1)::

    Density  v_d = softplus(G_d(v)) * v_m      (v'_d in [0, inf), masked by the structure mask v_m)
    Albedo   v_a = sigmoid(G_a(v))              (v_a in [0, 1]^3, not masked, as in the paper)

They are written once, in :mod:`artdeco_lite.heads` (:func:`~artdeco_lite.heads.compose`), which also names the
toy preset's departures from them (bounded density, position planes, coordinate features, shell bias, solid
interior; all off at the paper's defaults).

``forward`` is the differentiable path the trainer uses; ``detailize`` is the numpy-in / numpy-out inference
path used by the editor and the demo: it runs :func:`artdeco_lite.fast.fastpath.run_detailizer`, which knows the
network only through its interface (``config``, ``mask``, ``heads``, ``G_d`` / ``G_a``), so the import runs one
way (fast/ never imports this module).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpointing import atomic_torch_save, check_state_shapes, torch_load
from .config_checks import check_types, drop_retired, fail, one_of
from .fast.fastpath import run_detailizer
from .heads import (DENSITY_ACTIVATIONS, PLANE_AXES, axis_view, coarse_inside, compose, fourier_axis, grid_index,
                    solid_floor)
from .voxels import DILATE_MODES, MAX_K, check_grid_size, structure_mask_t, validate_voxels

__all__ = ["UpsampleCNN", "DENSITY_ACTIVATIONS", "DetailizerConfig", "DetailizerOutput", "Detailizer",
           "receptive_field_of"]

COARSE_DILATIONS = (1, 2, 2, 1, 1)  # official DECORGAN encoder dilations
COARSE_WIDTHS = (1, 2, 4, 4, 8)  # multiples of w for the five coarse convs (64,128,256,256,512 at w=64)


class UpsampleCNN(nn.Module):
    """One upsampling network (G_d or G_a): (B, in_channels, k, k, k) -> (B, out_channels, 4k, 4k, 4k), raw logits.

    Fully convolutional: any k works. See the module docstring for the layer layout.
    """

    def __init__(self, in_channels: int = 1, out_channels: int = 1, width: int = 8, slope: float = 0.02,
                 coord_features: int = 0):
        super().__init__()
        if int(width) != width or width < 1:
            raise ValueError(f"width must be a positive integer; got {width!r}")
        w = int(width)
        layers: list[nn.Module] = []
        c = in_channels
        for mult, d in zip(COARSE_WIDTHS, COARSE_DILATIONS):  # five 3^3 convs at k^3, size kept
            layers.append(nn.Conv3d(c, mult * w, 3, padding=d, dilation=d))
            c = mult * w
        for c_out in (4 * w, 2 * w):  # twice: x2 upsampling, then a 3^3 conv at the new resolution
            layers.append(nn.ConvTranspose3d(c, c_out, 4, stride=2, padding=1))
            c = c_out
            layers.append(nn.Conv3d(c, c, 3, padding=1))
        layers[-1] = nn.Conv3d(c_out, out_channels, 3, padding=1)  # the last conv maps to the outputs
        self.layers = nn.ModuleList(layers)
        self.slope = slope
        self.width, self.in_channels, self.out_channels = w, in_channels, out_channels
        # DEPARTURE (the toy preset's coordinate features, heads.py item 3): CoordConv-style Fourier features of the
        # absolute fine-voxel coordinates, concatenated after the last x2 upsampling and mixed by a 1^3 conv before
        # the output conv. The toy styles are solid textures of those coordinates; a translation-equivariant CNN on
        # a binary grid sees a constant input deep inside a part and can only paint the mean colour there. The
        # features give it one global texture phase. 0 (the paper): no mix layer.
        self.coord_features = int(coord_features)
        self.mix = nn.Conv3d(2 * w + 6 * self.coord_features, 2 * w, 1) if self.coord_features else None

    def forward(self, x: torch.Tensor, offset=(0, 0, 0)) -> torch.Tensor:
        """x: (B, C_in, k, k, k) -> (B, C_out, 4k, 4k, 4k) pre-activation output. ``offset``: fine-voxel index of
        x's corner in the full grid (only used by the coordinate features, for cropped inference)."""
        n = len(self.layers)
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < n - 1:
                x = F.leaky_relu(x, self.slope, inplace=not x.requires_grad)
            if i == n - 2 and self.mix is not None:
                x = F.leaky_relu(self.mix_coords(x, offset), self.slope)
        return x

    def mix_coords(self, x: torch.Tensor, offset=(0, 0, 0)) -> torch.Tensor:
        """``self.mix(cat([x, heads.fourier_coords(...)], 1))`` without the concatenation: (B, 2w, X, Y, Z) -> (B, 2w, X,
        Y, Z). Same math: a GEMM over x's channels plus the features' part, which is separable (each feature
        depends on one axis), so it is three small (2w, size) products broadcast over the grid. On the CPU a 1^3
        Conv3d takes the slow im2col path and the cat copies 36 expanded feature channels: both CNNs' forward +
        backward at the toy config went from 2.28 to 1.80 s with this change alone (fp32, an AVX2 CPU, loaded)."""
        w = self.mix.weight[:, :, 0, 0, 0]  # (2w, C + 6n)
        c, m = x.shape[1], 2 * self.coord_features
        xl = x.permute(0, 2, 3, 4, 1)  # (B, X, Y, Z, C)
        if xl.is_contiguous():  # channels_last_3d (the CPU trainer): one GEMM on a view, output channels_last too;
            # the einsum below would copy x to the default layout and back (~10 % of both CNNs' step, AVX2 CPU)
            feat = self.mix.bias.to(x.dtype)  # (2w,), broadcast to (X, Y, Z, 2w) by the three axis parts
            for axis, (size, off) in enumerate(zip(x.shape[2:], offset)):
                f = fourier_axis(size, self.coord_features, off, x.device).to(w.dtype)  # (2n, size)
                part = (w[:, c + axis * m:c + (axis + 1) * m] @ f).T.to(x.dtype)  # (size, 2w)
                feat = feat + part.reshape([size if a == axis else 1 for a in range(3)] + [-1])
            return (torch.matmul(xl, w[:, :c].T.to(x.dtype)) + feat).permute(0, 4, 1, 2, 3)
        y = torch.einsum("oc,bcxyz->boxyz", w[:, :c].to(x.dtype), x)
        for axis, (size, off) in enumerate(zip(x.shape[2:], offset)):
            f = fourier_axis(size, self.coord_features, off, x.device).to(w.dtype)  # (2n, size)
            part = w[:, c + axis * m:c + (axis + 1) * m] @ f  # (2w, size)
            y = y + part.to(y.dtype).view(1, -1, *axis_view(axis, size))
        return y + self.mix.bias.to(y.dtype).view(1, -1, 1, 1, 1)

    def num_params(self) -> int:
        return sum(p.numel() for p in self.parameters())


def receptive_field_of(layers) -> int:
    """Receptive-field radius in coarse voxels, from the layer list (Conv3d / ConvTranspose3d).

    Returns r such that every output voxel lying in coarse cell c depends only on input voxels within Chebyshev
    distance r of c. Computed by walking an index interval backwards through the layers.
    """
    convs = [m for m in layers if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d))]
    scale = 1  # output voxels per coarse voxel
    for m in convs:
        scale *= m.stride[0] if isinstance(m, nn.ConvTranspose3d) else 1
    lo, hi = 0, scale - 1  # output indices belonging to coarse cell c = 0
    for m in reversed(convs):
        k, s, p, d = m.kernel_size[0], m.stride[0], m.padding[0], m.dilation[0]
        if isinstance(m, nn.ConvTranspose3d):  # out[o] gets in[i] * W[o + p - s*i], 0 <= o + p - s*i <= d*(k-1)
            lo, hi = -((-(lo + p - d * (k - 1))) // s), (hi + p) // s
        else:  # out[o] reads in[o*s - p + d*j], j = 0..k-1  (stride 1 here)
            lo, hi = lo * s - p, hi * s - p + d * (k - 1)
    return max(-lo, hi)


@dataclass
class DetailizerConfig:
    """Hyper-parameters of the detailizer (paper §3.1 + supplementary). Defaults = the paper's plain heads (softplus
    density from G_d alone) with the official stage-1 mask, at a CPU scale (``width``, marked SCALE). The other
    fields are the toy preset's named departures (``artdeco_lite/configs/toy.json``); 0 turns each one off."""

    width: int = 8  # SCALE: w, channels of the first conv (paper / official 64)
    factor: int = 4  # K / k; fixed by the two x2 transposed convs (paper: 32 -> 128)
    mask_dilate: str = "fine"  # structure mask v_m: official stage 1 "fine" (one fine voxel); the paper text
    # "coarse" (one coarse voxel), the official stage 2 "none"
    density_activation: str = "softplus"  # v'_d = softplus(G_d + bias) (§3.1, official), or "sigmoid":
    # v_d = density_scale * sigmoid(G_d + bias) * v_m, bounded (:data:`DENSITY_ACTIVATIONS`)
    density_scale: float = 1.0  # multiplies the activation (official: 1)
    density_bias: float = 0.0  # added to G_d's logits before the activation (official: none, 0)
    coord_features: int = 0  # sin/cos features of the fine coordinates per axis, mixed in after the last upsampling
    # (CoordConv-like; 0 = off = paper)
    shell_bias: float = 0.0  # subtracted from G_d's logits in the dilation shell of v_m (outside the upsampled
    # coarse voxels), so training starts from the coarse shape (0 = off = paper)
    solid_interior: int = 0  # fine voxels deeper than this inside the upsampled coarse shape get a full density
    # floor (density_scale with sigmoid, 50 with softplus): renders never see them (0 = off = paper)
    pos_grid: int = 0  # side K of learned world-space logit planes (a triplane: xy + xz + yz, summed) added to G_d
    # and G_a; zero init = the plain CNN at step 0 (0 = off = paper)
    pos_grid_cell: int = 1  # texel size of those planes in fine voxels: (K/c)-sided planes, bilinearly upsampled
    # (periodic) to K, so no detail finer than c voxels (1 = a texel per voxel)
    leaky_slope: float = 0.02  # LeakyReLU negative slope (official: 0.02)
    albedo_channels: int = 3  # RGB

    RETIRED = {"pos_grid_mode": "triplane"}  # retired keys of old configs -> their off value (from_dict)

    def __post_init__(self):
        check_types(self)
        if self.width < 1:
            fail(self, "width", "must be a positive integer")
        if self.factor != 4:
            fail(self, "factor", "is fixed to 4 by the architecture (two x2 transposed convs)")
        one_of(self, "mask_dilate", DILATE_MODES)
        one_of(self, "density_activation", DENSITY_ACTIVATIONS)
        for name in ("pos_grid", "coord_features", "solid_interior"):
            if getattr(self, name) < 0:
                fail(self, name, "must be an integer >= 0 (0 = off)")
        c = self.pos_grid_cell
        if c < 1 or (self.pos_grid and self.pos_grid % c):
            fail(self, "pos_grid_cell", f"must be a positive integer dividing pos_grid ({self.pos_grid})")
        if not self.density_scale > 0:
            fail(self, "density_scale", "must be > 0")
        if self.shell_bias < 0:
            fail(self, "shell_bias", "must be >= 0 (0 = off)")
        if self.albedo_channels < 1 or self.leaky_slope < 0:
            raise ValueError(f"albedo_channels must be >= 1 and leaky_slope >= 0; got {self.albedo_channels!r}, "
                             f"{self.leaky_slope!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "DetailizerConfig":
        """A config dict as saved by :meth:`Detailizer.save` (also of older files): the retired ``pos_grid_mode``
        loads at "triplane", or at any value without position planes (``pos_grid`` 0); other values raise."""
        d = dict(d)
        if not d.get("pos_grid") and "pos_grid_mode" in d:
            d.pop("pos_grid_mode")  # without planes the mode was never read
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)} - set(cls.RETIRED))
        if unknown:
            raise ValueError(f"unknown DetailizerConfig field(s) {unknown}")
        return cls(**drop_retired(d, cls.RETIRED, "detailizer"))


class DetailizerOutput(NamedTuple):
    density: torch.Tensor  # (B, 1, K, K, K) >= 0, zero outside the mask
    albedo: torch.Tensor  # (B, 3, K, K, K) in [0, 1]
    mask: torch.Tensor  # (B, 1, K, K, K) binary structure mask v_m


class Detailizer(nn.Module):
    """G_d + G_a + structure mask. ``Detailizer()`` (toy, w=8), ``Detailizer(width=64)`` or ``Detailizer(cfg)``."""

    def __init__(self, config: DetailizerConfig | None = None, **kwargs):
        super().__init__()
        if config is None:
            config = DetailizerConfig(**kwargs)
        elif kwargs:
            config = dataclasses.replace(config, **kwargs)
        self.config = config
        self.G_d = UpsampleCNN(1, 1, config.width, config.leaky_slope, config.coord_features)
        self.G_a = UpsampleCNN(1, config.albedo_channels, config.width, config.leaky_slope, config.coord_features)
        if config.pos_grid:  # the toy preset's position planes (heads.py item 2); zero init: the plain CNN at first
            g = int(config.pos_grid) // int(config.pos_grid_cell)  # stored texels, read upsampled to pos_grid
            self.pos_density = nn.Parameter(torch.zeros(1, 1, len(PLANE_AXES), g, g))
            self.pos_albedo = nn.Parameter(torch.zeros(1, config.albedo_channels, len(PLANE_AXES), g, g))
        self.metadata: dict = {}
        # Informational only, written after each `detailize` (never read back: with several threads they describe
        # whichever call finished last; the notebooks print them): the kernels ("bf16+channels_last" or "fp32"),
        # the coarse crop box ((x0, x1), (y0, y1), (z0, z1)) or None = the whole grid, and whether the fine layers
        # ran sparsely. The same per call: the FastOutput of artdeco_lite.fast.fastpath.run_detailizer.
        self.last_path: str | None = None
        self.last_crop = None
        self.last_sparse: bool | None = None

    # ------------------------------------------------------------------ differentiable path (trainer)
    def mask(self, v: torch.Tensor) -> torch.Tensor:
        """Structure mask v_m (§3.1): (B, 1, k, k, k) -> (B, 1, K, K, K)."""
        return structure_mask_t(v, self.config.factor, self.config.mask_dilate)

    def planes(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The position planes (pos_density (1, 1, 3, g, g), pos_albedo (1, C, 3, g, g)), or None without them."""
        return (self.pos_density, self.pos_albedo) if self.config.pos_grid else None

    def heads(self, v: torch.Tensor, mask: torch.Tensor, offset=(0, 0, 0)) -> tuple[torch.Tensor, torch.Tensor]:
        """Both networks and the heads (:func:`artdeco_lite.heads.compose`) on a grid: v (B, 1, k, k, k) and its
        mask (B, 1, K, K, K) -> density (B, 1, K, K, K), albedo (B, 3, K, K, K). ``offset``: the fine index of the
        grid's corner in the whole grid (a crop's), for the heads that read absolute positions."""
        cfg = self.config
        d_logit, a_logit = self.G_d(v, offset).float(), self.G_a(v, offset).float()
        idx = grid_index(offset, d_logit.shape[2:], d_logit.device)
        inside = coarse_inside(v, cfg.factor) if cfg.shell_bias else None
        return compose(cfg, d_logit, a_logit, idx, mask, inside, solid_floor(cfg, v), self.planes())

    def forward(self, v: torch.Tensor) -> DetailizerOutput:
        """v: (B, 1, k, k, k) float occupancy in {0, 1} -> DetailizerOutput (density, albedo, mask) at K = 4k."""
        if not isinstance(v, torch.Tensor) or v.dim() != 5 or v.shape[1] != 1:
            shape = tuple(v.shape) if hasattr(v, "shape") else type(v).__name__
            raise ValueError(f"forward expects a (B, 1, k, k, k) float tensor; got {shape}")
        if not v.is_floating_point():
            v = v.float()
        m = self.mask(v)
        density, albedo = self.heads(v, m)
        return DetailizerOutput(density, albedo, m)

    # ------------------------------------------------------------------ inference path (editor, demo)
    @torch.inference_mode()
    def detailize(self, voxels, fast: bool | None = None, crop: bool = True, sparse: bool | None = None,
                  max_k: int | None = MAX_K) -> tuple[np.ndarray, np.ndarray]:
        """Detailize one coarse grid.

        Parameters
        ----------
        voxels : array_like bool, (k, k, k) indexed [x, y, z]
        fast : bool or None
            True: bf16 autocast + channels_last_3d; False: plain fp32; None: auto (bf16 where the CPU has fast bf16,
            unless ``ARTDECO_DISABLE_BF16=1``). See :mod:`artdeco_lite.fast.fastpath`.
        crop : bool
            Run the CNNs only on the mask's bounding box plus the receptive field (exact inside the mask).
        sparse : bool or None
            Evaluate the four fine layers only where the mask's outputs depend on them (exact inside the mask).
            None: where it pays (see :func:`artdeco_lite.fast.fastpath.run_detailizer`). ``fast=False, crop=False,
            sparse=False`` is the naive dense fp32 forward.
        max_k : int or None
            Refuse grids larger than ``max_k``^3 (default :data:`artdeco_lite.voxels.MAX_K` = 64: output 256^3)
            before any work; None: no limit (a GPU with memory to spare).

        Returns
        -------
        density : float32 (K, K, K), zero outside the mask
        albedo : float32 (K, K, K, 3) in [0, 1]  (0 outside what was computed -- the crop, or with ``sparse`` the
            mask; those voxels carry no density)

        Runs on the device the weights are on (``det.to("cuda")`` first for a GPU; numpy in and out either way).
        Thread-safe: one detailizer may serve several threads (an eval-mode detailizer; nothing per call is kept
        on it but the informational ``last_path`` / ``last_crop`` / ``last_sparse``).
        """
        device = next(self.parameters()).device
        check_grid_size(np.shape(voxels), max_k=max_k)  # before validate_voxels copies a huge array
        v = torch.from_numpy(validate_voxels(voxels).astype(np.float32))[None, None].to(device)
        was_training = self.training
        if was_training:  # (the shipped detailizers load in eval mode: no mode flip shared between threads)
            self.eval()
        try:
            out = run_detailizer(self, v, fast=fast, crop=crop, sparse=sparse)
        finally:
            if was_training:
                self.train()
        self.last_path, self.last_crop, self.last_sparse = out.path, out.crop, out.sparse
        return out.density[0, 0].cpu().numpy(), np.ascontiguousarray(out.albedo[0].permute(1, 2, 3, 0).cpu().numpy())

    # ------------------------------------------------------------------ introspection
    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def receptive_field(self) -> int:
        """Receptive-field radius in coarse voxels (9 for the official layout), computed from the layers."""
        return receptive_field_of(self.G_d.layers)

    def summary(self, k: int = 16) -> str:
        w = self.config.width
        widths = ",".join(str(m * w) for m in COARSE_WIDTHS) + f" | up {4 * w},{2 * w}"
        extra = self.num_parameters() - self.G_d.num_params() - self.G_a.num_params()  # position planes
        planes = f" + planes {extra:,}" if extra else ""
        return (f"Detailizer(w={w}: convs {widths}; G_d {self.G_d.num_params():,} + G_a {self.G_a.num_params():,}"
                f"{planes} = {self.num_parameters():,} params; k={k} -> K={k * self.config.factor}; mask={self.config.mask_dilate}; "
                f"RF={self.receptive_field()} coarse voxels)")

    # ------------------------------------------------------------------ persistence
    def save(self, path, **metadata) -> None:
        """Write {config, state_dict, metadata} atomically (:func:`artdeco_lite.checkpointing.atomic_torch_save`)."""
        atomic_torch_save({"config": dataclasses.asdict(self.config), "state_dict": self.state_dict(),
                           "metadata": {**self.metadata, **metadata}}, path)

    @classmethod
    def load(cls, path, map_location="cpu") -> "Detailizer":
        """Load a file written by :meth:`save` (``torch.load(weights_only=True)``: no pickled code runs).

        The file's config is checked against its weights on a meta-device skeleton (no memory) before the model
        is built, so a small file cannot make it allocate more than the weights it holds."""
        payload = torch_load(path, map_location=map_location)
        if not isinstance(payload, dict) or not {"config", "state_dict"} <= payload.keys():
            raise ValueError(f"{path} is not a Detailizer checkpoint (expected keys config, state_dict, metadata)")
        config = DetailizerConfig.from_dict(payload["config"])
        with torch.device("meta"):
            skeleton = cls(config)
        check_state_shapes(skeleton.state_dict(), payload["state_dict"], path)
        model = cls(config)
        model.load_state_dict(payload["state_dict"])
        model.metadata = dict(payload.get("metadata", {}))
        return model
