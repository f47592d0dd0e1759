"""The reference TOFG builder: docs/TOFG_SPEC.md transcribed as plainly as possible.

Two uses: the yardstick of the builder's speed benchmark (per-segment shapely rectangles and
per-pair ``intersection(...).area``), and the second of the "two correct builders" that docs/TOFG_SPEC.md §10
asks to agree node for node and edge for edge. It is written from that page and the conventions
of the builder's brief alone, never from the fast builder's code, so that a shared mistake is
unlikely. Clarity first: shapely objects per segment and per box, Python loops over nodes and
occupants, numpy only where it reads as the formula.

Geometry of a sample is done in the ego frame at t0 (coordinates within ~100 m of the origin):
areas and distances of small boxes near UTM coordinates (~4e6 m) would lose digits that the
1e-6 m^2 overlap threshold needs.

    from tests.tofg.reference_tofg import reference_build
    sample = reference_build(scene_map, log, anchor_frame, preset("fast"))
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.sample import (FEATURE, LANE_FEATURES, NODE_FEATURES, TENSORS, EdgeType, encode_provenance, pred,
                                   succ)

EGO_OCCUPANT = 0  # occupant index of the ego; track t is occupant 1 + t (the tie-breaking order)
# SceneLog status codes red 0, yellow 1, green 2, unknown 3 are the columns tl_red .. tl_none in order
NO_LIGHT = 3
US = 1e6  # microseconds per second


def wrap(angle: float) -> float:
    """An angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------
# static part: segments and static edges of the whole map (docs/TOFG_SPEC.md §3, §6, §10.1-§10.4)


@dataclass(frozen=True)
class StaticGraph:
    """Every centerline of a map cut into chords, in node order, and the static edges among them.

    Segment s belongs to SceneMap row ``lane[s]``; segments are sorted by (lane id, index along the
    centerline), so the nodes of a crop keep this order. Coordinates are UTM; edges join whole-map
    segment indices.
    """

    lane: np.ndarray  # (S,) SceneMap row
    start: np.ndarray  # (S, 2)
    end: np.ndarray  # (S, 2)
    width: np.ndarray  # (S,) local lane width at the midpoint
    edge_src: np.ndarray  # (E,)
    edge_dst: np.ndarray
    edge_type: np.ndarray  # (E,) EdgeType codes

    @property
    def mid(self) -> np.ndarray:
        return (self.start + self.end) / 2

    @property
    def vec(self) -> np.ndarray:
        return self.end - self.start


# per map (weakly held: a map read again is a new key), per (segment length, default width,
# scales, lateral switch, lateral factor)
_STATIC: weakref.WeakKeyDictionary[SceneMap, dict[tuple, StaticGraph]] = weakref.WeakKeyDictionary()


def static_graph(scene_map: SceneMap, segment_length_m: float, config: TofgConfig, num_scales: int) -> StaticGraph:
    """The whole map's segments and static edges, built once per map and parameters."""
    key = (segment_length_m, config.default_lane_width_m, num_scales, config.lateral_edges,
           config.lateral_width_factor)
    per_map = _STATIC.setdefault(scene_map, {})
    if key not in per_map:
        per_map[key] = _build_static(scene_map, segment_length_m, config, num_scales)
    return per_map[key]


def _build_static(scene_map: SceneMap, segment_length_m: float, config: TofgConfig, num_scales: int) -> StaticGraph:
    lane, start, end = [], [], []
    first_of_row: dict[int, int] = {}  # SceneMap row -> its first segment
    last_of_row: dict[int, int] = {}
    for row in sorted(range(len(scene_map.id)), key=lambda r: scene_map.id[r]):
        line = scene_map.centerline[row]
        length = line.length
        n = max(1, math.floor(length / segment_length_m + 0.5))  # docs/TOFG_SPEC.md §10.1: halves round up
        points = shapely.get_coordinates(shapely.line_interpolate_point(line, length * np.arange(n + 1) / n))
        first_of_row[row] = len(lane)
        for j in range(n):
            lane.append(row)
            start.append(points[j])
            end.append(points[j + 1])
        last_of_row[row] = len(lane) - 1
    lane_a, start_a, end_a = np.array(lane, dtype=np.int64), np.array(start), np.array(end)
    width = np.array([_local_width(scene_map.polygon[r], s, e, config.default_lane_width_m)
                      for r, s, e in zip(lane, start, end)])

    # succ_1: along a centerline, then the last chord to the first chord of every successor
    next_of: list[set[int]] = [set() for _ in lane]
    for s in range(len(lane)):
        if s != last_of_row[lane[s]]:
            next_of[s].add(s + 1)
        else:
            next_of[s].update(first_of_row[int(r)] for r in scene_map.successors[lane[s]] if r >= 0)
    edges: set[tuple[int, int, int]] = set()
    reach = next_of  # reach[a]: every b at the end of some path of exactly n successor hops
    for n in range(1, num_scales + 1):
        if n > 1:
            reach = [set().union(*(next_of[b] for b in ends)) for ends in reach]
        for a, ends in enumerate(reach):
            for b in ends:
                edges.add((a, b, succ(n)))
                edges.add((b, a, pred(n)))

    if config.lateral_edges:
        mid = (start_a + end_a) / 2
        for s in range(len(lane)):
            sides = ((scene_map.left[lane[s]], EdgeType.LEFT), (scene_map.right[lane[s]], EdgeType.RIGHT))
            for neighbour, kind in sides:
                if neighbour < 0:
                    continue
                lo, hi = first_of_row[int(neighbour)], last_of_row[int(neighbour)] + 1
                distance = np.hypot(*(mid[lo:hi] - mid[s]).T)
                nearest = int(np.argmin(distance))  # first of equals: the smaller node index
                if distance[nearest] < config.lateral_width_factor * width[s]:
                    edges.add((s, lo + nearest, kind))

    ordered = sorted(edges)
    return StaticGraph(
        lane=lane_a, start=start_a, end=end_a, width=width,
        edge_src=np.array([e[0] for e in ordered], dtype=np.int64),
        edge_dst=np.array([e[1] for e in ordered], dtype=np.int64),
        edge_type=np.array([e[2] for e in ordered], dtype=np.uint8),
    )


def _local_width(polygon: Polygon, start: np.ndarray, end: np.ndarray, default: float) -> float:
    """Length of the piece of the perpendicular through the chord's midpoint, cut by the lane's own
    polygon, that holds the midpoint; ``default`` where the polygon does not cover the midpoint."""
    mid = (start + end) / 2
    midpoint = Point(mid)
    if not polygon.covers(midpoint):
        return default
    vec = end - start
    normal = np.array([-vec[1], vec[0]]) / np.hypot(*vec)
    minx, miny, maxx, maxy = polygon.bounds
    reach = math.hypot(maxx - minx, maxy - miny) + 1.0  # longer than any chord of the polygon
    cut = polygon.intersection(LineString([mid - reach * normal, mid + reach * normal]))
    pieces = [p for p in shapely.get_parts(cut) if p.geom_type == "LineString"]
    return min(pieces, key=lambda p: p.distance(midpoint)).length


# ---------------------------------------------------------------------------------------------
# one sample


@dataclass(frozen=True)
class Occupant:
    """One occupant at one history frame, in the ego frame at t0."""

    index: int  # EGO_OCCUPANT or 1 + track index
    centre: np.ndarray  # (2,) box centre
    yaw: float  # relative to the ego yaw at t0
    box: Polygon
    velocity: np.ndarray  # (2,) global velocity rotated into the ego frame at t0
    yaw_rate: float


class EgoFrame:
    """The ego frame at t0: origin at the rear axle, x along the ego heading (docs/TOFG_SPEC.md §2)."""

    def __init__(self, x: float, y: float, yaw: float) -> None:
        self.origin = np.array([x, y])
        self.yaw = yaw
        c, s = math.cos(yaw), math.sin(yaw)
        self.rotation = np.array([[c, s], [-s, c]])  # global -> ego

    def point(self, xy: np.ndarray) -> np.ndarray:
        return (np.asarray(xy) - self.origin) @ self.rotation.T

    def vector(self, v: np.ndarray) -> np.ndarray:
        return np.asarray(v) @ self.rotation.T


def reference_build(scene_map: SceneMap, log: SceneLog, anchor_frame: int, config: TofgConfig,
                    kind: str = "") -> dict[str, np.ndarray]:
    """One sample anchored at lidar frame ``anchor_frame`` of ``log``: exactly sample.TENSORS."""
    t0 = int(log.frame_timestamp_us[anchor_frame])
    ego = EgoFrame(log.ego_x[anchor_frame], log.ego_y[anchor_frame], log.ego_yaw[anchor_frame])
    frames = history_frames(log, anchor_frame, config)
    current = config.history_frames - 1  # the current frame's position in the history

    fine = static_graph(scene_map, config.segment_length_m, config, config.num_scales)
    kept = crop(fine, ego, config.map_radius_m)
    n = len(kept)
    mid = ego.point(fine.mid[kept])
    vec = ego.vector(fine.vec[kept])
    rectangles = [_rectangle(mid[i], vec[i], fine.width[kept[i]]) for i in range(n)]
    tree = shapely.STRtree(rectangles)
    route = route_roadblocks(log, anchor_frame)
    on_route = np.array([scene_map.roadblock_id[fine.lane[s]] in route for s in kept], dtype=np.float64)

    features = np.zeros((config.history_frames * n, len(NODE_FEATURES)))
    winners: list[dict[int, list[int]]] = []  # per history frame: occupant index -> won nodes (in frame)
    occupants_at: list[dict[int, Occupant]] = []
    for k, f in enumerate(frames):
        occupants = frame_occupants(log, f, ego, config)
        won = occupancy(rectangles, tree, mid, occupants, config.overlap_area_m2)
        lights = traffic_lights(scene_map, fine.lane[kept], log, f)
        block = features[k * n:(k + 1) * n]
        block[:, [FEATURE["mid_x"], FEATURE["mid_y"]]] = mid
        block[:, [FEATURE["vec_x"], FEATURE["vec_y"]]] = vec
        block[:, FEATURE["tl_red"]:FEATURE["tl_none"] + 1] = lights
        block[:, FEATURE["on_route"]] = on_route
        block[:, FEATURE["time_s"]] = (log.frame_timestamp_us[f] - t0) / US
        by_occupant: dict[int, list[int]] = {}
        for i, who in enumerate(won):
            if who < 0:
                continue
            occ = occupants[who]
            block[i, FEATURE["occupied"]] = 1.0
            block[i, [FEATURE["flow_vx"], FEATURE["flow_vy"]]] = -occ.velocity
            block[i, FEATURE["flow_yaw"]] = occ.yaw
            block[i, FEATURE["flow_yaw_rate"]] = occ.yaw_rate
            block[i, FEATURE["occupant_is_ego"]] = float(who == EGO_OCCUPANT)
            by_occupant.setdefault(who, []).append(i)
        winners.append(by_occupant)
        occupants_at.append(occupants)

    edges = set()
    static = static_edges(fine, kept)
    for k in range(config.history_frames):
        edges.update((s + k * n, d + k * n, t) for s, d, t in static)
        edges.update(interaction_edges(winners[k], occupants_at[k], mid, k * n, config.interaction_radius_m))
        if k > 0:
            edges.update(temporal_edges(winners[k - 1], occupants_at[k - 1], winners[k], occupants_at[k], mid,
                                        (k - 1) * n, k * n))
    edge_index, edge_type = _sorted_edges(edges)

    lane_features, lane_edge_index, lane_edge_type, lane_ids = lane_graph(scene_map, log, frames[current], ego, route,
                                                                          config)
    agent_history, agent_valid = agents(log, frames, ego, config)
    sample = {
        "node_features": features,
        "edge_index": edge_index,
        "edge_type": edge_type,
        "ego_nodes": np.array([current * n + i for i in winners[current].get(EGO_OCCUPANT, [])]),
        "target": future_target(log, t0, ego, config),
        "agent_history": agent_history,
        "agent_valid": agent_valid,
        "lane_features": lane_features,
        "lane_edge_index": lane_edge_index,
        "lane_edge_type": lane_edge_type,
        "lane_ids": lane_ids,
        "provenance": encode_provenance(log=log.log, anchor_token=str(log.frame_token[anchor_frame]),
                                        anchor_timestamp_us=t0, location=log.location, kind=kind),
    }
    return {name: np.asarray(sample[name]).astype(dtype, copy=False) for name, (dtype, _) in TENSORS.items()}


def history_frames(log: SceneLog, anchor_frame: int, config: TofgConfig) -> list[int]:
    """Lidar frame of each history time, oldest first: the nearest one (ties to the earlier)."""
    t0 = log.frame_timestamp_us[anchor_frame]
    frames = []
    for k in range(config.history_frames):
        wanted = t0 - (config.history_frames - 1 - k) * config.history_step_s * US
        gap = np.abs(log.frame_timestamp_us - wanted)
        f = int(np.argmin(gap))  # first of equals: the earlier frame
        if gap[f] > config.frame_tolerance_s * US:
            raise ValueError(f"log {log.log}: no lidar frame within {config.frame_tolerance_s} s of "
                             f"t0 - {(config.history_frames - 1 - k) * config.history_step_s:.3f} s "
                             f"(anchor frame {anchor_frame})")
        frames.append(f)
    return frames


def crop(graph: StaticGraph, ego: EgoFrame, radius_m: float) -> np.ndarray:
    """Whole-map segment indices kept (midpoint within ``radius_m`` of the ego), ascending = node order."""
    distance = np.hypot(*(graph.mid - ego.origin).T)
    return np.flatnonzero(distance <= radius_m)


def static_edges(graph: StaticGraph, kept: np.ndarray) -> list[tuple[int, int, int]]:
    """Whole-map static edges whose both ends are kept, in node indices (docs/TOFG_SPEC.md §10.2)."""
    node_of = {int(s): i for i, s in enumerate(kept)}
    return [(node_of[s], node_of[d], int(t)) for s, d, t in zip(graph.edge_src.tolist(), graph.edge_dst.tolist(),
                                                               graph.edge_type.tolist())
            if s in node_of and d in node_of]


def _rectangle(centre: np.ndarray, direction: np.ndarray, width: float) -> Polygon:
    """The box centred at ``centre``, as long as ``direction`` and along it, ``width`` across."""
    along = direction / 2
    across = np.array([-direction[1], direction[0]]) / np.hypot(*direction) * (width / 2)
    return Polygon([centre - along - across, centre + along - across, centre + along + across,
                    centre - along + across])


def _oriented_box(centre: np.ndarray, yaw: float, length: float, width: float) -> Polygon:
    return _rectangle(centre, length * np.array([math.cos(yaw), math.sin(yaw)]), width)


def route_roadblocks(log: SceneLog, anchor_frame: int) -> set[int]:
    """Roadblock ids of the anchor's scene route (none when the frame has no scene)."""
    scene = log.frame_scene[anchor_frame]
    return {int(r) for r in log.scene_route[scene]} if scene >= 0 else set()


def frame_occupants(log: SceneLog, f: int, ego: EgoFrame, config: TofgConfig) -> dict[int, Occupant]:
    """The ego and every box of an occupant category at lidar frame ``f``, by occupant index."""
    dt = (log.frame_timestamp_us[f] - log.frame_timestamp_us[f - 1]) / US if f > 0 else 0.0
    yaw = log.ego_yaw[f]
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    centre = ego.point(np.array([log.ego_x[f], log.ego_y[f]]) + EGO_REAR_AXLE_TO_CENTER_M * heading)
    rel_yaw = wrap(yaw - ego.yaw)
    out = {EGO_OCCUPANT: Occupant(
        index=EGO_OCCUPANT, centre=centre, yaw=rel_yaw,
        box=_oriented_box(centre, yaw - ego.yaw, EGO_LENGTH_M, EGO_WIDTH_M),
        velocity=ego.vector(ego_velocity(log, f)),
        yaw_rate=wrap(yaw - log.ego_yaw[f - 1]) / dt if f > 0 else 0.0,
    )}
    previous = _frame_boxes(log, f - 1) if f > 0 else {}
    for track, row in _frame_boxes(log, f).items():
        if log.track_category[track] not in config.occupant_categories:
            continue
        centre = ego.point(np.array([log.box_x[row], log.box_y[row]]))
        yaw = log.box_yaw[row]
        before = previous.get(track)
        out[1 + track] = Occupant(
            index=1 + track, centre=centre, yaw=wrap(yaw - ego.yaw),
            box=_oriented_box(centre, yaw - ego.yaw, log.box_length[row], log.box_width[row]),
            velocity=ego.vector(np.array([log.box_vx[row], log.box_vy[row]])),
            yaw_rate=wrap(yaw - log.box_yaw[before]) / dt if before is not None else 0.0,
        )
    return out


def ego_velocity(log: SceneLog, f: int) -> np.ndarray:
    """The ego's velocity at lidar frame ``f`` in the global frame (the log holds it in the body frame)."""
    c, s = math.cos(log.ego_yaw[f]), math.sin(log.ego_yaw[f])
    return np.array([c * log.ego_vx[f] - s * log.ego_vy[f], s * log.ego_vx[f] + c * log.ego_vy[f]])


def _frame_boxes(log: SceneLog, f: int) -> dict[int, int]:
    """Track index -> box row at lidar frame ``f``."""
    rows = range(log.box_start[f], log.box_start[f + 1])
    return {int(log.box_track[r]): r for r in rows}


def occupancy(rectangles: list[Polygon], tree: shapely.STRtree, mid: np.ndarray, occupants: dict[int, Occupant],
              overlap_m2: float) -> list[int]:
    """Winning occupant index of each node, -1 where none overlaps it (docs/TOFG_SPEC.md §4, §10.5, §10.6)."""
    overlapping: dict[int, list[int]] = {}
    for who, occ in occupants.items():
        for i in tree.query(occ.box, predicate="intersects"):
            if rectangles[i].intersection(occ.box).area > overlap_m2:
                overlapping.setdefault(int(i), []).append(who)
    won = [-1] * len(rectangles)
    for i, candidates in overlapping.items():
        centroid = Point(mid[i])
        won[i] = min(candidates, key=lambda who: (occupants[who].box.distance(centroid), who))
    return won


def traffic_lights(scene_map: SceneMap, rows: np.ndarray, log: SceneLog, f: int) -> np.ndarray:
    """(len(rows), 4) one-hot red, yellow, green, none of each segment's parent at frame ``f``."""
    status: dict[int, int] = {}
    for r in range(log.light_start[f], log.light_start[f + 1]):
        status.setdefault(int(log.light_connector_id[r]), int(log.light_status[r]))  # first row wins
    out = np.zeros((len(rows), 4))
    for i, row in enumerate(rows):
        out[i, status.get(int(scene_map.id[row]), NO_LIGHT) if scene_map.is_connector[row] else NO_LIGHT] = 1.0
    return out


def interaction_edges(winners: dict[int, list[int]], occupants: dict[int, Occupant], mid: np.ndarray, offset: int,
                      radius_m: float) -> set[tuple[int, int, int]]:
    """docs/TOFG_SPEC.md §6, §10.7: the i-th rearmost node of A with the i-th rearmost of B, both directions."""
    def rear_to_front(who: int) -> list[int]:
        occ = occupants[who]
        heading = np.array([math.cos(occ.yaw), math.sin(occ.yaw)])
        return sorted(winners[who], key=lambda i: (float((mid[i] - occ.centre) @ heading), i))

    edges = set()
    present = sorted(winners)
    for a_pos, a in enumerate(present):
        for b in present[a_pos + 1:]:
            if np.hypot(*(occupants[a].centre - occupants[b].centre)) >= radius_m:
                continue
            for u, v in zip(rear_to_front(a), rear_to_front(b)):
                edges.add((u + offset, v + offset, EdgeType.INTERACT))
                edges.add((v + offset, u + offset, EdgeType.INTERACT))
    return edges


def temporal_edges(winners_before: dict[int, list[int]], occupants_before: dict[int, Occupant],
                   winners_now: dict[int, list[int]], occupants_now: dict[int, Occupant], mid: np.ndarray,
                   offset_before: int, offset_now: int) -> set[tuple[int, int, int]]:
    """docs/TOFG_SPEC.md §7, §10.11: each node an occupant holds now, from the nearest node it held at the frame
    before, both measured in the occupant's own frame of their time."""
    def own_frame(occ: Occupant, i: int) -> np.ndarray:
        c, s = math.cos(occ.yaw), math.sin(occ.yaw)
        d = mid[i] - occ.centre
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    edges = set()
    for who in sorted(set(winners_before) & set(winners_now)):
        before = [(i, own_frame(occupants_before[who], i)) for i in winners_before[who]]
        for u in winners_now[who]:
            here = own_frame(occupants_now[who], u)
            nearest = min(before, key=lambda item: (float(np.hypot(*(item[1] - here))), item[0]))[0]
            edges.add((nearest + offset_before, u + offset_now, EdgeType.TEMPORAL))
    return edges


def _sorted_edges(edges: set[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """(2, E) int32 src, dst and (E,) uint8 types, sorted by (type, src, dst)."""
    ordered = sorted(edges, key=lambda e: (e[2], e[0], e[1]))
    index = np.array([[e[0] for e in ordered], [e[1] for e in ordered]], dtype=np.int32).reshape(2, len(ordered))
    return index, np.array([e[2] for e in ordered], dtype=np.uint8)


def future_target(log: SceneLog, t0: int, ego: EgoFrame, config: TofgConfig) -> np.ndarray:
    """(future_steps, 3) ego x, y, yaw at t0 + step * j, interpolated in the pose stream."""
    ts = log.pose_timestamp_us
    out = []
    for j in range(1, config.future_steps + 1):
        t = t0 + j * config.future_step_s * US
        if t > ts[-1] or t < ts[0]:
            raise ValueError(f"log {log.log}: the future at t0 + {j * config.future_step_s} s runs past its ego poses")
        i = min(int(np.searchsorted(ts, t, side="right")) - 1, len(ts) - 2)
        alpha = (t - ts[i]) / (ts[i + 1] - ts[i])
        x = log.pose_x[i] + alpha * (log.pose_x[i + 1] - log.pose_x[i])
        y = log.pose_y[i] + alpha * (log.pose_y[i + 1] - log.pose_y[i])
        yaw = log.pose_yaw[i] + alpha * wrap(log.pose_yaw[i + 1] - log.pose_yaw[i])
        out.append([*ego.point(np.array([x, y])), wrap(yaw - ego.yaw)])
    return np.array(out)


def agents(log: SceneLog, frames: list[int], ego: EgoFrame, config: TofgConfig) -> tuple[np.ndarray, np.ndarray]:
    """(A, T, 7) histories and (A, T) validity: the ego, then occupant-category tracks seen within
    ``agent_radius_m`` of the ego at t0 in some history frame, by track index."""
    t = len(frames)
    ego_rows = np.zeros((t, 7))
    for k, f in enumerate(frames):
        ego_rows[k] = [*ego.point(np.array([log.ego_x[f], log.ego_y[f]])), wrap(log.ego_yaw[f] - ego.yaw),
                       *ego.vector(ego_velocity(log, f)), EGO_LENGTH_M, EGO_WIDTH_M]

    tracks: dict[int, np.ndarray] = {}  # track -> (T, 7), NaN where unobserved
    near: set[int] = set()
    for k, f in enumerate(frames):
        for track, row in _frame_boxes(log, f).items():
            if log.track_category[track] not in config.occupant_categories:
                continue
            centre = np.array([log.box_x[row], log.box_y[row]])
            if np.hypot(*(centre - ego.origin)) <= config.agent_radius_m:
                near.add(track)
            history = tracks.setdefault(track, np.full((t, 7), np.nan))
            history[k] = [*ego.point(centre), wrap(log.box_yaw[row] - ego.yaw),
                          *ego.vector(np.array([log.box_vx[row], log.box_vy[row]])),
                          log.box_length[row], log.box_width[row]]
    rows = [ego_rows] + [tracks[track] for track in sorted(near)]
    history = np.stack(rows)
    valid = ~np.isnan(history[:, :, 0])
    return np.nan_to_num(history, nan=0.0), valid


def lane_graph(scene_map: SceneMap, log: SceneLog, f: int, ego: EgoFrame, route: set[int],
               config: TofgConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The coarse LaneGCN-style graph at the current frame: features, edges, types, lane ids."""
    coarse = static_graph(scene_map, config.lane_graph_segment_length_m, config, num_scales=1)
    kept = crop(coarse, ego, config.map_radius_m)
    rows = coarse.lane[kept]
    features = np.zeros((len(kept), len(LANE_FEATURES)))
    column = {name: i for i, name in enumerate(LANE_FEATURES)}
    features[:, [column["mid_x"], column["mid_y"]]] = ego.point(coarse.mid[kept])
    features[:, [column["vec_x"], column["vec_y"]]] = ego.vector(coarse.vec[kept])
    features[:, column["tl_red"]:column["tl_none"] + 1] = traffic_lights(scene_map, rows, log, f)
    features[:, column["on_route"]] = [scene_map.roadblock_id[r] in route for r in rows]
    features[:, column["is_connector"]] = scene_map.is_connector[rows]
    edge_index, edge_type = _sorted_edges(set(static_edges(coarse, kept)))
    return features, edge_index, edge_type, scene_map.id[rows]
