"""Hand-built worlds with hand-derived answers, one per rule of docs/TOFG_SPEC.md §6-§10, each checked on
both builders (ours and the independent reference of tests/tofg/reference_tofg.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tofg.builders import ours
from tests.tofg.worlds import Lane, Vehicle, straight_lane_world
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.sample import FEATURE, EdgeType, pred, succ

WHOLE = TofgConfig(map_radius_m=1000.0, agent_radius_m=1000.0)
T = 5


def edges(sample, kind):
    mask = sample["edge_type"] == kind
    return sorted(zip(sample["edge_index"][0, mask].tolist(), sample["edge_index"][1, mask].tolist()))


def frame_edges(sample, kind, n, k=0):
    """Edges of one type inside frame k, in frame-local indices."""
    return [(a - k * n, b - k * n) for a, b in edges(sample, kind) if k * n <= a < (k + 1) * n]


def occupied(sample, n, k):
    f = sample["node_features"].reshape(T, n, -1)[k]
    return np.flatnonzero(f[:, FEATURE["occupied"]]).tolist()


def test_multi_scale_edges_follow_every_branch(build) -> None:
    # lane 1 (3 segments) forks into connectors 2 and 3 (3 each): nodes 0-2, 3-5, 6-8
    fork = [Lane(2, ((0.9, 0.0), (1.8, 0.0)), is_connector=True, roadblock_id=2),
            Lane(3, ((0.9, 0.0), (0.9 + 0.54, 0.72)), is_connector=True, roadblock_id=2)]  # 0.9 m long
    scene_map, log, anchor = straight_lane_world(length_m=0.9, vehicles=(), extra_lanes=fork, successors=(2, 3))
    sample = build(scene_map, log, anchor, WHOLE)
    n = 9
    assert len(sample["node_features"]) == T * n
    expected = {
        1: [(0, 1), (1, 2), (2, 3), (2, 6), (3, 4), (4, 5), (6, 7), (7, 8)],
        2: [(0, 2), (1, 3), (1, 6), (2, 4), (2, 7), (3, 5), (6, 8)],
        3: [(0, 3), (0, 6), (1, 4), (1, 7), (2, 5), (2, 8)],
        4: [(0, 4), (0, 7), (1, 5), (1, 8)],
    }
    for hops, pairs in expected.items():
        assert frame_edges(sample, succ(hops), n) == pairs
        assert frame_edges(sample, pred(hops), n) == sorted((b, a) for a, b in pairs)
        assert frame_edges(sample, succ(hops), n, k=T - 1) == pairs  # repeated in every frame


def test_paths_that_merge_give_one_edge() -> None:
    # a diamond 1 -> {2, 3} -> 4, one segment each: 1 reaches 4 in two hops along two paths
    lanes = [Lane(2, ((0.3, 0.0), (0.6, 0.3)), successors=(4,), roadblock_id=2),
             Lane(3, ((0.3, 0.0), (0.6, -0.3)), successors=(4,), roadblock_id=3),
             Lane(4, ((0.6, 0.0), (0.9, 0.0)), roadblock_id=4)]
    scene_map, log, anchor = straight_lane_world(length_m=0.3, vehicles=(), extra_lanes=lanes, successors=(2, 3))
    sample = ours(scene_map, log, anchor, WHOLE)
    assert frame_edges(sample, succ(2), 4) == [(0, 3)]
    assert frame_edges(sample, succ(1), 4) == [(0, 1), (0, 2), (1, 3), (2, 3)]


def test_lateral_edges_join_nearest_neighbour_segments_within_one_and_a_half_widths(build) -> None:
    # lane 2, 3.5 m to the left (+y), segmented with a 0.1 m offset; lane 3, 6 m to the right: too far
    left = Lane(2, ((-0.1, 3.5), (2.9, 3.5)), right=1)
    far = Lane(3, ((0.0, -6.0), (3.0, -6.0)), left=1)
    scene_map, log, anchor = straight_lane_world(length_m=3.0, vehicles=(), extra_lanes=[left, far], left=2, right=3)
    sample = build(scene_map, log, anchor, WHOLE)
    n = 30
    # main lane 0-9 (mid x 0.15 + 0.3 i), lane 2 10-19 (mid x 0.05 + 0.3 j): nearest j = i (0.1 m behind)
    assert frame_edges(sample, EdgeType.LEFT, n) == [(i, 10 + i) for i in range(10)]
    assert frame_edges(sample, EdgeType.RIGHT, n) == [(10 + j, j) for j in range(10)]
    # lane 3 is 6 m away, beyond 1.5 x 3.5 m: no edges from or to it
    assert len(edges(sample, EdgeType.LEFT)) == len(edges(sample, EdgeType.RIGHT)) == T * 10
    off = ours(scene_map, log, anchor, TofgConfig(map_radius_m=1000.0, lateral_edges=False))
    assert not edges(off, EdgeType.LEFT) and not edges(off, EdgeType.RIGHT)


def test_interaction_pairs_nodes_rear_to_front(build) -> None:
    # a 4.5 m car at 10 m (segments 25..40, 16 nodes) and a 9 m truck at 20 m heading backwards
    # (box [15.5, 24.5]: segments 51..81, 31 nodes): m = 16, paired from each one's own rear
    truck = Vehicle(pose=(20.0, 0.0, np.pi), length_m=9.0, width_m=2.5)
    scene_map, log, anchor = straight_lane_world(vehicles=(Vehicle(pose=(10.0, 0.0, 0.0)), truck))
    sample = build(scene_map, log, anchor, WHOLE)
    n = 100
    assert occupied(sample, n, T - 1) == list(range(25, 41)) + list(range(51, 82))
    car = list(range(25, 41))  # rear (low x) to front
    truck_rear_first = list(range(81, 50, -1))[:16]  # heading -x: its rear is at high x
    pairs = list(zip(car, truck_rear_first))
    assert frame_edges(sample, EdgeType.INTERACT, n, k=T - 1) == sorted(pairs + [(b, a) for a, b in pairs])
    assert len(edges(sample, EdgeType.INTERACT)) == T * 2 * 16


def test_interaction_needs_centres_closer_than_the_radius() -> None:
    cars = (Vehicle(pose=(2.5, 0.0, 0.0)), Vehicle(pose=(27.5, 0.0, 0.0)))
    scene_map, log, anchor = straight_lane_world(vehicles=cars)
    near = ours(scene_map, log, anchor, TofgConfig(map_radius_m=1000.0, interaction_radius_m=25.0 + 1e-6))
    far = ours(scene_map, log, anchor, TofgConfig(map_radius_m=1000.0, interaction_radius_m=25.0))
    assert len(edges(near, EdgeType.INTERACT)) > 0 and len(edges(far, EdgeType.INTERACT)) == 0


def test_temporal_edges_follow_a_moving_vehicle(build) -> None:
    # 3.2 m/s along the lane: 1.2 m = 4 segments per history step (0.375 s), so node i at frame k
    # comes from node i - 4 at frame k - 1, the same place relative to the vehicle
    moving = Vehicle(pose=lambda t: (10.0 + 3.2 * t, 0.0, 0.0), velocity=(3.2, 0.0))
    scene_map, log, anchor = straight_lane_world(vehicles=(moving,))
    sample = build(scene_map, log, anchor, WHOLE)
    n = 100
    frames = [occupied(sample, n, k) for k in range(T)]
    assert frames[-1] == list(range(25, 41))
    assert all(frames[k] == [i - 4 for i in frames[k + 1]] for k in range(T - 1))
    expected = sorted(((k - 1) * n + i - 4, k * n + i) for k in range(1, T) for i in frames[k])
    assert edges(sample, EdgeType.TEMPORAL) == expected
    f = sample["node_features"].reshape(T, n, -1)[-1]
    np.testing.assert_allclose(f[frames[-1], FEATURE["flow_vx"]], -3.2, rtol=1e-6)  # backward flow


def test_contested_segment_goes_to_the_box_holding_its_centroid_then_the_smaller_track(build) -> None:
    # segment 33 spans [9.9, 10.2] (centroid 10.05): car A [5.5, 10.0] overlaps it, car B [10.0, 14.5]
    # contains the centroid: B wins; with two boxes containing it, the smaller track index wins
    a, b = Vehicle(pose=(7.75, 0.0, 0.0)), Vehicle(pose=(12.25, 0.0, 0.0))
    scene_map, log, anchor = straight_lane_world(vehicles=(a, b))
    sample = build(scene_map, log, anchor, WHOLE)
    n = 100
    f = sample["node_features"].reshape(T, n, -1)[-1]
    assert f[33, FEATURE["occupied"]] == 1
    interact = frame_edges(sample, EdgeType.INTERACT, n, k=T - 1)
    # A holds 18..32 (15 nodes), B 33..48 (16 nodes): 15 pairs rear to front
    assert interact == sorted([(18 + k, 33 + k) for k in range(15)] + [(33 + k, 18 + k) for k in range(15)])
    both = (Vehicle(pose=(10.0, 0.0, 0.0)), Vehicle(pose=(10.0, 0.0, 0.0)))
    scene_map, log, anchor = straight_lane_world(vehicles=both)
    sample = build(scene_map, log, anchor, WHOLE)
    # identical boxes: track 0 wins every node, so track 1 holds none and nothing interacts
    assert not edges(sample, EdgeType.INTERACT)
    assert len(edges(sample, EdgeType.TEMPORAL)) == 64


def test_traffic_light_one_hot_on_connector_segments_only(build) -> None:
    connectors = [Lane(10 + i, ((30.0, 3.0 * i), (30.9, 3.0 * i)), is_connector=True, roadblock_id=5)
                  for i in range(4)]
    lights = {1: "red", 10: "red", 11: "yellow", 12: "green", 13: "unknown"}  # 1 is a lane: ignored
    scene_map, log, anchor = straight_lane_world(vehicles=(), extra_lanes=connectors, lights=lights)
    sample = build(scene_map, log, anchor, WHOLE)
    f = sample["node_features"].reshape(T, 112, -1)[-1]
    one_hot = f[:, FEATURE["tl_red"]:FEATURE["tl_none"] + 1]
    assert one_hot[:100].tolist() == [[0, 0, 0, 1]] * 100
    assert one_hot[100:].tolist() == [[1, 0, 0, 0]] * 3 + [[0, 1, 0, 0]] * 3 + [[0, 0, 1, 0]] * 3 + [[0, 0, 0, 1]] * 3


def test_route_flag_marks_the_route_roadblocks(build) -> None:
    other = Lane(2, ((0.0, 10.0), (3.0, 10.0)), roadblock_id=7)
    scene_map, log, anchor = straight_lane_world(vehicles=(), extra_lanes=[other], route=[7])
    sample = build(scene_map, log, anchor, WHOLE)
    route = sample["node_features"].reshape(T, 110, -1)[:, :, FEATURE["on_route"]]
    assert np.all(route[:, :100] == 0) and np.all(route[:, 100:] == 1)


def test_ego_nodes_flow_and_targets_in_the_ego_frame(build) -> None:
    # the ego drives along the lane at 4 m/s: rear axle at x = 5 + 4 t, heading +x
    scene_map, log, anchor = straight_lane_world(vehicles=(), ego=lambda t: (5.0 + 4.0 * t, 0.0, 0.0),
                                                 ego_velocity=(4.0, 0.0), frames=400)
    sample = build(scene_map, log, anchor, WHOLE)
    n = 100
    f = sample["node_features"].reshape(T, n, -1)[-1]
    # ego box centre at 5 + 1.461, length 5.176: [3.873, 9.049] -> segments 12..30
    assert sample["ego_nodes"].tolist() == [(T - 1) * n + i for i in range(12, 31)]
    np.testing.assert_allclose(f[12:31, FEATURE["occupant_is_ego"]], 1.0)
    np.testing.assert_allclose(f[12:31, FEATURE["flow_vx"]], -4.0, rtol=1e-6)
    np.testing.assert_allclose(f[:, FEATURE["mid_x"]], 0.15 + 0.3 * np.arange(n) - 5.0, atol=1e-5)
    np.testing.assert_allclose(sample["target"], [[2.0 * j, 0.0, 0.0] for j in range(1, 13)], atol=1e-5)
    np.testing.assert_allclose(sample["agent_history"][0, :, 0], [-6.0, -4.6, -3.0, -1.6, 0.0], atol=1e-5)


def test_yaw_and_yaw_rate_of_a_turning_vehicle(build) -> None:
    # yaw grows at 0.4 rad/s; the ego heads along +x, so flow_yaw is the vehicle's own yaw
    turning = Vehicle(pose=lambda t: (10.0, 0.0, 0.4 * t), velocity=(0.0, 0.0))
    scene_map, log, anchor = straight_lane_world(vehicles=(turning,))
    sample = build(scene_map, log, anchor, WHOLE)
    f = sample["node_features"].reshape(T, 100, -1)
    held = f[-1, :, FEATURE["occupied"]] == 1
    np.testing.assert_allclose(f[-1, held, FEATURE["flow_yaw"]], 0.0, atol=1e-6)
    np.testing.assert_allclose(f[-1, held, FEATURE["flow_yaw_rate"]], 0.4, rtol=1e-5)
    np.testing.assert_allclose(f[0, f[0, :, FEATURE["occupied"]] == 1, FEATURE["flow_yaw"]], -0.6, atol=1e-6)


def test_a_future_past_the_log_is_refused() -> None:
    scene_map, log, anchor = straight_lane_world(frames=100, anchor_frame=90)
    with pytest.raises(SampleError, match="future"):
        ours(scene_map, log, anchor, WHOLE)
    scene_map, log, anchor = straight_lane_world(anchor_frame=10)
    with pytest.raises(SampleError, match="history"):
        ours(scene_map, log, anchor, WHOLE)
