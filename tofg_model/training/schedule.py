"""The learning rate of each training step, as a function of the step and of how many epochs so far
did not improve the validation loss (both in the checkpoint, so a resumed run continues on the
same curve): a linear warm-up over the first ``warmup_steps``, then ``constant`` (the paper's
protocol), ``cosine`` decay to 0 at the run's last step, or ``plateau``: constant, halved once per
epoch that did not improve the best validation loss (reduce-on-plateau with a patience of one
epoch), so that a run stopped by early stopping has annealed, whatever its length."""

from __future__ import annotations

import math

SCHEDULES = ("constant", "cosine", "plateau")


def learning_rate(base_lr: float, schedule: str, warmup_steps: int, step: int, total_steps: int,
                  stale_epochs: int = 0) -> float:
    """The rate of step ``step`` (from 0) of a run of ``total_steps`` steps, after ``stale_epochs``
    epochs that did not improve the validation loss (read by ``plateau`` only)."""
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    warm = min(1.0, (step + 1) / warmup_steps) if warmup_steps else 1.0
    if schedule == "constant":
        return base_lr * warm
    if schedule == "plateau":
        return base_lr * warm * 0.5 ** stale_epochs
    progress = min(step, total_steps) / max(total_steps, 1)
    return base_lr * warm * 0.5 * (1 + math.cos(math.pi * progress))
