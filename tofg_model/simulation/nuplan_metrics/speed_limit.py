"""speed_limit_compliance: the devkit's speed_limit_compliance.py, over arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.kinematics import ego_speed_mps
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


@dataclass(frozen=True, eq=False)
class SpeedLimitCompliance:
    score: float
    violation_integral_m: float  # sum of over-speed x mean step
    max_overspeed_mps: float
    overspeed_mps: np.ndarray  # (S,) 0 where within the limit or no limit is known

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "violation_integral_m": self.violation_integral_m,
                "max_overspeed_mps": self.max_overspeed_mps}


def row_speed_limits_mps(lanes: SceneMap) -> np.ndarray:
    """(R,) each row's limit: a lane's own; a connector's the max over its incoming and outgoing
    lanes; NaN where it or any of those is missing or 0. The devkit skips a step unless every
    limit it gathers is truthy (speed_limit_compliance.py:135 ``if all(speed_limits)``), so a
    limit of 0, like a missing one, means no limit is known, not a limit of 0 m/s."""
    own = lanes.speed_limit_mps.astype(np.float64)
    own = np.where(own == 0, np.nan, own)
    limits = own.copy()
    for row in np.flatnonzero(lanes.is_connector):  # connectors only, a few per intersection
        around = own[np.r_[lanes.predecessors[row], lanes.successors[row]].astype(np.int64)]
        limits[row] = around.max() if len(around) and not np.isnan(around).any() else np.nan
    return limits


def speed_limit_compliance(ego: EgoTrace, lanes: SceneMap, ego_rows: np.ndarray,
                           config: NuplanMetricsConfig = DEFAULT_CONFIG) -> SpeedLimitCompliance:
    """max(0, 1 - sum(overspeed) x mean step / (max_overspeed_mps x duration)): over-speed is the
    ego state's speed (kinematics.ego_speed_mps) above the limit of its lane / connector
    (``ego_rows``, lanes.route_rows), 0 off the lanes or without a known, non-zero limit;
    duration = last time - first time (score 1 if not positive)."""
    limits = np.full(ego.steps, np.nan)
    on_lane = ego_rows >= 0
    limits[on_lane] = row_speed_limits_mps(lanes)[ego_rows[on_lane]]
    overspeed = np.where(np.isnan(limits), 0.0, np.maximum(ego_speed_mps(ego) - np.nan_to_num(limits), 0.0))
    duration_s = float(ego.time_s[-1] - ego.time_s[0]) if ego.steps else 0.0
    if duration_s <= 0:
        return SpeedLimitCompliance(score=1.0, violation_integral_m=0.0, max_overspeed_mps=0.0, overspeed_mps=overspeed)
    integral = float(overspeed.sum() * np.mean(np.diff(ego.time_s)))
    # the devkit floors the threshold at 1e-3 so a 0 threshold does not divide by zero
    score = max(0.0, 1.0 - integral / (max(config.max_overspeed_mps, 1e-3) * duration_s))
    return SpeedLimitCompliance(score=score, violation_integral_m=integral, max_overspeed_mps=float(overspeed.max()),
                                overspeed_mps=overspeed)
