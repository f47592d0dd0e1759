"""Fine lane segments of a whole map (docs/TOFG_SPEC.md §3 and §10.1): every centerline resampled at
uniform arc length into ``n = max(1, floor(L / s + 0.5))`` chords, with the local lane width across
each chord's midpoint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.geometry import expand_ranges, group_first


@dataclass(frozen=True, eq=False)
class Segments:
    """Segments of all lanes, lane by lane in ascending lane id, then along the centerline."""

    lane_order: np.ndarray  # (M,) SceneMap rows in ascending lane id: lane j of this table
    lane_start: np.ndarray  # (M + 1,) segments of lane j: lane_start[j]:lane_start[j + 1]
    lane: np.ndarray  # (S,) lane j of each segment
    start_x: np.ndarray  # chord start, UTM
    start_y: np.ndarray
    end_x: np.ndarray
    end_y: np.ndarray
    mid_x: np.ndarray  # chord midpoint
    mid_y: np.ndarray
    width_m: np.ndarray  # (S,)

    def __len__(self) -> int:
        return len(self.lane)


def segment_counts(length_m: np.ndarray, segment_length_m: float) -> np.ndarray:
    """Segments per centerline: max(1, floor(L / s + 0.5)) (halves round up)."""
    return np.maximum(1, np.floor(np.asarray(length_m) / segment_length_m + 0.5)).astype(np.int64)


def resample(scene_map: SceneMap, segment_length_m: float, default_width_m: float) -> Segments:
    """Resample every centerline of the map into chords and measure their widths."""
    order = np.argsort(scene_map.id, kind="stable")
    lines = scene_map.centerline[order]
    length = shapely.length(lines)
    n = segment_counts(length, segment_length_m)
    lane_start = np.concatenate([[0], np.cumsum(n)]).astype(np.int64)
    # points j = 0..n of each lane at arc length L * j / n
    lane_of_point = np.repeat(np.arange(len(order)), n + 1)
    j = expand_ranges(np.zeros(len(order), dtype=np.int64), n + 1)
    points = shapely.line_interpolate_point(lines[lane_of_point], length[lane_of_point] * j / n[lane_of_point])
    xy = shapely.get_coordinates(points)
    # drop the last point of each lane as a start, the first as an end
    point_start = lane_start[:-1] + np.arange(len(order))
    starts = expand_ranges(point_start, n)
    lane = np.repeat(np.arange(len(order)), n)
    sx, sy, ex, ey = xy[starts, 0], xy[starts, 1], xy[starts + 1, 0], xy[starts + 1, 1]
    width = segment_widths(scene_map.polygon[order][lane], sx, sy, ex, ey, default_width_m)
    return Segments(lane_order=order, lane_start=lane_start, lane=lane, start_x=sx, start_y=sy, end_x=ex, end_y=ey,
                    mid_x=(sx + ex) / 2, mid_y=(sy + ey) / 2, width_m=width)


def segment_widths(polygons: np.ndarray, sx: np.ndarray, sy: np.ndarray, ex: np.ndarray, ey: np.ndarray,
                   default_width_m: float) -> np.ndarray:
    """Local width of each segment's lane polygon: the piece, containing the midpoint, of the
    polygon's intersection with the line through the midpoint perpendicular to the segment;
    ``default_width_m`` where the polygon does not cover the midpoint (or the chord is degenerate)."""
    mx, my = (sx + ex) / 2, (sy + ey) / 2
    dx, dy = ex - sx, ey - sy
    norm = np.hypot(dx, dy)
    width = np.full(len(sx), float(default_width_m))
    mids = shapely.points(mx, my)
    ok = (norm > 0) & shapely.covers(polygons, mids)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return width
    # a cross line longer than the polygon's bounding box diagonal crosses it whole
    bounds = shapely.bounds(polygons[idx])
    half = np.hypot(bounds[:, 2] - bounds[:, 0], bounds[:, 3] - bounds[:, 1]) + 1.0
    nx, ny = -dy[idx] / norm[idx] * half, dx[idx] / norm[idx] * half
    coords = np.stack([np.stack([mx[idx] - nx, my[idx] - ny], 1), np.stack([mx[idx] + nx, my[idx] + ny], 1)], 1)
    cut = shapely.intersection(shapely.linestrings(coords), polygons[idx])
    parts, owner = shapely.get_parts(cut, return_index=True)
    is_line = shapely.get_type_id(parts) == 1
    parts, owner = parts[is_line], owner[is_line]
    # the piece through the midpoint is the one nearest to it (distance 0 up to rounding)
    dist = shapely.distance(parts, mids[idx][owner])
    best = np.lexsort((dist, owner))
    chosen = best[group_first(owner[best])]
    width[idx[owner[chosen]]] = shapely.length(parts[chosen])
    return width
