"""Edges that depend on the map only, computed once per map on all its segments (docs/TOFG_SPEC.md §6 and
§10.2-§10.4): multi-scale successor / predecessor edges and lateral edges, kept as one table indexed
by source segment so a sample's crop gathers its edges without scanning the map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.geometry import expand_ranges, group_first
from tofg_data.tofg.sample import EdgeType, pred, succ
from tofg_data.tofg.segments import Segments

LATERAL_WINDOW = 3  # neighbour segments searched on each side of the projected one


@dataclass(frozen=True, eq=False)
class EdgeTable:
    """Edges grouped by source segment: those of segment s are rows offsets[s]:offsets[s + 1],
    sorted by (type, dst)."""

    offsets: np.ndarray  # (S + 1,) int64
    dst: np.ndarray  # (E,) int64
    type: np.ndarray  # (E,) uint8

    def __len__(self) -> int:
        return len(self.dst)

    def count(self, edge_type: EdgeType) -> int:
        return int(np.count_nonzero(self.type == edge_type))

    @classmethod
    def from_pairs(cls, size: int, src: np.ndarray, dst: np.ndarray, edge_type: np.ndarray) -> EdgeTable:
        order = np.lexsort((dst, edge_type, src))
        offsets = np.concatenate([[0], np.cumsum(np.bincount(src, minlength=size))]).astype(np.int64)
        return cls(offsets=offsets, dst=dst[order].astype(np.int64), type=edge_type[order].astype(np.uint8))


def successor_pairs(segments: Segments, scene_map: SceneMap) -> tuple[np.ndarray, np.ndarray]:
    """Scale-1 successor edges: along each centerline, and from a lane's last segment to the first
    segment of each successor lane / connector. Sorted by (src, dst), unique."""
    start, n = segments.lane_start[:-1], np.diff(segments.lane_start)
    within = expand_ranges(start, n - 1)
    inverse = np.empty(len(segments.lane_order), dtype=np.int64)
    inverse[segments.lane_order] = np.arange(len(segments.lane_order))
    succ_rows = [scene_map.successors[r] for r in segments.lane_order]
    degree = np.array([len(s) for s in succ_rows], dtype=np.int64)
    to_lane = inverse[np.concatenate(succ_rows).astype(np.int64)] if degree.sum() else np.zeros(0, np.int64)
    from_lane = np.repeat(np.arange(len(n)), degree)
    src = np.concatenate([within, segments.lane_start[from_lane + 1] - 1])
    dst = np.concatenate([within + 1, start[to_lane]])
    return _unique_pairs(src, dst, len(segments))


def multi_scale_pairs(src1: np.ndarray, dst1: np.ndarray, size: int,
                      num_scales: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """succ_n for n = 1..num_scales: every segment reached by some path of exactly n hops."""
    offsets = np.concatenate([[0], np.cumsum(np.bincount(src1, minlength=size))]).astype(np.int64)
    scales = [(src1, dst1)]
    for _ in range(1, num_scales):
        src, mid = scales[-1]
        degree = offsets[mid + 1] - offsets[mid]
        nxt = dst1[expand_ranges(offsets[mid], degree)]
        scales.append(_unique_pairs(np.repeat(src, degree), nxt, size))
    return scales


def lateral_pairs(segments: Segments, scene_map: SceneMap,
                  width_factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(src, dst, type) of left and right edges: from each segment to the nearest segment (midpoint
    to midpoint, ties to the smaller index) of its lane's left / right neighbour lane, kept when
    strictly closer than ``width_factor`` x the source segment's width.

    The nearest is searched among the neighbour's segments within LATERAL_WINDOW of the one its
    centerline projection falls in: for lanes side by side in a roadblock (they never fold back
    within a lane width of each other) this is the nearest of them all."""
    inverse = np.empty(len(segments.lane_order), dtype=np.int64)
    inverse[segments.lane_order] = np.arange(len(segments.lane_order))
    mx, my = segments.mid_x, segments.mid_y
    out_src, out_dst, out_type = [], [], []
    for side, edge_type in ((scene_map.left, EdgeType.LEFT), (scene_map.right, EdgeType.RIGHT)):
        neighbour_row = side[segments.lane_order]  # per lane j: SceneMap row of its neighbour, -1
        has = neighbour_row[segments.lane] >= 0
        src = np.flatnonzero(has)
        if len(src) == 0:
            continue
        nb_lane = inverse[neighbour_row[segments.lane[src]]]
        lines = scene_map.centerline[segments.lane_order[nb_lane]]
        arc = shapely.line_locate_point(lines, shapely.points(mx[src], my[src]))
        n_nb = segments.lane_start[nb_lane + 1] - segments.lane_start[nb_lane]
        length = shapely.length(lines)
        with np.errstate(divide="ignore", invalid="ignore"):
            j0 = np.where(length > 0, np.floor(arc / length * n_nb), 0).astype(np.int64)
        j0 = np.clip(j0, 0, n_nb - 1)
        lo = np.maximum(j0 - LATERAL_WINDOW, 0)
        hi = np.minimum(j0 + LATERAL_WINDOW, n_nb - 1)
        count = hi - lo + 1
        owner = np.repeat(np.arange(len(src)), count)
        cand = segments.lane_start[nb_lane][owner] + expand_ranges(lo, count)
        dist = np.hypot(mx[cand] - mx[src][owner], my[cand] - my[src][owner])
        best = np.lexsort((cand, dist, owner))
        best = best[group_first(owner[best])]
        keep = dist[best] < width_factor * segments.width_m[src]
        out_src.append(src[keep])
        out_dst.append(cand[best][keep])
        out_type.append(np.full(int(keep.sum()), edge_type, dtype=np.uint8))
    if not out_src:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8)
    return np.concatenate(out_src), np.concatenate(out_dst), np.concatenate(out_type)


def static_edges(segments: Segments, scene_map: SceneMap, num_scales: int, lateral: bool,
                 lateral_width_factor: float) -> EdgeTable:
    """All map-only edges of the segments: succ_n / pred_n for n = 1..num_scales, and lateral."""
    size = len(segments)
    src1, dst1 = successor_pairs(segments, scene_map)
    srcs, dsts, types = [], [], []
    for n, (s, d) in enumerate(multi_scale_pairs(src1, dst1, size, num_scales), start=1):
        srcs += [s, d]
        dsts += [d, s]
        types += [np.full(len(s), succ(n), np.uint8), np.full(len(s), pred(n), np.uint8)]
    if lateral:
        s, d, t = lateral_pairs(segments, scene_map, lateral_width_factor)
        srcs.append(s)
        dsts.append(d)
        types.append(t)
    return EdgeTable.from_pairs(size, np.concatenate(srcs), np.concatenate(dsts), np.concatenate(types))


def _unique_pairs(src: np.ndarray, dst: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    key = np.unique(src.astype(np.int64) * size + dst)
    return key // size, key % size
