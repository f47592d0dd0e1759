"""Reference predictors: no parameters, no training. Every accuracy figure stands beside them, since a
learned model that does not beat them has learned nothing a reviewer would credit.

- ``constant-velocity``: the ego keeps its velocity at t0 and its heading (``kinematic.constant_velocity``).
- ``constant-turn-rate``: the ego keeps its speed and its yaw rate over the last history step
  (CTRV, ``kinematic.constant_turn_rate``).
- ``stationary``: the ego stays where it is.

All read the ego's ``agent_history`` row at t0, as the baselines do; ``tofg-model evaluate --model
NAME`` and every ``compare`` table evaluate them on the same batches as the models.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tofg_model.data.batch import TofgBatch
from tofg_model.models.kinematic import FUTURE_STEP_S, HISTORY_STEP_S, constant_turn_rate, constant_velocity, ego_state
from tofg_model.models.model_config import ModelConfig


@dataclass(frozen=True)
class ReferenceConfig(ModelConfig):
    """The time grid a reference predictor extrapolates on (docs/TOFG_SPEC.md §1)."""

    LABEL = "reference predictor"

    future_steps: int = 12
    future_step_s: float = FUTURE_STEP_S
    history_step_s: float = HISTORY_STEP_S

    def __post_init__(self) -> None:
        if not isinstance(self.future_steps, int) or self.future_steps < 1:
            raise ValueError(f"ReferenceConfig.future_steps must be an int >= 1, got {self.future_steps!r}")
        if not self.future_step_s > 0 or not self.history_step_s > 0:
            raise ValueError("ReferenceConfig: future_step_s and history_step_s must be > 0")


class ReferencePredictor(nn.Module):
    """``forward(batch) -> (B, future_steps, 3)`` from the ego's state at t0 by ``rule``."""

    def __init__(self, rule: Callable[[TofgBatch, ReferenceConfig], Tensor], config: ReferenceConfig) -> None:
        super().__init__()
        self.rule, self.config = rule, config

    def forward(self, batch: TofgBatch) -> Tensor:
        return self.rule(batch, self.config)


def _constant_velocity(batch: TofgBatch, c: ReferenceConfig) -> Tensor:
    xy, yaw, velocity, _ = ego_state(batch, c.history_step_s)
    return constant_velocity(xy, yaw, velocity, c.future_steps, c.future_step_s)


def _constant_turn_rate(batch: TofgBatch, c: ReferenceConfig) -> Tensor:
    xy, yaw, velocity, yaw_rate = ego_state(batch, c.history_step_s)
    return constant_turn_rate(xy, yaw, velocity, yaw_rate, c.future_steps, c.future_step_s)


def _stationary(batch: TofgBatch, c: ReferenceConfig) -> Tensor:
    xy, yaw, velocity, _ = ego_state(batch, c.history_step_s)
    return constant_velocity(xy, yaw, torch.zeros_like(velocity), c.future_steps, c.future_step_s)


RULES: dict[str, Callable[[TofgBatch, ReferenceConfig], Tensor]] = {
    "constant-velocity": _constant_velocity, "constant-turn-rate": _constant_turn_rate, "stationary": _stationary,
}


def build_reference(name: str, config: dict | None = None) -> ReferencePredictor:
    """The reference predictor ``name`` (a key of ``RULES``) from a config dict."""
    return ReferencePredictor(RULES[name], ReferenceConfig.from_dict(config or {}))
