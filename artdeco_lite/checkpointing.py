"""Training checkpoints that resume bit-identically: model, optimiser, step, every RNG state, history.

A checkpoint is one ``torch.save`` file written atomically (temporary file in the same folder, then
``os.replace``), so a run killed mid-write leaves the previous checkpoint intact. It holds only tensors and
plain Python containers, so it loads with ``torch.load(weights_only=True)`` (no pickled code runs).

Resuming continues exactly where the run stopped -- same weights, same Adam moments, same random cameras,
jitter, backgrounds, timesteps and noise -- provided the thread count and device are the same (floating-point
reductions on a CPU depend on how work is split over threads).
"""
from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path

import numpy as np
import torch

__all__ = ["capture_rng_state", "restore_rng_state", "atomic_write", "atomic_torch_save", "training_state",
           "load_checkpoint", "check_resumable"]


def capture_rng_state(generator: torch.Generator) -> dict:
    """The state of every RNG a run may touch: the run's own ``generator``, torch's global CPU RNG,
    numpy's legacy global RNG and Python's ``random``. Tensors and plain containers only."""
    np_state = np.random.get_state(legacy=False)  # {'bit_generator', 'state': {'key', 'pos'}, ...}
    return {
        "generator": generator.get_state(),
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
                  "pos": int(np_state["state"]["pos"]), "has_gauss": int(np_state["has_gauss"]),
                  "gauss": float(np_state["gauss"])},
        "python": random.getstate(),
    }


def restore_rng_state(state: dict, generator: torch.Generator) -> None:
    """Inverse of :func:`capture_rng_state` (sets ``generator`` and the three global RNGs)."""
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch"])
    npst = state["numpy"]
    np.random.set_state(("MT19937", npst["key"].numpy().astype(np.uint32), npst["pos"], npst["has_gauss"],
                         npst["gauss"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path, write) -> Path:
    """Write a file atomically: ``write(tmp)`` fills a temporary file in ``path``'s folder, then ``os.replace``.

    A reader never sees a partial file, and on any error the temporary file is removed. The file gets the usual
    permissions (0666 minus the umask), not mkstemp's 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp_", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def atomic_torch_save(payload: dict, path) -> Path:
    """``torch.save(payload, path)`` via :func:`atomic_write` (temporary file in the same folder + ``os.replace``)."""
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


def load_checkpoint(path, required=("model", "optimizer", "step", "rng", "history", "config")) -> dict:
    """Load a training checkpoint written by the trainer; raise a clear error if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; nothing to resume (train without resume=True first)")
    payload = torch.load(path, map_location="cpu", weights_only=True)
    missing = [k for k in required if not (isinstance(payload, dict) and k in payload)]
    if missing:
        raise ValueError(f"{path} is not a training checkpoint (missing {missing}); "
                         "a Detailizer.save file holds weights only -- load it with Detailizer.load")
    return payload


def training_state(config: dict, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                   generator: torch.Generator, step: int, history: list) -> dict:
    """The payload of a training checkpoint (everything :func:`load_checkpoint` requires)."""
    return {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": int(step),
            "rng": capture_rng_state(generator), "history": history, "config": config}


def check_resumable(saved: dict, now: dict, path, may_differ=()) -> None:
    """Raise a ValueError naming the config fields (other than ``may_differ``) that differ from the checkpoint's."""
    norm = lambda v: list(v) if isinstance(v, (tuple, list)) else v  # noqa: E731  (tuples come back as lists)
    diff = [k for k in now if k not in may_differ and norm(saved.get(k)) != norm(now[k])]
    if diff:
        raise ValueError(f"cannot resume from {path}: the config differs in {diff} "
                         f"(saved {[saved.get(k) for k in diff]}, now {[now[k] for k in diff]})")
