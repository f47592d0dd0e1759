"""How the ego follows a plan: perfectly (the paper's section IV.B, the default), or as nuPlan's
closed-loop simulation drives it (``controller="lqr"``): the devkit's ``two_stage_controller``, an
LQR tracker whose commands drive a kinematic bicycle model (nuplan-devkit v1.2,
``simulation/controller/tracker/lqr.py``, ``tracker_utils.py``, ``motion_model/kinematic_bicycle.py``,
with the settings of ``ego_controller/tracker/lqr_tracker.yaml``). Written from those
definitions, not from their code.

Perfect tracking puts the ego exactly on the plan's poses, sideways jumps included. The bicycle
can only move where it points: a plan's lateral jitter is smoothed out, and a plan that asks
for more than the car can do is not met.

Once per plan (the devkit refits at every step, where its planner replans) the tracker resamples
the plan every ``discretization_s`` and fits, by regularised least squares, a speed profile (an
initial speed and accelerations, jerk penalised) and a curvature profile (an initial curvature and
curvature rates, their rate penalised) that reproduce its displacements. Then per simulation step
it
- commands an acceleration that brings the speed to the profile's ``horizon_steps`` ahead (a
  one-step LQR on the speed, the acceleration held over the horizon), or, below
  ``stopping_speed_mps`` with the reference there too, a proportional stop;
- commands a steering rate from a one-step LQR on the lateral error, heading error and steering
  angle after ``horizon_steps`` of the small-angle bicycle dynamics along the profiles;
- and the bicycle applies both through first-order lags (``accel_time_constant_s``,
  ``steering_time_constant_s``), then moves: position along the heading at the speed, heading
  by speed x tan(steering) / wheel base, steering clipped to ``max_steering_rad``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_model.simulation.config import TrackerConfig
from tofg_model.simulation.plan import Plan

INITIAL_CURVATURE_PENALTY = 1e-10  # keeps the curvature fit unique when the plan starts at rest


@dataclass(frozen=True)
class VehicleState:
    """The bicycle's state at the rear axle: pose, speed along the heading, steering angle, and the
    acceleration its lag carries from the last step."""

    x: float
    y: float
    yaw: float
    speed_mps: float
    steering_rad: float = 0.0
    accel_mps2: float = 0.0


@dataclass(frozen=True, eq=False)
class _Profiles:
    """A plan's fitted speed and curvature, per discretization step from the plan's start."""

    time_s: np.ndarray  # (M,)
    speed_mps: np.ndarray  # (M,)
    curvature: np.ndarray  # (M,)


def _integration_matrix(values: np.ndarray, step_s: float) -> np.ndarray:
    """(M, M) matrix mapping (initial value, rates 0..M-2) to ``values`` x the quantity at each of
    the M steps (the initial value plus ``step_s`` x the rates before the step), times ``step_s``."""
    m = len(values)
    a = np.tri(m, m, -1)[:, :-1] * step_s  # rate j counts at every step after j
    return np.column_stack([np.ones(m), a]) * (values * step_s)[:, None]


def _rate_penalty(m: int) -> np.ndarray:
    """(M - 2, M) differences of the rates (columns 1..M-1); the initial value is not penalised."""
    d = np.zeros((max(m - 2, 0), m))
    d[np.arange(m - 2), np.arange(1, m - 1)] = -1.0
    d[np.arange(m - 2), np.arange(2, m)] = 1.0
    return d


def fit_profiles(plan: Plan, config: TrackerConfig) -> _Profiles:
    """The speed and curvature profiles that reproduce ``plan``'s motion, resampled every
    ``config.discretization_s`` (tracker_utils' two least-squares fits)."""
    dt = config.discretization_s
    times = np.arange(0.0, plan.time_s[-1] + 1e-9, dt)
    if len(times) < 3:
        raise ValueError(f"a plan must last >= {2 * dt:g} s to be tracked; this one lasts {plan.time_s[-1]:g} s")
    x, y, yaw = plan.pose_at(times)
    dx, dy, dyaw = np.diff(x), np.diff(y), wrap_angle(np.diff(yaw))
    m = len(dx)
    # speed: each displacement is (v0 + dt * sum of earlier accelerations) * dt along that pose's heading
    along = np.concatenate([_integration_matrix(np.cos(yaw[:-1]), dt), _integration_matrix(np.sin(yaw[:-1]), dt)])
    jerk = _rate_penalty(m)
    v0_a = np.linalg.solve(along.T @ along + config.jerk_penalty * jerk.T @ jerk, along.T @ np.concatenate([dx, dy]))
    speed = v0_a[0] + dt * np.concatenate([[0.0], np.cumsum(v0_a[1:])])
    # curvature: each heading change is (k0 + dt * sum of earlier curvature rates) * speed * dt
    turn = _integration_matrix(speed, dt)
    penalty = config.curvature_rate_penalty * np.eye(m)
    penalty[0, 0] = INITIAL_CURVATURE_PENALTY
    k0_r = np.linalg.solve(turn.T @ turn + penalty, turn.T @ dyaw)
    curvature = k0_r[0] + dt * np.concatenate([[0.0], np.cumsum(k0_r[1:])])
    return _Profiles(time_s=times[:-1], speed_mps=speed, curvature=curvature)


def _commands(state: VehicleState, plan: Plan, profiles: _Profiles, elapsed_s: float,
              config: TrackerConfig) -> tuple[float, float]:
    """(acceleration, steering rate) the tracker commands at ``elapsed_s`` after the plan's start."""
    dt, n = config.discretization_s, config.horizon_steps
    reference_speed = float(np.interp(elapsed_s + n * dt, profiles.time_s, profiles.speed_mps))
    if reference_speed <= config.stopping_speed_mps and state.speed_mps <= config.stopping_speed_mps:
        return -config.stopping_gain * (state.speed_mps - reference_speed), 0.0
    accel = -_speed_gain(config) * (state.speed_mps - reference_speed)
    rx, ry, ryaw = (float(v[0]) for v in plan.pose_at(np.array([elapsed_s])))
    lateral = -(state.x - rx) * np.sin(ryaw) + (state.y - ry) * np.cos(ryaw)
    error = np.array([lateral, float(wrap_angle(np.array(state.yaw - ryaw))), state.steering_rad])
    curvature = np.interp(elapsed_s + np.arange(n) * dt, profiles.time_s, profiles.curvature)
    speed = state.speed_mps + accel * dt * np.arange(n)
    a, bb, g = np.eye(3), np.zeros(3), np.zeros(3)
    for v, k in zip(speed, curvature):  # small-angle bicycle: lateral' = v heading, heading' = v (steer / L - k)
        step = np.eye(3)
        step[0, 1] = v * dt
        step[1, 2] = v * dt / config.wheel_base_m
        a, bb, g = step @ a, step @ bb + np.array([0.0, 0.0, dt]), step @ g + np.array([0.0, -v * k * dt, 0.0])
    drift = a @ error + g
    drift[1:] = wrap_angle(drift[1:])
    q = np.array([config.q_lateral_error, config.q_heading_error, config.q_steering_angle])
    steering_rate = -float(bb @ (q * drift)) / (float(bb @ (q * bb)) + config.r_steering_rate)
    return float(accel), steering_rate


def _propagate(state: VehicleState, accel_cmd: float, steering_rate_cmd: float, step_s: float,
               config: TrackerConfig) -> VehicleState:
    """One step of the kinematic bicycle: the commands through first-order lags, then Euler
    integration from the state at the start of the step."""
    accel = state.accel_mps2 + step_s / (step_s + config.accel_time_constant_s) * (accel_cmd - state.accel_mps2)
    ideal_steering = state.steering_rad + step_s * steering_rate_cmd
    steering = state.steering_rad + step_s / (step_s + config.steering_time_constant_s) * (
        ideal_steering - state.steering_rad)
    steering_rate = (steering - state.steering_rad) / step_s  # the lagged rate, integrated below (the devkit's order)
    yaw_rate = state.speed_mps * np.tan(state.steering_rad) / config.wheel_base_m
    return VehicleState(
        x=float(state.x + state.speed_mps * np.cos(state.yaw) * step_s),
        y=float(state.y + state.speed_mps * np.sin(state.yaw) * step_s),
        yaw=float(wrap_angle(np.array(state.yaw + yaw_rate * step_s))),
        speed_mps=float(state.speed_mps + accel * step_s),
        steering_rad=float(np.clip(state.steering_rad + steering_rate * step_s, -config.max_steering_rad,
                                   config.max_steering_rad)),
        accel_mps2=accel)


def _speed_gain(config: TrackerConfig) -> float:
    """k of the speed LQR's command, acceleration = -k (speed - reference speed): the acceleration
    held over the horizon (speed_N = speed_0 + b acceleration, b = horizon x step) that minimises
    q (speed_N - reference)^2 + r acceleration^2, k = q b / (q b^2 + r)."""
    b = config.horizon_steps * config.discretization_s
    return config.q_speed * b / (config.q_speed * b * b + config.r_acceleration)


def rest_distance_m(state: VehicleState, config: TrackerConfig) -> float:
    """How much farther a stop from ``state`` rolls. A command -g speed through the acceleration's
    lag rolls (speed + lagged acceleration x time constant) / g in all: the speed LQR's (g = k of
    ``_speed_gain``) down to the stopping speed, then the proportional stop's (g = stopping_gain)
    from there, or from below it where the lag's braking alone takes the speed under it."""
    speed, stopping = max(state.speed_mps, 0.0), config.stopping_speed_mps
    ahead = speed + state.accel_mps2 * config.accel_time_constant_s  # the lag's braking still to come
    return (max(ahead - stopping, 0.0) / _speed_gain(config)
            + min(max(ahead, 0.0), stopping) / config.stopping_gain)


def bicycle_plan(plan: Plan, state: VehicleState, config: TrackerConfig) -> Plan:
    """``plan`` as the tracker drives the bicycle along it from ``state`` (made at the plan's start),
    every ``config.discretization_s`` to the plan's end: a plan a car can follow, its heading the
    direction it moves, its turns and sideways steps smoothed as the bicycle smooths them."""
    steps = int(np.floor(plan.time_s[-1] / config.discretization_s + 1e-9))
    elapsed = np.arange(1, steps + 1) * config.discretization_s
    states = track(plan, state, elapsed, config)
    return Plan(time_s=np.concatenate([[0.0], elapsed]), x=np.array([state.x] + [s.x for s in states]),
                y=np.array([state.y] + [s.y for s in states]), yaw=np.array([state.yaw] + [s.yaw for s in states]))


def track(plan: Plan, state: VehicleState, elapsed_s: np.ndarray, config: TrackerConfig) -> list[VehicleState]:
    """Drive ``plan`` (made at ``state``'s time) from ``state`` to each of ``elapsed_s`` (increasing
    simulation times after the plan's start): the bicycle's state at each."""
    profiles = fit_profiles(plan, config)
    states, previous = [], 0.0
    for t in elapsed_s.tolist():
        state = _propagate(state, *_commands(state, plan, profiles, previous, config), t - previous, config)
        states.append(state)
        previous = t
    return states
