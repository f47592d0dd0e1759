"""A hand-built road for the nuPlan metric tests: two parallel straight lanes 3.5 m wide in one
roadblock (x 0..150, lane 0 at y = 0, lane 1 at y = 3.5), each followed by a lane of a second
roadblock (x 150..400); speed limit 10 m/s; the drivable area is their union."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely

from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M
from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.trace import AgentTrace, EgoTrace

LANE_WIDTH_M = 3.5
SPEED_LIMIT_MPS = 10.0
STEPS = 201  # 20 s at 10 Hz
DT_S = 0.1


def road() -> SceneMap:
    lines = [((0, 0), (150, 0)), ((0, 3.5), (150, 3.5)), ((150, 0), (400, 0)), ((150, 3.5), (400, 3.5))]
    centerlines = [shapely.LineString(line) for line in lines]
    return SceneMap(
        id=np.array([10, 11, 20, 21], dtype=np.int64), is_connector=np.zeros(4, dtype=bool),
        roadblock_id=np.array([1, 1, 2, 2], dtype=np.int64),
        left=np.array([1, -1, 3, -1]), right=np.array([-1, 0, -1, 2]),
        successors=[np.array([2]), np.array([3]), np.array([], dtype=np.int64), np.array([], dtype=np.int64)],
        predecessors=[np.array([], dtype=np.int64), np.array([], dtype=np.int64), np.array([0]), np.array([1])],
        centerline=np.array(centerlines, dtype=object),
        polygon=np.array([shapely.buffer(c, LANE_WIDTH_M / 2, cap_style="flat") for c in centerlines], dtype=object),
        width_m=np.full(4, LANE_WIDTH_M), speed_limit_mps=np.full(4, SPEED_LIMIT_MPS),
    )


def drivable_area() -> shapely.Geometry:
    return shapely.union_all(road().polygon)


def ego_drive(x_rear: Callable[[np.ndarray], np.ndarray], y: float = 0.0, yaw: float = 0.0,
              steps: int = STEPS) -> EgoTrace:
    """The ego with rear axle at (x_rear(t), y), heading ``yaw``."""
    t = np.arange(steps) * DT_S
    return EgoTrace(time_s=t, x=np.asarray(x_rear(t), dtype=np.float64), y=np.full(steps, y), yaw=np.full(steps, yaw))


def ego_centre_x(ego: EgoTrace) -> np.ndarray:
    return ego.x + EGO_REAR_AXLE_TO_CENTER_M * np.cos(ego.yaw)


def agents(boxes: list[list[tuple]], steps: int = STEPS) -> AgentTrace:
    """``boxes[s]``: (track, category, x, y, yaw, vx, vy, length, width) rows at step s."""
    boxes = boxes + [[] for _ in range(steps - len(boxes))]
    start = np.r_[0, np.cumsum([len(b) for b in boxes])].astype(np.int64)
    rows = [row for b in boxes for row in b]
    column = list(zip(*rows)) if rows else [()] * 9

    def floats(i: int) -> np.ndarray:
        return np.array(column[i], dtype=np.float64)

    return AgentTrace(start=start, track=np.array(column[0], dtype=np.int64), category=np.array(column[1], dtype=str),
                      x=floats(2), y=floats(3), yaw=floats(4), vx=floats(5), vy=floats(6), length=floats(7),
                      width=floats(8))


def moving_vehicle(track: int, x0: float, y: float, vx: float, steps: range, category: str = "vehicle",
                   length: float = 4.5, width: float = 2.0) -> list[list[tuple]]:
    """A box moving along x at ``vx`` present at ``steps`` (index s -> its rows at step s)."""
    out: list[list[tuple]] = [[] for _ in range(STEPS)]
    for s in steps:
        out[s].append((track, category, x0 + vx * s * DT_S, y, 0.0, vx, 0.0, length, width))
    return out


def merge(*tracks: list[list[tuple]]) -> list[list[tuple]]:
    return [sum((t[s] for t in tracks), []) for s in range(STEPS)]
