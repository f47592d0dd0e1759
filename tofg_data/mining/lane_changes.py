"""Lane changes mined from geometry: map-match an actor to lanes frame by frame, with
hysteresis, and find its moves between neighbouring lanes.

Matching: a frame's candidates are the lanes and connectors whose polygon contains the actor's
centre and whose centerline runs within ``heading_tolerance_rad`` of its heading; the best is the
one whose centerline is nearest. Hysteresis: a lane must hold for ``min_dwell_s`` before it counts
(shorter runs, e.g. a wobble over a boundary, are merged into the lane before), so a lane keep with
lateral wobble is not a change; nor is an aborted change, which crosses the boundary but never
comes within ``arrive_m`` of the new lane's centre. A change is a move from a lane to its left or
right neighbour, or to a neighbour's continuation across a connector; never to a lane the first
one leads into. Crossing: the moment the centre is as far from one lane's centerline as from the
other's (the boundary between them), interpolated between frames; start and end: where the centre
was last / first within ``settle_m`` of a lane centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap


@dataclass(frozen=True)
class LaneChangeConfig:
    heading_tolerance_rad: float = 1.0
    min_dwell_s: float = 0.5
    settle_m: float = 0.15
    arrive_m: float = 0.8  # a change counts once the centre comes this close to the new lane's centre
    max_manoeuvre_s: float = 10.0  # how far from the crossing start and end are searched


@dataclass(frozen=True)
class LaneChangeEvent:
    direction: str  # left / right
    from_lane_id: int
    to_lane_id: int
    start_us: int
    crossing_us: int
    end_us: int
    confidence: float


def _signed_offset(lines: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed lateral offset (left positive) of points from lines, and the lines' heading there."""
    pts = shapely.points(x, y)
    s = shapely.line_locate_point(lines, pts)
    length = shapely.length(lines)
    a = shapely.line_interpolate_point(lines, np.clip(s - 0.25, 0, length))
    b = shapely.line_interpolate_point(lines, np.clip(s + 0.25, 0, length))
    ax, ay = shapely.get_x(a), shapely.get_y(a)
    dx, dy = shapely.get_x(b) - ax, shapely.get_y(b) - ay
    norm = np.hypot(dx, dy)
    norm = np.where(norm > 0, norm, 1.0)
    on = shapely.line_interpolate_point(lines, s)
    ox, oy = x - shapely.get_x(on), y - shapely.get_y(on)
    return (dx * oy - dy * ox) / norm, np.arctan2(dy, dx)


def match_lanes(m: SceneMap, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                config: LaneChangeConfig = LaneChangeConfig()) -> np.ndarray:
    """The best-matching lane row per point (-1 where no lane fits), before hysteresis."""
    n = len(x)
    point_idx, lane = m.tree.query(shapely.points(x, y), predicate="within")
    if not len(point_idx):
        return np.full(n, -1, dtype=np.int64)
    offset, heading = _signed_offset(m.centerline[lane], x[point_idx], y[point_idx])
    dyaw = np.abs(np.angle(np.exp(1j * (heading - yaw[point_idx]))))
    ok = dyaw < config.heading_tolerance_rad
    point_idx, lane, offset = point_idx[ok], lane[ok], np.abs(offset[ok])
    # per point, the candidate nearest to its centerline (ties: the smaller row)
    order = np.lexsort((lane, offset, point_idx))
    first = np.ones(len(order), bool)
    first[1:] = point_idx[order][1:] != point_idx[order][:-1]
    best = np.full(n, -1, dtype=np.int64)
    best[point_idx[order][first]] = lane[order][first]
    return best


def debounce(rows: np.ndarray, min_frames: int) -> np.ndarray:
    """Runs shorter than ``min_frames`` take the lane of the run before them (hysteresis)."""
    out = rows.copy()
    if not len(out):
        return out
    change = np.flatnonzero(out[1:] != out[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(out)]])
    keep_lane = out[starts[0]]
    for s, e in zip(starts, ends):
        if e - s >= min_frames or s == 0:
            keep_lane = out[s]
        else:
            out[s:e] = keep_lane
    return out


def detect_lane_changes(m: SceneMap, t_us: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                        config: LaneChangeConfig = LaneChangeConfig()) -> list[LaneChangeEvent]:
    """Lane changes of one actor whose centre is at (x, y) heading ``yaw`` at times ``t_us``
    (sorted, one actor, roughly regular sampling)."""
    if len(t_us) < 2:
        return []
    period_s = float(np.median(np.diff(t_us))) / 1e6
    rows = debounce(match_lanes(m, x, y, yaw, config), max(1, int(round(config.min_dwell_s / period_s))))
    change = np.flatnonzero(rows[1:] != rows[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(rows)]])
    lane_runs = [(s, e, int(rows[s])) for s, e in zip(starts, ends) if rows[s] >= 0 and not m.is_connector[rows[s]]]
    events = []
    if not lane_runs:
        return events
    s0, e0, p = lane_runs[0]
    for s1, e1, q in lane_runs[1:]:
        side = None
        if p != q and q not in _next_lanes(m, p) and q not in [int(c) for c in m.successors[p]]:
            side = neighbour_side(m, p, q)  # otherwise: driving on, not changing lanes
        if side is not None and not _arrives(m, x[s1:e1], y[s1:e1], q, config.arrive_m):
            continue  # over the boundary and back without reaching the lane: an aborted change
        if side is not None:
            events.append(_event(m, t_us, x, y, s0, e1, e0, s1, p, q, side, config))
        s0, e0, p = s1, e1, q
    return events


def _arrives(m: SceneMap, x: np.ndarray, y: np.ndarray, lane: int, within_m: float) -> bool:
    d, _ = _signed_offset(np.full(len(x), m.centerline[lane], dtype=object), x, y)
    return bool(len(d)) and float(np.abs(d).min()) <= within_m


def _event(m: SceneMap, t_us, x, y, s0, e1, e0, s1, p, q, side, config) -> LaneChangeEvent:
    """Times of one change from lane ``p`` (run [s0, e0)) to ``q`` (run [s1, e1))."""
    window = int(round(config.max_manoeuvre_s / (float(np.median(np.diff(t_us))) / 1e6)))
    lo, hi = max(s0, e0 - window), min(e1, s1 + window)
    xs, ys = x[lo:hi], y[lo:hi]
    d_p, _ = _signed_offset(np.full(hi - lo, m.centerline[p], dtype=object), xs, ys)
    d_q, _ = _signed_offset(np.full(hi - lo, m.centerline[q], dtype=object), xs, ys)
    margin = np.abs(d_p) - np.abs(d_q)  # < 0 nearer p, > 0 nearer q: zero at the boundary
    k = s1 - lo  # first frame matched to q
    j = k
    while j > 0 and margin[j - 1] > 0:
        j -= 1
    if j > 0 and margin[j] > 0 >= margin[j - 1]:
        f = -margin[j - 1] / (margin[j] - margin[j - 1])
        crossing = t_us[lo + j - 1] + f * (t_us[lo + j] - t_us[lo + j - 1])
    else:
        crossing = float(t_us[lo + j])
    before = np.flatnonzero(np.abs(d_p[:j]) <= config.settle_m)
    after = np.flatnonzero(np.abs(d_q[j:]) <= config.settle_m)
    start = t_us[lo + before[-1]] if len(before) else t_us[lo]
    end = t_us[lo + j + after[0]] if len(after) else t_us[hi - 1]
    # confidence: how steadily the centre moved across (share of steps towards the new lane)
    a = int(before[-1]) if len(before) else 0
    b = j + int(after[0]) if len(after) else hi - lo - 1
    steps = np.diff(margin[a:b + 1])
    confidence = float(np.mean(steps > -0.02)) if len(steps) else 0.0
    return LaneChangeEvent(side, int(m.id[p]), int(m.id[q]), int(start), int(round(crossing)), int(end),
                           round(confidence, 3))


def neighbour_side(m: SceneMap, a: int, b: int) -> str | None:
    """'left' / 'right' if lane ``b`` is beside ``a``, directly or across a connector (a's
    neighbour continues into b, or a continues into b's neighbour); else None."""
    for side, arr in (("left", m.left), ("right", m.right)):
        if arr[a] == b:
            return side
        na = arr[a]
        if na >= 0 and _reach(m, na, b):
            return side
        if any(arr[x] >= 0 and arr[x] == b for x in _next_lanes(m, a)):
            return side
    return None


def _next_lanes(m: SceneMap, a: int) -> list[int]:
    """Lanes one connector ahead of ``a``."""
    out = []
    for c in m.successors[a]:
        out += [int(x) for x in m.successors[c]] if m.is_connector[c] else [int(c)]
    return out


def _reach(m: SceneMap, a: int, b: int) -> bool:
    """``b`` follows ``a`` through at most one connector."""
    return b in _next_lanes(m, a) or b in [int(c) for c in m.successors[a]]
