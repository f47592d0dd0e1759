"""The nuPlan closed-loop metrics on hand-built drives with known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.model.simulation.worlds import STEPS, agents, drivable_area, ego_drive, merge, moving_vehicle, road
from tofg_model.simulation.nuplan_metrics import NuplanMetricsConfig, nuplan_metrics, scenario_score
from tofg_model.simulation.nuplan_metrics.boxes import ego_corners
from tofg_model.simulation.nuplan_metrics.collisions import CollisionType, no_ego_at_fault_collisions
from tofg_model.simulation.nuplan_metrics.comfort import ego_is_comfortable
from tofg_model.simulation.nuplan_metrics.drivable_area import drivable_area_compliance
from tofg_model.simulation.nuplan_metrics.driving_direction import driving_direction_compliance
from tofg_model.simulation.nuplan_metrics.kinematics import ego_kinematics
from tofg_model.simulation.nuplan_metrics.lanes import in_one_lane, route_rows
from tofg_model.simulation.nuplan_metrics.progress import ego_progress_along_expert_route
from tofg_model.simulation.nuplan_metrics.speed_limit import speed_limit_compliance
from tofg_model.simulation.nuplan_metrics.time_to_collision import time_to_collision_within_bound
from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace

NONE = agents([])
EXPERT = ego_drive(lambda t: 5.0 + 8.0 * t)  # 8 m/s along lane 0 into its successor: 160 m


def _one_lane(ego):
    return in_one_lane(road(), ego_corners(ego.center_xy(), ego.yaw))


def _collisions(ego, boxes):
    return no_ego_at_fault_collisions(ego, agents(boxes), _one_lane(ego))


def test_the_expert_replayed_scores_one():
    result = nuplan_metrics(EXPERT, NONE, EXPERT, road(), drivable_area())
    assert result.score == 1.0
    assert len(result.no_ego_at_fault_collisions.step) == 0
    assert result.drivable_area_compliance.score == 1.0
    assert result.driving_direction_compliance.score == 1.0
    progress = result.ego_progress_along_expert_route
    assert progress.score == 1.0 and progress.ego_progress_m == pytest.approx(160.0)
    assert progress.expert_progress_m == pytest.approx(160.0)
    assert result.ego_is_making_progress.score == 1.0
    assert result.ego_is_comfortable.score == 1.0
    assert result.speed_limit_compliance.score == 1.0
    assert result.time_to_collision_within_bound.score == 1.0
    json.dumps(result.to_dict())


def test_progress_across_roadblocks_and_half_the_expert():
    ego = ego_drive(lambda t: 5.0 + np.minimum(8.0 * t, 80.0))
    progress = ego_progress_along_expert_route(ego, EXPERT, road())
    assert progress.ego_progress_m == pytest.approx(80.0)
    assert progress.score == pytest.approx(0.5)
    beyond = ego_drive(lambda t: 5.0 + 8.0 * t, y=3.5)  # the neighbour lane is the same roadblocks
    assert ego_progress_along_expert_route(beyond, EXPERT, road()).ego_progress_m == pytest.approx(160.0)
    backwards = ego_drive(lambda t: 100.0 - 0.15 * t)  # 3 m back: beyond the 2 m tolerance
    assert ego_progress_along_expert_route(backwards, EXPERT, road()).score == 0.0


WAITING_EXPERT = ego_drive(lambda t: 5.0 + 1.86 * t / 20.0)  # creeps 1.86 m in 20 s (waits at a light)


@pytest.mark.parametrize(("ego_m", "ratio"), [(0.0, 1.0), (-1.9, 1.0), (-2.1, 0.0), (1.0, 1.0)])
def test_progress_threshold_is_the_devkits_two_metres(ego_m, ratio):
    # ego_progress_along_expert_route.py:166 and its yaml: 2 m. Standing still (or rolling back
    # under 2 m) beside an expert that creeps 1.86 m is full progress: max(ego, 2) / max(1.86, 2)
    ego = ego_drive(lambda t: 5.0 + ego_m * t / 20.0)
    progress = ego_progress_along_expert_route(ego, WAITING_EXPERT, road())
    assert progress.expert_progress_m == pytest.approx(1.86)
    assert progress.ego_progress_m == pytest.approx(ego_m)
    assert progress.score == ratio
    assert nuplan_metrics(ego, NONE, WAITING_EXPERT, road(), drivable_area()).ego_is_making_progress.score == ratio
    # the older releases' 0.1 m would call standing still no progress at all
    old = NuplanMetricsConfig(score_progress_threshold_m=0.1)
    assert ego_progress_along_expert_route(ego_drive(lambda t: 5.0 + 0 * t), WAITING_EXPERT, road(),
                                           old).score == pytest.approx(0.1 / 1.86)


def test_rear_end_into_a_stopped_vehicle_is_at_fault():
    ego = ego_drive(lambda t: 5.0 + 10.0 * t)
    collisions = _collisions(ego, moving_vehicle(7, 60.0, 0.0, 0.0, range(STEPS)))
    assert collisions.track.tolist() == [7]  # once, though the boxes overlap for many steps
    assert collisions.kind.tolist() == [CollisionType.STOPPED_TRACK]
    assert collisions.at_fault.tolist() == [True]
    assert collisions.energy_mps.tolist() == pytest.approx([5.0])  # half of the 10 m/s lost
    assert collisions.score == 0.0
    assert collisions.to_dict()["at_fault"] == {"vru": 0, "vehicle": 1, "object": 0}


@pytest.mark.parametrize(("track_mps", "kind"),
                         [(0.049, CollisionType.STOPPED_TRACK), (0.051, CollisionType.ACTIVE_FRONT)])
def test_a_track_is_stopped_at_the_devkits_five_centimetres_a_second(track_mps, kind):
    # idm/utils.py:191 is_track_stopped: speed <= 0.05 m/s
    ego = ego_drive(lambda t: 5.0 + 10.0 * t)
    collisions = _collisions(ego, moving_vehicle(7, 60.0, 0.0, track_mps, range(STEPS)))
    assert collisions.kind.tolist() == [kind]
    assert NuplanMetricsConfig().track_stopped_speed_mps == 0.05


def test_collisions_read_the_states_speed_not_a_smoothing_of_the_poses():
    # 10 m/s, then an abrupt stop at x = 50 (t = 4.5 s); an oncoming car reaches the standing
    # ego's front two steps later. The state says 0 m/s: a stopped-ego collision, not at fault.
    # Savitzky-Golay of the poses still reads more than 0.05 m/s there: an active front one.
    t = np.arange(STEPS) * 0.1
    x = 5.0 + np.minimum(10.0 * t, 45.0)
    speed = np.where(10.0 * t < 45.0, 10.0, 0.0)
    stopped_at = int(np.argmax(speed == 0))
    front_m = 50.0 + 1.461 + 5.176 / 2
    oncoming = [[] for _ in range(STEPS)]
    for s in range(STEPS):  # its rear bumper touches the ego's front at stopped_at + 2
        oncoming[s].append((5, "vehicle", front_m + 2.25 + 5.0 * 0.1 * (stopped_at + 2 - s), 0.0, np.pi, -5.0, 0.0,
                            4.5, 2.0))
    state = EgoTrace(time_s=t, x=x, y=np.zeros(STEPS), yaw=np.zeros(STEPS), speed_mps=speed)
    collisions = _collisions(state, oncoming)
    assert collisions.step.tolist() == [stopped_at + 2]
    assert collisions.kind.tolist() == [CollisionType.STOPPED_EGO] and collisions.score == 1.0
    assert collisions.energy_mps.tolist() == pytest.approx([2.5])  # half the car's 5 m/s
    poses = EgoTrace(time_s=t, x=x, y=np.zeros(STEPS), yaw=np.zeros(STEPS))
    assert ego_kinematics(poses).speed_mps[stopped_at + 2] > 0.05
    assert _collisions(poses, oncoming).kind.tolist() == [CollisionType.ACTIVE_FRONT]


def test_hit_from_behind_is_active_rear_and_not_at_fault():
    ego = ego_drive(lambda t: 50.0 + 5.0 * t)
    collisions = _collisions(ego, moving_vehicle(3, 30.0, 0.0, 10.0, range(STEPS)))
    assert collisions.kind.tolist() == [CollisionType.ACTIVE_REAR]
    assert collisions.at_fault.tolist() == [False]
    assert collisions.score == 1.0


def test_lateral_contact_is_at_fault_only_during_a_lane_change():
    straddling = ego_drive(lambda t: 5.0 + 10.0 * t, y=1.75)  # corners over both lanes
    assert not _one_lane(straddling).any()
    beside = moving_vehicle(4, 5.0 + 1.461, 3.5, 10.0, range(20, STEPS))
    collisions = _collisions(straddling, beside)
    assert collisions.kind.tolist() == [CollisionType.ACTIVE_LATERAL]
    assert collisions.at_fault.tolist() == [True] and collisions.step.tolist() == [20]
    in_lane = ego_drive(lambda t: 5.0 + 10.0 * t)
    assert _one_lane(in_lane).all()
    collisions = _collisions(in_lane, moving_vehicle(4, 5.0 + 1.461, 2.0, 10.0, range(30, 35)))
    assert collisions.kind.tolist() == [CollisionType.ACTIVE_LATERAL]
    assert collisions.at_fault.tolist() == [False]
    assert collisions.step.tolist() == [30]  # five steps of contact, one collision


def test_one_object_halves_two_zero():
    ego = ego_drive(lambda t: 5.0 + 10.0 * t)
    cone = moving_vehicle(1, 40.0, 0.0, 0.0, range(STEPS), category="traffic_cone", length=0.5, width=0.5)
    assert _collisions(ego, cone).score == 0.5
    second = moving_vehicle(2, 80.0, 0.0, 0.0, range(STEPS), category="barrier", length=0.5, width=0.5)
    assert _collisions(ego, merge(cone, second)).score == 0.0


def _drivable(ego, area):
    return drivable_area_compliance(ego, road(), route_rows(road(), ego.center_xy(), ego.yaw), area)


@pytest.mark.parametrize(("out_m", "score"), [(0.2, 1.0), (0.29, 1.0), (0.31, 0.0), (0.5, 0.0)])
def test_drivable_area(out_m, score):
    # the left corners out_m beyond lane 1's edge, the road's edge: 0.3 m is the threshold
    ego = ego_drive(lambda t: 5.0 + 8.0 * t, y=3.5 + 1.75 + out_m - 2.297 / 2)
    result = _drivable(ego, drivable_area())
    assert result.score == score
    assert result.max_distance_m == pytest.approx(out_m)
    assert len(result.violating_steps) == (0 if score else STEPS)


def test_a_corner_in_any_lane_is_in_though_the_drivable_area_misses_it():
    # the drivable area holds only lane 0; the ego drives in lane 1 (its corners in lane 1 and
    # 3.5 m from the drivable area): in, as the devkit's corner-in-a-lane rule says
    only_lane_0 = road().polygon[0]
    in_lane_1 = ego_drive(lambda t: 5.0 + 5.0 * t, y=3.5)
    result = _drivable(in_lane_1, only_lane_0)
    assert result.score == 1.0 and result.max_distance_m == pytest.approx(3.5 + 1.15 - 1.75, abs=0.01)
    assert _drivable(in_lane_1, only_lane_0).violating_steps.tolist() == []


@pytest.mark.parametrize(("out_m", "score"), [(0.25, 1.0), (0.35, 0.0)])
def test_a_corner_near_the_centres_lane_is_forgiven(out_m, score):
    # the drivable area holds only lane 0 and the ego's left corners lie out_m beyond lane 1's
    # outer edge, 3.5 m + out_m from the drivable area: within 0.3 m of the centre's lane
    # (lane 1) they are forgiven (drivable_area_compliance.py:80, strict <), beyond it they are far
    only_lane_0 = road().polygon[0]
    ego = ego_drive(lambda t: 5.0 + 5.0 * t, y=3.5 + 1.75 + out_m - 2.297 / 2)
    result = _drivable(ego, only_lane_0)
    assert result.score == score
    assert len(result.violating_steps) == (0 if score else STEPS)


@pytest.mark.parametrize(("back_m", "over_s", "score"), [(1.9, 1.0, 1.0), (3.0, 1.0, 0.5), (6.5, 1.0, 0.0),
                                                          (3.0, 2.0, 1.0)])
def test_driving_direction_thresholds_are_two_and_six_metres_over_a_second(back_m, over_s, score):
    # driving_direction_compliance_statistics.yaml: < 2 m back within 1 s is fine, < 6 m half,
    # else 0; 3 m spread over 2 s is 1.5 m in any second
    ego = ego_drive(lambda t: 50.0 - back_m * np.clip((t - 5.0) / over_s, 0.0, 1.0))
    assert driving_direction_compliance(ego, road(), route_rows(road(), ego.center_xy(), ego.yaw)).score == score


def test_three_metres_backwards_within_a_second_scores_half():
    # still, then 3 m backwards over 1 s (10 steps), then still
    ego = ego_drive(lambda t: 50.0 - 3.0 * np.clip(t - 5.0, 0.0, 1.0))
    rows = route_rows(road(), ego.center_xy(), ego.yaw)
    result = driving_direction_compliance(ego, road(), rows)
    assert result.min_progress_m == pytest.approx(-3.0)
    assert result.score == 0.5
    assert driving_direction_compliance(ego, road(), rows, NuplanMetricsConfig(driving_direction_violation_m=2.5)).score == 0.0


def test_a_speed_limit_of_zero_is_no_limit():
    # speed_limit_compliance.py:135: a step is scored only if all(speed_limits), so 0 is skipped
    lanes = road()
    zero = SceneMap(**{**vars(lanes), "speed_limit_mps": np.zeros(4)})
    ego = ego_drive(lambda t: 5.0 + 12.0 * t)
    result = speed_limit_compliance(ego, zero, route_rows(zero, ego.center_xy(), ego.yaw))
    assert result.score == 1.0 and result.max_overspeed_mps == 0.0


def test_speed_limit_reads_the_states_speed():
    ego = ego_drive(lambda t: 5.0 + 8.0 * t)  # the poses say 8 m/s, the state says 12
    state = EgoTrace(time_s=ego.time_s, x=ego.x, y=ego.y, yaw=ego.yaw, speed_mps=np.full(STEPS, 12.0))
    rows = route_rows(road(), ego.center_xy(), ego.yaw)
    assert speed_limit_compliance(ego, road(), rows).score == 1.0
    assert speed_limit_compliance(state, road(), rows).max_overspeed_mps == 2.0


def test_speed_limit_twelve_on_ten():
    ego = ego_drive(lambda t: 5.0 + 12.0 * t)
    result = speed_limit_compliance(ego, road(), route_rows(road(), ego.center_xy(), ego.yaw))
    assert result.max_overspeed_mps == pytest.approx(2.0)
    assert result.score == pytest.approx(1.0 - (STEPS * 2.0 * 0.1) / (2.23 * 20.0))


def test_harsh_brake_is_uncomfortable():
    ego = ego_drive(lambda t: 5.0 + np.where(t < 5 / 3, 10.0 * t - 3.0 * t**2, 25.0 / 3))
    # the quadratic fits are exact on the -6 m/s^2 stretch away from the stop; at the stop the
    # devkit's order-2 filter rings, so the minimum lies a little below -6
    assert ego_kinematics(ego).lon_accel_mps2[:9] == pytest.approx(np.full(9, -6.0))
    comfort = ego_is_comfortable(ego)
    assert -6.2 < comfort.min_lon_accel_mps2 < -6.0
    assert comfort.score == 0.0
    assert ego_is_comfortable(EXPERT).score == 1.0


def test_localisation_noise_is_smoothed_away():
    # 8 m/s straight, rear axle jittered by 2 cm (x and y): the devkit's Savitzky-Golay chain
    # finds it comfortable, plain differences would not
    rng = np.random.default_rng(7)
    ego = EgoTrace(time_s=EXPERT.time_s, x=EXPERT.x + rng.normal(0.0, 0.02, STEPS),
                   y=EXPERT.y + rng.normal(0.0, 0.02, STEPS), yaw=EXPERT.yaw)
    raw_speed = np.hypot(np.diff(ego.x), np.diff(ego.y)) / 0.1
    assert np.abs(np.diff(raw_speed, 2) / 0.1**2).max() > 4.13  # the jerk bound, plain differences
    comfort = ego_is_comfortable(ego)
    assert comfort.score == 1.0
    assert comfort.max_abs_lon_jerk_mps3 < 4.13 and comfort.max_abs_jerk_mps3 < 8.37
    assert ego_kinematics(ego).speed_mps == pytest.approx(np.full(STEPS, 8.0), abs=0.1)


def _ttc(ego, boxes):
    collisions = _collisions(ego, boxes)
    return time_to_collision_within_bound(ego, agents(boxes, ego.steps), collisions, _one_lane(ego),
                                          np.zeros(ego.steps, dtype=bool))


@pytest.mark.parametrize(("gap_m", "ttc_s", "score"), [(4.95, 0.5, 0.0), (19.95, 2.0, 1.0)])
def test_time_to_collision_with_a_stopped_car_ahead(gap_m, ttc_s, score):
    ego = ego_drive(lambda t: 5.0 + 10.0 * t, steps=3)
    front_m = 5.0 + 1.461 + 5.176 / 2
    stopped = [[(1, "vehicle", front_m + gap_m + 2.25, 0.0, 0.0, 0.0, 0.0, 4.5, 2.0)] for _ in range(3)]
    result = _ttc(ego, stopped)
    assert result.ttc_s[0] == pytest.approx(ttc_s)
    assert result.score == score


def test_time_to_collision_horizon_is_three_seconds():
    # time_to_collision_within_bound_statistics.yaml: projections at arange(0.1, 3.0, 0.1), so a
    # collision 2.9 s ahead counts and one 3.0 s ahead does not
    ego = ego_drive(lambda t: 5.0 + 10.0 * t, steps=3)
    front_m = 5.0 + 1.461 + 5.176 / 2
    for gap_m, expected in ((28.95, 2.9), (29.95, np.inf)):
        stopped = [[(1, "vehicle", front_m + gap_m + 2.25, 0.0, 0.0, 0.0, 0.0, 4.5, 2.0)] for _ in range(3)]
        assert _ttc(ego, stopped).ttc_s[0] == pytest.approx(expected)


def test_time_to_collision_looks_ahead_thirty_degrees():
    # a stopped car across the road, its centre 25 degrees off the ego's heading seen from the
    # rear axle, 1.45 m ahead of the front bumper: counted in the devkit's 30-degree cone
    # (idm/utils.py:33), not in a 20-degree one; the ego is in one lane, so lateral tracks are not
    ego = ego_drive(lambda t: 5.0 + 10.0 * t, steps=3)
    crossing = [[(1, "vehicle", 11.5, 6.5 * np.tan(np.deg2rad(25.0)), np.pi / 2, 0.0, 0.0, 4.5, 2.0)]
                for _ in range(3)]
    result = _ttc(ego, crossing)
    assert result.ttc_s[0] == pytest.approx(0.2) and result.score == 0.0
    narrow = time_to_collision_within_bound(ego, agents(crossing, 3), _collisions(ego, crossing), _one_lane(ego),
                                            np.zeros(3, dtype=bool), NuplanMetricsConfig(ahead_angle_deg=20.0))
    assert np.isinf(narrow.ttc_s[0])


def test_time_to_collision_ignores_tracks_behind_and_a_stopped_ego():
    ego = ego_drive(lambda t: 5.0 + 10.0 * t, steps=3)
    behind = [[(1, "vehicle", -10.0, 0.0, 0.0, 20.0, 0.0, 4.5, 2.0)] for _ in range(3)]
    assert np.isinf(_ttc(ego, behind).min_ttc_s)
    still = ego_drive(lambda t: 5.0 + 0.0 * t, steps=3)
    ahead = [[(1, "vehicle", 15.0, 0.0, np.pi, 5.0, 0.0, 4.5, 2.0)] for _ in range(3)]
    assert np.isinf(_ttc(still, ahead).min_ttc_s)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.5, 1.0]), min_size=4, max_size=4),
       st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_scenario_score_is_the_product_times_the_weighted_average(multipliers, weighted):
    score = scenario_score(*multipliers, *weighted)
    expected = np.prod(multipliers) * (5 * weighted[0] + 5 * weighted[1] + 4 * weighted[2] + 2 * weighted[3]) / 16
    assert score == pytest.approx(expected)
    assert 0.0 <= score <= 1.0


@settings(max_examples=15, deadline=None)
@given(st.floats(0.0, 15.0), st.floats(-1.5, 5.0), st.floats(-0.2, 0.2))
def test_every_score_lies_in_zero_one(speed, y, yaw):
    ego = ego_drive(lambda t: 5.0 + speed * t, y=y, yaw=yaw)
    result = nuplan_metrics(ego, agents(moving_vehicle(1, 60.0, 0.0, 3.0, range(STEPS))), EXPERT, road(),
                            drivable_area())
    scores = [v["score"] for v in result.to_dict().values() if isinstance(v, dict)]
    assert all(0.0 <= s <= 1.0 for s in [result.score, *scores])
