"""Training checkpoints that resume bit-identically: model, optimiser, step, every RNG state, history.

A checkpoint is one ``torch.save`` file written atomically (temporary file in the same folder, then
``os.replace``), so a run killed mid-write leaves the previous checkpoint intact. It holds only tensors and
plain Python containers, so it loads with ``torch.load(weights_only=True)`` (no pickled code runs).

Resuming continues exactly where the run stopped -- same weights, same Adam moments, same random cameras,
jitter, backgrounds, timesteps and noise -- provided the thread count and device are the same (floating-point
reductions on a CPU depend on how work is split over threads).
"""
from __future__ import annotations

import errno
import os
import random
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

__all__ = ["capture_rng_state", "restore_rng_state", "atomic_write", "atomic_write_text", "atomic_savez",
           "atomic_torch_save", "remove_stale_temporaries", "check_writable_dir", "check_writable_file", "training_state",
           "load_checkpoint", "check_resumable", "torch_load", "check_state_shapes", "RunLock"]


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


_TMP_PREFIX = ".tmp_"  # temporary files are ".tmp_<pid>_<random><suffix>" in the target's folder


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # someone else's process, or no way to tell: leave its file alone
        return True
    return True


def remove_stale_temporaries(folder) -> list[Path]:
    """Delete the temporary files of atomic writes in ``folder`` whose writer process no longer exists.

    A process killed with SIGKILL (or a power cut) during :func:`atomic_write` cannot clean up; the next atomic
    write into the same folder does. Files of live processes (and any name this module did not make) are kept.
    """
    removed = []
    for p in Path(folder).glob(_TMP_PREFIX + "*"):
        pid = p.name[len(_TMP_PREFIX):].split("_", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


def _fsync(path, directory: bool = False) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:  # e.g. directories cannot be opened on Windows
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _mode_for(path: Path) -> int:
    """The permissions a write of ``path`` gives: an existing file's own, else 0666 minus the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_umask()


def atomic_write(path, write) -> Path:
    """Write a file atomically: ``write(tmp)`` fills a temporary file in ``path``'s folder, then ``os.replace``.

    A reader never sees a partial file, and on any error the temporary file is removed. The data is fsync'ed
    before the rename and the folder after it, so a power cut leaves the old file or the new one, never an
    empty one. Leftovers of writers that were killed outright are removed (:func:`remove_stale_temporaries`).
    A new file gets the usual permissions (0666 minus the umask), not mkstemp's 0600; a replaced file keeps its
    own. An OSError names ``path`` (never the temporary file).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"cannot write {path}: it is a folder")
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path.parent)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{_TMP_PREFIX}{os.getpid()}_", suffix=path.suffix)
        os.close(fd)
        write(tmp)
        os.chmod(tmp, _mode_for(path))
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None and os.path.exists(tmp):
            os.remove(tmp)
        if isinstance(e, OSError):
            raise OSError(e.errno or errno.EIO, e.strerror or str(e), str(path)) from None
        raise
    _fsync(path.parent, directory=True)
    return path


class RunLock:
    """``with RunLock(folder):`` this process alone uses ``folder`` (e.g. one training run per run folder).

    The lock is the file ``folder/.lock`` holding the owner's pid, created with ``O_CREAT | O_EXCL`` (creates
    ``folder``). A lock whose process no longer exists (killed with SIGKILL, a power cut), or that has held no
    pid for :attr:`EMPTY_GRACE_S`, is stale and taken over; a live one raises FileExistsError naming its process.
    The file is removed on exit.
    """

    NAME = ".lock"
    EMPTY_GRACE_S = 10.0  # a lock created this instant holds no pid yet: not stale

    def __init__(self, folder, what: str = "folder"):
        self.folder, self.what = Path(folder), what
        self.path = self.folder / self.NAME

    def _owner(self) -> int | None:
        try:
            text = self.path.read_text().strip()
        except OSError:
            return None
        return int(text) if text.isdigit() else None

    def _stale(self, owner: int | None) -> bool:
        if owner is not None:
            return not _pid_alive(owner)
        try:
            return time.time() - self.path.stat().st_mtime > self.EMPTY_GRACE_S
        except OSError:  # gone meanwhile
            return True

    def __enter__(self) -> "RunLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        for _attempt in range(2):  # the second after removing a stale lock
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner()
                if not self._stale(owner):
                    who = owner if owner is not None else "(starting)"
                    raise FileExistsError(f"the {self.what} {self.folder} is in use by process {who} (its lock "
                                          f"{self.path}); wait for it to finish or use another folder") from None
                self.path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
            return self
        raise FileExistsError(f"cannot lock the {self.what} {self.folder}: {self.path} keeps reappearing")

    def __exit__(self, *exc) -> None:
        if self._owner() == os.getpid():
            self.path.unlink(missing_ok=True)


def check_writable_dir(folder, what: str = "folder") -> Path:
    """Raise an OSError naming ``folder`` unless files can be written into it (it may not exist yet).

    Tries for real (permissions lie for root and on read-only mounts such as /proc): creates the missing folders,
    writes and deletes a probe file, then removes the folders it created, so nothing is left behind.
    """
    folder = Path(folder)
    made = []
    try:
        p = folder
        while not p.exists() and p.parent != p:
            made.append(p)
            p = p.parent
        if not p.is_dir():
            raise NotADirectoryError(f"cannot write the {what} {folder}: {p} is a file, not a folder")
        for d in reversed(made):
            d.mkdir()
        fd, probe = tempfile.mkstemp(dir=folder, prefix=f"{_TMP_PREFIX}{os.getpid()}_probe")
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        if isinstance(e, NotADirectoryError) and str(e).startswith("cannot write"):
            raise
        raise type(e)(f"cannot write the {what} {folder}: {e.strerror or e}") from None
    finally:
        for d in made:
            try:
                d.rmdir()
            except OSError:
                pass
    return folder


def check_writable_file(path, what: str = "output file") -> Path:
    """Raise an OSError naming ``path`` unless it can be written (not a folder; its folder writable). Writes
    nothing; an existing file is left as it is (it would be replaced atomically)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"cannot write the {what} {path}: it is a folder")
    check_writable_dir(path.parent, what=f"{what} {path.name} into")
    return path


def atomic_write_text(path, text: str) -> Path:
    """``Path(path).write_text(text)`` via :func:`atomic_write` (UTF-8)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def atomic_savez(path, **arrays) -> Path:
    """``np.savez_compressed(path, **arrays)`` via :func:`atomic_write`; like numpy, adds ``.npz`` if missing."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    return atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays))


def atomic_torch_save(payload: dict, path) -> Path:
    """``torch.save(payload, path)`` via :func:`atomic_write` (temporary file in the same folder + ``os.replace``).

    torch's zip writer reports a failed write (a full disk) as a RuntimeError; it is raised as an OSError naming
    ``path``, like any other failed write."""
    def write(tmp):
        try:
            torch.save(payload, tmp)
        except RuntimeError as e:
            raise OSError(errno.EIO, f"torch.save failed, is the disk full? ({e})") from None

    return atomic_write(path, write)


def torch_load(path, map_location="cpu"):
    """``torch.load(path, weights_only=True)`` (no pickled code runs) without torch's UserWarnings (e.g. "Detected
    pickle protocol 4"): a caller reports a bad file in its own one line."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.load(os.fspath(path), map_location=map_location, weights_only=True)


def check_state_shapes(expected: dict, state_dict, path) -> None:
    """Raise a ValueError naming ``path`` unless ``state_dict`` holds exactly the tensors of ``expected`` (a model's
    ``state_dict()``, e.g. built on the meta device), with the same shapes. Call it before building the real
    model: a file's config must not make it larger than the weights the file holds."""
    if not isinstance(state_dict, dict):
        raise ValueError(f"{path}: its state_dict is a {type(state_dict).__name__}, not a dict of tensors")
    missing, extra = sorted(set(expected) - set(state_dict)), sorted(set(state_dict) - set(expected))
    wrong = [f"{k} {tuple(getattr(state_dict[k], 'shape', ()))} (config: {tuple(v.shape)})"
             for k, v in expected.items() if k in state_dict and getattr(state_dict[k], "shape", None) != v.shape]
    if missing or extra or wrong:
        raise ValueError(f"{path}: the weights do not match its config (missing {missing[:3]}, unexpected "
                         f"{extra[:3]}, shapes {wrong[:3]})")


def load_checkpoint(path, required=("model", "optimizer", "step", "rng", "history", "config")) -> dict:
    """Load a training checkpoint written by the trainer; raise a clear error if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; nothing to resume (train without resume=True first)")
    try:
        payload = torch_load(path)
    except Exception as e:  # truncated, empty, foreign or hostile file: RuntimeError, UnpicklingError, EOFError, ...
        raise ValueError(f"{path} is not a readable training checkpoint ({type(e).__name__}: {e})") from None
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
