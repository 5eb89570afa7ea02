"""The shipped coarse training sets (paper §3.3): generated shapes, bit-packed in ``data/shapes/``.

Each category and resolution has one file ``data/shapes/{category}_k{k}.npz`` with a train and a
test split. Every split mixes, by index ``i % 10``: 3/10 simple generated shapes, 3/10 complex ones,
2/10 augmented copies (random scale + rot90) and 2/10 DECOLLAGE merges of two shapes
(:mod:`artdeco_lite.augment`). The same recipe (seeds, knobs, augmentation draws) is used at every
k, so ``chair_k16`` and ``chair_k32`` hold the same chairs at two resolutions.

Arrays in a file (``S`` = ``train`` or ``test``, N shapes, k the resolution):
``S_bits`` uint8 (N, k^3/8) = ``np.packbits`` of the C-order (k, k, k) grids; ``S_tags`` "simple" |
"complex" (merges count as complex; augmented copies keep their source's tag); ``S_kinds``
"generated" | "augmented" | "merged"; ``S_knobs`` JSON of the knobs of the source shape(s); ``k``.

Files are written with fixed zip timestamps so that ``scripts/make_coarse_dataset.py`` regenerates
them byte for byte (given the same numpy/zlib; see data/README.md).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ..paths import data_path, missing_data_error
from ..augment import augment, merge
from .shapes import CATEGORIES, make_shape, shape_info

__all__ = ["DATA_DIR", "list_categories", "load_coarse_dataset", "load_coarse_info",
           "generate_split", "write_coarse_dataset", "save_npz_deterministic", "sha256_of"]

# data/shapes, found by artdeco_lite.paths (override the data folder with ARTDECO_DATA_DIR).
DATA_DIR = data_path("shapes")
SPLITS = ("train", "test")
_KIND_OF = ["generated:simple"] * 3 + ["generated:complex"] * 3 + ["augmented"] * 2 + ["merged"] * 2


def list_categories(root: Path | str | None = None) -> list[str]:
    """Categories that have a dataset file in ``root`` (default :data:`DATA_DIR`), in CATEGORIES order."""
    root = Path(root or DATA_DIR)
    return [c for c in CATEGORIES if any(root.glob(f"{c}_k*.npz"))]


def _path(category: str, k: int, root) -> Path:
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORIES}")
    p = Path(root or DATA_DIR) / f"{category}_k{k}.npz"
    if not p.exists():
        hint = "run `python scripts/make_coarse_dataset.py` to generate it"
        if root is None:
            raise missing_data_error(p, f"shapes/{p.name}", hint)
        raise FileNotFoundError(f"{p} not found; {hint}")
    return p


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}; got {split!r}")
    return split


def load_coarse_dataset(category: str, k: int = 16, split: str = "train", root=None) -> np.ndarray:
    """The coarse grids of one split: bool (N, k, k, k), indexed [n, x, y, z], z up."""
    _check_split(split)
    with np.load(_path(category, k, root)) as f:
        bits, kk = f[f"{split}_bits"], int(f["k"])
    return np.unpackbits(bits, axis=1, count=kk ** 3).reshape(-1, kk, kk, kk).astype(bool)


def load_coarse_info(category: str, k: int = 16, split: str = "train", root=None) -> dict:
    """Per-shape metadata of a split: ``{"tags": (N,) str, "kinds": (N,) str, "knobs": list of dict}``."""
    _check_split(split)
    with np.load(_path(category, k, root)) as f:
        return {"tags": f[f"{split}_tags"].astype(str), "kinds": f[f"{split}_kinds"].astype(str),
                "knobs": [json.loads(s) for s in f[f"{split}_knobs"]]}


def _rounded(knobs: dict) -> dict:
    return {n: (round(v, 4) if isinstance(v, float) else v) for n, v in knobs.items()}


def generate_split(category: str, k: int, n: int, seed: int = 0, split_index: int = 0):
    """Generate one split: ``(voxels bool (n, k, k, k), tags, kinds, knobs_json)``, deterministic.

    Item ``i`` draws everything from ``SeedSequence(seed, spawn_key=(category, split, i))``.
    """
    ci = CATEGORIES.index(category)
    vox, tags, kinds, knobs = [], [], [], []
    for i in range(n):
        ss = np.random.SeedSequence(seed, spawn_key=(ci, split_index, i))
        s_a, s_b, s_aug = (int(x) for x in ss.generate_state(3))
        kind = _KIND_OF[i % len(_KIND_OF)]
        if kind.startswith("generated"):
            complexity = kind.split(":")[1]
            info = shape_info(category, k, s_a, complexity)
            v, tag, kn = make_shape(category, k, s_a, complexity), info["tag"], [info["knobs"]]
            kind = "generated"
        elif kind == "augmented":
            info = shape_info(category, k, s_a)
            v = augment(make_shape(category, k, s_a), np.random.default_rng(s_aug))
            tag, kn = info["tag"], [info["knobs"]]
        else:
            ia, ib = shape_info(category, k, s_a), shape_info(category, k, s_b)
            v = merge(make_shape(category, k, s_a), make_shape(category, k, s_b), np.random.default_rng(s_aug))
            tag, kn = "complex", [ia["knobs"], ib["knobs"]]
        vox.append(v); tags.append(tag); kinds.append(kind)
        knobs.append(json.dumps([_rounded(x) for x in kn], sort_keys=True))
    return np.stack(vox), np.array(tags), np.array(kinds), np.array(knobs)


def save_npz_deterministic(path, arrays: dict) -> None:
    """Like ``np.savez_compressed`` but with fixed zip timestamps/attributes (byte-reproducible)."""
    with zipfile.ZipFile(path, "w") as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type, info.external_attr = zipfile.ZIP_DEFLATED, 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)


def sha256_of(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_coarse_dataset(category: str, k: int, out_dir, seed: int = 0, n_train: int = 200,
                         n_test: int = 40) -> Path:
    """Generate both splits of one category at resolution k and write ``{category}_k{k}.npz``."""
    arrays = {"k": np.array(k, np.int64)}
    for si, (split, n) in enumerate((("train", n_train), ("test", n_test))):
        vox, tags, kinds, knobs = generate_split(category, k, n, seed, si)
        arrays.update({f"{split}_bits": np.packbits(vox.reshape(n, -1), axis=1), f"{split}_tags": tags,
                       f"{split}_kinds": kinds, f"{split}_knobs": knobs})
    out = Path(out_dir) / f"{category}_k{k}.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    save_npz_deterministic(out, arrays)
    return out
