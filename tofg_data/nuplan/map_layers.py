"""The vector layers of a nuPlan map GeoPackage, as data.

Layer names and columns follow docs/NUPLAN_FORMAT.md §2.4 (columns the devkit reads, plus
those of a DDL reported against a real ``sg-one-north`` map). ``required`` marks the columns the
devkit cannot do without; those marked ``not_null`` must be INTEGER and NOT NULL in every row,
because one NULL turns a pandas id column into floats and breaks every lookup.
"""

from __future__ import annotations

from dataclasses import dataclass

INT = "INTEGER"
REAL = "REAL"
TEXT = "TEXT"

WGS84_SRS_ID = 4326
GEOMETRY_COLUMN = "geom"  # what real files are reported to use; readers take it from gpkg_geometry_columns


@dataclass(frozen=True)
class LayerColumn:
    name: str
    sql_type: str
    required: bool = False  # read by the devkit (and by us)
    not_null: bool = False  # must be a non-NULL integer in every row


@dataclass(frozen=True)
class Layer:
    name: str
    geometry_type: str | None  # GeoPackage geometry type name; None for attribute tables (meta)
    columns: tuple[LayerColumn, ...]  # attribute columns, without fid and geometry

    @property
    def column_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns)

    @property
    def required_columns(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.columns if c.required)


def _c(spec: str) -> tuple[LayerColumn, ...]:
    """Columns from a compact spec: ``name:type[!|*]``; ``*`` required, ``!`` required + not null."""
    types = {"i": INT, "r": REAL, "t": TEXT}
    out = []
    for item in spec.split():
        name, kind = item.split(":")
        out.append(
            LayerColumn(
                name,
                types[kind[0]],
                required=kind.endswith(("*", "!")),
                not_null=kind.endswith("!"),
            )
        )
    return tuple(out)


LAYERS: tuple[Layer, ...] = (
    Layer(
        "lanes_polygons",
        "POLYGON",
        _c(
            "creator_id:t name:t road_type_fid:i lane_type_fid:i width:r left_offset:r "
            "right_offset:r min_speed:r max_speed:r stops:i left_has_reflectors:i "
            "right_has_reflectors:i from_edge_fid:i to_edge_fid:i lane_fid:i! lane_group_fid:i! "
            "lane_index:i! left_boundary_fid:i! right_boundary_fid:i! speed_limit_mps:r*"
        ),
    ),
    Layer(
        "baseline_paths",
        "LINESTRING",
        _c("path_type_fid:i creator_id:t dubins_node_fids:t lane_fid:i* lane_connector_fid:i*"),
    ),
    Layer(
        "boundaries",
        "LINESTRING",
        _c("boundary_type_fid:i boundary_segment_fids:t has_reflectors:i creator_id:t"),
    ),
    Layer(
        "lane_connectors",
        "LINESTRING",
        _c(
            "exit_lane_group_fid:i entry_lane_group_fid:i turn_type_fid:i bulb_fids:t overlap:t "
            "creator_id:t reflector_side_fid:i left_has_reflectors:i right_has_reflectors:i "
            "exit_lane_fid:i! entry_lane_fid:i! lane_group_connector_fid:i! intersection_fid:i! "
            "traffic_light_stop_line_fids:t* speed_limit_mps:r*"
        ),
    ),
    Layer(
        "gen_lane_connectors_scaled_width_polygons",
        "POLYGON",
        _c(
            "baseline_path_fid:i from_edge_fid:i to_edge_fid:i lane_connector_fid:i! "
            "left_boundary_fid:i! right_boundary_fid:i!"
        ),
    ),
    Layer(
        "lane_groups_polygons",
        "POLYGON",
        _c("left_boundary_fid:i right_boundary_fid:i from_edge_fid:i to_edge_fid:i creator_id:t"),
    ),
    Layer(
        "lane_group_connectors",
        "POLYGON",
        _c(
            "left_boundary_fid:i right_boundary_fid:i from_edge_fid:i to_edge_fid:i creator_id:t "
            "from_lane_group_fid:i! to_lane_group_fid:i! intersection_fid:i!"
        ),
    ),
    Layer("intersections", "POLYGON", _c("intersection_type_fid:i is_mini:i creator_id:t")),
    Layer(
        "stop_polygons",
        "POLYGON",
        _c(
            "lane_group_fid:i lane_fids:t lane_connector_fids:t traffic_light_fids:t "
            "crosswalk_fids:t precedence_area_fids:t creator_id:t stop_polygon_type_fid:i!"
        ),
    ),
    Layer("crosswalks", "POLYGON", _c("intersection_fids:t lane_fids:t is_marked:i creator_id:t")),
    Layer("walkways", "POLYGON", _c("creator_id:t")),
    Layer("carpark_areas", "POLYGON", _c("heading:r creator_id:t")),
    Layer("generic_drivable_areas", "POLYGON", _c("creator_id:t")),
    Layer("road_segments", "POLYGON", _c("lane_group_fids:t")),
    Layer("traffic_lights", "POINT", _c("ori_mean_yaw:r lane_connector_fids:t creator_id:t")),
    Layer("dubins_nodes", "POINT", _c("radius:r heading:r creator_id:t")),
    Layer("meta", None, _c("key:t value:t")),
)
LAYERS_BY_NAME: dict[str, Layer] = {layer.name: layer for layer in LAYERS}

# stop_polygons.stop_polygon_type_fid -> StopLineType (nuplan/common/maps/maps_datatypes.py)
STOP_LINE_TYPES = {
    0: "PED_CROSSING",
    1: "STOP_SIGN",
    2: "TRAFFIC_LIGHT",
    3: "TURN_STOP",
    4: "YIELD",
    5: "UNKNOWN",
}
