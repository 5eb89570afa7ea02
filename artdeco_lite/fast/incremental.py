"""Incremental detailization for the editor: after an edit, recompute only what the changed coarse voxels reach.

The detailizer is fully convolutional (§3.1), so a fine output voxel depends only on the coarse voxels within the
receptive field (9 coarse voxels for the official layout). An edit of a few coarse voxels therefore changes the
fields only near the edit. :class:`IncrementalDetailizer` keeps, between calls, the five coarse layers' activations
of both networks on the whole k^3 grid and the last fields, and on a new grid

* finds the coarse voxels that changed and covers them with boxes D (:func:`change_boxes`: one per group of
  changes, so two armrests on opposite sides are two small boxes, not one across the chair);
* recomputes coarse layer i only on D grown by the dilations of layers 0..i (each layer reads one dilation
  around its output), from the cached layer i-1 ("valid" convs on slices, zero-padded only at the grid's edge,
  as the full forward pads);
* recomputes the fine layers (:func:`~artdeco_lite.fast.sparse_cnn.fine_forward`, the sparse path) only at the
  wanted outputs within D grown by the receptive field, on a sub-crop 3 coarse voxels larger (the fine layers
  read < 2 coarse voxels around an output), and pastes them, with the heads
  (:func:`~artdeco_lite.fast.fastpath.paste_heads`, :func:`artdeco_lite.heads.compose`), into the cached fields.

The result equals ``Detailizer.detailize`` (the sparse path) at every voxel to float rounding
(``tests/test_incremental.py``). Departure from the paper: none (the paper's editor re-runs the network; this is an
inference detail that makes an edit at k = 32 cheaper on a CPU without bf16 units, README "Performance").
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..voxels import MAX_K, check_grid_size, validate_voxels
from .fastpath import BF16_PATH, FP32_PATH, choose_path, paste_heads, plan_on, wanted_outputs
from .sparse_cnn import as_kernel_input, coarse_features, coarse_layer, fine_forward, split_layers

__all__ = ["IncrementalDetailizer", "change_boxes"]

FINE_MARGIN = 3  # coarse voxels of context around the recomputed fine outputs (the fine layers read < 2)


def _grow(box, r: int, k: int):
    """Box ((x0, x1), (y0, y1), (z0, z1)) grown by ``r`` on every side, clipped to [0, k)."""
    return tuple((max(a - r, 0), min(b + r, k)) for a, b in box)


def _window(box, f: int = 1):
    """Index (..., x0:x1, y0:y1, z0:z1) of ``box`` scaled by ``f``."""
    return (...,) + tuple(slice(f * a, f * b) for a, b in box)


class IncrementalDetailizer:
    """``detailize(voxels)`` of a :class:`~artdeco_lite.networks.Detailizer`, incremental across calls.

    The first call (and a call with another k, or after the weights changed) runs the whole forward; later calls
    recompute only the part of the fields that the changed coarse voxels reach. Same output as
    ``model.detailize(voxels)`` (sparse fine layers) to float rounding.

    Attributes (informational, per the last call): ``last_update`` ("full", "edit" or "unchanged"),
    ``last_changed`` (coarse voxels that changed; after a full run, the occupied ones), ``last_regions`` (the coarse boxes whose fine outputs were
    recomputed: the changes grown by the receptive field, :func:`change_boxes`), ``last_share`` (their fraction of
    the fine grid), ``last_path`` (the kernels, as ``Detailizer.last_path``).
    Not thread-safe (it keeps state); one per editor.
    """

    def __init__(self, model, fast: bool | None = None, max_k: int | None = MAX_K):
        self.model, self.fast, self.max_k = model, fast, max_k
        self.reset()

    def reset(self) -> None:
        """Forget the cached state: the next call runs the whole forward."""
        self._v = self._key = None
        self._hs, self._density, self._albedo = None, None, None
        self.last_update, self.last_changed, self.last_regions, self.last_share, self.last_path = None, 0, [], 0.0, None

    # ------------------------------------------------------------------ public
    @torch.inference_mode()
    def detailize(self, voxels) -> tuple[np.ndarray, np.ndarray]:
        """(k, k, k) bool -> density float32 (K, K, K), albedo float32 (K, K, K, 3), as ``Detailizer.detailize``."""
        model = self.model
        check_grid_size(np.shape(voxels), max_k=self.max_k)
        device = next(model.parameters()).device
        v = torch.from_numpy(validate_voxels(voxels).astype(np.float32))[None, None].to(device)
        path = choose_path(self.fast) if device.type == "cpu" else FP32_PATH
        key = (path, v.shape, tuple((p.data_ptr(), p._version) for p in model.parameters()))
        was_training = model.training
        model.eval()
        try:
            if key != self._key:
                self._full(v, path)
                self._key = key
            else:
                self._edit(v)
        finally:
            if was_training:
                model.train()
        self.last_path = path
        return (self._density[0, 0].cpu().numpy().copy(),
                np.ascontiguousarray(self._albedo[0].permute(1, 2, 3, 0).cpu().numpy()))

    # ------------------------------------------------------------------ the two cases
    def _dtype(self):
        return torch.bfloat16 if self._key is not None and self._key[0] == BF16_PATH else torch.float32

    def _full(self, v: torch.Tensor, path: str) -> None:
        dtype = torch.bfloat16 if path == BF16_PATH else torch.float32
        self._hs = [coarse_features(net, v, dtype, keep=True) for net in (self.model.G_d, self.model.G_a)]
        k, f = v.shape[-1], self.model.config.factor
        self._density = v.new_zeros((1, 1) + (f * k,) * 3)
        self._albedo = v.new_zeros((1, self.model.config.albedo_channels) + (f * k,) * 3)
        self._v = v
        self._fine([((0, k),) * 3], dtype)
        self.last_update, self.last_changed = "full", int(v.sum())

    def _edit(self, v: torch.Tensor) -> None:
        changed = (v != self._v)[0, 0]
        n = int(changed.sum())
        self.last_changed = n
        if n == 0:
            self.last_update, self.last_regions, self.last_share = "unchanged", [], 0.0
            return
        k, dtype, rf = v.shape[-1], self._dtype(), self.model.receptive_field()
        boxes = change_boxes(changed.cpu().numpy(), rf)
        self._v = v
        for net, layers in zip((self.model.G_d, self.model.G_a), self._hs):  # coarse layers: on D + their dilations
            prev = as_kernel_input(v, dtype)
            grown = boxes
            for i, d in enumerate(m.dilation[0] for m in split_layers(net)[0]):
                grown = [_grow(b, d, k) for b in grown]
                for region in grown:  # (overlaps are computed twice, from the same inputs: the same values)
                    src = _grow(region, d, k)  # what the layer reads, clipped; zeros where clipped (padding=d)
                    pad = []
                    for (a, b), (sa, sb) in reversed(list(zip(region, src))):  # F.pad order: last axis first
                        pad += [d - (a - sa), d - (sb - b)]
                    x = F.pad(prev[_window(src)], pad)
                    layers[i][_window(region)] = coarse_layer(net, i, x, dtype, padding=False)
                prev = layers[i]
        self._fine([_grow(b, rf, k) for b in boxes], dtype)
        self.last_update = "edit"

    def _fine(self, regions, dtype) -> None:
        """Recompute the fields at the fine voxels of the coarse boxes ``regions`` from the cached coarse features."""
        model, v, f = self.model, self._v, self.model.config.factor
        k = v.shape[-1]
        hull = tuple((min(r[a][0] for r in regions), max(r[a][1] for r in regions)) for a in range(3))
        sub = _grow(hull, FINE_MARGIN, k)  # the sub-crop the plan and the fine layers run on
        offset = tuple(f * a for a, _ in sub)
        local = [tuple(slice(f * (a - s), f * (b - s)) for (a, b), (s, _) in zip(r, sub)) for r in regions]
        v_sub = v[_window(sub)]
        m_sub = model.mask(v_sub)  # the mask of the sub-crop: wrong only within one coarse voxel of its cut edges
        inner = torch.zeros_like(m_sub[0, 0], dtype=torch.bool)  # the recomputed outputs (sub-crop-local)
        for sl in local:
            inner[sl] = True
        self.last_regions = list(regions)
        self.last_share = float(inner.sum()) / (f * k) ** 3
        need = wanted_outputs(m_sub) & inner  # as run_detailizer, within the recomputed boxes
        for r in regions:
            self._density[_window(r, f)] = 0
            self._albedo[_window(r, f)] = 0
        if need.any():  # (the solid floor, an erosion by r fine voxels of the sub-crop, is exact inside its margin)
            plan = plan_on(need, v.device)
            d, a = [fine_forward(net, layers[-1][_window(sub)], plan, dtype, offset=offset)
                    for net, layers in zip((model.G_d, model.G_a), self._hs)]
            paste_heads(model, self._density, self._albedo, plan, d, a, v_sub, m_sub, offset)


def change_boxes(changed: np.ndarray, rf: int) -> list:
    """Boxes ((x0, x1), (y0, y1), (z0, z1)) covering the True voxels of ``changed`` (k, k, k): one per connected
    group of changes, merged while one box grown by ``rf`` is no larger than the two grown apart (two armrests on
    opposite sides stay two boxes; a box and its neighbour become one)."""
    from skimage.measure import label, regionprops

    k = changed.shape[0]
    boxes = [tuple((p.bbox[a], p.bbox[a + 3]) for a in range(3)) for p in regionprops(label(changed, connectivity=3))]
    vol = lambda b: int(np.prod([e - s for s, e in _grow(b, rf, k)]))  # noqa: E731
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                u = tuple((min(a[0], b[0]), max(a[1], b[1])) for a, b in zip(boxes[i], boxes[j]))
                if vol(u) <= vol(boxes[i]) + vol(boxes[j]):
                    boxes = [b for n, b in enumerate(boxes) if n not in (i, j)] + [u]
                    merged = True
                    break
            if merged:
                break
    return boxes
