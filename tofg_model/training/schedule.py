"""The learning rate of each training step, as a function of the step alone (so that a resumed run
continues on the same curve): a linear warm-up over the first ``warmup_steps``, then ``constant``
(the paper's protocol) or ``cosine`` decay to 0 at the run's last step."""

from __future__ import annotations

import math

SCHEDULES = ("constant", "cosine")


def learning_rate(base_lr: float, schedule: str, warmup_steps: int, step: int, total_steps: int) -> float:
    """The rate of step ``step`` (from 0) of a run of ``total_steps`` steps."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    warm = min(1.0, (step + 1) / warmup_steps) if warmup_steps else 1.0
    if schedule == "constant":
        return base_lr * warm
    progress = min(step, total_steps) / max(total_steps, 1)
    return base_lr * warm * 0.5 * (1 + math.cos(math.pi * progress))
