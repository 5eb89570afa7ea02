"""A training run's folder: its resolved config, a per-step metrics log, optional TensorBoard, a graceful stop.

Files the trainer writes into ``TrainConfig.out_dir`` (next to ``checkpoint.pt``, ``detailizer.pt`` and previews):

- ``config.json``: the resolved :class:`~artdeco_lite.train_config.TrainConfig` (every field, nested by section:
  ``TrainConfig.to_dict()``), itself a valid ``train --config`` file, so ``python -m artdeco_lite train --config RUN/config.json`` repeats the run;
- ``metrics.jsonl``: one JSON object per step (step, stage, loss, sds, reg, lambda_reg, t_min, t_max, t, grad_norm,
  shape, time_s), the same dicts as the returned history; plot it with pandas (``pd.read_json(p, lines=True)``) or
  watch it with ``tail -f``. On resume it is rewritten from the checkpoint's history first, so it never holds steps
  the checkpoint does not know about;
- ``tb/``: TensorBoard event files of the scalar metrics, where the ``tensorboard`` package is installed
  (``TrainConfig.tensorboard``: None = when installed, True = required, False = never).

:func:`stop_on_signals` turns SIGINT (Ctrl-C) and SIGTERM into a request to stop after the current step, so the
trainer can write a checkpoint first (:class:`TrainingInterrupted`); a second Ctrl-C stops at once.

:class:`RunFolder` is the folder as the trainer sees it: the checkpoint (write, resume), the log, the previews and
the stop signal, with the rank-0-writes rule of a several-process run in one place.
"""
from __future__ import annotations

import contextlib
import json
import logging
import math
import signal
import threading
from pathlib import Path

from . import distributed
from .checkpointing import (atomic_torch_save, atomic_write_text, capture_rng_state, load_checkpoint,
                            restore_rng_state, training_state)

__all__ = ["CONFIG_FILE", "METRICS_FILE", "TB_DIR", "CHECKPOINT_FILE", "RunLog", "RunFolder", "TrainingInterrupted",
           "stop_on_signals", "read_metrics", "save_preview"]

CONFIG_FILE, METRICS_FILE, TB_DIR, CHECKPOINT_FILE = "config.json", "metrics.jsonl", "tb", "checkpoint.pt"
logger = logging.getLogger(__name__)


def _json_line(info: dict) -> str:
    return json.dumps(info, default=float, allow_nan=True)


class RunLog:
    """``config.json`` + ``metrics.jsonl`` (+ TensorBoard) of one run in ``out_dir``; see the module docstring.

    ``history`` is what the run already holds (a resumed checkpoint's steps): metrics.jsonl is rewritten to match.
    """

    def __init__(self, out_dir, config: dict, history: list, tensorboard: bool | None = None):
        self.dir = Path(out_dir)
        atomic_write_text(self.dir / CONFIG_FILE, json.dumps(config, indent=1, default=str) + "\n")
        atomic_write_text(self.dir / METRICS_FILE, "".join(_json_line(h) + "\n" for h in history))
        self._file = open(self.dir / METRICS_FILE, "a", encoding="utf-8")
        self._tb = None
        if tensorboard is not False:
            try:
                from torch.utils.tensorboard import SummaryWriter  # needs the optional `tensorboard` package
            except ImportError:
                if tensorboard:
                    self.close()
                    raise ValueError("TrainConfig.tensorboard is True but the tensorboard package is not installed "
                                     "(pip install tensorboard), or set it to None / False") from None
            else:
                self._tb = SummaryWriter(str(self.dir / TB_DIR), purge_step=len(history) or None)

    def log(self, info: dict) -> None:
        """Append one step's dict (flushed, so ``tail -f`` shows it at once); scalars also go to TensorBoard."""
        self._file.write(_json_line(info) + "\n")
        self._file.flush()
        if self._tb is not None:
            for key, value in info.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and key != "step" \
                        and math.isfinite(value):
                    self._tb.add_scalar(f"train/{key}", value, int(info["step"]) + 1)

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(run_dir) -> list[dict]:
    """The per-step dicts of ``run_dir/metrics.jsonl``."""
    text = (Path(run_dir) / METRICS_FILE).read_text(encoding="utf-8")
    return [json.loads(line) for line in text.splitlines() if line.strip()]


class TrainingInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT/SIGTERM after a whole step; ``checkpoint`` is where it was saved (None: no out_dir)."""

    def __init__(self, step: int, checkpoint: Path | None, signum: int):
        self.step, self.checkpoint, self.signum = step, checkpoint, signum
        where = f"checkpoint {checkpoint}" if checkpoint is not None else "nothing saved (no out_dir)"
        super().__init__(f"training stopped by {signal.Signals(signum).name} after step {step}; {where}")


class _StopRequest:
    signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None


@contextlib.contextmanager
def stop_on_signals(enabled: bool = True):
    """Within the block, SIGINT/SIGTERM set ``.signum`` of the yielded object instead of stopping the process
    (a second SIGINT raises KeyboardInterrupt at once). Outside the main thread (where Python cannot install
    handlers) or with ``enabled=False`` nothing changes. The previous handlers are restored on exit."""
    stop = _StopRequest()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, _frame):
        if stop.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.signum = signum
        logger.warning("%s received: stopping after this step (checkpoint first)", signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def save_preview(path, rgb, opacity, coarse_opacity, title: str = "") -> None:
    """PNG of the training views: rgb (V,3,H,W) on top, rendered mask vs coarse mask below."""
    import torch
    from matplotlib.figure import Figure  # no pyplot: safe in threads and headless

    v = rgb.shape[0]
    fig = Figure(figsize=(1.6 * v, 3.4))
    axes = fig.subplots(2, v, squeeze=False)
    for i in range(v):
        axes[0, i].imshow(rgb[i].permute(1, 2, 0).clamp(0, 1).cpu().numpy())
        both = torch.stack([opacity[i, 0], coarse_opacity[i, 0], torch.zeros_like(opacity[i, 0])], -1)
        axes[1, i].imshow(both.clamp(0, 1).cpu().numpy())  # red = rendered, green = coarse, yellow = both
        for a in axes[:, i]:
            a.set_xticks([]), a.set_yticks([])
    axes[1, 0].set_ylabel("mask: R ours, G coarse", fontsize=7)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


class RunFolder:
    """A run's folder as the trainer sees it (``out_dir`` None: an inert folder that writes nothing).

    ``config`` is the run's ``TrainConfig.to_dict()``; ``ctx`` the :class:`~artdeco_lite.distributed.DistContext`
    (only rank 0 writes; collectives run on every rank). Wrap the loop in :meth:`open`: inside, the
    log is open and SIGINT/SIGTERM only set :attr:`stopped`.
    """

    def __init__(self, out_dir, config: dict, ctx, tensorboard: bool | None = None):
        self.dir = Path(out_dir) if out_dir is not None else None
        self.config, self.ctx, self.tensorboard = config, ctx, tensorboard
        self._log: RunLog | None = None
        self._stop = _StopRequest()

    @property
    def checkpoint_path(self) -> Path | None:
        return self.dir / CHECKPOINT_FILE if self.dir is not None else None

    def load(self, resume) -> tuple[dict, Path]:
        """The checkpoint to resume from: ``resume`` True -> ``out_dir/checkpoint.pt``, a path -> that file."""
        if resume is True and self.dir is None:
            raise ValueError("resume=True needs TrainConfig.out_dir (where checkpoint.pt lives) or a path")
        path = self.checkpoint_path if resume is True else Path(resume)
        return load_checkpoint(path), path

    def restore(self, ck: dict, path, model, optimizer, generator) -> tuple[int, list]:
        """Weights, Adam moments and this rank's RNG states from checkpoint ``ck``; -> (step, history)."""
        model.load_state_dict(ck["model"])
        optimizer.load_state_dict(ck["optimizer"])
        restore_rng_state(distributed.rank_rng_state(ck, self.ctx, path), generator)
        return int(ck["step"]), list(ck["history"])

    def save_checkpoint(self, step: int, model, optimizer, generator, history: list) -> None:
        """``checkpoint.pt`` at ``step`` (atomic; every rank's RNG: a collective, so every rank calls it)."""
        if self.dir is None:
            return
        ranks = distributed.gather_rng_states(capture_rng_state(generator), self.ctx)
        if self.ctx.is_main:  # one writer
            atomic_torch_save({**training_state(self.config, model, optimizer, generator, step, history), **ranks},
                              self.checkpoint_path)

    @contextlib.contextmanager
    def open(self, history: list):
        """``with run.open(history):`` the loop. The log is rewritten to ``history`` (a resumed run's steps) and kept
        open (rank 0); SIGINT/SIGTERM only set :attr:`stopped` (:func:`stop_on_signals`)."""
        with contextlib.ExitStack() as stack:
            if self.dir is not None and self.ctx.is_main:
                self._log = RunLog(self.dir, self.config, history, self.tensorboard)
                stack.callback(self._log.close)
            self._stop = stack.enter_context(stop_on_signals(enabled=self.dir is not None))
            try:
                yield self
            finally:
                self._log = None

    def log(self, info: dict) -> None:
        if self._log is not None:
            self._log.log(info)

    def preview(self, step: int, views, every: int = 1) -> None:
        """``preview_<step>.png`` of ``views`` = (rgb, opacity, m_hat, title) when ``step`` is a multiple of
        ``every`` (0: never)."""
        if self.dir is not None and self.ctx.is_main and views is not None and every and step % every == 0:
            save_preview(self.dir / f"preview_{step:06d}.png", *views)

    @property
    def stopped(self) -> bool:
        """A signal asked the run to stop (this rank's view; :meth:`agree_to_stop` makes it every rank's)."""
        return self._stop.requested

    def agree_to_stop(self) -> bool:
        """Once per step: whether to stop; several processes: a signal that reached one rank stops them all
        (a collective, every rank calls it)."""
        if self.ctx.active and self.dir is not None:
            flag = {"stop": float(self._stop.requested)}
            distributed.average_scalars(flag, ("stop",), self.ctx)
            self._stop.signum = self._stop.signum or (signal.SIGTERM if flag["stop"] > 0 else None)
        return self._stop.requested

    def interrupted(self, step: int) -> TrainingInterrupted:
        return TrainingInterrupted(step, self.checkpoint_path, self._stop.signum)

    def save_detailizer(self, model) -> None:
        if self.dir is not None and self.ctx.is_main:
            model.save(self.dir / "detailizer.pt")
