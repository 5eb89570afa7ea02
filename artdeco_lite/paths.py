"""Where artdeco-lite finds its shipped data and writes its outputs: the one place that knows.

Search order for the data folder (``checkpoints/``, ``shapes/``, ``toy_prior/``, ``judge/``, ``results/``):

1. the environment variable ``ARTDECO_DATA_DIR`` (a folder with that layout), if set;
2. ``artdeco_lite/data`` inside an installed wheel (``pip install .`` ships ``data/`` as package data);
3. ``data/`` of the repository checkout next to the package (editable install, ``PYTHONPATH``).

Outputs (editor exports, reproduce scratch runs) go to ``ARTDECO_OUTPUT_DIR`` if set, else ``./outputs``
of the checkout when running from one, else ``./outputs`` of the current directory.
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DATA_ENV", "OUTPUT_ENV", "data_dir", "data_path", "missing_data_error", "output_dir", "repo_root"]

DATA_ENV = "ARTDECO_DATA_DIR"
OUTPUT_ENV = "ARTDECO_OUTPUT_DIR"
_PACKAGE = Path(__file__).resolve().parent


def repo_root() -> Path | None:
    """The checkout holding this package (it has ``pyproject.toml`` and ``data/``), or None when installed."""
    root = _PACKAGE.parent
    return root if (root / "pyproject.toml").is_file() and (root / "data").is_dir() else None


def data_dir() -> Path:
    """The data folder (see the module docstring for the search order). Never raises; may not exist."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env).expanduser()
    installed = _PACKAGE / "data"
    if installed.is_dir():
        return installed
    root = repo_root()
    return root / "data" if root is not None else installed


def data_path(*parts: str, must_exist: bool = False) -> Path:
    """``data_dir() / parts``; with ``must_exist`` a missing file raises :func:`missing_data_error`."""
    p = data_dir().joinpath(*parts)
    if must_exist and not p.exists():
        raise missing_data_error(p, "/".join(parts))
    return p


def missing_data_error(path, what: str, hint: str = "") -> FileNotFoundError:
    """The one clear error for shipped data that is not there: where it was looked for and the variable to set
    (``hint``: how to make the file instead, appended)."""
    return FileNotFoundError(f"{path} not found: artdeco-lite looks for its data in ${DATA_ENV}, then in the "
                             f"installed package, then in the checkout's data/ folder; set {DATA_ENV} to a "
                             f"folder holding {what}" + (f", or {hint}" if hint else ""))


def output_dir() -> Path:
    """Where exports and scratch runs go (created on first write by the caller)."""
    env = os.environ.get(OUTPUT_ENV)
    if env:
        return Path(env).expanduser()
    root = repo_root()
    return (root if root is not None else Path.cwd()) / "outputs"
