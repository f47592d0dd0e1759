"""Hand-built worlds for TOFG tests: a SceneMap and a SceneLog made in memory, with every pose
and size chosen by the test, so that expected nodes and edges can be counted by hand.

``straight_lane_world()`` is the worked check of docs/TOFG_SPEC.md §9: one straight 30 m lane,
3.5 m wide, one 4.5 x 2 m vehicle at rest centred on it at 10 m, the ego far away. Its arguments
make variants: other lane sizes, any vehicles (pose and velocity may be functions of time),
extra lanes with neighbours and successors, traffic lights, a moving ego.

Times: lidar frames at exactly 20 Hz, ego poses at 100 Hz; the anchor is frame ``anchor_frame``
and pose / velocity functions take the time in seconds relative to it (history at -1.5 .. 0).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_log import LIGHT_STATUSES, SceneLog
from tofg_data.scenes.scene_map import SceneMap

Pose = tuple[float, float, float]  # x, y, yaw
Velocity = tuple[float, float]
T0_US = 1_600_000_000_000_000  # the first frame's timestamp
FRAME_US = 50_000  # 20 Hz lidar
POSE_US = 10_000  # 100 Hz ego poses
MAIN_LANE_ID = 1
MAIN_ROADBLOCK_ID = 1


@dataclass(frozen=True)
class Lane:
    """A lane or connector: a polyline centerline with a polygon of constant width around it."""

    id: int
    centerline: Sequence[tuple[float, float]]
    width_m: float = 3.5
    roadblock_id: int = MAIN_ROADBLOCK_ID
    is_connector: bool = False
    left: int = -1  # lane id of the left neighbour, -1 if none
    right: int = -1
    successors: Sequence[int] = ()  # lane / connector ids


@dataclass(frozen=True)
class Vehicle:
    """A tracked box; tracks get sorted tokens in list order, so list position = track index."""

    pose: Pose | Callable[[float], Pose | None]  # box centre at t (s from the anchor); None: unobserved
    velocity: Velocity | Callable[[float], Velocity] = (0.0, 0.0)  # global frame
    length_m: float = 4.5
    width_m: float = 2.0
    category: str = "vehicle"


def straight_lane_world(length_m: float = 30.0, width_m: float = 3.5, vehicles: Sequence[Vehicle] | None = None,
                        extra_lanes: Sequence[Lane] = (), left: int = -1, right: int = -1,
                        successors: Sequence[int] = (), ego: Pose | Callable[[float], Pose] = (-200.0, 0.0, 0.0),
                        ego_velocity: Velocity = (0.0, 0.0), lights: Mapping[int, str] | None = None,
                        route: Sequence[int] | None = None, frames: int = 200,
                        anchor_frame: int = 40) -> tuple[SceneMap, SceneLog, int]:
    """Lane ``MAIN_LANE_ID`` from (0, 0) to (length_m, 0) (with these neighbour and successor ids) plus
    ``extra_lanes``; by default one vehicle at rest at (10, 0) heading along the lane. Returns
    (map, log, anchor frame)."""
    main = Lane(MAIN_LANE_ID, ((0.0, 0.0), (length_m, 0.0)), width_m=width_m, left=left, right=right,
                successors=successors)
    if vehicles is None:
        vehicles = (Vehicle(pose=(10.0, 0.0, 0.0)),)
    lanes = [main, *extra_lanes]
    scene_map = make_map(lanes)
    log = make_log(vehicles, ego=ego, ego_velocity=ego_velocity, lights=lights or {},
                   route=route if route is not None else sorted({lane.roadblock_id for lane in lanes}),
                   frames=frames, anchor_frame=anchor_frame)
    return scene_map, log, anchor_frame


def make_map(lanes: Sequence[Lane]) -> SceneMap:
    """A SceneMap of these lanes (rows in the given order; predecessors from the successors)."""
    row = {lane.id: i for i, lane in enumerate(lanes)}
    centerlines = [shapely.LineString(lane.centerline) for lane in lanes]
    polygons = [shapely.buffer(c, lane.width_m / 2, cap_style="flat") for c, lane in zip(centerlines, lanes)]

    def rows(ids: Sequence[int]) -> np.ndarray:
        return np.array([row[i] for i in ids], dtype=np.int64)

    return SceneMap(
        id=np.array([lane.id for lane in lanes], dtype=np.int64),
        is_connector=np.array([lane.is_connector for lane in lanes]),
        roadblock_id=np.array([lane.roadblock_id for lane in lanes], dtype=np.int64),
        left=np.array([row.get(lane.left, -1) for lane in lanes], dtype=np.int64),
        right=np.array([row.get(lane.right, -1) for lane in lanes], dtype=np.int64),
        successors=[rows(lane.successors) for lane in lanes],
        predecessors=[rows([o.id for o in lanes if lane.id in o.successors]) for lane in lanes],
        centerline=np.array(centerlines, dtype=object),
        polygon=np.array(polygons, dtype=object),
        width_m=np.array([p.area / c.length for p, c in zip(polygons, centerlines)]),
    )


def make_log(vehicles: Sequence[Vehicle], ego: Pose | Callable[[float], Pose], ego_velocity: Velocity,
             lights: Mapping[int, str], route: Sequence[int], frames: int, anchor_frame: int) -> SceneLog:
    """A one-scene log: ``frames`` lidar frames, the ego's poses (rear axle) and body-frame velocity,
    the vehicles' boxes where their pose is not None, the same light statuses in every frame."""
    def at(value: object, t: float) -> object:
        return value(t) if callable(value) else value

    frame_us = T0_US + FRAME_US * np.arange(frames, dtype=np.int64)
    frame_t = (frame_us - frame_us[anchor_frame]) / 1e6
    pose_us = np.arange(T0_US, frame_us[-1] + 1, POSE_US, dtype=np.int64)
    ego_frames = np.array([at(ego, t) for t in frame_t], dtype=np.float64)
    ego_poses = np.array([at(ego, t) for t in (pose_us - frame_us[anchor_frame]) / 1e6], dtype=np.float64)

    box_start, box_rows = [0], []
    for t in frame_t:
        for track, vehicle in enumerate(vehicles):
            pose = at(vehicle.pose, t)
            if pose is not None:
                box_rows.append((track, *pose, *at(vehicle.velocity, t), vehicle.length_m, vehicle.width_m))
        box_start.append(len(box_rows))
    boxes = np.array(box_rows, dtype=np.float64).reshape(-1, 8)

    status = {s: i for i, s in enumerate(LIGHT_STATUSES)}
    light_ids = np.array(sorted(lights), dtype=np.int64)
    light_codes = np.array([status[lights[i]] for i in light_ids], dtype=np.int8)
    return SceneLog(
        log="hand_built", location="nowhere",
        frame_token=np.array([f"{i:016x}" for i in range(frames)], dtype=object),
        frame_timestamp_us=frame_us, frame_scene=np.zeros(frames, dtype=np.int64),
        ego_x=ego_frames[:, 0], ego_y=ego_frames[:, 1], ego_yaw=ego_frames[:, 2],
        ego_vx=np.full(frames, float(ego_velocity[0])), ego_vy=np.full(frames, float(ego_velocity[1])),
        pose_timestamp_us=pose_us, pose_x=ego_poses[:, 0], pose_y=ego_poses[:, 1], pose_yaw=ego_poses[:, 2],
        track_token=np.array([f"{i + 1:016x}" for i in range(len(vehicles))], dtype=object),
        track_category=np.array([v.category for v in vehicles], dtype=object),
        box_start=np.array(box_start, dtype=np.int64), box_track=boxes[:, 0].astype(np.int64),
        box_x=boxes[:, 1], box_y=boxes[:, 2], box_yaw=boxes[:, 3], box_vx=boxes[:, 4], box_vy=boxes[:, 5],
        box_length=boxes[:, 6], box_width=boxes[:, 7],
        light_start=np.arange(frames + 1, dtype=np.int64) * len(light_ids),
        light_connector_id=np.tile(light_ids, frames), light_status=np.tile(light_codes, frames),
        scene_route=(np.array(route, dtype=np.int64),),
    )
