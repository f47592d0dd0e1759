"""The ego's velocities, accelerations, jerks and yaw rates, by finite differences of its poses.

One helper for every metric so they agree on the ego's speed. ``np.gradient`` with second-order
edges: central differences inside, exact for poses quadratic in time (constant acceleration).
The devkit instead reads speed and acceleration from the simulated ego state and smooths with a
Savitzky-Golay filter (state_extractors.py: accelerations window 8, order 2; jerk and yaw rate
derivatives window 15 / 5, order 2; yaw acceleration order 3). We do not smooth (no scipy in the
project's dependencies); on a motion model's smooth output the two agree, on noisy poses ours is
the stricter (higher) estimate of accelerations and jerks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


@dataclass(frozen=True, eq=False)
class EgoKinematics:
    speed_mps: np.ndarray  # (S,) |rear-axle velocity| (the devkit's dynamic_car_state.speed)
    lon_accel_mps2: np.ndarray  # (S,) box-centre acceleration along the heading
    lat_accel_mps2: np.ndarray  # (S,) and to its left
    lon_jerk_mps3: np.ndarray  # (S,) d/dt of lon_accel
    jerk_mps3: np.ndarray  # (S,) d/dt of |centre acceleration| (the devkit's 'magnitude' jerk)
    yaw_rate_radps: np.ndarray
    yaw_accel_radps2: np.ndarray


def _derivative(values: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    if len(time_s) < 3:  # second-order edges need three points; a shorter trace does not move
        return np.zeros_like(values, dtype=np.float64)
    return np.gradient(values, time_s, axis=0, edge_order=2)


def ego_kinematics(ego: EgoTrace) -> EgoKinematics:
    """The ego's derivatives at each time point (see the module docstring for the method)."""
    t = ego.time_s
    rear_velocity = _derivative(np.column_stack([ego.x, ego.y]), t)
    center_accel = _derivative(_derivative(ego.center_xy(), t), t)
    cos, sin = np.cos(ego.yaw), np.sin(ego.yaw)
    lon_accel = cos * center_accel[:, 0] + sin * center_accel[:, 1]
    lat_accel = -sin * center_accel[:, 0] + cos * center_accel[:, 1]
    yaw_rate = _derivative(np.unwrap(ego.yaw), t)
    return EgoKinematics(
        speed_mps=np.hypot(rear_velocity[:, 0], rear_velocity[:, 1]),
        lon_accel_mps2=lon_accel, lat_accel_mps2=lat_accel,
        lon_jerk_mps3=_derivative(lon_accel, t),
        jerk_mps3=_derivative(np.hypot(center_accel[:, 0], center_accel[:, 1]), t),
        yaw_rate_radps=yaw_rate, yaw_accel_radps2=_derivative(yaw_rate, t),
    )
