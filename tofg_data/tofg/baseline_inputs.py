"""What the baselines read from the same sample (docs/TOFG_SPEC.md §8): agent histories with a validity
mask, and a coarse LaneGCN-style lane graph with traffic-light and route flags."""

from __future__ import annotations

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_WIDTH_M
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.geometry import expand_ranges, rotate, to_frame
from tofg_data.tofg.occupants import Origin
from tofg_data.tofg.static_map import LaneSegments
from tofg_data.tofg.traffic_lights import light_one_hot


def agent_histories(log: SceneLog, frames: np.ndarray, origin: Origin, occupant_track: np.ndarray,
                    config: TofgConfig) -> tuple[np.ndarray, np.ndarray]:
    """(A, T, 7) x, y, yaw, vx, vy, length, width in the ego frame and the (A, T) validity mask.
    Row 0 is the ego (rear axle, the point its targets are given for); then, by track index, every
    occupant-category track seen in a history frame within ``agent_radius_m`` of the ego at t0."""
    counts = np.diff(log.box_start)[frames]
    rows = expand_ranges(log.box_start[frames], counts)
    step = np.repeat(np.arange(len(frames)), counts)
    keep = occupant_track[log.box_track[rows]]
    rows, step = rows[keep], step[keep]
    x, y = to_frame(log.box_x[rows], log.box_y[rows], origin.x, origin.y, origin.yaw)
    near = np.hypot(x, y) <= config.agent_radius_m
    tracks = np.unique(log.box_track[rows][near])
    in_set = np.isin(log.box_track[rows], tracks)
    rows, step, x, y = rows[in_set], step[in_set], x[in_set], y[in_set]
    agent = 1 + np.searchsorted(tracks, log.box_track[rows])
    out = np.zeros((1 + len(tracks), len(frames), 7), dtype=np.float64)
    valid = np.zeros((1 + len(tracks), len(frames)), dtype=bool)
    vx, vy = rotate(log.box_vx[rows], log.box_vy[rows], -origin.yaw)
    out[agent, step] = np.stack([x, y, wrap_angle(log.box_yaw[rows] - origin.yaw), vx, vy,
                                 log.box_length[rows], log.box_width[rows]], axis=1)
    valid[agent, step] = True
    ex, ey = to_frame(log.ego_x[frames], log.ego_y[frames], origin.x, origin.y, origin.yaw)
    evx, evy = rotate(log.ego_vx[frames], log.ego_vy[frames], log.ego_yaw[frames] - origin.yaw)
    out[0] = np.stack([ex, ey, wrap_angle(log.ego_yaw[frames] - origin.yaw), evx, evy,
                       np.full(len(frames), EGO_LENGTH_M), np.full(len(frames), EGO_WIDTH_M)], axis=1)
    valid[0] = True
    return out.astype(np.float32), valid


def lane_graph(graph: LaneSegments, log: SceneLog, frame: int, origin: Origin, route: np.ndarray,
               radius_m: float) -> dict[str, np.ndarray]:
    """The coarse lane graph around the ego at t0: LANE_FEATURES, edges, lane ids."""
    crop = graph.crop(origin.x, origin.y, radius_m)
    seg = graph.segments
    n = crop.nodes
    lane = seg.lane[n]
    mx, my = to_frame(seg.mid_x[n], seg.mid_y[n], origin.x, origin.y, origin.yaw)
    vx, vy = rotate(seg.end_x[n] - seg.start_x[n], seg.end_y[n] - seg.start_y[n], -origin.yaw)
    lights = light_one_hot(log, frame, graph.lane_id[lane], graph.is_connector[lane])
    features = np.column_stack([mx, my, vx, vy, lights, np.isin(graph.roadblock_id[lane], route),
                                graph.is_connector[lane]]).astype(np.float32)
    return {"lane_features": features, "lane_edge_index": np.stack([crop.src, crop.dst]).astype(np.int32),
            "lane_edge_type": crop.type.astype(np.uint8), "lane_ids": graph.lane_id[lane].astype(np.int64)}
