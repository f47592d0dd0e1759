"""The ego's speed, accelerations, jerks and yaw rates from its poses, the nuPlan devkit's way.

One helper for every metric so they agree on the ego's speed. Two stages:

1. The motion state. The devkit's simulated ego carries its rear-axle velocity and acceleration
   (ego frame), angular velocity and angular acceleration from its motion model; we have only
   poses, so we take Savitzky-Golay derivatives (window 9 = 0.9 s, order 2) of the rear-axle x, y
   (rotated into the ego frame at each step) and of the unwrapped heading. A quadratic fit is
   exact for constant acceleration; the window is ours: with the devkit's derivative default
   (approximate_derivatives: window 5) a constant-speed drive with 2 cm position noise breaks the
   jerk bound in a quarter of the seeds (mostly at the trace's ends, where the edge fits
   extrapolate), window 7 only just passes, window 9 passes every seed with a factor 2 to spare.
2. The comfort quantities, exactly as state_extractors.py derives them from that state: the box
   centre's acceleration by the devkit's get_acceleration_shifted (dynamic_car_state.py), which
   adds d * (omega^2 + alpha) to the longitudinal component and leaves the lateral one as at the
   rear axle (not the rigid-body transfer, which would be (-d omega^2, +d alpha): we follow the
   devkit); lon / lat acceleration and the acceleration magnitude (at the rear axle, the devkit's
   dynamic_car_state.acceleration) Savitzky-Golay filtered with window 8, order 2; jerks the
   window-15, order-2 first derivative of those filtered accelerations; yaw rate and yaw
   acceleration the window-5 derivatives of the unwrapped heading, order 2 and order 3. Each is
   rounded to 8 decimals, as the devkit's extractors do, and every window is shrunk to the trace's
   length (the devkit's ``min(window_length, len)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M
from tofg_model.simulation.nuplan_metrics.savgol import savgol_filter
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace

# stage 1 (ours; see the module docstring)
POSE_WINDOW, POSE_ORDER = 9, 2
# stage 2 (the devkit's state_extractors.py)
ACCEL_WINDOW, ACCEL_ORDER = 8, 2  # extract_ego_acceleration
JERK_WINDOW, JERK_ORDER = 15, 2  # extract_ego_jerk
# extract_ego_yaw_rate declares window_length=15 but does not pass it on, so approximate_derivatives'
# default 5 applies; ego_yaw_acceleration asks for deriv 2 with poly_order 3
YAW_WINDOW, YAW_RATE_ORDER, YAW_ACCEL_ORDER = 5, 2, 3
DECIMALS = 8


@dataclass(frozen=True, eq=False)
class EgoKinematics:
    speed_mps: np.ndarray  # (S,) |rear-axle velocity| (the devkit's dynamic_car_state.speed)
    lon_accel_mps2: np.ndarray  # (S,) the devkit's centre acceleration, ego x, filtered
    lat_accel_mps2: np.ndarray  # (S,) and ego y
    lon_jerk_mps3: np.ndarray  # (S,) d/dt of lon_accel
    jerk_mps3: np.ndarray  # (S,) d/dt of the filtered |rear-axle acceleration| (the devkit's 'magnitude' jerk)
    yaw_rate_radps: np.ndarray
    yaw_accel_radps2: np.ndarray


def _savgol(values: np.ndarray, window: int, order: int, deriv: int, delta_s: float) -> np.ndarray:
    """savgol_filter with the window shrunk to the trace. A trace too short to fit the polynomial
    (len <= order; the devkit raises there) does not move: zeros."""
    window = min(window, len(values))
    if order >= window:
        return np.zeros(len(values))
    return savgol_filter(values, window, order, deriv, delta_s)


def _devkit(values: np.ndarray, window: int, order: int, deriv: int, delta_s: float) -> np.ndarray:
    """A comfort quantity as the devkit's extractors return it: filtered, rounded to 8 decimals."""
    return np.round(_savgol(values, window, order, deriv, delta_s), DECIMALS)


def ego_speed_mps(ego: EgoTrace) -> np.ndarray:
    """(S,) the ego speed the collision, TTC and speed-limit metrics use: the state's own
    (``EgoTrace.speed_mps``), as the devkit's dynamic_car_state.speed; only a trace without one
    falls back to the Savitzky-Golay speed of its poses. A smoothed speed lags an abrupt stop by
    a few steps, which would turn a collision of a stopped ego into an active one."""
    return ego.speed_mps if ego.speed_mps is not None else ego_kinematics(ego).speed_mps


def ego_kinematics(ego: EgoTrace) -> EgoKinematics:
    """The ego's derivatives at each time point (see the module docstring for the method)."""
    # approximate_derivatives: the samples are taken as equally spaced at the mean step
    delta_s = float(np.diff(ego.time_s).mean()) if ego.steps > 1 else 1.0
    heading = np.unwrap(ego.yaw)  # the devkit's phase_unwrap: successive headings within pi

    def pose_derivative(values: np.ndarray, deriv: int) -> np.ndarray:
        return _savgol(values, POSE_WINDOW, POSE_ORDER, deriv, delta_s)

    cos, sin = np.cos(ego.yaw), np.sin(ego.yaw)
    vx, vy = pose_derivative(ego.x, 1), pose_derivative(ego.y, 1)
    ax, ay = pose_derivative(ego.x, 2), pose_derivative(ego.y, 2)
    rear_lon_accel, rear_lat_accel = cos * ax + sin * ay, -sin * ax + cos * ay
    angular_velocity, angular_accel = pose_derivative(heading, 1), pose_derivative(heading, 2)
    centre_lon_accel = rear_lon_accel + EGO_REAR_AXLE_TO_CENTER_M * (angular_velocity**2 + angular_accel)

    lon_accel = _devkit(centre_lon_accel, ACCEL_WINDOW, ACCEL_ORDER, 0, delta_s)
    accel_magnitude = _devkit(np.hypot(rear_lon_accel, rear_lat_accel), ACCEL_WINDOW, ACCEL_ORDER, 0, delta_s)
    return EgoKinematics(
        speed_mps=np.hypot(vx, vy),
        lon_accel_mps2=lon_accel,
        lat_accel_mps2=_devkit(rear_lat_accel, ACCEL_WINDOW, ACCEL_ORDER, 0, delta_s),
        lon_jerk_mps3=_devkit(lon_accel, JERK_WINDOW, JERK_ORDER, 1, delta_s),
        jerk_mps3=_devkit(accel_magnitude, JERK_WINDOW, JERK_ORDER, 1, delta_s),
        yaw_rate_radps=_devkit(heading, YAW_WINDOW, YAW_RATE_ORDER, 1, delta_s),
        yaw_accel_radps2=_devkit(heading, YAW_WINDOW, YAW_ACCEL_ORDER, 2, delta_s),
    )
