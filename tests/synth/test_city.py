"""The procedural city is a well-formed nuPlan lane graph, in the right traffic handedness."""

from __future__ import annotations

import numpy as np
import pytest

from tofg_data.nuplan.locations import location
from tofg_data.synth.city import FID_BASE, CityConfig, build_city
from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.synth import polyline as pl


@pytest.fixture(scope="module", params=["us-nv-las-vegas-strip", "sg-one-north"])
def city(request):
    return build_city(location(request.param), CityConfig(), np.random.default_rng(5))


def test_every_lane_continues_and_connectors_join_lane_ends_smoothly(city):
    for obj in city.lanes.values():
        assert obj.successors and obj.predecessors, obj.fid
        if not obj.is_connector:
            continue
        into, out = city.lanes[obj.exit_lane], city.lanes[obj.entry_lane]
        assert obj.predecessors == [into.fid] and obj.successors == [out.fid]
        assert np.allclose(obj.points[0], into.points[-1]) and np.allclose(obj.points[-1], out.points[0])
        # tangent-continuous: the first chord of a sampled curve deviates from the end tangent by
        # about half the turn between its first two chords, so no more than that turn
        h = pl.headings(obj.points)
        assert abs(wrap_angle(h[0] - pl.headings(into.points)[-1])) <= abs(wrap_angle(h[1] - h[0])) + 1e-9
        assert abs(wrap_angle(h[-1] - pl.headings(out.points)[0])) <= abs(wrap_angle(h[-1] - h[-2])) + 1e-9


def test_neighbours_are_consistent_and_lane_index_runs_left_to_right(city):
    for rb in city.roadblocks.values():
        if rb.is_connector:
            continue
        lanes = [city.lanes[f] for f in rb.lanes]
        assert [lane.lane_index for lane in lanes] == list(range(len(lanes)))
        for a, b in zip(lanes, lanes[1:]):
            assert a.right == b.fid and b.left == a.fid
            # b lies to the right of a (driving direction)
            mid = len(a.points) // 2
            d = a.points[mid + 1] - a.points[mid]
            v = b.points[mid] - a.points[mid]
            assert d[0] * v[1] - d[1] * v[0] < 0


def test_traffic_keeps_to_the_side_of_the_road_of_its_country(city):
    lht = city.location.left_hand_traffic
    for _, (_, pair) in city.road_segments.items():
        a, b = (city.roadblocks[f] for f in pair)
        lane = city.lanes[a.lanes[0]]
        mid = len(lane.points) // 2
        d = lane.points[mid + 1] - lane.points[mid]
        other = np.asarray(b.polygon.centroid.coords[0]) - lane.points[mid]
        oncoming_on_left = d[0] * other[1] - d[1] * other[0] > 0
        assert oncoming_on_left != lht


def test_id_ranges_keep_kinds_apart(city):
    lanes = [f for f, o in city.lanes.items() if not o.is_connector]
    conns = [f for f, o in city.lanes.items() if o.is_connector]
    assert max(lanes) < FID_BASE["connector"] <= min(conns)
    rbs = [f for f, r in city.roadblocks.items() if not r.is_connector]
    rbcs = [f for f, r in city.roadblocks.items() if r.is_connector]
    assert max(rbs) < FID_BASE["roadblock_connector"] <= min(rbcs)
    assert all(10_000 <= f < 100_000 for f in lanes + conns + rbs + rbcs)


def test_same_rng_same_city():
    a = build_city(location("us-ma-boston"), CityConfig(), np.random.default_rng(9))
    b = build_city(location("us-ma-boston"), CityConfig(), np.random.default_rng(9))
    assert sorted(a.lanes) == sorted(b.lanes)
    assert all(np.array_equal(a.lanes[f].points, b.lanes[f].points) for f in a.lanes)


def test_mix_of_lane_counts_curves_and_controls(city):
    counts = {len(r.lanes) for r in city.roadblocks.values() if not r.is_connector}
    assert counts >= {1, 2, 3} or counts >= {2, 3, 4}
    controls = {i.control for i in city.intersections.values()}
    assert controls == {"none", "signal", "stop"}
    movements = {o.movement for o in city.lanes.values() if o.is_connector}
    assert movements == {"straight", "left", "right"}
