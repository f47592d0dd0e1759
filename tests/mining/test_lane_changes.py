"""Lane-change detection on hand-built lanes with known manoeuvres."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from tofg_data.mining.lane_changes import detect_lane_changes
from tofg_data.scenes.scene_map import SceneMap

W = 3.5  # lane width
HZ = 20


def _map(lines: dict[str, np.ndarray], left: dict[str, str], succ: dict[str, list[str]],
         connectors: set[str] = frozenset()) -> SceneMap:
    names = sorted(lines)
    row = {n: i for i, n in enumerate(names)}
    cl = [shapely.LineString(lines[n]) for n in names]
    pred = {n: [a for a, bs in succ.items() if n in bs] for n in names}
    right = {b: a for a, b in left.items()}
    return SceneMap(
        id=np.arange(len(names), dtype=np.int64) + 100, is_connector=np.array([n in connectors for n in names]),
        roadblock_id=np.zeros(len(names), dtype=np.int64),
        left=np.array([row.get(left.get(n, ""), -1) for n in names]),
        right=np.array([row.get(right.get(n, ""), -1) for n in names]),
        successors=[np.array([row[s] for s in succ.get(n, [])], dtype=np.int64) for n in names],
        predecessors=[np.array([row[p] for p in pred[n]], dtype=np.int64) for n in names],
        centerline=np.array(cl, dtype=object),
        polygon=np.array([shapely.buffer(c, W / 2, cap_style="flat") for c in cl], dtype=object),
        width_m=np.full(len(names), W),
    )


def _straight(x0: float, x1: float, y: float) -> np.ndarray:
    return np.column_stack([np.linspace(x0, x1, 50), np.full(50, y)])


def _arc(radius: float, angle: float, n: int = 200, centre_y: float = 100.0) -> np.ndarray:
    """A counter-clockwise arc about (0, centre_y): concentric arcs are parallel lanes."""
    a = np.linspace(-np.pi / 2, -np.pi / 2 + angle, n)
    return np.column_stack([radius * np.cos(a), centre_y + radius * np.sin(a)])


def _quintic(u):
    u = np.clip(u, 0, 1)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _drive(path: np.ndarray, lateral: np.ndarray, speed: float = 10.0):
    """Times, centre x, y and heading of an actor moving along ``path`` at ``speed`` with a left
    offset ``lateral(t)`` (one value per frame)."""
    line = shapely.LineString(path)
    t = np.arange(len(lateral)) / HZ
    s = np.clip(speed * t, 0, line.length - 0.01)
    p = shapely.line_interpolate_point(line, s)
    q = shapely.line_interpolate_point(line, s + 0.01)
    dx, dy = shapely.get_x(q) - shapely.get_x(p), shapely.get_y(q) - shapely.get_y(p)
    h = np.arctan2(dy, dx)
    x = shapely.get_x(p) - np.sin(h) * lateral
    y = shapely.get_y(p) + np.cos(h) * lateral
    return (t * 1e6).astype(np.int64) + 1_600_000_000_000_000, x, y, h


def _change(n_s: float, start_s: float, duration_s: float, amount: float) -> np.ndarray:
    t = np.arange(int(n_s * HZ)) / HZ
    return amount * _quintic((t - start_s) / duration_s)


STRAIGHT = _map({"a": _straight(0, 300, W / 2), "b": _straight(0, 300, -W / 2)}, {"b": "a"}, {})


@pytest.mark.parametrize("direction", ["left", "right"])
def test_a_change_left_and_right_on_a_straight_road(direction):
    path = _straight(0, 300, -W / 2 if direction == "left" else W / 2)
    lateral = _change(20, 5.0, 4.0, W if direction == "left" else -W)
    t, x, y, h = _drive(path, lateral)
    (event,) = detect_lane_changes(STRAIGHT, t, x, y, h)
    assert event.direction == direction
    assert (event.from_lane_id, event.to_lane_id) == ((101, 100) if direction == "left" else (100, 101))
    assert abs(event.crossing_us - t[0] - 7.0e6) < 0.05e6  # the quintic profile is half way at 7 s
    assert event.start_us < event.crossing_us < event.end_us
    assert 5.0e6 <= event.start_us - t[0] <= 6.0e6 and 8.0e6 <= event.end_us - t[0] <= 9.0e6
    assert event.confidence > 0.9


def test_a_change_on_a_curve():
    inner, outer = _arc(100 - W / 2, np.pi / 2), _arc(100 + W / 2, np.pi / 2)
    m = _map({"a": inner, "b": outer}, {"b": "a"}, {})  # turning left: the inner lane is on the left
    t, x, y, h = _drive(outer * 1.0, _change(15, 4.0, 3.0, W), speed=8.0)
    (event,) = detect_lane_changes(m, t, x, y, h)
    assert event.direction == "left" and abs(event.crossing_us - t[0] - 5.5e6) < 0.15e6


def test_a_change_across_a_connector():
    m = _map(
        {"a1": _straight(0, 100, W / 2), "b1": _straight(0, 100, -W / 2), "ca": _straight(100, 110, W / 2),
         "cb": _straight(100, 110, -W / 2), "a2": _straight(110, 300, W / 2), "b2": _straight(110, 300, -W / 2)},
        {"b1": "a1", "b2": "a2"}, {"a1": ["ca"], "b1": ["cb"], "ca": ["a2"], "cb": ["b2"]}, connectors={"ca", "cb"})
    # starts on b1, crosses inside the intersection, ends on a2
    t, x, y, h = _drive(_straight(0, 300, -W / 2), _change(20, 8.5, 4.0, W))
    (event,) = detect_lane_changes(m, t, x, y, h)
    assert event.direction == "left" and (event.from_lane_id, event.to_lane_id) == (m.id[2], m.id[1])  # b1 -> a2
    assert abs(event.crossing_us - t[0] - 10.5e6) < 0.5e6


def test_wobble_over_the_boundary_is_not_a_change():
    t = np.arange(20 * HZ) / HZ
    lateral = 2.0 * np.sin(2 * np.pi * t / 1.0)  # 2 m swings: the centre pokes over for 0.16 s
    tt, x, y, h = _drive(_straight(0, 300, -W / 2), lateral)
    assert detect_lane_changes(STRAIGHT, tt, x, y, h) == []


@pytest.mark.parametrize("peak", [1.2, 2.0])
def test_an_aborted_change_is_not_a_change(peak):
    t = np.arange(20 * HZ) / HZ
    lateral = peak * (_quintic((t - 5.0) / 1.5) - _quintic((t - 6.6) / 1.5))  # out and back
    tt, x, y, h = _drive(_straight(0, 300, -W / 2), lateral)
    assert detect_lane_changes(STRAIGHT, tt, x, y, h) == []


def test_driving_straight_on_through_lanes_is_not_a_change():
    m = _map({"a1": _straight(0, 100, 0.0), "c": _straight(100, 110, 0.0), "a2": _straight(110, 300, 0.0)},
             {}, {"a1": ["c"], "c": ["a2"]}, connectors={"c"})
    t, x, y, h = _drive(_straight(0, 300, 0.0), np.zeros(25 * HZ))
    assert detect_lane_changes(m, t, x, y, h) == []
