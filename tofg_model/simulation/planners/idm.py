"""An IDM lane follower along the route: the standard rule-based baseline of nuPlan closed loop
(the devkit's ``IDMPlanner``; its parameters below). Written from the model's definition
(Treiber, Hennecke and Helbing 2000), not from the devkit's code.

At each replan: the ego's lane (the lane or connector whose polygon holds its rear axle, best
aligned with its heading), then a path of centrelines ahead along successors, preferring the
route's roadblocks, then straight on. The leader is the nearest box ahead whose centre is within
half the two widths of the path, or a red light's connector start. The speed follows IDM,
integrated every 0.1 s over the 6 s plan; the lateral offset from the centreline fades out over
``lateral_blend_s``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M
from tofg_data.scenes.scene_log import LIGHT_STATUSES
from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.plan import Plan
from tofg_model.simulation.planners.base import PlannerInput, PlanTiming

EGO_FRONT_M = EGO_REAR_AXLE_TO_CENTER_M + EGO_LENGTH_M / 2  # rear axle to front bumper
RED = LIGHT_STATUSES.index("red")


@dataclass(frozen=True)
class IdmConfig:
    """The devkit IDM planner's defaults; the desired speed is the lane's speed limit where the map
    has one, else ``target_speed_mps``."""

    target_speed_mps: float = 10.0
    min_gap_m: float = 1.0
    headway_s: float = 1.5
    accel_max_mps2: float = 1.0
    decel_mps2: float = 3.0  # IDM's comfortable deceleration b
    hard_decel_mps2: float = 6.0  # the most it brakes (IDM alone is unbounded)
    horizon_s: float = 6.0
    dt_s: float = 0.1
    path_length_m: float = 150.0
    lateral_blend_s: float = 2.0
    exponent: float = 4.0


class IdmPlanner:
    name = "idm"
    corrected = True

    def __init__(self, config: IdmConfig = IdmConfig()) -> None:
        self.config = config

    def prepare(self, location: str) -> None:
        pass

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]:
        start = time.perf_counter()
        c = self.config
        x0, y0, yaw0 = state.ego_pose
        rows = lane_path(state.lanes, x0, y0, yaw0, state.route, c.path_length_m)
        # successive centrelines share their end points: one line through all of them
        path = shapely.LineString(np.concatenate([shapely.get_coordinates(state.lanes.centerline[r]) for r in rows]))
        s0 = float(path.project(shapely.Point(x0, y0)))
        lead_s, lead_v = self._leader(state, path, rows, s0)
        speed = float(np.hypot(*state.ego_velocity))
        s = self._integrate(s0, speed, lead_s, lead_v, self._desired_speed(state.lanes, rows))
        t = np.arange(len(s)) * c.dt_s
        px, py, path_heading = _along(path, s)
        # the offset from the centreline, and the heading's from the path's, fade out together
        fade = np.clip(1 - t / c.lateral_blend_s, 0, 1)
        x, y = px + (x0 - px[0]) * fade, py + (y0 - py[0]) * fade
        heading = wrap_angle(path_heading + wrap_angle(yaw0 - path_heading[0]) * fade)
        return Plan(time_s=t, x=x, y=y, yaw=heading), PlanTiming(inference_s=time.perf_counter() - start)

    def _desired_speed(self, lanes: SceneMap, rows: np.ndarray) -> float:
        limits = lanes.speed_limit_mps[rows]
        known = limits[np.isfinite(limits)]
        return float(known[0]) if len(known) else self.config.target_speed_mps

    def _leader(self, state: PlannerInput, path: shapely.LineString, rows: np.ndarray,
                s0: float) -> tuple[float, float]:
        """Arc length (of its rear) and speed along the path of the nearest obstacle ahead; inf, 0
        if none."""
        log, f = state.log, state.frame
        lo, hi = log.box_start[f], log.box_start[f + 1]
        points = shapely.points(log.box_x[lo:hi], log.box_y[lo:hi])
        along = shapely.line_locate_point(path, points)
        lateral = shapely.distance(path, points)
        ahead = (along > s0) & (along < path.length) & (lateral < (EGO_WIDTH_M + log.box_width[lo:hi]) / 2)
        candidates_s = [np.inf]
        candidates_v = [0.0]
        if ahead.any():
            i = np.flatnonzero(ahead)
            _, _, heading = _along(path, along[i])
            v = log.box_vx[lo:hi][i] * np.cos(heading) + log.box_vy[lo:hi][i] * np.sin(heading)
            rear = along[i] - log.box_length[lo:hi][i] / 2
            k = int(np.argmin(rear))
            candidates_s.append(float(rear[k]))
            candidates_v.append(max(0.0, float(v[k])))
        stop = _red_light_start(state, path, rows, s0)
        if stop is not None:
            candidates_s.append(stop)
            candidates_v.append(0.0)
        k = int(np.argmin(candidates_s))
        return candidates_s[k], candidates_v[k]

    def _integrate(self, s0: float, v0: float, lead_s: float, lead_v: float, desired_mps: float) -> np.ndarray:
        """The rear axle's arc length at every dt over the horizon (IDM, semi-implicit Euler)."""
        c = self.config
        steps = int(round(c.horizon_s / c.dt_s))
        s, v = np.empty(steps + 1), v0
        s[0] = s0
        for k in range(steps):  # 60 scalar steps: a recurrence, not vectorisable
            gap = max(lead_s - (s[k] + EGO_FRONT_M), 0.1)
            wanted = c.min_gap_m + max(0.0, v * c.headway_s + v * (v - lead_v) / (2 * np.sqrt(c.accel_max_mps2 * c.decel_mps2)))
            a = c.accel_max_mps2 * (1 - (v / max(desired_mps, 0.1)) ** c.exponent - (wanted / gap) ** 2)
            v_next = max(0.0, v + min(max(a, -c.hard_decel_mps2), c.accel_max_mps2) * c.dt_s)
            s[k + 1] = s[k] + (v + v_next) / 2 * c.dt_s
            v = v_next
            lead_s += lead_v * c.dt_s
        return s


def lane_path(lanes: SceneMap, x: float, y: float, yaw: float, route: np.ndarray, length_m: float) -> np.ndarray:
    """Rows of the lanes and connectors ahead of the pose, starting with its own."""
    point = shapely.Point(x, y)
    candidates = lanes.tree.query(point, predicate="intersects")
    if len(candidates) == 0:
        candidates = lanes.tree.query_nearest(point)
    along = shapely.line_locate_point(lanes.centerline[candidates], point)
    _, _, heading = _along_many(lanes.centerline[candidates], along)
    row = int(candidates[np.argmin(np.abs(wrap_angle(heading - yaw)))])
    rows = [row]
    total = float(lanes.centerline[row].length) - float(along[np.flatnonzero(candidates == row)[0]])
    on_route = set(route.tolist())
    while total < length_m and len(rows) < 64:
        nxt = lanes.successors[rows[-1]]
        if len(nxt) == 0:
            break
        preferred = [r for r in nxt if lanes.roadblock_id[r] in on_route] or list(nxt)
        rows.append(min(preferred, key=lambda r: (_turn(lanes, r), r)))
        total += float(lanes.centerline[rows[-1]].length)
    return np.array(rows, dtype=np.int64)


def _turn(lanes: SceneMap, row: int) -> float:
    """How much a lane turns, start to end (rad): straight on is preferred off the route."""
    line = lanes.centerline[row]
    _, _, h = _along(line, np.array([0.0, line.length]))
    return abs(float(wrap_angle(h[1] - h[0])))


def _red_light_start(state: PlannerInput, path: shapely.LineString, rows: np.ndarray, s0: float) -> float | None:
    """Arc length of the first connector start ahead on the path whose light is red now."""
    log, f = state.log, state.frame
    lo, hi = log.light_start[f], log.light_start[f + 1]
    red = set(log.light_connector_id[lo:hi][log.light_status[lo:hi] == RED].tolist())
    lanes = state.lanes
    for r in rows[1:]:  # the ego's own lane: already past its start
        if lanes.is_connector[r] and int(lanes.id[r]) in red:
            start = float(path.project(shapely.Point(shapely.get_coordinates(lanes.centerline[r])[0])))
            if start > s0 + EGO_FRONT_M:
                return start
    return None


def _along(line: shapely.LineString, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (x, y) and tangent headings at arc lengths ``s`` of one line."""
    return _along_many(np.full(len(s), line, dtype=object), s)


def _along_many(lines: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same for one arc length on each of several lines."""
    xy = shapely.get_coordinates(shapely.line_interpolate_point(lines, s))
    length = shapely.length(lines)
    ahead = shapely.get_coordinates(shapely.line_interpolate_point(lines, np.minimum(s + 0.5, length)))
    behind = shapely.get_coordinates(shapely.line_interpolate_point(lines, np.maximum(s - 0.5, 0.0)))
    d = ahead - behind
    return xy[:, 0], xy[:, 1], np.arctan2(d[:, 1], d[:, 0])
