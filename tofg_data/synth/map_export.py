"""The procedural city as nuPlan map layers (``LayerData`` per GeoPackage layer, UTM metres)."""

from __future__ import annotations

import numpy as np
import shapely

from tofg_data.nuplan.map_writer import LayerData
from tofg_data.synth.city import CONTROL_SIGNAL, FID_BASE, City

CREATOR = "tofg-synth"
# lane_connectors.turn_type_fid; the real code table is unverified (docs/NUPLAN_FORMAT.md §7),
# so these are our own, documented in data_cards/synth.md
TURN_TYPE = {"straight": 0, "left": 1, "right": 2}
INTERSECTION_TYPE_TRAFFIC_LIGHT, INTERSECTION_TYPE_OTHER = 1, 0


def _layer(fids: list[int], geoms: list, **columns) -> LayerData:
    return LayerData(np.array(fids, dtype=np.int64), np.array(geoms, dtype=object),
                     {k: list(v) for k, v in columns.items()})


def _ids(values) -> str:
    return ",".join(str(v) for v in values)


def city_layers(city: City) -> dict[str, LayerData]:
    """Every vector layer of the city's map, with every column of map_layers.LAYERS filled."""
    ox, oy = city.origin_utm
    shift = np.array([ox, oy])

    def utm(g):
        return shapely.transform(g, lambda xy: xy + shift)

    def line(points: np.ndarray):
        return shapely.LineString(points + shift)

    lanes = [o for f, o in sorted(city.lanes.items()) if not o.is_connector]
    conns = [o for f, o in sorted(city.lanes.items()) if o.is_connector]
    rbs = [r for f, r in sorted(city.roadblocks.items()) if not r.is_connector]
    rbcs = [r for f, r in sorted(city.roadblocks.items()) if r.is_connector]
    inters = city.intersections
    n_l, n_c = len(lanes), len(conns)
    out: dict[str, LayerData] = {}

    out["lanes_polygons"] = _layer(
        [o.fid for o in lanes], [utm(o.polygon) for o in lanes],
        creator_id=[CREATOR] * n_l, name=[f"lane {o.fid}" for o in lanes], road_type_fid=[0] * n_l,
        lane_type_fid=[0] * n_l, width=[o.width_m for o in lanes], left_offset=[o.width_m / 2 for o in lanes], right_offset=[o.width_m / 2 for o in lanes],
        min_speed=[0.0] * n_l, max_speed=[o.speed_limit_mps for o in lanes],
        stops=[int(o.control != "none") for o in lanes], left_has_reflectors=[0] * n_l,
        right_has_reflectors=[0] * n_l, from_edge_fid=[None] * n_l, to_edge_fid=[None] * n_l,
        lane_fid=[o.fid for o in lanes], lane_group_fid=[o.roadblock for o in lanes],
        lane_index=[o.lane_index for o in lanes], left_boundary_fid=[o.left_boundary for o in lanes],
        right_boundary_fid=[o.right_boundary for o in lanes],
        speed_limit_mps=[o.speed_limit_mps for o in lanes],
    )
    objs = lanes + conns
    out["baseline_paths"] = _layer(
        [FID_BASE["baseline_path"] + i for i in range(len(objs))], [line(o.points) for o in objs],
        path_type_fid=[0] * len(objs), creator_id=[CREATOR] * len(objs),
        dubins_node_fids=[""] * len(objs),
        lane_fid=[o.fid for o in lanes] + [None] * n_c,
        lane_connector_fid=[None] * n_l + [o.fid for o in conns],
    )
    bfids = sorted(city.boundaries)
    out["boundaries"] = _layer(
        bfids, [line(city.boundaries[f][0]) for f in bfids],
        boundary_type_fid=[city.boundaries[f][1] for f in bfids], boundary_segment_fids=[""] * len(bfids),
        has_reflectors=[0] * len(bfids), creator_id=[CREATOR] * len(bfids),
    )
    rb_of_lane = {o.fid: o.roadblock for o in city.lanes.values()}
    out["lane_connectors"] = _layer(
        [o.fid for o in conns], [line(o.points) for o in conns],
        exit_lane_group_fid=[rb_of_lane[o.exit_lane] for o in conns],
        entry_lane_group_fid=[rb_of_lane[o.entry_lane] for o in conns],
        turn_type_fid=[TURN_TYPE[o.movement] for o in conns], bulb_fids=[""] * n_c, overlap=[""] * n_c,
        creator_id=[CREATOR] * n_c, reflector_side_fid=[0] * n_c, left_has_reflectors=[0] * n_c,
        right_has_reflectors=[0] * n_c, exit_lane_fid=[o.exit_lane for o in conns],
        entry_lane_fid=[o.entry_lane for o in conns], lane_group_connector_fid=[o.roadblock for o in conns],
        intersection_fid=[o.intersection for o in conns],
        # '' means no light; a stop sign's stop line is not a traffic-light stop line
        traffic_light_stop_line_fids=[str(o.stop_line) if o.control == CONTROL_SIGNAL else "" for o in conns],
        speed_limit_mps=[o.speed_limit_mps for o in conns],
    )
    out["gen_lane_connectors_scaled_width_polygons"] = _layer(
        [FID_BASE["connector_polygon"] + i for i in range(n_c)], [utm(o.polygon) for o in conns],
        baseline_path_fid=[FID_BASE["baseline_path"] + n_l + i for i in range(n_c)],
        from_edge_fid=[None] * n_c, to_edge_fid=[None] * n_c, lane_connector_fid=[o.fid for o in conns],
        left_boundary_fid=[o.left_boundary for o in conns], right_boundary_fid=[o.right_boundary for o in conns],
    )
    out["lane_groups_polygons"] = _layer(
        [r.fid for r in rbs], [utm(r.polygon) for r in rbs],
        left_boundary_fid=[r.left_boundary for r in rbs], right_boundary_fid=[r.right_boundary for r in rbs],
        from_edge_fid=[None] * len(rbs), to_edge_fid=[None] * len(rbs), creator_id=[CREATOR] * len(rbs),
    )
    out["lane_group_connectors"] = _layer(
        [r.fid for r in rbcs], [utm(r.polygon) for r in rbcs],
        left_boundary_fid=[None] * len(rbcs), right_boundary_fid=[None] * len(rbcs),
        from_edge_fid=[None] * len(rbcs), to_edge_fid=[None] * len(rbcs), creator_id=[CREATOR] * len(rbcs),
        from_lane_group_fid=[r.from_roadblock for r in rbcs], to_lane_group_fid=[r.to_roadblock for r in rbcs],
        intersection_fid=[r.intersection for r in rbcs],
    )
    ifids = sorted(inters)
    out["intersections"] = _layer(
        ifids, [utm(inters[f].polygon) for f in ifids],
        intersection_type_fid=[INTERSECTION_TYPE_TRAFFIC_LIGHT if inters[f].control == CONTROL_SIGNAL
                               else INTERSECTION_TYPE_OTHER for f in ifids],
        is_mini=[0] * len(ifids), creator_id=[CREATOR] * len(ifids),
    )
    sfids = sorted(city.stop_lines)
    lanes_of_rb = {r.fid: r.lanes for r in rbs}
    conns_of_stop: dict[int, list[int]] = {}
    for o in conns:
        conns_of_stop.setdefault(o.stop_line, []).append(o.fid)
    out["stop_polygons"] = _layer(
        sfids, [utm(city.stop_lines[f][0]) for f in sfids],
        lane_group_fid=[city.stop_lines[f][2] for f in sfids],
        lane_fids=[_ids(lanes_of_rb[city.stop_lines[f][2]]) for f in sfids],
        lane_connector_fids=[_ids(conns_of_stop.get(f, [])) for f in sfids],
        traffic_light_fids=[""] * len(sfids), crosswalk_fids=[""] * len(sfids),
        precedence_area_fids=[""] * len(sfids), creator_id=[CREATOR] * len(sfids),
        stop_polygon_type_fid=[city.stop_lines[f][1] for f in sfids],
    )
    cfids = sorted(city.crosswalks)
    out["crosswalks"] = _layer(
        cfids, [utm(city.crosswalks[f][0]) for f in cfids],
        intersection_fids=[str(city.crosswalks[f][1]) for f in cfids], lane_fids=[""] * len(cfids),
        is_marked=[1] * len(cfids), creator_id=[CREATOR] * len(cfids),
    )
    wfids = sorted(city.walkway_polygons)
    out["walkways"] = _layer(wfids, [utm(city.walkway_polygons[f]) for f in wfids],
                             creator_id=[CREATOR] * len(wfids))
    pfids = sorted(city.carparks)
    out["carpark_areas"] = _layer(pfids, [utm(city.carparks[f][0]) for f in pfids],
                                  heading=[city.carparks[f][1] for f in pfids],
                                  creator_id=[CREATOR] * len(pfids))
    out["generic_drivable_areas"] = _layer([], [], creator_id=[])
    gfids = sorted(city.road_segments)
    out["road_segments"] = _layer(gfids, [utm(city.road_segments[f][0]) for f in gfids],
                                  lane_group_fids=[_ids(city.road_segments[f][1]) for f in gfids])
    tfids = sorted(city.traffic_lights)
    out["traffic_lights"] = _layer(
        tfids, [shapely.Point(city.traffic_lights[f][0] + shift) for f in tfids],
        ori_mean_yaw=[city.traffic_lights[f][1] for f in tfids],
        lane_connector_fids=[_ids(city.traffic_lights[f][2]) for f in tfids],
        creator_id=[CREATOR] * len(tfids),
    )
    out["dubins_nodes"] = _layer([], [], radius=[], heading=[], creator_id=[])
    return out
