"""driving_direction_compliance: the devkit's driving_direction_compliance.py, over arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


@dataclass(frozen=True, eq=False)
class DrivingDirectionCompliance:
    score: float  # 1, 0.5 or 0
    min_progress_m: float  # the most negative movement along the lane direction within one horizon
    progress_over_horizon_m: np.ndarray  # (S,) the movement along the baselines over the past horizon

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "min_progress_m": self.min_progress_m}


def horizon_steps(time_s: np.ndarray, horizon_s: float) -> int:
    """Samples in ``horizon_s``: int(horizon / mean step), the step taken in whole microseconds as
    the devkit's integer timestamps are, so 1 s at 10 Hz is 10 and not 9.999... -> 9."""
    if len(time_s) < 2:
        return 0
    step_us = round(float(np.mean(np.diff(time_s))) * 1e6)
    return int(horizon_s * 1e6 / step_us)


def driving_direction_compliance(ego: EgoTrace, lanes: SceneMap, ego_rows: np.ndarray,
                                 config: NuplanMetricsConfig = DEFAULT_CONFIG) -> DrivingDirectionCompliance:
    """The ego centre's movement along the baseline of its lane / connector (``ego_rows``, from
    lanes.route_rows), summed over the last horizon: 1 while the worst backward movement is below
    driving_direction_compliance_m (2 m), 0.5 below driving_direction_violation_m (6 m), else 0.

    The devkit's bookkeeping, kept: a step's progress is the change of the distance along the
    baseline since the last step in the same object; the step entering a new object and the one
    after it count 0; steps off every lane count 0 and do not reset the previous distance; a
    distance of exactly 0 (projection clamped to the baseline's start) counts 0. The sum at step i
    runs over steps max(0, i - n)..i with n = horizon / step, i.e. n + 1 per-step values."""
    steps = ego.steps
    progress = np.zeros(steps)
    valid = np.flatnonzero(ego_rows >= 0)
    if len(valid):
        rows = ego_rows[valid]
        along = shapely.line_locate_point(lanes.centerline[rows], shapely.points(ego.center_xy()[valid]))
        entered = np.r_[False, rows[1:] != rows[:-1]]  # first valid step keeps its object: no reset
        recorded = ~entered  # the devkit stores no distance on the entering step
        counts = np.r_[False, ~entered[1:] & recorded[:-1]] & (along != 0.0)
        progress[valid[1:]] = np.where(counts[1:], along[1:] - along[:-1], 0.0)
    n = horizon_steps(ego.time_s, config.driving_direction_horizon_s)
    cumulative = np.r_[0.0, np.cumsum(progress)]
    index = np.arange(steps)
    over_horizon = cumulative[index + 1] - cumulative[np.maximum(0, index - n)]
    worst_backward_m = max(0.0, -float(over_horizon.min())) if steps else 0.0
    if worst_backward_m < config.driving_direction_compliance_m:
        score = 1.0
    elif worst_backward_m < config.driving_direction_violation_m:
        score = 0.5
    else:
        score = 0.0
    return DrivingDirectionCompliance(score=score, min_progress_m=-worst_backward_m,
                                      progress_over_horizon_m=over_horizon)
