"""ego_is_comfortable: the devkit's ego_is_comfortable.py and its six within-bound metrics
(ego_lon_acceleration, ego_lat_acceleration, ego_yaw_rate, ego_yaw_acceleration, ego_lon_jerk,
ego_jerk), over arrays."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.kinematics import ego_kinematics
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


@dataclass(frozen=True)
class Comfort:
    score: float
    min_lon_accel_mps2: float
    max_lon_accel_mps2: float
    max_abs_lat_accel_mps2: float
    max_abs_yaw_rate_radps: float
    max_abs_yaw_accel_radps2: float
    max_abs_lon_jerk_mps3: float
    max_abs_jerk_mps3: float

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def ego_is_comfortable(ego: EgoTrace, config: NuplanMetricsConfig = DEFAULT_CONFIG) -> Comfort:
    """1 if every step is within all bounds, strictly as the devkit's WithinBoundMetricBase
    (min < value < max): lon accel in (-4.05, 2.40), |lat accel| < 4.89, |yaw rate| < 0.95,
    |yaw accel| < 1.93, |lon jerk| < 4.13, |jerk| < 8.37; else 0. The quantities are the devkit's
    Savitzky-Golay filtered ones (kinematics.py)."""
    k = ego_kinematics(ego)

    def peak(values: np.ndarray) -> float:
        return float(np.abs(values).max()) if len(values) else 0.0

    comfort = Comfort(
        score=0.0,
        min_lon_accel_mps2=float(k.lon_accel_mps2.min()) if ego.steps else 0.0,
        max_lon_accel_mps2=float(k.lon_accel_mps2.max()) if ego.steps else 0.0,
        max_abs_lat_accel_mps2=peak(k.lat_accel_mps2), max_abs_yaw_rate_radps=peak(k.yaw_rate_radps),
        max_abs_yaw_accel_radps2=peak(k.yaw_accel_radps2), max_abs_lon_jerk_mps3=peak(k.lon_jerk_mps3),
        max_abs_jerk_mps3=peak(k.jerk_mps3))
    within = (config.min_lon_accel_mps2 < comfort.min_lon_accel_mps2
              and comfort.max_lon_accel_mps2 < config.max_lon_accel_mps2
              and comfort.max_abs_lat_accel_mps2 < config.max_abs_lat_accel_mps2
              and comfort.max_abs_yaw_rate_radps < config.max_abs_yaw_rate_radps
              and comfort.max_abs_yaw_accel_radps2 < config.max_abs_yaw_accel_radps2
              and comfort.max_abs_lon_jerk_mps3 < config.max_abs_lon_jerk_mps3
              and comfort.max_abs_jerk_mps3 < config.max_abs_jerk_mps3)
    return replace(comfort, score=float(within))
