"""nuPlan's two-stage controller (``controller="lqr"``): the fitted profiles reproduce a plan's
speed and curvature; a feasible plan is tracked exactly or closely; the bicycle never slides
sideways, so a plan's sideways jump is smoothed; a stop brakes to rest without reversing; in
closed loop the correction still keeps the ego on the road, the expert is never tracked, and the
steps up to the next replan depend on nothing logged after the replan."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from tests.model.simulation.test_closed_loop import PROTOCOL, DriftPlanner, first_world
from tofg_model.simulation.config import CorrectionConfig, SimulationConfig, TrackerConfig
from tofg_model.simulation.nuplan_metrics import nuplan_metrics
from tofg_model.simulation.plan import Plan
from tofg_model.simulation.planners.constant_velocity import ConstantVelocityPlanner
from tofg_model.simulation.planners.expert import ExpertPlanner
from tofg_model.simulation.rollout import roll_out
from tofg_model.simulation.tracking import (VehicleState, bicycle_plan, fit_profiles, rest_distance_m,
                                           track as track_states)

CONFIG = TrackerConfig()
T = np.arange(13) * 0.5  # a model's plan: the ego's pose, then 12 poses 0.5 s apart
STEPS = np.arange(1, 6) * 0.1  # one replan interval of simulation steps


def track(plan: Plan, state: VehicleState, elapsed_s: np.ndarray, config: TrackerConfig):
    """x, y, yaw at each step and the last state."""
    states = track_states(plan, state, elapsed_s, config)
    return (np.array([s.x for s in states]), np.array([s.y for s in states]), np.array([s.yaw for s in states]),
            states[-1])


def circle(radius_m: float, speed_mps: float, start_rad: float = 0.0) -> Plan:
    angle = start_rad + speed_mps * T / radius_m
    return Plan(time_s=T, x=radius_m * np.sin(angle), y=radius_m * (1 - np.cos(angle)), yaw=angle)


def test_the_fitted_profiles_are_the_plans_speed_and_curvature():
    accelerating = Plan(time_s=T, x=5.0 * T + 0.5 * T ** 2, y=np.zeros(13), yaw=np.zeros(13))
    profiles = fit_profiles(accelerating, CONFIG)
    assert profiles.time_s[0] == 0.0 and np.diff(profiles.time_s) == pytest.approx(0.1)
    # 5 m/s + 1 m/s^2; the linear interpolation between the 0.5 s poses makes the speed a staircase the fit smooths
    assert profiles.speed_mps == pytest.approx(5.0 + profiles.time_s, abs=0.3)
    assert np.abs(profiles.curvature).max() < 1e-9
    turning = fit_profiles(circle(50.0, 10.0), CONFIG)
    assert turning.curvature == pytest.approx(1 / 50.0, abs=2e-4)
    assert turning.speed_mps == pytest.approx(10.0, abs=0.05)


def test_a_straight_plan_at_the_ego_speed_is_tracked_exactly():
    x, y, yaw, state = track(Plan(time_s=T, x=10.0 * T, y=np.zeros(13), yaw=np.zeros(13)),
                             VehicleState(0.0, 0.0, 0.0, 10.0), STEPS, CONFIG)
    assert x == pytest.approx([1.0, 2.0, 3.0, 4.0, 5.0], abs=1e-9)
    assert np.abs(y).max() < 1e-12 and np.abs(yaw).max() < 1e-12
    assert state.speed_mps == pytest.approx(10.0, abs=1e-9) and state.steering_rad == 0.0


def test_a_curve_is_followed_for_20_s_within_a_fifth_of_a_metre():
    radius, state = 50.0, VehicleState(0.0, 0.0, 0.0, 10.0)
    for _ in range(40):  # replan every 0.5 s from where the ego is on the circle
        plan = circle(radius, 10.0, np.arctan2(state.x, radius - state.y))
        plan = Plan(time_s=T, x=np.r_[state.x, plan.x[1:]], y=np.r_[state.y, plan.y[1:]],
                    yaw=np.r_[state.yaw, plan.yaw[1:]])
        *_, state = track(plan, state, STEPS, CONFIG)
    assert abs(np.hypot(state.x, state.y - radius) - radius) < 0.2
    assert state.speed_mps == pytest.approx(10.0, abs=0.05)
    assert state.steering_rad == pytest.approx(np.arctan(CONFIG.wheel_base_m / radius), abs=0.01)


@settings(max_examples=25, deadline=None)
@given(speed=st.floats(0.0, 20.0), offset=st.floats(-2.0, 2.0), yaw=st.floats(-0.3, 0.3))
def test_the_bicycle_only_moves_where_it_points(speed, offset, yaw):
    plan = Plan(time_s=T, x=speed * T, y=np.r_[0.0, np.full(12, offset)], yaw=np.r_[yaw, np.zeros(12)])
    start = VehicleState(0.0, 0.0, yaw, speed)
    x, y, heading, _ = track(plan, start, STEPS, CONFIG)
    px, py, pyaw = np.r_[0.0, x[:-1]], np.r_[0.0, y[:-1]], np.r_[yaw, heading[:-1]]
    # each step is a displacement along the heading at the step's start: no sideways slip
    assert np.abs(-(x - px) * np.sin(pyaw) + (y - py) * np.cos(pyaw)).max() < 1e-9


def test_a_sideways_jump_in_the_plan_is_smoothed_then_reached():
    jump = Plan(time_s=T, x=10.0 * T, y=np.r_[0.0, np.full(12, 0.5)], yaw=np.zeros(13))
    x, y, yaw, state = track(jump, VehicleState(0.0, 0.0, 0.0, 10.0), STEPS, CONFIG)
    assert 0.0 < y[-1] < 0.05  # perfect tracking would be 0.5 m to the side after 0.5 s
    assert 0.0 < yaw[-1] < 0.05 and state.steering_rad > 0.0
    for _ in range(30):  # the same lane, 0.5 m to the left, replanned for 15 s
        lane = Plan(time_s=T, x=state.x + 10.0 * T, y=np.r_[state.y, np.full(12, 0.5)], yaw=np.r_[state.yaw, np.zeros(12)])
        *_, state = track(lane, state, STEPS, CONFIG)
    assert state.y == pytest.approx(0.5, abs=0.05) and abs(state.yaw) < 0.01


def test_a_stop_brakes_to_rest_and_never_reverses():
    state, speeds = VehicleState(0.0, 0.0, 0.0, 10.0), []
    for _ in range(12):
        held = Plan(time_s=T, x=np.full(13, state.x), y=np.full(13, state.y), yaw=np.full(13, state.yaw))
        x, *_, state = track(held, state, STEPS, CONFIG)
        speeds.append(state.speed_mps)
    assert np.all(np.diff(speeds) < 0) and speeds[-1] >= 0.0
    assert speeds[6] < CONFIG.stopping_speed_mps < speeds[5]  # from 10 m/s, below the stopping speed in 3.5 s


@settings(max_examples=25, deadline=None)
@given(speed_mps=st.floats(0.0, 15.0), elapsed_s=st.floats(0.5, 4.0))
@example(speed_mps=13.5, elapsed_s=3.5)  # just over the stopping speed, the lag still braking: 0.128 m long once
def test_where_a_stop_comes_to_rest_is_known_from_any_point_of_it(speed_mps, elapsed_s):
    held = Plan(time_s=np.arange(13) * 0.5, x=np.zeros(13), y=np.zeros(13), yaw=np.zeros(13))
    states = track_states(held, VehicleState(0.0, 0.0, 0.0, speed_mps), np.arange(1, 301) * 0.1, CONFIG)
    rest_m = states[-1].x  # 30 s on: at rest
    # known a little long, never short: the correction checks the ego stopped within 12 cm past its rest
    assert 0.0 <= rest_distance_m(VehicleState(0.0, 0.0, 0.0, speed_mps), CONFIG) - rest_m < 0.12
    # from any state on the way (the correction's last tracked pose), with the lagged braking it carries
    mid = states[int(round(elapsed_s / 0.1)) - 1]
    assert 0.0 <= mid.x + rest_distance_m(mid, CONFIG) - rest_m < 0.12


def test_a_plan_rolled_out_through_the_bicycle_is_the_tracked_drive_every_step():
    straight = bicycle_plan(Plan(time_s=T, x=10.0 * T, y=np.zeros(13), yaw=np.zeros(13)),
                            VehicleState(0.0, 0.0, 0.0, 10.0), CONFIG)
    assert straight.time_s == pytest.approx(np.arange(61) * 0.1, abs=1e-12)  # every 0.1 s to the plan's 6 s
    assert straight.x == pytest.approx(10.0 * straight.time_s, abs=1e-9)
    assert np.abs(straight.y).max() < 1e-12 and np.abs(straight.yaw).max() < 1e-12
    # a sideways step: the roll-out is the tracker's drive, reaching the side lane over seconds
    start = VehicleState(0.0, 0.0, 0.0, 10.0)
    jump = Plan(time_s=T, x=10.0 * T, y=np.r_[0.0, np.full(12, 0.5)], yaw=np.zeros(13))
    rolled = bicycle_plan(jump, start, CONFIG)
    x, y, yaw, _ = track(jump, start, rolled.time_s[1:], CONFIG)
    assert np.array_equal(rolled.x[1:], x) and np.array_equal(rolled.y[1:], y) and np.array_equal(rolled.yaw[1:], yaw)
    assert (rolled.x[0], rolled.y[0], rolled.yaw[0]) == (0.0, 0.0, 0.0)
    assert 0.0 < rolled.y[5] < 0.05 and rolled.y[-1] == pytest.approx(0.5, abs=0.1)
    # a heading 0.2 rad off its path, as a model's plan may hold: the roll-out moves along its heading
    skewed = bicycle_plan(Plan(time_s=T, x=10.0 * T, y=np.zeros(13), yaw=np.r_[0.0, np.full(12, 0.2)]), start, CONFIG)
    slip = -np.diff(skewed.x) * np.sin(skewed.yaw[:-1]) + np.diff(skewed.y) * np.cos(skewed.yaw[:-1])
    assert np.abs(slip).max() < 1e-9 and np.abs(skewed.yaw).max() > 0.05
    # from rest the first step stays put (why a roll-out needs replans longer than a step), the next ones go
    departing = bicycle_plan(Plan(time_s=T, x=0.5 * T ** 2, y=np.zeros(13), yaw=np.zeros(13)),
                             VehicleState(0.0, 0.0, 0.0, 0.0), CONFIG)
    assert departing.x[1] == 0.0 and 0.0 < departing.x[2] < departing.x[5] < 0.5 * 0.5 ** 2


def test_the_settings_are_checked():
    with pytest.raises(ValueError, match="horizon_steps"):
        TrackerConfig(horizon_steps=1)
    with pytest.raises(ValueError, match="must be > 0"):
        TrackerConfig(wheel_base_m=0.0)
    with pytest.raises(ValueError, match="controller must be one of perfect, lqr"):
        SimulationConfig(controller="pid")
    with pytest.raises(ValueError, match="plan_rollout must be one of none, bicycle"):
        SimulationConfig(plan_rollout="spline")
    with pytest.raises(ValueError, match="needs replan_s above the tracker's step"):
        SimulationConfig(plan_rollout="bicycle", replan_s=0.1)
    assert SimulationConfig(plan_rollout="bicycle", replan_s=0.2).replan_s == 0.2
    with pytest.raises(ValueError, match="to be tracked"):
        fit_profiles(Plan(time_s=np.array([0.0, 0.1]), x=np.zeros(2), y=np.zeros(2), yaw=np.zeros(2)), CONFIG)


LQR = replace(PROTOCOL, controller="lqr")


def test_in_closed_loop_the_correction_keeps_the_tracked_ego_on_the_road(city_scenes, city_scenarios):
    world = first_world(city_scenes, city_scenarios, "us-nv-las-vegas-strip")
    corrected = roll_out(world, DriftPlanner(), LQR)
    assert corrected.corrections > 0 and "road" in set(corrected.reason)
    score = nuplan_metrics(corrected.ego, world.agents, world.expert, world.lanes, world.drivable.union)
    assert score.drivable_area_compliance.score == 1.0
    assert corrected.ego.x.tolist() != roll_out(world, DriftPlanner(), PROTOCOL).ego.x.tolist()
    again = roll_out(world, DriftPlanner(), LQR)
    assert again.ego.x.tolist() == corrected.ego.x.tolist() and again.ego.yaw.tolist() == corrected.ego.yaw.tolist()


def test_the_expert_replays_the_log_whatever_the_controller(city_scenes, city_scenarios):
    world = first_world(city_scenes, city_scenarios, "us-nv-las-vegas-strip")
    tracked, perfect = roll_out(world, ExpertPlanner(), LQR), roll_out(world, ExpertPlanner(), PROTOCOL)
    assert tracked.ego.x.tolist() == perfect.ego.x.tolist() == world.expert.x.tolist()


def test_constant_velocity_driven_by_the_tracker_keeps_its_pace(city_scenes, city_scenarios):
    world = first_world(city_scenes, city_scenarios, "us-pa-pittsburgh-hazelwood", moving_m=20.0, within_s=8.0)
    # uncorrected (the correction checks the two differently: 0.5 s ahead, or the tracked drive 3 s
    # ahead), the two drives cover the same distance; their direction may differ: constant
    # velocity extrapolates the logged velocity, the bicycle drives along its heading
    free = replace(PROTOCOL, correction=CorrectionConfig(mode="off"))
    tracked = roll_out(world, ConstantVelocityPlanner(), replace(free, controller="lqr"))
    perfect = roll_out(world, ConstantVelocityPlanner(), free)

    def travelled(ego):
        return np.hypot(np.diff(ego.x), np.diff(ego.y)).sum()

    assert travelled(tracked.ego) == pytest.approx(travelled(perfect.ego), rel=0.01)
