"""Invariants of the builder over random worlds (hypothesis): edge indices in range and sorted, per-frame
edges inside their frame, temporal edges only between consecutive frames, occupied nodes exactly those
whose rectangle overlaps an occupant (checked with shapely), no NaN; and moving and rotating the whole
world leaves the sample unchanged."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.tofg.worlds import Lane, Vehicle, straight_lane_world
from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.occupants import history_frames
from tofg_data.tofg.sample import FEATURE, EdgeType
from tofg_data.tofg.static_map import build_static_map

T = 5
SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def worlds(draw):
    """A main lane with a left neighbour, a crossing connector, moving vehicles and an ego near them.

    Every drawn number gets its own small irrational offset: hypothesis favours round values, which
    put geometry exactly on thresholds (rule 10.13 lets builds differ there)."""
    offsets = iter(np.modf(np.arange(1, 200) * 0.6180339887498949)[0] * 1e-2 + 1e-3)
    real = st.floats

    def floats(lo: float, hi: float) -> st.SearchStrategy[float]:
        return real(lo, hi).map(lambda v, d=next(offsets): v + d)

    length = draw(floats(8.0, 40.0))
    offset = draw(floats(3.0, 4.5))
    angle = draw(floats(0.3, 1.2)) * draw(st.sampled_from([-1, 1]))  # crossing, never near-collinear
    # centred off the main lane's middle and of a length of its own: symmetric layouts make exact ties
    at, half = draw(floats(0.2, 0.45)) * length, draw(floats(6.0, 12.0))
    cross = Lane(3, ((at - half * np.cos(angle), -half * np.sin(angle)),
                     (at + half * np.cos(angle), half * np.sin(angle))), is_connector=True, roadblock_id=2)
    left = Lane(2, ((draw(floats(-1.0, 1.0)), offset), (length + draw(floats(-1.0, 1.0)), offset)), right=1)
    vehicles = []
    for _ in range(draw(st.integers(0, 5))):
        x, y = draw(floats(-2.0, length + 2)), draw(floats(-2.0, offset + 2))
        yaw, speed = draw(floats(-np.pi, np.pi)), draw(floats(0.0, 8.0))
        turn = draw(floats(-0.5, 0.5))
        vx, vy = speed * np.cos(yaw), speed * np.sin(yaw)
        vehicles.append(Vehicle(pose=lambda t, x=x, y=y, yaw=yaw, vx=vx, vy=vy, turn=turn: (x + vx * t, y + vy * t,
                                                                                              yaw + turn * t),
                                velocity=(vx, vy), length_m=draw(floats(1.5, 10.0)),
                                width_m=draw(floats(0.6, 2.8)),
                                category=draw(st.sampled_from(["vehicle", "vehicle", "bicycle", "pedestrian"]))))
    ex, ey, eyaw = draw(floats(-5.0, length + 5)), draw(floats(-3.0, offset + 3)), draw(floats(-np.pi, np.pi))
    espeed = draw(floats(0.0, 6.0))
    ego = lambda t: (ex + espeed * np.cos(eyaw) * t, ey + espeed * np.sin(eyaw) * t, eyaw)  # noqa: E731
    config = TofgConfig(segment_length_m=draw(st.sampled_from([0.3, 0.5, 1.0])), map_radius_m=draw(floats(8.0, 60.0)),
                        interaction_radius_m=draw(floats(5.0, 100.0)))
    world = straight_lane_world(length_m=length, vehicles=vehicles, extra_lanes=[left, cross], left=2,
                                successors=(), ego=ego, ego_velocity=(espeed, 0.0), lights={3: "red"},
                                frames=200, anchor_frame=40)
    return (*world, config)


def moved(scene_map, log, dx: float, dy: float, theta: float):
    """The same world rotated by theta about the origin, then shifted by (dx, dy)."""
    c, s = np.cos(theta), np.sin(theta)

    def xy(x, y):
        return c * x - s * y + dx, s * x + c * y + dy

    def geoms(g):
        return shapely.transform(g, lambda p: np.stack(xy(p[:, 0], p[:, 1]), axis=1))

    def yaw(a):
        return np.mod(a + theta + np.pi, 2 * np.pi) - np.pi

    new_map = replace(scene_map, centerline=geoms(scene_map.centerline), polygon=geoms(scene_map.polygon))
    ex, ey = xy(log.ego_x, log.ego_y)
    px, py = xy(log.pose_x, log.pose_y)
    bx, by = xy(log.box_x, log.box_y)
    bvx, bvy = c * log.box_vx - s * log.box_vy, s * log.box_vx + c * log.box_vy
    new_log = replace(log, ego_x=ex, ego_y=ey, ego_yaw=yaw(log.ego_yaw), pose_x=px, pose_y=py,
                      pose_yaw=yaw(log.pose_yaw), box_x=bx, box_y=by, box_yaw=yaw(log.box_yaw), box_vx=bvx, box_vy=bvy)
    return new_map, new_log


def build(scene_map, log, anchor, config):
    static = build_static_map(scene_map, config)
    return static, build_tofg(static, log, anchor, config)


@SETTINGS
@given(worlds())
def test_structural_invariants(world) -> None:
    scene_map, log, anchor, config = world
    static, sample = build(scene_map, log, anchor, config)
    x = sample["node_features"]
    n = len(x) // T
    src, dst = sample["edge_index"].astype(np.int64)
    etype = sample["edge_type"]
    assert not np.isnan(x).any() and not np.isnan(sample["target"]).any()
    assert np.all((0 <= src) & (src < T * n) & (0 <= dst) & (dst < T * n))
    key = (etype.astype(np.int64) * T * n + src) * T * n + dst
    assert np.all(np.diff(key) > 0), "edges sorted by (type, src, dst), each once"
    same_frame = etype != EdgeType.TEMPORAL
    assert np.all(src[same_frame] // n == dst[same_frame] // n)
    assert np.all(dst[~same_frame] // n == src[~same_frame] // n + 1)
    # every occupied node at k has exactly one temporal edge in at most; sources were occupied at k - 1
    occupied = x[:, FEATURE["occupied"]] == 1
    assert np.all(occupied[src[~same_frame]]) and np.all(occupied[dst[~same_frame]])
    assert len(np.unique(dst[~same_frame])) == int((~same_frame).sum())
    assert np.all(occupied[src[etype == EdgeType.INTERACT]])
    assert set(sample["ego_nodes"].tolist()) == set(
        ((T - 1) * n + np.flatnonzero(occupied[-n:] & (x[-n:, FEATURE["occupant_is_ego"]] == 1))).tolist())
    assert np.all(x[~occupied][:, FEATURE["flow_vx"]:FEATURE["flow_yaw_rate"] + 1] == 0)
    assert np.all(x[:, FEATURE["tl_red"]:FEATURE["tl_none"] + 1].sum(axis=1) == 1)

    # occupancy against shapely: rectangles from the static map, boxes straight from the log
    seg = static.segments.segments
    crop = static.segments.crop(log.ego_x[anchor], log.ego_y[anchor], config.map_radius_m)
    i = crop.nodes
    dx, dy = seg.end_x[i] - seg.start_x[i], seg.end_y[i] - seg.start_y[i]
    rect = _rectangles(seg.mid_x[i], seg.mid_y[i], np.arctan2(dy, dx), np.hypot(dx, dy), seg.width_m[i])
    occupant = np.isin(log.track_category, config.occupant_categories)
    for k, f in enumerate(history_frames(log, anchor, config)):
        rows = np.arange(log.box_start[f], log.box_start[f + 1])
        rows = rows[occupant[log.box_track[rows]]]
        yaw = log.ego_yaw[f]
        boxes = _rectangles(np.r_[log.ego_x[f] + EGO_REAR_AXLE_TO_CENTER_M * np.cos(yaw), log.box_x[rows]],
                            np.r_[log.ego_y[f] + EGO_REAR_AXLE_TO_CENTER_M * np.sin(yaw), log.box_y[rows]],
                            np.r_[yaw, log.box_yaw[rows]], np.r_[EGO_LENGTH_M, log.box_length[rows]],
                            np.r_[EGO_WIDTH_M, log.box_width[rows]])
        area = shapely.area(shapely.intersection(rect[:, None], boxes[None, :]))
        clear = (area > 1e-5).any(axis=1)  # rule 13: decisions within 1e-6 m^2 of the threshold may differ
        unclear = (area > 1e-7).any(axis=1) & ~clear
        got = occupied[k * n:(k + 1) * n]
        np.testing.assert_array_equal(got[~unclear], clear[~unclear])


def _rectangles(cx, cy, yaw, length, width) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = []
    for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        corners.append(np.stack([cx + a * length / 2 * c - b * width / 2 * s,
                                 cy + a * length / 2 * s + b * width / 2 * c], axis=1))
    return shapely.polygons(np.stack(corners, axis=1))


@SETTINGS
@given(worlds(), st.floats(-5e5, 5e5), st.floats(-5e6, 5e6), st.floats(-np.pi, np.pi))
def test_moving_and_rotating_the_world_changes_nothing(world, dx, dy, theta) -> None:
    scene_map, log, anchor, config = world
    _, sample = build(scene_map, log, anchor, config)
    _, other = build(*moved(scene_map, log, dx, dy, theta), anchor, config)
    assert list(sample) == list(other)
    for name in sample:
        if sample[name].dtype.kind == "f":
            np.testing.assert_allclose(other[name], sample[name], atol=1e-5, rtol=0, err_msg=name)
        else:
            np.testing.assert_array_equal(other[name], sample[name], err_msg=name)
