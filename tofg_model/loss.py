"""The training loss: the paper's imitation loss (section III.B), the sum over the future steps of the
L2 distance of (x, y), plus a heading term, the sum over steps of the wrapped absolute yaw error
(the paper has none; nuPlan's objective has an unwrapped one, docs/MODELS.md §5.2)."""

from __future__ import annotations

import torch
from torch import Tensor

from tofg_model.metrics import check_trajectories, wrap_angle


def imitation_loss(pred: Tensor, target: Tensor, heading_weight: float = 1.0) -> Tensor:
    """Mean over the batch of ``sum_t ||xy_pred - xy_true||_2 + heading_weight * sum_t
    |wrap(yaw_pred - yaw_true)|``; ``pred`` and ``target`` are (B, steps, 3). A scalar.

    The distance's gradient at exactly zero is 0 (``vector_norm``), not NaN."""
    check_trajectories(pred, target)
    distance = torch.linalg.vector_norm(pred[..., :2] - target[..., :2], dim=-1)
    heading = wrap_angle(pred[..., 2] - target[..., 2]).abs()
    return (distance.sum(1) + heading_weight * heading.sum(1)).mean()
