"""The trainer with the toy world's shapes filled in: what ``artdeco_lite.train_detailizer`` is.

:func:`artdeco_lite.train.train_detailizer` (the method, §3.4) takes its coarse shapes as arguments; this wrapper
supplies the toy world's stand-ins for the paper's data: stage 1's one simple shape per category
(:func:`artdeco_lite.toy.shapes.simple_shape`) and stage 2's shipped training split
(:func:`artdeco_lite.toy.datasets.load_coarse_dataset`, ``split="train"``) for every category of the config.
"""
from __future__ import annotations

import logging

import numpy as np

from ..train import TrainConfig, TrainResult
from ..train import train_detailizer as _train_detailizer

__all__ = ["train_detailizer", "toy_training_shapes"]
logger = logging.getLogger(__name__)


def toy_training_shapes(cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """(stage-1 simple shape (k, k, k) bool, stage-2 training set (S, k, k, k) bool) for ``cfg``'s categories."""
    from .datasets import load_coarse_dataset
    from .shapes import simple_shape

    simple = simple_shape(cfg.category_list[0], cfg.k)
    train = np.concatenate([np.asarray(load_coarse_dataset(c, k=cfg.k, split="train")) for c in cfg.category_list])
    return simple, train


def train_detailizer(config: TrainConfig | None, guidance, shapes=None, stage1_shape=None, **kwargs) -> TrainResult:
    """:func:`artdeco_lite.train.train_detailizer` with the toy world's shapes wherever ``shapes`` /
    ``stage1_shape`` are not given (same keyword arguments: resume, progress, stop_at).

    ``config`` None: ``TrainConfig.preset("toy")``, the recipe of the shipped detailizers (logged). A
    ``TrainConfig()`` is the paper's method, which the toy prior does not carry (``artdeco_lite/configs/toy.json``).
    """
    if config is None:
        config = TrainConfig.preset("toy")
        logger.info("no config given: the toy preset (artdeco_lite/configs/toy.json, how data/checkpoints were "
                    "trained), prompt %r", config.prompt)
    if stage1_shape is None:
        from .shapes import simple_shape

        stage1_shape = simple_shape(config.category_list[0], config.k)
    if shapes is None and (config.one_stage or config.stage1_steps < config.steps):
        shapes = toy_training_shapes(config)[1]
    return _train_detailizer(config, guidance, shapes=shapes, stage1_shape=stage1_shape, **kwargs)
