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


Corridor = tuple[int, float, float]  # (lanes per direction, lane width m, speed limit m/s)
Road = tuple[int, int, Corridor]  # (node_a, node_b, corridor)


@dataclass
class _Network:
    """The map under construction: what build_city's steps add to, in the order they add it."""

    lanes: dict[int, LaneObject] = field(default_factory=dict)
    roadblocks: dict[int, Roadblock] = field(default_factory=dict)
    intersections: dict[int, Intersection] = field(default_factory=dict)
    boundaries: dict[int, tuple[np.ndarray, int]] = field(default_factory=dict)
    stop_lines: dict[int, tuple[shapely.Polygon, int, int]] = field(default_factory=dict)
    crosswalks: dict[int, tuple[shapely.Polygon, int]] = field(default_factory=dict)
    walkways: dict[int, np.ndarray] = field(default_factory=dict)
    walkway_polygons: dict[int, shapely.Polygon] = field(default_factory=dict)
    road_segments: dict[int, tuple[shapely.Polygon, list[int]]] = field(default_factory=dict)
    traffic_lights: dict[int, tuple[np.ndarray, float, list[int]]] = field(default_factory=dict)
    # per node: incoming and outgoing roadblocks
    incoming: dict[int, list[int]] = field(default_factory=dict)
    outgoing: dict[int, list[int]] = field(default_factory=dict)
    rb_road: dict[int, int] = field(default_factory=dict)  # roadblock fid -> road index (to forbid U-turns)
    road_refs: list = field(default_factory=list)  # per road: (reference polyline a->b, normals, cum, half width)


def build_city(location: Location, config: CityConfig, rng: np.random.Generator) -> City:
    """Generate the city of one location from ``rng`` (same seed, same city).

    The steps draw from ``rng`` and allocate ids in a fixed order: the grid, the corridors, each
    road with its lanes, each node's intersection with its connectors and signals, the car parks."""
    ox, oy = lonlat_to_utm(np.array([location.origin_lon_lat[0]]), np.array([location.origin_lon_lat[1]]),
                           location.epsg)
    origin = (float(np.round(ox[0])), float(np.round(oy[0])))
    ids = _Ids()
    lht = location.left_hand_traffic

    node_xy = _grid_nodes(config, rng)
    roads = _grid_roads(config, _corridors(config, rng))
    degree, setback = _node_sizes(len(node_xy), roads)

    net = _Network(incoming={n: [] for n in range(len(node_xy))}, outgoing={n: [] for n in range(len(node_xy))})
    for r, road in enumerate(roads):
        _add_road(net, r, road, node_xy, setback, config, lht, ids, rng)
    for n in range(len(node_xy)):
        _add_intersection(net, n, roads, degree, config, lht, ids, rng)

    carparks = _carparks(node_xy, config, ids, rng)
    return City(location, origin, net.lanes, net.roadblocks, net.intersections, net.boundaries, net.stop_lines,
                net.crosswalks, net.walkways, net.walkway_polygons, carparks, net.road_segments, net.traffic_lights)


def _grid_nodes(config: CityConfig, rng: np.random.Generator) -> np.ndarray:
    """(nodes_x * nodes_y, 2) the jittered grid of intersections, centred on 0; node (i, j) is row
    j * nodes_x + i."""
    gx = np.concatenate([[0.0], np.cumsum(rng.uniform(*config.spacing_m, config.nodes_x - 1))])
    gy = np.concatenate([[0.0], np.cumsum(rng.uniform(*config.spacing_m, config.nodes_y - 1))])
    gx -= gx.mean()
    gy -= gy.mean()
    node_xy = np.array([[x, y] for y in gy for x in gx])
    node_xy += rng.uniform(-config.jitter_m, config.jitter_m, node_xy.shape)
    return node_xy


def _corridors(config: CityConfig, rng: np.random.Generator) -> dict[tuple[str, int], Corridor]:
    """A corridor is a grid row or column; its roads share lane count, width and speed limit."""
    def corridor_lanes(on_ring: bool) -> int:
        if on_ring:
            return config.ring_lanes
        return int(rng.choice(4, p=np.asarray(config.lanes_weights) / sum(config.lanes_weights))) + 1

    corridors = {}
    for j in range(config.nodes_y):
        ring = j in (0, config.nodes_y - 1)
        corridors[("row", j)] = (corridor_lanes(ring), rng.uniform(*config.lane_width_m),
                                 float(rng.choice(config.speed_limits_mps)))
    for i in range(config.nodes_x):
        ring = i in (0, config.nodes_x - 1)
        corridors[("col", i)] = (corridor_lanes(ring), rng.uniform(*config.lane_width_m),
                                 float(rng.choice(config.speed_limits_mps)))
    return corridors


def _grid_roads(config: CityConfig, corridors: dict[tuple[str, int], Corridor]) -> list[Road]:
    """Every road between neighbouring nodes: the rows' roads, then the columns'."""
    def node(i: int, j: int) -> int:
        return j * config.nodes_x + i

    roads = []
    for j in range(config.nodes_y):
        for i in range(config.nodes_x - 1):
            roads.append((node(i, j), node(i + 1, j), corridors[("row", j)]))
    for i in range(config.nodes_x):
        for j in range(config.nodes_y - 1):
            roads.append((node(i, j), node(i, j + 1), corridors[("col", i)]))
    return roads


def _node_sizes(num_nodes: int, roads: list[Road]) -> tuple[np.ndarray, np.ndarray]:
    """(degree, setback) per node: how many roads meet there, and how far from the node the roads
    stop (the intersection's half-size: the widest crossing road plus room for turns and a
    crosswalk)."""
    degree = np.zeros(num_nodes, dtype=int)
    half_width = np.zeros(num_nodes)
    for a, b, (k, w, _) in roads:
        for n in (a, b):
            degree[n] += 1
            half_width[n] = max(half_width[n], k * w + 0.3)
    setback = half_width + CROSSWALK_DEPTH_M + 4.0
    return degree, setback


def _add_road(net: _Network, r: int, road: Road, node_xy: np.ndarray, setback: np.ndarray, config: CityConfig,
              lht: bool, ids: _Ids, rng: np.random.Generator) -> None:
    """Road ``r``: its reference line (straight or a curve), a roadblock of lanes per direction, the
    road segment between its curbs and a sidewalk on each side."""
    a, b, (k, w, speed) = road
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
    net.road_refs.append((ref, nrm, cum, k * w + median))
    seg_blocks = []
    curbs = []  # per direction, its curb boundary (the outermost one) in its driving direction
    for direction in (0, 1):  # 0: a -> b, 1: b -> a
        dref = ref if direction == 0 else ref[::-1].copy()
        rb, curb = _add_roadblock(net, r, dref, k, w, speed, median, lht, ids)
        curbs.append(curb)
        start, end = (a, b) if direction == 0 else (b, a)
        net.outgoing[start].append(rb)
        net.incoming[end].append(rb)
        seg_blocks.append(rb)
    seg_fid = ids.new("road_segment")
    # the road is the area between its two curbs: built from the very boundary vertices the
    # lanes are made of, so every lane lies inside it exactly, curves and median included
    net.road_segments[seg_fid] = (shapely.Polygon(np.vstack([curbs[0], curbs[1]])), seg_blocks)
    # sidewalks on both sides, 0.5 m off the curb, 3 m wide
    hw = k * w + median
    for side in (1.0, -1.0):
        fid = ids.new("walkway")
        net.walkways[fid] = pl.offset(ref, nrm, side * (hw + 2.0))
        net.walkway_polygons[fid] = _strip(ref, nrm, cum, 0.0, cum[-1], side * (hw + 3.5), side * (hw + 0.5))


def _add_roadblock(net: _Network, r: int, dref: np.ndarray, k: int, w: float, speed: float, median: float,
                   lht: bool, ids: _Ids) -> tuple[int, np.ndarray]:
    """One direction of road ``r`` along ``dref`` (its driving direction): its k + 1 boundaries, k
    lanes and the roadblock holding them. Returns the roadblock's fid and its curb boundary."""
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
        net.boundaries[fid] = (pl.offset(dref, dnrm, off), kind)
        b_fids.append(fid)
    rb = ids.new("roadblock")
    net.rb_road[rb] = r
    lane_fids = []
    for i in range(k):
        fid = ids.new("lane")
        center = pl.offset(dref, dnrm, (b_off[i] + b_off[i + 1]) / 2)
        left_b, right_b = net.boundaries[b_fids[i]][0], net.boundaries[b_fids[i + 1]][0]
        net.lanes[fid] = LaneObject(
            fid=fid, is_connector=False, points=center, width_m=w, roadblock=rb,
            lane_index=i, speed_limit_mps=speed, left_boundary=b_fids[i],
            right_boundary=b_fids[i + 1],
            polygon=shapely.Polygon(np.vstack([left_b, right_b[::-1]])),
        )
        lane_fids.append(fid)
    for i in range(k):
        net.lanes[lane_fids[i]].left = lane_fids[i - 1] if i > 0 else -1
        net.lanes[lane_fids[i]].right = lane_fids[i + 1] if i < k - 1 else -1
    outer_l, outer_r = net.boundaries[b_fids[0]][0], net.boundaries[b_fids[-1]][0]
    net.roadblocks[rb] = Roadblock(rb, False, lane_fids,
                                   shapely.Polygon(np.vstack([outer_l, outer_r[::-1]])),
                                   left_boundary=b_fids[0], right_boundary=b_fids[-1])
    return rb, (outer_l if lht else outer_r)


def _node_control(n: int, degree: np.ndarray, config: CityConfig, rng: np.random.Generator) -> str:
    """How node ``n`` is controlled: bends none; interior nodes signalised or all-way stops; the
    ring's T junctions, busy, mostly signalised."""
    interior = [(i, j) for j in range(1, config.nodes_y - 1) for i in range(1, config.nodes_x - 1)]
    if degree[n] == 2:
        return CONTROL_NONE
    if (n % config.nodes_x, n // config.nodes_x) in interior:
        return CONTROL_SIGNAL if rng.random() < config.signalised_fraction else CONTROL_STOP
    return CONTROL_SIGNAL if rng.random() < 0.8 else CONTROL_STOP


def _add_intersection(net: _Network, n: int, roads: list[Road], degree: np.ndarray, config: CityConfig,
                      lht: bool, ids: _Ids, rng: np.random.Generator) -> None:
    """Node ``n``'s intersection: its control, a stop line and connectors per approach, its
    polygon, and where signalised its signal plan, traffic lights and crosswalks."""
    control = _node_control(n, degree, config, rng)
    # the junction core: hull of the roadblock ends that touch the node (the connectors' curves,
    # which bulge past it at the corners, are added once they are built)
    ends = []
    for rb in net.incoming[n]:
        lb, rbd = net.roadblocks[rb].left_boundary, net.roadblocks[rb].right_boundary
        ends += [net.boundaries[lb][0][-1], net.boundaries[rbd][0][-1]]
    for rb in net.outgoing[n]:
        lb, rbd = net.roadblocks[rb].left_boundary, net.roadblocks[rb].right_boundary
        ends += [net.boundaries[lb][0][0], net.boundaries[rbd][0][0]]
    hull = shapely.convex_hull(shapely.MultiPoint(np.array(ends)))
    ifid = ids.new("intersection")
    inter = Intersection(ifid, n, control, hull, list(net.incoming[n]))
    net.intersections[ifid] = inter

    movements = _movements(net.incoming[n], net.outgoing[n], net.lanes, net.roadblocks, net.rb_road)
    straight_fed = {rb_out for (_, rb_out), m in movements.items() if m == MOVEMENT_STRAIGHT}
    junction_parts = [hull]
    for rb_in in net.incoming[n]:
        junction_parts += _add_approach(net, rb_in, inter, movements, straight_fed, degree[n] == 2, ids)
    # a turn's inner edge cuts the hull's corner chamfer: the junction is the hull plus every
    # connector, so the drivable area holds each connector whole. Neighbouring connectors of a
    # bend are not exact offsets of each other, so beyond the hull they can enclose small gaps;
    # a junction has no islands, so those are filled
    inter.polygon = shapely.Polygon(shapely.union_all(junction_parts).exterior)
    if control == CONTROL_SIGNAL:
        _add_signals(net, n, inter, roads, lht, ids, rng)


def _add_approach(net: _Network, rb_in: int, inter: Intersection, movements: dict[tuple[int, int], str],
                  straight_fed: set[int], bend: bool, ids: _Ids) -> list[shapely.Polygon]:
    """Approach ``rb_in`` of ``inter``: its lanes' control, its stop line, and a roadblock
    connector of lane connectors to each exit. Returns the connectors' polygons."""
    ifid, control = inter.fid, inter.control
    lanes, roadblocks = net.lanes, net.roadblocks
    lane_in = [lanes[f] for f in roadblocks[rb_in].lanes]
    for f in roadblocks[rb_in].lanes:
        lanes[f].intersection = ifid
        lanes[f].control = control
    stop_fid = -1
    if control != CONTROL_NONE:
        stop_fid = ids.new("stop_line")
        ref_lb = net.boundaries[roadblocks[rb_in].left_boundary][0]
        ref_rb = net.boundaries[roadblocks[rb_in].right_boundary][0]
        net.stop_lines[stop_fid] = (_stop_polygon(ref_lb, ref_rb), 2 if control == CONTROL_SIGNAL else 1, rb_in)
    exits = [(rb_out, m) for (a, rb_out), m in movements.items() if a == rb_in]
    has_straight = any(m == MOVEMENT_STRAIGHT for _, m in exits)
    parts = []
    for rb_out, movement in exits:
        lane_out = [lanes[f] for f in roadblocks[rb_out].lanes]
        pairs = _lane_pairs(len(lane_in), len(lane_out), movement, bend, has_straight, rb_out in straight_fed)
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
            net.boundaries[lb_fid] = (left_line, BOUNDARY_VIRTUAL)
            net.boundaries[rb_fid] = (right_line, BOUNDARY_VIRTUAL)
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
        parts += [lanes[f].polygon for f in con_fids]
    return parts


def _lane_pairs(k_in: int, k_out: int, movement: str, bend: bool, has_straight: bool,
                into_straight_fed: bool) -> list[tuple[int, int]]:
    """(lane index in, lane index out) of each connector of one movement."""
    if movement == MOVEMENT_STRAIGHT or bend:  # bends: every lane carries on
        return [(i, i) for i in range(min(k_in, k_out))]
    if has_straight and into_straight_fed:  # single turn lanes at the edges
        return [(0, 0)] if movement == MOVEMENT_LEFT else [(k_in - 1, k_out - 1)]
    if has_straight:  # into a T junction's stem: left turns fill its left half
        half = k_out // 2
        return ([(0, j) for j in range(max(half, 1))] if movement == MOVEMENT_LEFT
                else [(k_in - 1, j) for j in range(half, k_out)] or [(k_in - 1, 0)])
    if movement == MOVEMENT_LEFT:  # T junction stem: left half turns left
        return [(i, min(i, k_out - 1)) for i in range((k_in + 1) // 2)]
    pairs = [(i, max(k_out - k_in + i, 0)) for i in range((k_in + 1) // 2, k_in)]
    return pairs or [(k_in - 1, k_out - 1)]


def _add_signals(net: _Network, n: int, inter: Intersection, roads: list[Road], lht: bool, ids: _Ids,
                 rng: np.random.Generator) -> None:
    """A signalised node's signal plan, a traffic light per approach (at its curb), and crosswalks
    across each road just outside the intersection."""
    lanes, roadblocks = net.lanes, net.roadblocks
    _plan_signals(inter, lanes, roadblocks, lht, rng)
    for rb_in in net.incoming[n]:
        lane_in = [lanes[f] for f in roadblocks[rb_in].lanes]
        curb = lane_in[0] if lht else lane_in[-1]
        pos = curb.points[-1] + pl.left_normals(curb.points[-2:])[-1] * (curb.width_m * (0.9 if lht else -0.9))
        cons = sorted(c for lane in lane_in for c in lane.successors)
        net.traffic_lights[ids.new("traffic_light")] = (pos, float(pl.headings(curb.points[-2:])[0]), cons)
    # crosswalks across each road, just outside the intersection
    for rb in net.outgoing[n]:
        ref, nrm, cum, hw = net.road_refs[net.rb_road[rb]]
        a_end = roads[net.rb_road[rb]][0] == n
        s0, s1 = (0.3, 0.3 + CROSSWALK_DEPTH_M) if a_end else (cum[-1] - 0.3 - CROSSWALK_DEPTH_M, cum[-1] - 0.3)
        net.crosswalks[ids.new("crosswalk")] = (_strip(ref, nrm, cum, s0, s1, hw, -hw), inter.fid)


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
