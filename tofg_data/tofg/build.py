"""One TOFG sample from a scenario anchor (docs/TOFG_SPEC.md): crop the map's precomputed segments around
the ego, occupy them frame by frame, add interaction and temporal edges, materialise the tensors
of docs/TOFG_SPEC.md §8 (plus the baselines' inputs).

The per-map half (``StaticMap``) is built once and shared by every sample on that map; what is
left per sample is array work over a few thousand nodes, so the same code rebuilds graphs online
in closed-loop simulation.
"""

from __future__ import annotations

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.baseline_inputs import agent_histories, lane_graph
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.geometry import rotate, to_frame
from tofg_data.tofg.interaction import interaction_edges
from tofg_data.tofg.occupancy import NodeRectangles, occupy
from tofg_data.tofg.occupants import Occupants, Origin, frame_occupants, history_frames, occupant_tracks, origin_of
from tofg_data.tofg.sample import FEATURE, NODE_FEATURES, EdgeType, encode_provenance
from tofg_data.tofg.static_map import Crop, StaticMap
from tofg_data.tofg.temporal import temporal_edges
from tofg_data.tofg.traffic_lights import light_one_hot


def build_tofg(static: StaticMap, log: SceneLog, anchor_frame: int, config: TofgConfig,
               kind: str = "", with_future: bool = True, with_graph: bool = True) -> dict[str, np.ndarray]:
    """The sample anchored at lidar frame ``anchor_frame`` of ``log``: the tensors of
    ``sample.TENSORS``, in that order. Raises SampleError when the scenario cannot be built.
    Closed-loop planning builds only what its planner reads: ``with_future=False`` (the future is
    what is being planned) leaves the target NaN instead of reading the log's future, and
    ``with_graph=False`` (a baseline, which reads only the agent histories and the lane graph)
    leaves the TOFG empty: no nodes, edges or ego nodes."""
    if not 0 <= anchor_frame < len(log.frame_timestamp_us):
        raise SampleError(f"log {log.log}: anchor frame {anchor_frame} is outside the log")
    origin = origin_of(log, anchor_frame)
    frames = history_frames(log, anchor_frame, config)
    target = (future_targets(log, origin, config) if with_future
              else np.full((config.future_steps, 3), np.nan, dtype=np.float32))
    scene = log.frame_scene[anchor_frame]
    route = log.scene_route[scene] if scene >= 0 else np.zeros(0, dtype=np.int64)
    occupant_track = occupant_tracks(log, config)
    sample = (occupancy_graph(static, log, frames, origin, route, occupant_track, config) if with_graph else {
        "node_features": np.zeros((0, len(NODE_FEATURES)), dtype=np.float32),
        "edge_index": np.zeros((2, 0), dtype=np.int32), "edge_type": np.zeros(0, dtype=np.uint8),
        "ego_nodes": np.zeros(0, dtype=np.int32)})
    history, valid = agent_histories(log, frames, origin, occupant_track, config)
    sample.update({"target": target, "agent_history": history, "agent_valid": valid})
    sample.update(lane_graph(static.lane_graph, log, anchor_frame, origin, route, config.map_radius_m))
    sample["provenance"] = encode_provenance(log=log.log, anchor_token=str(log.frame_token[anchor_frame]),
                                             anchor_timestamp_us=origin.timestamp_us, location=log.location, kind=kind)
    return sample


def occupancy_graph(static: StaticMap, log: SceneLog, frames: np.ndarray, origin: Origin, route: np.ndarray,
                    occupant_track: np.ndarray, config: TofgConfig) -> dict[str, np.ndarray]:
    """The TOFG proper of the history ``frames``: node features, edges and the ego's current nodes."""
    graph = static.segments
    crop = graph.crop(origin.x, origin.y, config.map_radius_m)
    seg, n_nodes, t_frames = graph.segments, len(crop.nodes), len(frames)
    lane = seg.lane[crop.nodes]
    mx, my = to_frame(seg.mid_x[crop.nodes], seg.mid_y[crop.nodes], origin.x, origin.y, origin.yaw)
    vx, vy = rotate(seg.end_x[crop.nodes] - seg.start_x[crop.nodes], seg.end_y[crop.nodes] - seg.start_y[crop.nodes],
                    -origin.yaw)
    rects = NodeRectangles.of(mx, my, vx, vy, seg.width_m[crop.nodes])
    lane_id, is_connector = graph.lane_id[lane], graph.is_connector[lane]

    features = np.zeros((t_frames, n_nodes, len(NODE_FEATURES)))
    features[:, :, FEATURE["mid_x"]], features[:, :, FEATURE["mid_y"]] = mx, my
    features[:, :, FEATURE["vec_x"]], features[:, :, FEATURE["vec_y"]] = vx, vy
    features[:, :, FEATURE["on_route"]] = np.isin(graph.roadblock_id[lane], route)

    occ = Occupants.concat([frame_occupants(log, int(f), origin, occupant_track) for f in frames])
    owner = occupy(rects, occ, t_frames, config.overlap_area_m2)
    temporal_src, temporal_dst = [], []
    for k, frame in enumerate(frames):
        _frame_features(features[k], owner[k], occ, light_one_hot(log, int(frame), lane_id, is_connector),
                        (log.frame_timestamp_us[frame] - origin.timestamp_us) / 1e6)
        if k > 0:
            s, d = temporal_edges(owner[k - 1], owner[k], occ, mx, my)
            temporal_src.append(s + (k - 1) * n_nodes)
            temporal_dst.append(d + k * n_nodes)
    temporal = (np.concatenate(temporal_src), np.concatenate(temporal_dst))
    interact = interaction_edges(owner, occ, mx, my, config.interaction_radius_m)
    ego_nodes = (t_frames - 1) * n_nodes + np.flatnonzero(features[-1, :, FEATURE["occupant_is_ego"]] > 0)
    edge_index, edge_type = _assemble_edges(crop, n_nodes, t_frames, interact, temporal)
    return {"node_features": features.reshape(t_frames * n_nodes, len(NODE_FEATURES)).astype(np.float32),
            "edge_index": edge_index, "edge_type": edge_type, "ego_nodes": ego_nodes.astype(np.int32)}


def future_targets(log: SceneLog, origin: Origin, config: TofgConfig) -> np.ndarray:
    """(steps, 3) ego x, y, yaw at t0 + j * step, interpolated in the pose stream, ego frame."""
    t = origin.timestamp_us + np.round(np.arange(1, config.future_steps + 1) * config.future_step_s * 1e6)
    pt = log.pose_timestamp_us
    if t[-1] > pt[-1]:
        raise SampleError(f"log {log.log}: the future ({config.future_steps * config.future_step_s:g} s) runs past "
                          f"the last ego pose ({(pt[-1] - origin.timestamp_us) / 1e6:.2f} s after t0)")
    x, y = np.interp(t, pt, log.pose_x), np.interp(t, pt, log.pose_y)
    i = np.clip(np.searchsorted(pt, t, side="right") - 1, 0, len(pt) - 2)
    frac = (t - pt[i]) / (pt[i + 1] - pt[i])
    yaw = log.pose_yaw[i] + wrap_angle(log.pose_yaw[i + 1] - log.pose_yaw[i]) * frac
    lx, ly = to_frame(x, y, origin.x, origin.y, origin.yaw)
    return np.stack([lx, ly, wrap_angle(yaw - origin.yaw)], axis=1).astype(np.float32)


def _frame_features(out: np.ndarray, owner: np.ndarray, occ: Occupants, lights: np.ndarray,
                    time_s: float) -> None:
    """One frame's occupancy, flow, ego flag, lights and time columns (static ones are set already)."""
    held = owner >= 0
    o = owner[held]
    out[held, FEATURE["occupied"]] = 1.0
    out[held, FEATURE["flow_vx"]] = -occ.vx[o]
    out[held, FEATURE["flow_vy"]] = -occ.vy[o]
    out[held, FEATURE["flow_yaw"]] = occ.yaw[o]
    out[held, FEATURE["flow_yaw_rate"]] = occ.yaw_rate[o]
    out[held, FEATURE["occupant_is_ego"]] = occ.index[o] == 0
    out[:, FEATURE["tl_red"]:FEATURE["tl_none"] + 1] = lights
    out[:, FEATURE["time_s"]] = time_s


def _assemble_edges(crop: Crop, n_nodes: int, t_frames: int, interact: tuple[np.ndarray, np.ndarray],
                    temporal: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """All edges sorted by (type, src, dst): the map's repeated in every frame, then the dynamic."""
    offsets = np.arange(t_frames, dtype=np.int64) * n_nodes
    parts_src, parts_dst, parts_type = [], [], []
    bounds = np.searchsorted(crop.type, np.arange(EdgeType.INTERACT + 1))
    for t in range(EdgeType.INTERACT):  # map edge types, each already sorted by (src, dst) in a frame
        s, d = crop.src[bounds[t]:bounds[t + 1]], crop.dst[bounds[t]:bounds[t + 1]]
        parts_src.append((s[None, :] + offsets[:, None]).ravel())
        parts_dst.append((d[None, :] + offsets[:, None]).ravel())
        parts_type.append(np.full(len(s) * t_frames, t, dtype=np.uint8))
    for t, (s, d) in ((EdgeType.INTERACT, interact), (EdgeType.TEMPORAL, temporal)):
        order = np.lexsort((d, s))
        parts_src.append(s[order])
        parts_dst.append(d[order])
        parts_type.append(np.full(len(s), t, dtype=np.uint8))
    edge_index = np.stack([np.concatenate(parts_src), np.concatenate(parts_dst)]).astype(np.int32)
    return edge_index, np.concatenate(parts_type)
