"""Which lanes and lane connectors the ego (or the expert) is in, as the devkit's route_extractor.py
decides it, over a SceneMap."""

from __future__ import annotations

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap

_HEADING_PROBE_M = 0.5  # half the centreline stretch whose direction is compared with the heading


def containing_rows(lanes: SceneMap, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point index, lane row) of every lane / connector polygon that contains (or touches) a point."""
    point, row = lanes.tree.query(shapely.points(xy), predicate="intersects")
    return point.astype(np.int64), row.astype(np.int64)


def route_rows(lanes: SceneMap, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(S,) the lane / connector row each pose is in, -1 outside all of them.

    The devkit (get_current_route_objects) takes the lane containing the pose, and only where no lane
    does, the connectors containing it; among several it keeps the previous pose's object (a
    sequential candidate search). We break ties instead by how well the centreline's direction at
    the pose's projection agrees with the heading, which needs no pass over the steps and picks the
    same object whenever the heading disambiguates (overlapping connectors of one intersection)."""
    return _route(lanes, xy, yaw)[0]


def route_directions(lanes: SceneMap, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(S,) the direction (rad) of the centreline of each pose's ``route_rows`` lane at the pose's
    projection onto it, NaN outside every lane and connector."""
    return _route(lanes, xy, yaw)[1]


def _route(lanes: SceneMap, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    chosen, chosen_direction = np.full(len(xy), -1, dtype=np.int64), np.full(len(xy), np.nan)
    point, row = containing_rows(lanes, xy)
    if len(point) == 0:
        return chosen, chosen_direction
    lines = lanes.centerline[row]
    points = shapely.points(xy[point])
    along = shapely.line_locate_point(lines, points)
    length = shapely.length(lines)
    ahead = shapely.line_interpolate_point(lines, np.minimum(along + _HEADING_PROBE_M, length))
    behind = shapely.line_interpolate_point(lines, np.maximum(along - _HEADING_PROBE_M, 0.0))
    direction = np.arctan2(shapely.get_y(ahead) - shapely.get_y(behind), shapely.get_x(ahead) - shapely.get_x(behind))
    alignment = np.cos(yaw[point] - direction)
    order = np.lexsort((-alignment, lanes.is_connector[row], point))  # by point, lanes first, best aligned first
    first = order[np.unique(point[order], return_index=True)[1]]
    chosen[point[first]], chosen_direction[point[first]] = row[first], direction[first]
    return chosen, chosen_direction


def in_one_lane(lanes: SceneMap, corners: np.ndarray) -> np.ndarray:
    """(S,) True where all four corners (FL, RL, RR, FR) lie in one common lane / connector, or in
    connected ones (the devkit's extract_common_or_connecting_route_objs): the rear corners in the
    same object or one the other's object leads into, and each front corner in the same or a
    following object of the opposite rear corner. False during a lane change and where any corner is
    off the lanes (the devkit's 'not in common or connected route objects')."""
    steps = len(corners)
    point, row = containing_rows(lanes, corners.reshape(-1, 2))
    step, corner = point // 4, point % 4
    # common: one (step, row) pair per corner inside, so four pairs = all corners in that row
    key, count = np.unique(step * len(lanes.id) + row, return_counts=True)
    result = np.zeros(steps, dtype=bool)
    result[key[count == 4] // len(lanes.id)] = True
    every_corner_in_some_lane = np.bincount(np.unique(point) // 4, minlength=steps) == 4
    # connected: set logic over each remaining step's few rows; only steps straddling two objects
    # get here (a handful per lane change), so the Python loop is short
    for s in np.flatnonzero(every_corner_in_some_lane & ~result):
        sets = [set(row[(step == s) & (corner == c)].tolist()) for c in range(4)]
        result[s] = _connected(lanes, *sets)
    return result


def _connected(lanes: SceneMap, front_left: set[int], rear_left: set[int], rear_right: set[int],
               front_right: set[int]) -> bool:
    def outgoing(rows: set[int]) -> set[int]:
        return rows | {int(r) for x in rows for r in lanes.successors[x]}

    def incoming(rows: set[int]) -> set[int]:
        return rows | {int(r) for x in rows for r in lanes.predecessors[x]}

    rear = (rear_left & outgoing(rear_right)) | (rear_right & outgoing(rear_left))
    if not rear:
        return False
    return bool((incoming(front_left) & outgoing(rear_right)) & (incoming(front_right) & outgoing(rear_left)))
