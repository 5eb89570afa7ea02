"""Command-line argument helpers shared by the CLI's commands (:mod:`.cli`, :mod:`.train_command`).

They live apart from :mod:`.cli` so that a command module can use them without importing the CLI that
dispatches to it (which would be an import circle).
"""
from __future__ import annotations

import dataclasses
import json

__all__ = ["UsageError", "config_overrides", "slug"]


class UsageError(ValueError):
    """Bad command-line input (reported as one ``error:`` line, exit 2)."""


def config_overrides(pairs, config_cls) -> dict:
    """``["guidance_scale=7.5", "mask_dilate=fine"]`` -> {field: value}; values are read as JSON, else as text.

    ``pairs`` are the ``--set FIELD=VALUE`` arguments; a key that ``config_cls`` does not accept (its fields, or
    for :class:`~artdeco_lite.train_config.TrainConfig` its ``accepts``: dotted section names and the older flat
    names) or a pair without ``=`` is a :class:`UsageError`.
    """
    names = {f.name for f in dataclasses.fields(config_cls)}
    known = getattr(config_cls, "accepts", names.__contains__)  # TrainConfig: dotted and older flat names too
    out = {}
    for pair in pairs or ():
        key, sep, text = pair.partition("=")
        if not sep or not known(key):
            raise UsageError(f"--set wants FIELD=VALUE with a {config_cls.__name__} field; got {pair!r}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def slug(text: str) -> str:
    """A prompt as a file or folder name: lower case, runs of non-alphanumerics -> ``_`` ("a wooden chair" ->
    ``a_wooden_chair``); ``detailizer`` when nothing is left."""
    return "_".join("".join(c if c.isalnum() else " " for c in text.lower()).split()) or "detailizer"
