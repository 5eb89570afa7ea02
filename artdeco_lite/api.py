"""The public detailizer API: find, load and run the trained detailizers shipped in ``data/checkpoints``.

    >>> from artdeco_lite.api import list_detailizers, load_detailizer
    >>> list_detailizers()                      # e.g. ['chair_wooden', ...]
    >>> det = load_detailizer(list_detailizers()[0])
    >>> density, albedo = det.detailize(voxels)  # voxels: bool (k, k, k) -> (4k,)^3, (4k,)^3 x 3

Each checkpoint is a :meth:`Detailizer.save` file; its metadata holds the prompt, category, steps, seed,
wall time and config of the training run (:func:`detailizer_info`).
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from .paths import data_dir, missing_data_error

__all__ = ["DATA_DIR", "CHECKPOINT_DIR", "list_detailizers", "resolve_detailizer", "load_detailizer",
           "detailizer_info"]

DATA_DIR = data_dir()  # artdeco_lite.paths: $ARTDECO_DATA_DIR, the installed package, or the checkout's data/
CHECKPOINT_DIR = DATA_DIR / "checkpoints"  # shipped detailizers: <name>.pt


def list_detailizers(checkpoint_dir=None, missing_ok: bool = False) -> list[str]:
    """Names (file stems) of the shipped detailizers ``data/checkpoints/*.pt``, sorted; [] if the folder has none.

    A missing folder raises FileNotFoundError naming ``$ARTDECO_DATA_DIR`` (the data did not install or the
    variable points elsewhere), unless ``missing_ok`` (then []: for callers with a fallback, e.g. the editor).
    """
    d = Path(checkpoint_dir) if checkpoint_dir is not None else CHECKPOINT_DIR
    if not d.is_dir():
        if missing_ok:
            return []
        raise missing_data_error(d, "checkpoints/")
    return sorted(p.stem for p in d.glob("*.pt") if p.is_file() and not p.name.startswith("."))


def resolve_detailizer(name_or_path, checkpoint_dir=None) -> Path:
    """The checkpoint file for a shipped name (see :func:`list_detailizers`) or an explicit path.

    Raises
    ------
    ValueError
        Unknown name (the message lists the available names) or a path that does not exist.
    """
    s = os.fspath(name_or_path)
    d = Path(checkpoint_dir) if checkpoint_dir is not None else CHECKPOINT_DIR
    names = list_detailizers(d, missing_ok=True)  # an explicit path still works without the data
    if s in names:
        return d / f"{s}.pt"
    looks_like_path = s.endswith(".pt") or os.sep in s or "/" in s
    if looks_like_path:
        p = Path(s).expanduser()
        if p.is_file():
            return p
        raise ValueError(f"detailizer file not found: {s}")
    avail = ", ".join(names) if names else "none shipped yet (train one: python -m artdeco_lite train --prompt ...)"
    raise ValueError(f"unknown detailizer {s!r}; available: {avail}")


def load_detailizer(name_or_path, checkpoint_dir=None):
    """Load a shipped detailizer by name, or any :meth:`Detailizer.save` file by path -> ``Detailizer`` (eval mode).

    Loading uses ``torch.load(weights_only=True)``: no pickled code runs. A file that is not a detailizer
    checkpoint raises ValueError.
    """
    from .networks import Detailizer

    path = resolve_detailizer(name_or_path, checkpoint_dir)
    try:
        det = Detailizer.load(path)
    except ValueError:
        raise
    except Exception as e:  # truncated / foreign file: torch raises RuntimeError, UnpicklingError, ...
        raise ValueError(f"{path} is not a readable Detailizer checkpoint ({type(e).__name__}: {e})") from None
    det.eval()
    return det


def detailizer_info(name_or_path, checkpoint_dir=None) -> dict:
    """A checkpoint's metadata (prompt, category, steps, seed, wall time, training config, ...) plus its path,
    parameter count and network config (``detailizer_config``)."""
    det = load_detailizer(name_or_path, checkpoint_dir)
    info = dict(det.metadata)
    info["detailizer_config"] = dataclasses.asdict(det.config)
    info["path"] = str(resolve_detailizer(name_or_path, checkpoint_dir))
    info["num_parameters"] = det.num_parameters()
    return info
