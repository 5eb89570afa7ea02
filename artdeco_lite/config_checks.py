"""Checks shared by the config sections (:class:`~artdeco_lite.networks.DetailizerConfig`,
:class:`~artdeco_lite.losses.SDSConfig`, :class:`~artdeco_lite.losses.MaskLossConfig`,
:class:`~artdeco_lite.train_config.OptimConfig`, :class:`~artdeco_lite.train_config.TrainConfig`).

Each section validates its own fields in its ``__post_init__`` with these helpers, so a value of the wrong kind
(``--set lr=abc``, ``k=[16]``) or an unknown enum value (``density_activation="sigmod"``) is a one-line ValueError
naming the section and the field, never a TypeError deep inside a run or a silent fallback.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import os

__all__ = ["RETIRED_IN", "ANY", "fail", "check_types", "one_of", "drop_retired"]

RETIRED_IN = "d9900e6"  # the last commit that still had the retired experiment switches (lab/LOG.md)
ANY = object()  # a retired key's "off" value in drop_retired: any value is off (it was read only with another on)


def fail(obj, name: str, why: str):
    """Raise ``ValueError("<Section>.<name> <why>; got <value>")``."""
    raise ValueError(f"{type(obj).__name__}.{name} {why}; got {getattr(obj, name)!r}")


def _real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def check_types(obj, kinds: dict | None = None, optional=()) -> None:
    """Every dataclass field of ``obj`` has the kind of its default (or ``kinds[name]`` where the default is None):
    int, finite float, bool, str or tuple (a list is turned into a tuple, an int into a float, a PathLike into a
    str). Fields named in ``optional`` may be None; nested dataclass fields (sections) are skipped."""
    kinds = kinds or {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        kind = kinds.get(f.name, type(f.default) if f.default is not dataclasses.MISSING else None)
        if (v is None and f.name in optional) or kind is None or dataclasses.is_dataclass(v):
            continue
        if kind is str and isinstance(v, os.PathLike):
            v = os.fspath(v)
        if kind is float:
            if not _real(v) or not math.isfinite(v):
                fail(obj, f.name, "must be a finite number")
            v = float(v)
        elif kind is int:
            if not _real(v) or v != int(v):
                fail(obj, f.name, "must be an integer")
            v = int(v)
        elif kind is bool and not isinstance(v, bool):
            fail(obj, f.name, "must be true or false")
        elif kind is str and not isinstance(v, str):
            fail(obj, f.name, "must be a string")
        elif kind is tuple:
            if isinstance(v, str) or not isinstance(v, (tuple, list)):
                fail(obj, f.name, "must be a list")
            v = tuple(v)
        object.__setattr__(obj, f.name, v)


def one_of(obj, name: str, allowed) -> None:
    """``getattr(obj, name)`` must be one of ``allowed`` (an unknown enum value is an error, never a default)."""
    if getattr(obj, name) not in allowed:
        fail(obj, name, f"must be one of {tuple(allowed)}")


def drop_retired(d: dict, retired: dict, where: str) -> dict:
    """``d`` without the keys of retired experiments, each accepted only at its "off" value (``retired[key]``;
    :data:`ANY`: every value is off); another value is a one-line ValueError naming :data:`RETIRED_IN`."""
    for key in [k for k in d if k in retired]:
        value, off = d.pop(key), retired[key]
        norm = lambda x: list(x) if isinstance(x, tuple) else x  # noqa: E731
        if off is not ANY and norm(value) != norm(off):
            raise ValueError(f"{where}.{key} = {value!r}: this experiment is retired (the code was last in commit "
                             f"{RETIRED_IN}, see lab/LOG.md); only its off value {off!r} is accepted")
    return d
