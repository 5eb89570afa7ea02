"""Hyper-parameter schedules: the diffusion-time range ``[t_min, t_max]`` and ``lambda_reg`` of Eq. (3).

threestudio writes a schedule as ``[start_step, start_value, end_value, end_step]``: the value is
``start_value`` up to ``start_step``, moves linearly to ``end_value`` at ``end_step`` and stays there
(linear, clamped). :class:`Ramp` is that, with ``scaled`` / ``shifted`` to map a schedule written for the
official run length onto a short CPU run.

Official ART-DECO values (threestudio + MVDream fork, see ``shared/reference.md``)::

    stage 1 (15k steps):  t_min      0.98 -> 0.02  over    0 -  8k
                          t_max      0.98 -> 0.50  over    0 -  8k
                          lambda_reg 1e4  -> 10    over    0 -  8k      (paper §3.2: "10^4 ... reduced to 10")
    stage 2 (to 50k):     t_min/t_max: the same ramps over 0 - 40k (global step)
                          lambda_reg 1000 -> 10    over  15k - 30k

:class:`CurriculumSchedules` maps both onto one run of ``total_steps`` with ``stage1_steps`` steps of stage 1
(§3.4): stage-1 ramps are scaled by ``stage1_steps / 15k``, stage-2 ramps are mapped affinely so that official
step 15k lands on ``stage1_steps`` and 50k on ``total_steps``.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass

__all__ = [
    "Ramp",
    "OFFICIAL_STAGE1_STEPS",
    "OFFICIAL_TOTAL_STEPS",
    "OFFICIAL_STAGE1",
    "OFFICIAL_STAGE2",
    "CurriculumSchedules",
]

OFFICIAL_STAGE1_STEPS = 15_000  # official stage-1 length
OFFICIAL_TOTAL_STEPS = 50_000  # official stage-2 resumes to 50k


@dataclass(frozen=True)
class Ramp:
    """threestudio's ``[start_step, start_value, end_value, end_step]``: linear between the steps, clamped outside.

    ``Ramp(0, 0.98, 0.02, 8000)(4000) == 0.5``; ``Ramp.constant(10.0)`` is a constant.
    """

    start_step: float
    start_value: float
    end_value: float
    end_step: float

    def __post_init__(self) -> None:
        for name in ("start_step", "start_value", "end_value", "end_step"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not abs(float(v)) < float("inf"):
                raise ValueError(f"Ramp.{name} must be a finite number; got {v!r}")
        if self.end_step < self.start_step:
            raise ValueError(f"Ramp end_step ({self.end_step}) must be >= start_step ({self.start_step})")

    @classmethod
    def constant(cls, value: float) -> "Ramp":
        """A schedule that is ``value`` at every step."""
        return cls(0, float(value), float(value), 0)

    def __call__(self, step: float) -> float:
        if self.end_step == self.start_step:  # a step function (or a constant)
            return float(self.end_value if step >= self.end_step else self.start_value)
        frac = (step - self.start_step) / (self.end_step - self.start_step)
        if frac <= 0.0:  # clamped: exact endpoint values
            return float(self.start_value)
        if frac >= 1.0:
            return float(self.end_value)
        return float(self.start_value + (self.end_value - self.start_value) * frac)

    def scaled(self, factor: float) -> "Ramp":
        """Stretch the step axis by ``factor`` (e.g. ``total_steps / reference_steps``); values unchanged."""
        if not factor > 0:
            raise ValueError(f"scale factor must be > 0; got {factor!r}")
        return Ramp(self.start_step * factor, self.start_value, self.end_value, self.end_step * factor)

    def shifted(self, offset: float) -> "Ramp":
        """Move the ramp along the step axis by ``offset`` steps."""
        return Ramp(self.start_step + offset, self.start_value, self.end_value, self.end_step + offset)


# ---------------------------------------------------------------- official values (per their own step axis)
OFFICIAL_STAGE1 = {  # stage 1, steps 0-15k
    "t_min": Ramp(0, 0.98, 0.02, 8000),
    "t_max": Ramp(0, 0.98, 0.50, 8000),
    "lambda_reg": Ramp(0, 1e4, 10.0, 8000),  # paper §3.2: "lambda_reg = 10^4 ... gradually reduce to 10"
}
OFFICIAL_STAGE2 = {  # stage 2, global steps 15k-50k (the t ramps restart their 0-40k axis at global step 0)
    "t_min": Ramp(0, 0.98, 0.02, 40_000),
    "t_max": Ramp(0, 0.98, 0.50, 40_000),
    "lambda_reg": Ramp(15_000, 1000.0, 10.0, 30_000),
}


@dataclass(frozen=True)
class CurriculumSchedules:
    """The official two-stage schedules mapped onto a run of ``total_steps`` (stage 1 = ``[0, stage1_steps)``).

    Stage 1 ramps are scaled by ``stage1_steps / 15k``. Stage 2 ramps (written in official global steps 15k-50k)
    are mapped by ``step = stage1_steps + (official_step - 15k) * (total_steps - stage1_steps) / 35k``, so at the
    stage boundary the values jump exactly as when the official stage 2 resumes from stage 1's checkpoint
    (t_min 0.02 -> 0.62, t_max 0.50 -> 0.80, lambda_reg 10 -> 1000). With ``stage1_steps == total_steps`` there is no stage 2.
    """

    total_steps: int
    stage1_steps: int

    def __post_init__(self) -> None:
        if int(self.total_steps) != self.total_steps or self.total_steps < 1:
            raise ValueError(f"total_steps must be a positive integer; got {self.total_steps!r}")
        if int(self.stage1_steps) != self.stage1_steps or not 0 <= self.stage1_steps <= self.total_steps:
            raise ValueError(f"stage1_steps must be an integer in [0, total_steps={self.total_steps}]; "
                             f"got {self.stage1_steps!r}")

    def _stage1(self, ramp: Ramp) -> Ramp:
        return ramp.scaled(max(self.stage1_steps, 1) / OFFICIAL_STAGE1_STEPS)

    def _stage2(self, ramp: Ramp) -> Ramp:
        f = max(self.total_steps - self.stage1_steps, 1) / (OFFICIAL_TOTAL_STEPS - OFFICIAL_STAGE1_STEPS)
        return ramp.shifted(-OFFICIAL_STAGE1_STEPS).scaled(f).shifted(self.stage1_steps)

    def stage(self, step: int) -> int:
        """1 for steps in [0, stage1_steps), else 2."""
        return 1 if step < self.stage1_steps else 2

    def _value(self, name: str, step: int) -> float:
        if self.stage(step) == 1:
            return self._stage1(OFFICIAL_STAGE1[name])(step)
        return self._stage2(OFFICIAL_STAGE2[name])(step)

    def t_range(self, step: int) -> tuple[float, float]:
        """``(t_min, t_max)`` as fractions of the diffusion steps T at training step ``step``."""
        return self._value("t_min", step), self._value("t_max", step)

    def lambda_reg(self, step: int) -> float:
        """Weight of the mask loss in Eq. (3) at training step ``step``."""
        return self._value("lambda_reg", step)
