"""A procedural city in nuPlan's map model: roads, lanes, connectors, intersections, signals.

The city is a jittered grid of intersections joined by two-way roads (straight or curved, 1 to 4
lanes per direction, the outer ring always 2). Interior intersections are signalised or all-way
stops; the four corners are plain bends. Everything is built in local metres around the
location's origin and shifted to its UTM coordinates at the end, so map and poses line up.

Left-hand traffic (Singapore) mirrors which side of the road each direction uses; lane index 0 is
always the leftmost lane (nuPlan's convention), so left turns leave lane 0 and right turns the
last lane in both cases.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
import shapely.affinity

from tofg_data.nuplan.locations import Location
from tofg_data.nuplan.projection import lonlat_to_utm
from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.synth import polyline as pl

# id ranges per feature kind: five-digit ids like real maps, lanes and connectors (and roadblocks
# and roadblock connectors) in disjoint ranges so a route id resolves to one kind only
FID_BASE = {
    "boundary": 10000,
    "lane": 20000,
    "connector": 30000,
    "roadblock": 40000,
    "roadblock_connector": 50000,
    "intersection": 60000,
    "stop_line": 61000,
    "crosswalk": 62000,
    "walkway": 63000,
    "carpark": 64000,
    "road_segment": 65000,
    "traffic_light": 66000,
    "baseline_path": 70000,
    "connector_polygon": 80000,
}

MOVEMENT_STRAIGHT, MOVEMENT_LEFT, MOVEMENT_RIGHT = "straight", "left", "right"
CONTROL_NONE, CONTROL_SIGNAL, CONTROL_STOP = "none", "signal", "stop"
STOP_LINE_SETBACK_M = 5.0  # vehicles stop this far before the end of their lane
CROSSWALK_DEPTH_M = 3.5
# boundary_type_fid as py123d reads real maps: 0 dashed white, 2 solid white, 3 unknown/virtual
BOUNDARY_DASHED, BOUNDARY_SOLID, BOUNDARY_VIRTUAL = 0, 2, 3


@dataclass(frozen=True)
class CityConfig:
    """Shape of the procedural city; defaults give a ~0.8 x 0.6 km downtown grid."""

    nodes_x: int = 5
    nodes_y: int = 4
    spacing_m: tuple[float, float] = (150.0, 220.0)
    jitter_m: float = 12.0
    curved_fraction: float = 0.3
    signalised_fraction: float = 0.7
    lane_width_m: tuple[float, float] = (3.2, 3.8)
    lanes_weights: tuple[float, float, float, float] = (0.2, 0.4, 0.3, 0.1)  # 1..4 lanes
    ring_lanes: int = 2
    speed_limits_mps: tuple[float, ...] = (11.18, 13.41, 15.65, 17.88)  # 25..40 mph
    carpark_fraction: float = 0.5


@dataclass
class LaneObject:
    """A lane or lane connector, with everything the simulator and the map writer need."""

    fid: int
    is_connector: bool
    points: np.ndarray  # (n, 2) centerline in driving direction, local metres
    width_m: float
    roadblock: int  # lane_group_fid or lane_group_connector_fid
    lane_index: int  # -1 for connectors
    speed_limit_mps: float
    left_boundary: int = -1
    right_boundary: int = -1
    left: int = -1  # neighbour lane fids in the same roadblock
    right: int = -1
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    intersection: int = -1  # for connectors; for lanes, the intersection at their end
    movement: str = ""  # connectors: straight / left / right
    control: str = CONTROL_NONE  # connectors: control of their intersection; lanes: at their end
    stop_line: int = -1  # connectors: the stop line of their approach
    exit_lane: int = -1
    entry_lane: int = -1
    polygon: shapely.Polygon | None = None


@dataclass
class Roadblock:
    fid: int
    is_connector: bool
    lanes: list[int]  # lane fids, by lane_index for roadblocks
    polygon: shapely.Polygon
    left_boundary: int = -1
    right_boundary: int = -1
    from_roadblock: int = -1  # roadblock connectors only
    to_roadblock: int = -1
    intersection: int = -1


@dataclass
class Intersection:
    fid: int
    node: int
    control: str
    polygon: shapely.Polygon
    approaches: list[int]  # incoming roadblock fids
    # signal plan: phases of green connector fids; cycle timing in seconds
    phases: list[list[int]] = field(default_factory=list)
    green_s: list[float] = field(default_factory=list)
    offset_s: float = 0.0
    # turns across oncoming traffic that may also go, yielding, while their axis has green:
    # connector fid -> the oncoming connectors they must give way to
    permissive: dict[int, list[int]] = field(default_factory=dict)


@dataclass
class City:
    """The whole procedural map, in local metres plus the location's UTM origin."""

    location: Location
    origin_utm: tuple[float, float]
    lanes: dict[int, LaneObject]
    roadblocks: dict[int, Roadblock]
    intersections: dict[int, Intersection]
    boundaries: dict[int, tuple[np.ndarray, int]]  # fid -> (points, boundary_type_fid)
    stop_lines: dict[int, tuple[shapely.Polygon, int, int]]  # fid -> (polygon, type, roadblock)
    crosswalks: dict[int, tuple[shapely.Polygon, int]]  # fid -> (polygon, intersection)
    walkways: dict[int, np.ndarray]  # fid -> centerline of the sidewalk (polygon = buffer)
    walkway_polygons: dict[int, shapely.Polygon]
    carparks: dict[int, tuple[shapely.Polygon, float]]  # fid -> (polygon, heading)
    road_segments: dict[int, tuple[shapely.Polygon, list[int]]]
    traffic_lights: dict[int, tuple[np.ndarray, float, list[int]]]  # fid -> (xy, yaw, connectors)


def _strip(ref: np.ndarray, normals: np.ndarray, cum: np.ndarray, s0: float, s1: float,
           left_m: float, right_m: float) -> shapely.Polygon:
    """Polygon between arc lengths s0..s1 and left offsets right_m..left_m of a reference line.

    It keeps every vertex of the reference line in between, so on a curved road the strip follows
    the curve instead of cutting its chords.
    """
    inner = cum[(cum > s0) & (cum < s1)]
    s = np.concatenate([[s0], inner, [s1]])
    pts = np.column_stack([np.interp(s, cum, ref[:, 0]), np.interp(s, cum, ref[:, 1])])
    nrm = np.column_stack([np.interp(s, cum, normals[:, 0]), np.interp(s, cum, normals[:, 1])])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    left = pts + nrm * left_m
    right = pts + nrm * right_m
    return shapely.Polygon(np.vstack([left, right[::-1]]))


class _Ids:
    def __init__(self) -> None:
        self._next = dict(FID_BASE)

    def new(self, kind: str) -> int:
        fid = self._next[kind]
        self._next[kind] += 1
        return fid


def build_city(location: Location, config: CityConfig, rng: np.random.Generator) -> City:
    """Generate the city of one location from ``rng`` (same seed, same city)."""
    ox, oy = lonlat_to_utm(np.array([location.origin_lon_lat[0]]), np.array([location.origin_lon_lat[1]]),
                           location.epsg)
    origin = (float(np.round(ox[0])), float(np.round(oy[0])))
    ids = _Ids()
    lht = location.left_hand_traffic

    # --- nodes and corridors -------------------------------------------------------------
    gx = np.concatenate([[0.0], np.cumsum(rng.uniform(*config.spacing_m, config.nodes_x - 1))])
    gy = np.concatenate([[0.0], np.cumsum(rng.uniform(*config.spacing_m, config.nodes_y - 1))])
    gx -= gx.mean()
    gy -= gy.mean()
    node_xy = np.array([[x, y] for y in gy for x in gx])
    node_xy += rng.uniform(-config.jitter_m, config.jitter_m, node_xy.shape)

    def node(i: int, j: int) -> int:
        return j * config.nodes_x + i

    def corridor_lanes(on_ring: bool) -> int:
        if on_ring:
            return config.ring_lanes
        return int(rng.choice(4, p=np.asarray(config.lanes_weights) / sum(config.lanes_weights))) + 1

    # a corridor is a grid row or column; its roads share lane count, width and speed limit
    corridors = {}
    for j in range(config.nodes_y):
        ring = j in (0, config.nodes_y - 1)
        corridors[("row", j)] = (corridor_lanes(ring), rng.uniform(*config.lane_width_m),
                                 float(rng.choice(config.speed_limits_mps)))
    for i in range(config.nodes_x):
        ring = i in (0, config.nodes_x - 1)
        corridors[("col", i)] = (corridor_lanes(ring), rng.uniform(*config.lane_width_m),
                                 float(rng.choice(config.speed_limits_mps)))

    roads = []  # (node_a, node_b, corridor)
    for j in range(config.nodes_y):
        for i in range(config.nodes_x - 1):
            roads.append((node(i, j), node(i + 1, j), corridors[("row", j)]))
    for i in range(config.nodes_x):
        for j in range(config.nodes_y - 1):
            roads.append((node(i, j), node(i, j + 1), corridors[("col", i)]))

    degree = np.zeros(len(node_xy), dtype=int)
    half_width = np.zeros(len(node_xy))
    for a, b, (k, w, _) in roads:
        for n in (a, b):
            degree[n] += 1
            half_width[n] = max(half_width[n], k * w + 0.3)
    # intersection half-size: the widest crossing road plus room for turns and a crosswalk
    setback = half_width + CROSSWALK_DEPTH_M + 4.0

    lanes: dict[int, LaneObject] = {}
    roadblocks: dict[int, Roadblock] = {}
    boundaries: dict[int, tuple[np.ndarray, int]] = {}
    stop_lines: dict[int, tuple[shapely.Polygon, int, int]] = {}
    crosswalks: dict[int, tuple[shapely.Polygon, int]] = {}
    walkways: dict[int, np.ndarray] = {}
    walkway_polygons: dict[int, shapely.Polygon] = {}
    road_segments: dict[int, tuple[shapely.Polygon, list[int]]] = {}
    # per node: incoming (roadblock fid, end point heading) and outgoing roadblocks
    incoming: dict[int, list[int]] = {n: [] for n in range(len(node_xy))}
    outgoing: dict[int, list[int]] = {n: [] for n in range(len(node_xy))}
    rb_road: dict[int, int] = {}  # roadblock fid -> road index (to forbid U-turns)
    road_refs = []  # per road: (reference polyline a->b, normals, cum, half widths)

    for r, (a, b, (k, w, speed)) in enumerate(roads):
        pa, pb = node_xy[a], node_xy[b]
        chord = pb - pa
        if rng.random() < config.curved_fraction:
            bulge = rng.uniform(0.08, 0.18) * rng.choice([-1.0, 1.0])
            ctrl = (pa + pb) / 2 + np.array([-chord[1], chord[0]]) * bulge
            t = np.linspace(0, 1, 200)[:, None]
            raw = (1 - t) ** 2 * pa + 2 * (1 - t) * t * ctrl + t**2 * pb
        else:
            raw = np.linspace(pa, pb, 200)
        ref = pl.resample(pl.trim(raw, setback[a], setback[b]), 2.0)
        nrm = pl.left_normals(ref)
        cum = pl.arc_length(ref)
        median = 0.15
        road_refs.append((ref, nrm, cum, k * w + median))
        seg_blocks = []
        curbs = []  # per direction, its curb boundary (the outermost one) in its driving direction
        for direction in (0, 1):  # 0: a -> b, 1: b -> a
            dref = ref if direction == 0 else ref[::-1].copy()
            dnrm = pl.left_normals(dref)
            # boundary j (0 = leftmost) at this left offset; lanes between j and j + 1
            if lht:
                b_off = [median + w * (k - j) for j in range(k + 1)]
            else:
                b_off = [-(median + w * j) for j in range(k + 1)]
            b_fids = []
            for j, off in enumerate(b_off):
                fid = ids.new("boundary")
                kind = BOUNDARY_SOLID if j in (0, k) else BOUNDARY_DASHED
                boundaries[fid] = (pl.offset(dref, dnrm, off), kind)
                b_fids.append(fid)
            rb = ids.new("roadblock")
            rb_road[rb] = r
            lane_fids = []
            for i in range(k):
                fid = ids.new("lane")
                center = pl.offset(dref, dnrm, (b_off[i] + b_off[i + 1]) / 2)
                left_b, right_b = boundaries[b_fids[i]][0], boundaries[b_fids[i + 1]][0]
                lanes[fid] = LaneObject(
                    fid=fid, is_connector=False, points=center, width_m=w, roadblock=rb,
                    lane_index=i, speed_limit_mps=speed, left_boundary=b_fids[i],
                    right_boundary=b_fids[i + 1],
                    polygon=shapely.Polygon(np.vstack([left_b, right_b[::-1]])),
                )
                lane_fids.append(fid)
            for i in range(k):
                lanes[lane_fids[i]].left = lane_fids[i - 1] if i > 0 else -1
                lanes[lane_fids[i]].right = lane_fids[i + 1] if i < k - 1 else -1
            outer_l, outer_r = boundaries[b_fids[0]][0], boundaries[b_fids[-1]][0]
            curbs.append(outer_l if lht else outer_r)
            roadblocks[rb] = Roadblock(rb, False, lane_fids,
                                       shapely.Polygon(np.vstack([outer_l, outer_r[::-1]])),
                                       left_boundary=b_fids[0], right_boundary=b_fids[-1])
            start, end = (a, b) if direction == 0 else (b, a)
            outgoing[start].append(rb)
            incoming[end].append(rb)
            seg_blocks.append(rb)
        seg_fid = ids.new("road_segment")
        # the road is the area between its two curbs: built from the very boundary vertices the
        # lanes are made of, so every lane lies inside it exactly, curves and median included
        road_segments[seg_fid] = (shapely.Polygon(np.vstack([curbs[0], curbs[1]])), seg_blocks)
        # sidewalks on both sides, 0.5 m off the curb, 3 m wide
        hw = k * w + median
        for side in (1.0, -1.0):
            fid = ids.new("walkway")
            walkways[fid] = pl.offset(ref, nrm, side * (hw + 2.0))
            walkway_polygons[fid] = _strip(ref, nrm, cum, 0.0, cum[-1], side * (hw + 3.5), side * (hw + 0.5))

    # --- intersections -----------------------------------------------------------------
    intersections: dict[int, Intersection] = {}
    traffic_lights: dict[int, tuple[np.ndarray, float, list[int]]] = {}
    interior = [(i, j) for j in range(1, config.nodes_y - 1) for i in range(1, config.nodes_x - 1)]
    for n in range(len(node_xy)):
        if degree[n] == 2:
            control = CONTROL_NONE
        elif (n % config.nodes_x, n // config.nodes_x) in interior:
            control = CONTROL_SIGNAL if rng.random() < config.signalised_fraction else CONTROL_STOP
        else:  # T junctions on the ring: busy, mostly signalised
            control = CONTROL_SIGNAL if rng.random() < 0.8 else CONTROL_STOP
        # the junction core: hull of the roadblock ends that touch the node (the connectors' curves,
        # which bulge past it at the corners, are added once they are built)
        ends = []
        for rb in incoming[n]:
            lb, rbd = roadblocks[rb].left_boundary, roadblocks[rb].right_boundary
            ends += [boundaries[lb][0][-1], boundaries[rbd][0][-1]]
        for rb in outgoing[n]:
            lb, rbd = roadblocks[rb].left_boundary, roadblocks[rb].right_boundary
            ends += [boundaries[lb][0][0], boundaries[rbd][0][0]]
        hull = shapely.convex_hull(shapely.MultiPoint(np.array(ends)))
        ifid = ids.new("intersection")
        inter = Intersection(ifid, n, control, hull, list(incoming[n]))
        intersections[ifid] = inter

        movements = _movements(incoming[n], outgoing[n], lanes, roadblocks, rb_road)
        straight_fed = {rb_out for (_, rb_out), m in movements.items() if m == MOVEMENT_STRAIGHT}
        junction_parts = [hull]
        for rb_in in incoming[n]:
            lane_in = [lanes[f] for f in roadblocks[rb_in].lanes]
            for f in roadblocks[rb_in].lanes:
                lanes[f].intersection = ifid
                lanes[f].control = control
            stop_fid = -1
            if control != CONTROL_NONE:
                stop_fid = ids.new("stop_line")
                ref_lb = boundaries[roadblocks[rb_in].left_boundary][0]
                ref_rb = boundaries[roadblocks[rb_in].right_boundary][0]
                stop_lines[stop_fid] = (_stop_polygon(ref_lb, ref_rb), 2 if control == CONTROL_SIGNAL else 1, rb_in)
            exits = [(rb_out, m) for (a, rb_out), m in movements.items() if a == rb_in]
            has_straight = any(m == MOVEMENT_STRAIGHT for _, m in exits)
            for rb_out, movement in exits:
                lane_out = [lanes[f] for f in roadblocks[rb_out].lanes]
                k_in, k_out = len(lane_in), len(lane_out)
                if movement == MOVEMENT_STRAIGHT or degree[n] == 2:  # bends: every lane carries on
                    pairs = [(i, i) for i in range(min(k_in, k_out))]
                elif has_straight and rb_out in straight_fed:  # single turn lanes at the edges
                    pairs = [(0, 0)] if movement == MOVEMENT_LEFT else [(k_in - 1, k_out - 1)]
                elif has_straight:  # into a T junction's stem: left turns fill its left half
                    half = k_out // 2
                    pairs = ([(0, j) for j in range(max(half, 1))] if movement == MOVEMENT_LEFT
                             else [(k_in - 1, j) for j in range(half, k_out)] or [(k_in - 1, 0)])
                elif movement == MOVEMENT_LEFT:  # T junction stem: left half turns left
                    pairs = [(i, min(i, k_out - 1)) for i in range((k_in + 1) // 2)]
                else:
                    pairs = [(i, max(k_out - k_in + i, 0)) for i in range((k_in + 1) // 2, k_in)]
                    pairs = pairs or [(k_in - 1, k_out - 1)]
                rbc = ids.new("roadblock_connector")
                con_fids = []
                for i_in, i_out in pairs:
                    li, lo = lane_in[i_in], lane_out[i_out]
                    fid = ids.new("connector")
                    pts = _connector_curve(li.points, lo.points)
                    nrm = pl.left_normals(pts)
                    lb_fid, rb_fid = ids.new("boundary"), ids.new("boundary")
                    left_line = pl.offset(pts, nrm, li.width_m / 2)
                    right_line = pl.offset(pts, nrm, -li.width_m / 2)
                    boundaries[lb_fid] = (left_line, BOUNDARY_VIRTUAL)
                    boundaries[rb_fid] = (right_line, BOUNDARY_VIRTUAL)
                    poly_c = shapely.make_valid(shapely.Polygon(np.vstack([left_line, right_line[::-1]])))
                    lanes[fid] = LaneObject(
                        fid=fid, is_connector=True, points=pts, width_m=li.width_m, roadblock=rbc,
                        lane_index=-1, speed_limit_mps=min(li.speed_limit_mps, lo.speed_limit_mps),
                        left_boundary=lb_fid, right_boundary=rb_fid, successors=[lo.fid],
                        predecessors=[li.fid], intersection=ifid, movement=movement,
                        control=control, stop_line=stop_fid, exit_lane=li.fid, entry_lane=lo.fid,
                        polygon=poly_c,
                    )
                    li.successors.append(fid)
                    lo.predecessors.append(fid)
                    con_fids.append(fid)
                poly_rbc = shapely.convex_hull(shapely.union_all([lanes[f].polygon for f in con_fids]))
                roadblocks[rbc] = Roadblock(rbc, True, con_fids, poly_rbc, from_roadblock=rb_in,
                                            to_roadblock=rb_out, intersection=ifid)
                junction_parts += [lanes[f].polygon for f in con_fids]
        # a turn's inner edge cuts the hull's corner chamfer: the junction is the hull plus every
        # connector, so the drivable area holds each connector whole. Neighbouring connectors of a
        # bend are not exact offsets of each other, so beyond the hull they can enclose small gaps;
        # a junction has no islands, so those are filled
        inter.polygon = shapely.Polygon(shapely.union_all(junction_parts).exterior)
        if control == CONTROL_SIGNAL:
            _plan_signals(inter, lanes, roadblocks, lht, rng)
            for rb_in in incoming[n]:
                lane_in = [lanes[f] for f in roadblocks[rb_in].lanes]
                curb = lane_in[0] if lht else lane_in[-1]
                pos = curb.points[-1] + pl.left_normals(curb.points[-2:])[-1] * (curb.width_m * (0.9 if lht else -0.9))
                cons = sorted(c for lane in lane_in for c in lane.successors)
                traffic_lights[ids.new("traffic_light")] = (pos, float(pl.headings(curb.points[-2:])[0]), cons)
            # crosswalks across each road, just outside the intersection
            for rb in outgoing[n]:
                ref, nrm, cum, hw = road_refs[rb_road[rb]]
                a_end = roads[rb_road[rb]][0] == n
                s0, s1 = (0.3, 0.3 + CROSSWALK_DEPTH_M) if a_end else (cum[-1] - 0.3 - CROSSWALK_DEPTH_M, cum[-1] - 0.3)
                crosswalks[ids.new("crosswalk")] = (_strip(ref, nrm, cum, s0, s1, hw, -hw), ifid)

    carparks = _carparks(node_xy, config, ids, rng)
    return City(location, origin, lanes, roadblocks, intersections, boundaries, stop_lines,
                crosswalks, walkways, walkway_polygons, carparks, road_segments, traffic_lights)


def _movements(incoming: list[int], outgoing: list[int], lanes: dict[int, LaneObject],
               roadblocks: dict[int, Roadblock], rb_road: dict[int, int]) -> dict[tuple[int, int], str]:
    """The movement (straight / left / right) from each approach to each exit, U-turns excluded."""
    out = {}
    for rb_in in incoming:
        h_in = float(pl.headings(lanes[roadblocks[rb_in].lanes[0]].points[-2:])[0])
        for rb_out in outgoing:
            if rb_road[rb_out] == rb_road[rb_in]:
                continue
            h_out = float(pl.headings(lanes[roadblocks[rb_out].lanes[0]].points[:2])[0])
            turn = float(wrap_angle(h_out - h_in))
            if abs(turn) < np.radians(35):
                out[(rb_in, rb_out)] = MOVEMENT_STRAIGHT
            else:
                out[(rb_in, rb_out)] = MOVEMENT_LEFT if turn > 0 else MOVEMENT_RIGHT
    return out


def _stop_polygon(left: np.ndarray, right: np.ndarray) -> shapely.Polygon:
    """A 1 m deep stop line across a roadblock, STOP_LINE_SETBACK_M before its end."""
    def at(line: np.ndarray, back_m: float) -> np.ndarray:
        cum = pl.arc_length(line)
        s = cum[-1] - back_m
        return np.array([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])])

    s_near, s_far = STOP_LINE_SETBACK_M - 0.5, STOP_LINE_SETBACK_M + 0.5
    return shapely.Polygon([at(left, s_far), at(left, s_near), at(right, s_near), at(right, s_far)])


def _connector_curve(into: np.ndarray, out: np.ndarray) -> np.ndarray:
    """A tangent-continuous cubic from the end of one lane to the start of the next.

    The handles are those of a circular arc through the same turn angle (4/3 tan(angle/4) r),
    so a symmetric turn is within 0.1 % of an arc and a straight connector is a straight line.
    """
    p0, p3 = into[-1], out[0]
    d0 = into[-1] - into[-2]
    d3 = out[1] - out[0]
    d0 /= np.linalg.norm(d0)
    d3 /= np.linalg.norm(d3)
    chord = float(np.linalg.norm(p3 - p0))
    angle = abs(float(wrap_angle(np.arctan2(d3[1], d3[0]) - np.arctan2(d0[1], d0[0]))))
    ratio = (4 / 3) * np.tan(angle / 4) / (2 * np.sin(angle / 2)) if angle > 1e-6 else 1 / 3
    handle = ratio * chord
    n = max(8, int(np.ceil(chord * 6.0)))  # ~0.2 m steps: chords within 1.5 degrees of the tangent
    return pl.cubic_bezier(p0, p0 + d0 * handle, p3 - d3 * handle, p3, n)


def _plan_signals(inter: Intersection, lanes: dict[int, LaneObject], roadblocks: dict[int, Roadblock],
                  left_hand_traffic: bool, rng: np.random.Generator) -> None:
    """Per axis of opposing approaches: straight and near-side turns, with the turns across
    oncoming traffic (left in right-hand traffic, right in left-hand traffic) permitted but
    yielding; then a short protected phase for those turns.

    No two movements that must not meet are green without one yielding to the other, which is
    how real signal plans are built (a "leading/lagging protected-permissive" left turn).
    """
    across = MOVEMENT_RIGHT if left_hand_traffic else MOVEMENT_LEFT
    headings_in = {}
    for rb in inter.approaches:
        pts = lanes[roadblocks[rb].lanes[0]].points
        headings_in[rb] = float(pl.headings(pts[-2:])[0])
    axes: list[list[int]] = []
    for rb in inter.approaches:
        for axis in axes:
            if abs(abs(float(wrap_angle(headings_in[rb] - headings_in[axis[0]]))) - np.pi) < np.radians(40):
                axis.append(rb)
                break
        else:
            axes.append([rb])
    for axis in axes:
        through: dict[int, list[int]] = {}
        turn_across: dict[int, list[int]] = {}
        for rb in axis:
            for lane_fid in roadblocks[rb].lanes:
                for c in lanes[lane_fid].successors:
                    (turn_across if lanes[c].movement == across else through).setdefault(rb, []).append(c)
        all_through = sorted(c for cs in through.values() for c in cs)
        all_across = sorted(c for cs in turn_across.values() for c in cs)
        for rb, cs in turn_across.items():
            oncoming = sorted(c for other, o in through.items() if other != rb for c in o)
            for c in cs:
                inter.permissive[c] = oncoming
        inter.phases.append(sorted(all_through + all_across))
        inter.green_s.append(float(rng.uniform(25.0, 40.0)))
        if all_across and len(axis) > 1:
            inter.phases.append(all_across)
            inter.green_s.append(float(rng.uniform(6.0, 9.0)))
    inter.offset_s = float(rng.uniform(0.0, 60.0))


def _carparks(node_xy: np.ndarray, config: CityConfig, ids: _Ids,
              rng: np.random.Generator) -> dict[int, tuple[shapely.Polygon, float]]:
    """Rectangular car parks in the middle of some blocks (parked cars live there)."""
    out = {}
    for j in range(config.nodes_y - 1):
        for i in range(config.nodes_x - 1):
            if rng.random() >= config.carpark_fraction:
                continue
            corners = node_xy[[j * config.nodes_x + i, j * config.nodes_x + i + 1,
                               (j + 1) * config.nodes_x + i, (j + 1) * config.nodes_x + i + 1]]
            cx, cy = corners.mean(axis=0)
            heading = float(rng.choice([0.0, np.pi / 2]))
            length, width = rng.uniform(30, 50), rng.uniform(18, 26)
            rect = shapely.box(-length / 2, -width / 2, length / 2, width / 2)
            c, s_ = np.cos(heading), np.sin(heading)
            rect = shapely.affinity.affine_transform(rect, [c, -s_, s_, c, cx, cy])
            out[ids.new("carpark")] = (rect, heading)
    return out
