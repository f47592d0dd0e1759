"""A tiny hand-made Las Vegas map with known answers, and helpers that break one thing in a copy.

Layout in local metres, east = +x, north = +y, offset by (X0, Y0) in UTM zone 11N (close to the
devkit's own Vegas test point). Traffic drives east; lane_index 0 is the left (north) lane.

    y=9..29  carpark 5200 (x 0..20)          walkway 5100 along y 7..9, x 0..220
    y=3.5..7 lane 1 (idx 0) --2000--> lane 3 (idx 0)
    y=0..3.5 lane 2 (idx 1) --2001--> lane 4 (idx 1)
                            `-2002--> lane 3 (diagonal)
             roadblock 1000 (x 0..100) | connector 1100 in intersection 3000 (x 100..120) |
             roadblock 1001 (x 120..220) | generic drivable area 5300 (x 220..230)

Stop line 4000 (traffic light, x 98..100) governs connectors 2000 and 2001; stop line 4001 is a
pedestrian crossing stop at x 113..114 before crosswalk 5000 (x 114..118).
"""

from __future__ import annotations

import json
import shutil
from contextlib import closing
from pathlib import Path

import numpy as np
import shapely

from tofg_data.nuplan.geopackage import connect_for_update
from tofg_data.nuplan.locations import LOCATIONS_BY_MAP_NAME, MAPS_JSON_NAME
from tofg_data.nuplan.map_layers import LAYERS_BY_NAME
from tofg_data.nuplan.map_writer import LayerData, write_maps_root

VEGAS = LOCATIONS_BY_MAP_NAME["us-nv-las-vegas-strip"]
X0, Y0 = 664_700.0, 3_999_600.0
LANE_WIDTH = 3.5
MPH30, MPH25 = 13.4112, 11.176

LANE_IDS = (1, 2, 3, 4)
CONNECTOR_IDS = (2000, 2001, 2002)
ROADBLOCK_IDS = (1000, 1001)
ROADBLOCK_CONNECTOR_IDS = (1100,)
INTERSECTION_ID = 3000
TRAFFIC_LIGHT_STOP_LINE = 4000
PED_STOP_LINE = 4001
DIAGONAL_LENGTH = float(np.hypot(20.0, 3.5))
DRIVABLE_AREA_M2 = 230.0 * 7.0 + 20.0 * 20.0


def box(x0: float, y0: float, x1: float, y1: float) -> shapely.Polygon:
    """A rectangle given in local metres."""
    return shapely.box(X0 + x0, Y0 + y0, X0 + x1, Y0 + y1)


def line(*xy: tuple[float, float]) -> shapely.LineString:
    """A polyline given in local metres."""
    return shapely.LineString([(X0 + x, Y0 + y) for x, y in xy])


def layer_data(layer: str, fid, geometry, /, **columns) -> LayerData:
    """LayerData with every column of the layer: those given, NULL for the rest."""
    spec = LAYERS_BY_NAME[layer]
    unknown = set(columns) - set(spec.column_names)
    if unknown:
        raise ValueError(f"{layer}: no column {sorted(unknown)[0]}")
    n = len(fid)
    cols = {c.name: columns.get(c.name, [None] * n) for c in spec.columns}
    return LayerData(np.asarray(fid, dtype=np.int64), np.asarray(geometry, dtype=object), cols)


def tiny_vegas_layers() -> dict[str, LayerData]:
    """The layers of the tiny Vegas map (UTM metres)."""
    diagonal = shapely.Polygon(
        [(X0 + 100, Y0 + 0), (X0 + 120, Y0 + 3.5), (X0 + 120, Y0 + 7), (X0 + 100, Y0 + 3.5)]
    )
    return {
        "lanes_polygons": layer_data(
            "lanes_polygons",
            LANE_IDS,
            [box(0, 3.5, 100, 7), box(0, 0, 100, 3.5), box(120, 3.5, 220, 7), box(120, 0, 220, 3.5)],
            lane_fid=list(LANE_IDS),
            lane_group_fid=[1000, 1000, 1001, 1001],
            lane_index=[0, 1, 0, 1],
            left_boundary_fid=[7000, 7001, 7003, 7004],
            right_boundary_fid=[7001, 7002, 7004, 7005],
            speed_limit_mps=np.array([MPH30, np.nan, MPH30, MPH25]),
            width=np.full(4, LANE_WIDTH),
            creator_id=["tiny"] * 4,
        ),
        "baseline_paths": layer_data(
            "baseline_paths",
            [8001, 8002, 8003, 8004, 8005, 8006, 8007],
            [
                line((0, 5.25), (100, 5.25)),
                line((0, 1.75), (100, 1.75)),
                line((120, 5.25), (220, 5.25)),
                line((120, 1.75), (220, 1.75)),
                line((100, 5.25), (120, 5.25)),
                line((100, 1.75), (120, 1.75)),
                line((100, 1.75), (120, 5.25)),
            ],
            lane_fid=[1, 2, 3, 4, None, None, None],
            lane_connector_fid=[None, None, None, None, 2000, 2001, 2002],
            path_type_fid=[0] * 7,
        ),
        "lane_connectors": layer_data(
            "lane_connectors",
            CONNECTOR_IDS,
            [line((100, 5.25), (120, 5.25)), line((100, 1.75), (120, 1.75)), line((100, 1.75), (120, 5.25))],
            exit_lane_fid=[1, 2, 2],
            entry_lane_fid=[3, 4, 3],
            exit_lane_group_fid=[1000] * 3,
            entry_lane_group_fid=[1001] * 3,
            lane_group_connector_fid=[1100] * 3,
            intersection_fid=[INTERSECTION_ID] * 3,
            traffic_light_stop_line_fids=["4000", "4000", ""],
            speed_limit_mps=[MPH30, MPH25, None],
            turn_type_fid=[0, 0, None],
        ),
        "gen_lane_connectors_scaled_width_polygons": layer_data(
            "gen_lane_connectors_scaled_width_polygons",
            [9000, 9001, 9002],
            [box(100, 3.5, 120, 7), box(100, 0, 120, 3.5), diagonal],
            lane_connector_fid=list(CONNECTOR_IDS),
            baseline_path_fid=[8005, 8006, 8007],
            left_boundary_fid=[7010, 7012, 7014],
            right_boundary_fid=[7011, 7013, 7015],
        ),
        "lane_groups_polygons": layer_data(
            "lane_groups_polygons",
            ROADBLOCK_IDS,
            [box(0, 0, 100, 7), box(120, 0, 220, 7)],
            left_boundary_fid=[7000, 7003],
            right_boundary_fid=[7002, 7005],
        ),
        "lane_group_connectors": layer_data(
            "lane_group_connectors",
            ROADBLOCK_CONNECTOR_IDS,
            [box(100, 0, 120, 7)],
            from_lane_group_fid=[1000],
            to_lane_group_fid=[1001],
            intersection_fid=[INTERSECTION_ID],
        ),
        "intersections": layer_data(
            "intersections", [INTERSECTION_ID], [box(100, 0, 120, 7)], intersection_type_fid=[1], is_mini=[0]
        ),
        "stop_polygons": layer_data(
            "stop_polygons",
            [TRAFFIC_LIGHT_STOP_LINE, PED_STOP_LINE],
            [box(98, 0, 100, 7), box(113, 0, 114, 7)],
            stop_polygon_type_fid=[2, 0],
            lane_group_fid=[1000, None],
            lane_connector_fids=["2000,2001", "2000,2001,2002"],
            crosswalk_fids=[None, "5000"],
        ),
        "crosswalks": layer_data(
            "crosswalks", [5000], [box(114, 0, 118, 7)], intersection_fids=["3000"], is_marked=[1]
        ),
        "walkways": layer_data("walkways", [5100], [box(0, 7, 220, 9)]),
        "carpark_areas": layer_data("carpark_areas", [5200], [box(0, 9, 20, 29)], heading=[0.0]),
        "generic_drivable_areas": layer_data("generic_drivable_areas", [5300], [box(220, 0, 230, 7)]),
        "road_segments": layer_data(
            "road_segments",
            [5400, 5401],
            [box(0, 0, 100, 7), box(120, 0, 220, 7)],
            lane_group_fids=["1000", "1001"],
        ),
        "traffic_lights": layer_data(
            "traffic_lights",
            [6000],
            [shapely.Point(X0 + 100, Y0 + 8)],
            ori_mean_yaw=[np.pi],
            lane_connector_fids=["2000,2001"],
        ),
        "boundaries": layer_data(
            "boundaries",
            [7000, 7001, 7002, 7003, 7004, 7005, 7010, 7011, 7012, 7013, 7014, 7015],
            [
                line((0, 7), (100, 7)),
                line((0, 3.5), (100, 3.5)),
                line((0, 0), (100, 0)),
                line((120, 7), (220, 7)),
                line((120, 3.5), (220, 3.5)),
                line((120, 0), (220, 0)),
                # the sides of the three connector polygons (virtual lines in the intersection)
                line((100, 7), (120, 7)),
                line((100, 3.5), (120, 3.5)),
                line((100, 3.5), (120, 3.5)),
                line((100, 0), (120, 0)),
                line((100, 3.5), (120, 7)),
                line((100, 0), (120, 3.5)),
            ],
            boundary_type_fid=[2, 0, 2, 2, 0, 2, 3, 3, 3, 3, 3, 3],
        ),
    }


def make_tiny_map_root(root: Path) -> Path:
    """Write a maps root whose Vegas map is the tiny map (the other three cities are empty)."""
    write_maps_root(root, {VEGAS.map_name: tiny_vegas_layers()})
    return root


# ---------------------------------------------------------------------------------------------
# bad input: each helper breaks one thing in a root (copy it first with copy_root)


def copy_root(src: Path, dst: Path) -> Path:
    """A copy of a maps root to break."""
    shutil.copytree(src, dst)
    return dst


def vegas_gpkg(root: Path) -> Path:
    """The Vegas GeoPackage of a maps root."""
    return root / VEGAS.map_name / VEGAS.map_version / "map.gpkg"


def execute(root: Path, sql: str, params: tuple = ()) -> None:
    """Run one SQL statement on the Vegas GeoPackage (R-tree trigger functions registered)."""
    with closing(connect_for_update(vegas_gpkg(root))) as con, con:
        con.execute(sql, params)


def drop_layer(root: Path, layer: str) -> None:
    execute(root, f'DROP TABLE "{layer}"')


def drop_column(root: Path, layer: str, column: str) -> None:
    execute(root, f'ALTER TABLE "{layer}" DROP COLUMN "{column}"')


def set_value(root: Path, layer: str, column: str, fid: int, value) -> None:
    execute(root, f'UPDATE "{layer}" SET "{column}" = ? WHERE fid = ?', (value, fid))


def set_null(root: Path, layer: str, column: str, fid: int) -> None:
    """NULL one value, after dropping the layer's NOT NULL constraints (a file written without them)."""
    with closing(connect_for_update(vegas_gpkg(root))) as con, con:
        con.execute("PRAGMA writable_schema = ON")
        con.execute(
            "UPDATE sqlite_master SET sql = replace(sql, ' NOT NULL', '') WHERE type = 'table' AND name = ?",
            (layer,),
        )
    set_value(root, layer, column, fid, None)


def duplicate_row(root: Path, layer: str, fid: int) -> None:
    """Insert a copy of a feature under a new fid."""
    with closing(connect_for_update(vegas_gpkg(root))) as con, con:
        con.execute(f'CREATE TEMP TABLE dup AS SELECT * FROM "{layer}" WHERE fid = ?', (fid,))
        con.execute("UPDATE dup SET fid = NULL")
        con.execute(f'INSERT INTO "{layer}" SELECT * FROM dup')


def set_geometry_blob(root: Path, layer: str, fid: int, blob: bytes) -> None:
    set_value(root, layer, "geom", fid, blob)


def geometry_blob(root: Path, layer: str, fid: int) -> bytes:
    with closing(connect_for_update(vegas_gpkg(root))) as con:
        return con.execute(f'SELECT geom FROM "{layer}" WHERE fid = ?', (fid,)).fetchone()[0]


def set_srs(root: Path, layer: str, srs_id: int) -> None:
    execute(root, "UPDATE gpkg_geometry_columns SET srs_id = ? WHERE table_name = ?", (srs_id, layer))


def delete_meta(root: Path, key: str) -> None:
    execute(root, "DELETE FROM meta WHERE key = ?", (key,))


def edit_json(root: Path, edit) -> None:
    """Rewrite the maps JSON through ``edit(listing) -> listing``."""
    path = root / MAPS_JSON_NAME
    path.write_text(json.dumps(edit(json.loads(path.read_text()))))
