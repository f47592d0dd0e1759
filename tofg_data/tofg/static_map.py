"""The per-map half of a TOFG build, done once and reused by every sample on that map: segments,
widths, roadblocks, static edges, and a lane-level spatial index; ``crop`` cuts a sample's region
out of it (docs/TOFG_SPEC.md §3 and §10.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.geometry import expand_ranges
from tofg_data.tofg.segments import Segments, resample
from tofg_data.tofg.static_edges import EdgeTable, static_edges


@dataclass(frozen=True, eq=False)
class Crop:
    """A sample's segments (global indices, ascending) and the static edges among them, in local
    indices, sorted by (type, src, dst)."""

    nodes: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    type: np.ndarray


@dataclass(frozen=True, eq=False)
class LaneSegments:
    """All segments of a map at one resolution, their static edges and lane attributes."""

    segments: Segments
    edges: EdgeTable
    lane_id: np.ndarray  # (M,) per lane j (ascending)
    roadblock_id: np.ndarray
    is_connector: np.ndarray
    lane_box: np.ndarray  # (M, 4) min x, min y, max x, max y of the lane's segment midpoints

    @classmethod
    def build(cls, scene_map: SceneMap, segment_length_m: float, default_width_m: float, num_scales: int,
              lateral: bool, lateral_width_factor: float) -> LaneSegments:
        segments = resample(scene_map, segment_length_m, default_width_m)
        edges = static_edges(segments, scene_map, num_scales, lateral, lateral_width_factor)
        mx, my, first = segments.mid_x, segments.mid_y, segments.lane_start[:-1]
        box = np.stack([np.minimum.reduceat(mx, first), np.minimum.reduceat(my, first),
                        np.maximum.reduceat(mx, first), np.maximum.reduceat(my, first)], axis=1)
        order = segments.lane_order
        return cls(segments=segments, edges=edges, lane_id=scene_map.id[order],
                   roadblock_id=scene_map.roadblock_id[order], is_connector=scene_map.is_connector[order],
                   lane_box=box)

    def __len__(self) -> int:
        return len(self.segments)

    def nodes_within(self, x: float, y: float, radius_m: float) -> np.ndarray:
        """Segments whose midpoint is at most ``radius_m`` from (x, y), ascending."""
        b = self.lane_box
        gap = np.hypot(np.maximum(np.maximum(b[:, 0] - x, x - b[:, 2]), 0.0),
                       np.maximum(np.maximum(b[:, 1] - y, y - b[:, 3]), 0.0))
        lanes = np.flatnonzero(gap <= radius_m)
        start = self.segments.lane_start
        cand = expand_ranges(start[lanes], start[lanes + 1] - start[lanes])
        d = np.hypot(self.segments.mid_x[cand] - x, self.segments.mid_y[cand] - y)
        return cand[d <= radius_m]

    def crop(self, x: float, y: float, radius_m: float) -> Crop:
        """The region around (x, y) with its static edges (both ends kept)."""
        nodes = self.nodes_within(x, y, radius_m)
        off = self.edges.offsets
        count = off[nodes + 1] - off[nodes]
        rows = expand_ranges(off[nodes], count)
        src = np.repeat(np.arange(len(nodes), dtype=np.int64), count)
        dst_global = self.edges.dst[rows]
        pos = np.minimum(np.searchsorted(nodes, dst_global), max(len(nodes) - 1, 0))
        keep = nodes[pos] == dst_global if len(nodes) else np.zeros(0, dtype=bool)
        src, dst, etype = src[keep], pos[keep], self.edges.type[rows][keep]
        order = np.argsort(etype, kind="stable")  # (src, type, dst) -> (type, src, dst)
        return Crop(nodes=nodes, src=src[order], dst=dst[order], type=etype[order])


@dataclass(frozen=True, eq=False)
class StaticMap:
    """Everything a sample needs from its map: the fine TOFG segments and the coarse lane graph of
    the baselines."""

    segments: LaneSegments
    lane_graph: LaneSegments


def build_static_map(scene_map: SceneMap, config: TofgConfig) -> StaticMap:
    """Resample and connect the whole map at the config's two resolutions."""
    fine = LaneSegments.build(scene_map, config.segment_length_m, config.default_lane_width_m, config.num_scales,
                              config.lateral_edges, config.lateral_width_factor)
    coarse = LaneSegments.build(scene_map, config.lane_graph_segment_length_m, config.default_lane_width_m, 1,
                                True, config.lateral_width_factor)
    return StaticMap(segments=fine, lane_graph=coarse)
