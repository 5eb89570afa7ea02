"""A training run's folder: its resolved config, a per-step metrics log, optional TensorBoard, a graceful stop.

Files the trainer writes into ``TrainConfig.out_dir`` (next to ``checkpoint.pt``, ``detailizer.pt`` and previews):

- ``config.json``: the resolved :class:`~artdeco_lite.train_config.TrainConfig` (every field), itself a valid
  ``train --config`` file, so ``python -m artdeco_lite train --config RUN/config.json`` repeats the run;
- ``metrics.jsonl``: one JSON object per step (step, stage, loss, sds, reg, lambda_reg, t_min, t_max, t, grad_norm,
  shape, time_s), the same dicts as the returned history; plot it with pandas (``pd.read_json(p, lines=True)``) or
  watch it with ``tail -f``. On resume it is rewritten from the checkpoint's history first, so it never holds steps
  the checkpoint does not know about;
- ``tb/``: TensorBoard event files of the scalar metrics, where the ``tensorboard`` package is installed
  (``TrainConfig.tensorboard``: None = when installed, True = required, False = never).

:func:`stop_on_signals` turns SIGINT (Ctrl-C) and SIGTERM into a request to stop after the current step, so the
trainer can write a checkpoint first (:class:`TrainingInterrupted`); a second Ctrl-C stops at once.
"""
from __future__ import annotations

import contextlib
import json
import logging
import math
import signal
import threading
from pathlib import Path

from .checkpointing import atomic_write_text

__all__ = ["CONFIG_FILE", "METRICS_FILE", "TB_DIR", "RunLog", "TrainingInterrupted", "stop_on_signals",
           "read_metrics"]

CONFIG_FILE, METRICS_FILE, TB_DIR = "config.json", "metrics.jsonl", "tb"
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
