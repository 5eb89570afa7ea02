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

Density  v_d = softplus(G_d(v)) * v_m      (§3.1: v'_d in [0, inf), masked by v_m)
Albedo   v_a = sigmoid(G_a(v))              (§3.1: v_a in [0, 1]^3, not masked, as in the paper)

``forward`` is the differentiable path the trainer uses; ``detailize`` is the numpy-in / numpy-out inference
path used by the editor and the demo, which can take the fast path of :mod:`artdeco_lite.fast.fastpath`.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpointing import atomic_torch_save
from .config_checks import check_types, drop_retired, fail, one_of
from .voxels import DILATE_MODES, MAX_K, check_grid_size, dilate_t, structure_mask_t, validate_voxels

__all__ = ["UpsampleCNN", "DENSITY_ACTIVATIONS", "DetailizerConfig", "DetailizerOutput", "Detailizer", "receptive_field_of"]

COARSE_DILATIONS = (1, 2, 2, 1, 1)  # official DECORGAN encoder dilations
COARSE_WIDTHS = (1, 2, 4, 4, 8)  # multiples of w for the five coarse convs (64,128,256,256,512 at w=64)
PLANES = {"triplane": 3, "sides": 2}  # position planes per pos_grid_mode ("full" is one K^3 grid)
POS_GRID_MODES = ("full", *PLANES)  # the values of pos_grid_mode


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
        # DEPARTURE (issue 11): CoordConv-style Fourier features of the absolute fine-voxel coordinates, concatenated
        # after the last x2 upsampling and mixed by a 1^3 conv before the output conv. The toy styles are solid
        # textures of those coordinates; a translation-equivariant CNN on a binary grid sees a constant input deep
        # inside a part and can only paint the mean colour there. The features give it one global texture phase.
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
        """``self.mix(cat([x, fourier_coords(...)], 1))`` without the concatenation: (B, 2w, X, Y, Z) -> (B, 2w, X,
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
            y = y + part.to(y.dtype).view(1, -1, *_axis_view(axis, size))
        return y + self.mix.bias.to(y.dtype).view(1, -1, 1, 1, 1)

    def num_params(self) -> int:
        return sum(p.numel() for p in self.parameters())


def fourier_periods(n: int) -> list[float]:
    """The periods P_j = 4 * 2^(j/2) fine voxels, j < n, of the coordinate features."""
    return [4.0 * 2 ** (j / 2) for j in range(n)]


def fourier_features_at(coords: torch.Tensor, n: int) -> torch.Tensor:
    """:func:`fourier_coords` at N points: fine-voxel indices (N, 3) (absolute) -> (N, 6n) float32, same order."""
    i = coords.float() + 0.5
    feats = []
    for axis in range(3):
        for p in fourier_periods(n):
            a = (2 * torch.pi / p) * i[:, axis]
            feats += [torch.sin(a), torch.cos(a)]
    return torch.stack(feats, 1)


def fourier_axis(size: int, n: int, offset: int = 0, device=None) -> torch.Tensor:
    """One axis of :func:`fourier_coords`: (2n, size) float32, rows sin, cos of 2 pi (i + offset + 0.5) / P_j."""
    i = torch.arange(size, dtype=torch.float32, device=device) + offset + 0.5
    feats = []
    for p in fourier_periods(n):
        a = (2 * torch.pi / p) * i
        feats += [torch.sin(a), torch.cos(a)]
    return torch.stack(feats)


def fourier_coords(shape, n: int, offset=(0, 0, 0), device=None) -> torch.Tensor:
    """(1, 6n, X, Y, Z) sin/cos of 2 pi (i + 0.5) / P_j per axis, periods P_j = 4 * 2^(j/2) fine voxels (axis x
    first, then y, z; the channel order :meth:`UpsampleCNN.mix_coords` and the sparse path assume)."""
    feats = [fourier_axis(size, n, off, device).view(2 * n, *_axis_view(axis, size)).expand(-1, *shape)
             for axis, (size, off) in enumerate(zip(shape, offset))]
    return torch.cat(feats)[None]


def _axis_view(axis: int, size: int) -> tuple[int, int, int]:
    """(size, 1, 1), (1, size, 1) or (1, 1, size): a per-axis vector broadcast over a 3D grid."""
    return tuple(size if a == axis else 1 for a in range(3))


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


DENSITY_ACTIVATIONS = ("softplus", "sigmoid")  # §3.1's softplus (paper, official); sigmoid: bounded, the toy preset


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

    @property
    def pos_grid_mode(self) -> str:
        """Position planes are always a triplane (read-only; the "full" and "sides" modes are retired)."""
        return "triplane"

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
        if config.pos_grid:  # learned positional embedding of the fine voxels (zero init: starts as the plain CNN)
            g = int(config.pos_grid) // int(config.pos_grid_cell)  # stored texels; _pos upsamples them to pos_grid
            shape = (g, g, g) if config.pos_grid_mode == "full" else (PLANES[config.pos_grid_mode], g, g)
            self.pos_density = nn.Parameter(torch.zeros(1, 1, *shape))
            self.pos_albedo = nn.Parameter(torch.zeros(1, config.albedo_channels, *shape))
        self.metadata: dict = {}
        # Informational only, written after each `detailize` (never read back: with several threads they describe
        # whichever call finished last): the kernels ("bf16+channels_last" or "fp32"), the coarse crop box
        # ((x0, x1), (y0, y1), (z0, z1)) or None = the whole grid, and whether the fine layers ran sparsely.
        self.last_path: str | None = None
        self.last_crop = None
        self.last_sparse: bool | None = None

    # ------------------------------------------------------------------ differentiable path (trainer)
    def mask(self, v: torch.Tensor) -> torch.Tensor:
        """Structure mask v_m (§3.1): (B, 1, k, k, k) -> (B, 1, K, K, K)."""
        return structure_mask_t(v, self.config.factor, self.config.mask_dilate)

    def heads(self, v: torch.Tensor, mask: torch.Tensor, offset=(0, 0, 0)) -> tuple[torch.Tensor, torch.Tensor]:
        """Run both networks and the output activations. v: (B,1,k,k,k) -> density (B,1,K,K,K), albedo (B,3,K,K,K)."""
        d_logit, a_logit = self.G_d(v, offset).float(), self.G_a(v, offset).float()
        ix, iy, iz = [torch.arange(n, device=d_logit.device) + int(o) for o, n in zip(offset, d_logit.shape[2:])]
        idx = (ix[:, None, None], iy[None, :, None], iz[None, None, :])  # absolute fine indices, broadcast to the grid
        inside = F.interpolate(v.float(), scale_factor=self.config.factor, mode="nearest") if self.config.shell_bias \
            else None
        density, albedo = self.activate(d_logit, a_logit, idx, inside)
        density = density * mask
        if self.config.solid_interior:
            density = torch.maximum(density, self.solid_interior(v))
        return density, albedo

    def activate(self, d_logit: torch.Tensor, a_logit: torch.Tensor, idx, inside: torch.Tensor | None):
        """The heads after the CNNs, before the mask: position planes, shell bias, activations (§3.1 + issue 11).

        ``d_logit`` (B, 1, *S), ``a_logit`` (B, 3, *S) at the fine voxels with absolute indices ``idx`` = (ix, iy, iz),
        broadcastable to S (a grid: S = (X, Y, Z); the sparse path: N points, S = (N,)); ``inside`` (B, 1, *S): 1 where
        the voxel's coarse voxel is occupied (only read with ``shell_bias``). -> density (B, 1, *S), albedo (B, 3, *S).
        """
        cfg = self.config
        if cfg.pos_grid:  # wrapped: the grids tile space (k = 32 at pos_grid 64)
            idx = tuple(i % cfg.pos_grid for i in idx)
            d_logit = d_logit + self._pos(self.pos_density, idx)
            a_logit = a_logit + self._pos(self.pos_albedo, idx)
        if cfg.shell_bias:  # the dilation shell of v_m: fine voxels whose coarse voxel is empty
            d_logit = d_logit - cfg.shell_bias * (1.0 - inside)
        act = torch.sigmoid if cfg.density_activation == "sigmoid" else F.softplus
        return act(d_logit + cfg.density_bias) * cfg.density_scale, torch.sigmoid(a_logit)

    def solid_interior(self, v: torch.Tensor) -> torch.Tensor:
        """The density floor of ``solid_interior`` (issue 11): (B, 1, k, k, k) -> (B, 1, K, K, K), "full" on the fine
        voxels deeper than ``solid_interior`` inside the upsampled coarse shape, 0 elsewhere."""
        r = int(self.config.solid_interior)
        inner = F.pad(F.interpolate(v.float(), scale_factor=self.config.factor, mode="nearest"), (r,) * 6)
        # erode by r fine voxels (a (2r+1)^3 cube = r erosions by 3^3), outside = empty: min = -max(-x), separable
        inner = -dilate_t(-inner, r)[..., r:-r, r:-r, r:-r]
        full = self.config.density_scale if self.config.density_activation == "sigmoid" else 50.0
        return full * inner

    def _pos(self, p: torch.Tensor, idx) -> torch.Tensor:
        """The position grid ``p`` (1, C, G, G, G) or P planes (1, C, P, G, G) (:data:`PLANES`) read at ``idx`` =
        (ix, iy, iz), long index tensors in [0, G) that broadcast against each other: (X, 1, 1), (1, Y, 1), (1, 1, Z) for a grid
        -> (1, C, X, Y, Z), or three aligned (N,) vectors for N points -> (1, C, N) (the sparse path).
        Callers wrap indices modulo G: grids larger than G (k = 32 at pos_grid 64) tile the planes periodically."""
        ix, iy, iz = idx
        p = self._texels_to_voxels(p)
        mode = self.config.pos_grid_mode
        if mode == "full":
            return p[:, :, ix, iy, iz]
        if mode == "sides":  # planes: 0 = (x, z), 1 = (y, z), summed
            return p[:, :, 0][:, :, ix, iz] + p[:, :, 1][:, :, iy, iz]
        # planes: 0 = (x, y), 1 = (x, z), 2 = (y, z), summed (a triplane, as in EG3D)
        return p[:, :, 0][:, :, ix, iy] + p[:, :, 1][:, :, ix, iz] + p[:, :, 2][:, :, iy, iz]

    def _texels_to_voxels(self, p: torch.Tensor) -> torch.Tensor:
        """Stored grid (1, C, [P,] G/c, G/c[, G/c]) -> (1, C, [P,] G, G[, G]): periodic linear upsampling by the
        texel size c = ``pos_grid_cell`` (pad one texel by wrapping, interpolate, crop); c = 1 returns ``p``."""
        c = int(self.config.pos_grid_cell)
        if c == 1:
            return p
        planes = self.config.pos_grid_mode != "full"
        q = p.flatten(1, 2) if planes else p  # (1, C*P, g, g) or (1, C, g, g, g)
        q = F.pad(q, (1,) * (2 * (q.dim() - 2)), mode="circular")
        q = F.interpolate(q, scale_factor=c, mode="bilinear" if planes else "trilinear", align_corners=False)
        q = q[(..., *[slice(c, -c)] * (q.dim() - 2))]
        return q.unflatten(1, (p.shape[1], p.shape[2])) if planes else q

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
        from .fast import fastpath  # local import: fastpath imports this module's names

        device = next(self.parameters()).device
        check_grid_size(np.shape(voxels), max_k=max_k)  # before validate_voxels copies a huge array
        v = torch.from_numpy(validate_voxels(voxels).astype(np.float32))[None, None].to(device)
        was_training = self.training
        if was_training:  # (the shipped detailizers load in eval mode: no mode flip shared between threads)
            self.eval()
        try:
            out = fastpath.run_detailizer(self, v, fast=fast, crop=crop, sparse=sparse)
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
        """Load a file written by :meth:`save` (``torch.load(weights_only=True)``: no pickled code runs)."""
        payload = torch.load(os.fspath(path), map_location=map_location, weights_only=True)
        if not isinstance(payload, dict) or not {"config", "state_dict"} <= payload.keys():
            raise ValueError(f"{path} is not a Detailizer checkpoint (expected keys config, state_dict, metadata)")
        model = cls(DetailizerConfig.from_dict(payload["config"]))
        model.load_state_dict(payload["state_dict"])
        model.metadata = dict(payload.get("metadata", {}))
        return model
