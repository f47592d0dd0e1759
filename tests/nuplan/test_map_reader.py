"""Map reader: exact results on the tiny map, and one error per kind of broken input."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.nuplan import map_fixtures as fx
from tests.nuplan.map_fixtures import VEGAS, X0, Y0, box, layer_data
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.geopackage import encode_gpb
from tofg_data.nuplan.locations import MAPS_JSON_NAME
from tofg_data.nuplan.map_reader import read_map
from tofg_data.nuplan.map_writer import write_map_gpkg
from tofg_data.nuplan.projection import project_geometries

MM = 1e-3


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    return fx.make_tiny_map_root(tmp_path_factory.mktemp("tiny") / "maps")


@pytest.fixture(scope="module")
def tiny(tiny_root):
    return read_map(tiny_root, VEGAS.map_name)


@pytest.fixture
def broken(tiny_root, tmp_path) -> Path:
    """A private copy of the tiny root, for one test to break."""
    return fx.copy_root(tiny_root, tmp_path / "maps")


# --------------------------------------------------------------------------- the tiny map


def test_map_identity(tiny, tiny_root):
    assert (tiny.map_name, tiny.version, tiny.epsg) == ("us-nv-las-vegas-strip", "9.15.1915", 32611)
    assert tiny.path == fx.vegas_gpkg(tiny_root)


def test_lane_table_columns(tiny):
    lanes = tiny.lanes
    assert lanes.id.tolist() == [1, 2, 3, 4, 2000, 2001, 2002]
    assert lanes.is_connector.tolist() == [False] * 4 + [True] * 3
    assert lanes.roadblock_id.tolist() == [1000, 1000, 1001, 1001, 1100, 1100, 1100]
    assert lanes.lane_index.tolist() == [0, 1, 0, 1, -1, -1, -1]
    assert lanes.left_id.tolist() == [-1, 1, -1, 3, -1, -1, -1]
    assert lanes.right_id.tolist() == [2, -1, 4, -1, -1, -1, -1]
    assert lanes.intersection_id.tolist() == [-1] * 4 + [3000] * 3
    assert lanes.turn_type_fid.tolist() == [-1] * 4 + [0, 0, -1]
    np.testing.assert_array_equal(
        lanes.speed_limit_mps, [fx.MPH30, np.nan, fx.MPH30, fx.MPH25, fx.MPH30, fx.MPH25, np.nan]
    )
    for array in (lanes.id, lanes.roadblock_id, lanes.lane_index, lanes.succ_index, lanes.stop_line_ids):
        assert array.dtype == np.int64


def test_traffic_light_stop_lines(tiny):
    lanes = tiny.lanes
    assert lanes.has_traffic_light.tolist() == [False] * 4 + [True, True, False]
    assert lanes.stop_line_indptr.tolist() == [0, 0, 0, 0, 0, 1, 2, 2]
    assert lanes.stop_lines_of(4).tolist() == [4000]
    assert lanes.stop_lines_of(6).tolist() == []


def test_topology(tiny):
    lanes = tiny.lanes
    succ = {int(lanes.id[r]): lanes.id[lanes.successors(r)].tolist() for r in range(len(lanes))}
    pred = {int(lanes.id[r]): lanes.id[lanes.predecessors(r)].tolist() for r in range(len(lanes))}
    assert succ == {1: [2000], 2: [2001, 2002], 3: [], 4: [], 2000: [3], 2001: [4], 2002: [3]}
    assert pred == {1: [], 2: [], 3: [2000, 2002], 4: [2001], 2000: [1], 2001: [2], 2002: [2]}
    assert lanes.succ_indptr.tolist() == [0, 1, 3, 3, 3, 4, 5, 6]


def test_lengths_widths_and_directions(tiny):
    lanes = tiny.lanes
    np.testing.assert_allclose(lanes.length_m, [100, 100, 100, 100, 20, 20, fx.DIAGONAL_LENGTH], atol=MM)
    np.testing.assert_allclose(lanes.width_m, [3.5] * 6 + [70.0 / fx.DIAGONAL_LENGTH], atol=MM)
    start = shapely.get_point(lanes.centerline, 0)
    end = shapely.get_point(lanes.centerline, -1)
    assert np.all(shapely.get_x(end) > shapely.get_x(start))  # driving east
    np.testing.assert_allclose(shapely.bounds(lanes.polygon[0]), [X0, Y0 + 3.5, X0 + 100, Y0 + 7], atol=MM)
    assert shapely.get_y(start).tolist() == pytest.approx(
        [Y0 + 5.25, Y0 + 1.75, Y0 + 5.25, Y0 + 1.75, Y0 + 5.25, Y0 + 1.75, Y0 + 1.75], abs=MM
    )


def test_row_of(tiny):
    assert tiny.lanes.row_of([2002, 1, 4]).tolist() == [6, 0, 3]
    assert tiny.lanes.row_of(np.array([[3, 2000]])).tolist() == [[2, 4]]
    assert tiny.lanes.row_of([1, 77], default=-1).tolist() == [0, -1]
    with pytest.raises(KeyError, match="77"):
        tiny.lanes.row_of([1, 77])
    assert tiny.roadblocks.row_of([1100, 1000]).tolist() == [2, 0]
    assert tiny.stop_lines.row_of([4001]).tolist() == [1]


def test_roadblocks(tiny):
    rb = tiny.roadblocks
    assert rb.id.tolist() == [1000, 1001, 1100]
    assert rb.is_connector.tolist() == [False, False, True]
    assert rb.intersection_id.tolist() == [-1, -1, 3000]
    assert [tiny.lanes.id[rb.lanes_of(r)].tolist() for r in range(3)] == [[1, 2], [3, 4], [2000, 2001, 2002]]
    assert [rb.id[rb.successors(r)].tolist() for r in range(3)] == [[1100], [], [1001]]
    assert [rb.id[rb.predecessors(r)].tolist() for r in range(3)] == [[], [1100], [1000]]
    assert rb.polygon[2].area == pytest.approx(140.0, abs=MM)


def test_plain_layers(tiny):
    assert tiny.stop_lines.id.tolist() == [4000, 4001]
    assert tiny.stop_lines.type_id.tolist() == [2, 0]
    assert tiny.stop_lines.type_name.tolist() == ["TRAFFIC_LIGHT", "PED_CROSSING"]
    assert (tiny.intersections.id.tolist(), tiny.intersections.type_id.tolist()) == ([3000], [1])
    assert tiny.boundaries.type_id.tolist() == [2, 0, 2, 2, 0, 2, 3, 3, 3, 3, 3, 3]
    assert tiny.crosswalks.type_id.tolist() == [-1]
    assert [
        len(t) for t in (tiny.walkways, tiny.carpark_areas, tiny.generic_drivable_areas, tiny.road_segments)
    ] == [1, 1, 1, 2]
    light = tiny.traffic_lights.geometry[0]
    assert (light.x, light.y) == pytest.approx((X0 + 100, Y0 + 8), abs=MM)
    assert tiny.crosswalks.geometry[0].area == pytest.approx(28.0, abs=MM)


def test_drivable_area(tiny):
    area = tiny.drivable_area
    assert area.area == pytest.approx(fx.DRIVABLE_AREA_M2, abs=MM)
    assert area.covers(shapely.Point(X0 + 110, Y0 + 3))  # the intersection
    assert not area.covers(shapely.Point(X0 + 50, Y0 + 8))  # the walkway


def test_lanes_containing(tiny):
    points = np.array([[X0 + 50, Y0 + 5], [X0 + 110, Y0 + 3], [X0 + 500, Y0 + 500], [X0 + 150, Y0 + 1]])
    point_index, lane_row = tiny.lanes_containing(points)
    assert point_index.tolist() == [0, 1, 1, 3]
    assert tiny.lanes.id[lane_row].tolist() == [1, 2001, 2002, 4]
    same = tiny.lanes_containing(shapely.points(points))
    assert [a.tolist() for a in same] == [point_index.tolist(), lane_row.tolist()]


def test_empty_city_reads_as_empty_tables(tiny_root):
    boston = read_map(tiny_root, "us-ma-boston")
    assert boston.epsg == 32619
    assert len(boston.lanes) == 0 and len(boston.roadblocks) == 0
    assert boston.lanes.succ_indptr.tolist() == [0]
    assert boston.drivable_area.is_empty
    assert [a.tolist() for a in boston.lanes_containing(np.array([[0.0, 0.0]]))] == [[], []]


def test_optional_column_may_be_absent(broken):
    fx.drop_column(broken, "lane_connectors", "turn_type_fid")
    assert read_map(broken, VEGAS.map_name).lanes.turn_type_fid.tolist() == [-1] * 7


def test_srs_defined_by_wkt_only(broken):
    fx.execute(
        broken,
        "UPDATE gpkg_spatial_ref_sys SET organization = 'NONE', organization_coordsys_id = 0 "
        "WHERE srs_id = 4326",
    )
    assert len(read_map(broken, VEGAS.map_name).lanes) == 7


def test_z_and_multipolygon_lanes_are_read(tmp_path):
    layers = fx.tiny_vegas_layers()
    lanes = layers["lanes_polygons"]
    polygons = [shapely.force_3d(p, 606.0) for p in lanes.geometry]
    polygons[1] = shapely.MultiPolygon([box(0, 0, 50, 3.5), box(50, 0, 100, 3.5)])
    lanes.geometry = np.array(polygons, dtype=object)
    fx.write_maps_root(tmp_path, {VEGAS.map_name: layers})
    m = read_map(tmp_path, VEGAS.map_name)
    assert m.lanes.polygon[0].has_z and m.lanes.polygon[1].geom_type == "MultiPolygon"
    assert m.lanes.width_m[:2] == pytest.approx([3.5, 3.5], abs=MM)


# --------------------------------------------------------------------------- bad input


def expect_error(
    root: Path, *, path: Path, reason: str, table=None, column=None, row=None
) -> NuPlanFormatError:
    with pytest.raises(NuPlanFormatError) as info:
        read_map(root, VEGAS.map_name)
    err = info.value
    assert err.path == str(path)
    assert (err.table, err.column, err.row) == (table, column, row)
    assert reason in err.reason
    assert str(path) in str(err)
    return err


def test_json_missing(broken):
    (broken / MAPS_JSON_NAME).unlink()
    expect_error(broken, path=broken / MAPS_JSON_NAME, reason="maps JSON missing")


def test_json_unreadable(broken):
    (broken / MAPS_JSON_NAME).write_text("{not json")
    expect_error(broken, path=broken / MAPS_JSON_NAME, reason="not a readable JSON file")


def test_json_without_the_map(broken):
    fx.edit_json(broken, lambda d: {k: v for k, v in d.items() if k != VEGAS.map_name})
    expect_error(broken, path=broken / MAPS_JSON_NAME, reason="map 'us-nv-las-vegas-strip' is not listed")


def test_json_without_version(broken):
    fx.edit_json(broken, lambda d: {**d, VEGAS.map_name: {"layers": {}}})
    expect_error(broken, path=broken / MAPS_JSON_NAME, reason="has no string 'version'")


def test_json_version_cannot_leave_the_root(broken):
    fx.edit_json(broken, lambda d: {**d, VEGAS.map_name: {"version": "../../etc"}})
    expect_error(broken, path=broken / MAPS_JSON_NAME, reason="'../../etc' is not a plain folder name")


def test_gpkg_missing(broken):
    fx.vegas_gpkg(broken).unlink()
    expect_error(broken, path=fx.vegas_gpkg(broken), reason="map file missing")


def test_gpkg_not_a_database(broken):
    fx.vegas_gpkg(broken).write_bytes(b"this is not sqlite" * 100)
    expect_error(broken, path=fx.vegas_gpkg(broken), reason="not a readable GeoPackage")


@pytest.mark.parametrize(
    "layer",
    [
        "meta",
        "lanes_polygons",
        "baseline_paths",
        "lane_connectors",
        "gen_lane_connectors_scaled_width_polygons",
        "lane_groups_polygons",
        "lane_group_connectors",
        "stop_polygons",
    ],
)
def test_layer_missing(broken, layer):
    fx.drop_layer(broken, layer)
    expect_error(broken, path=fx.vegas_gpkg(broken), reason="layer missing", table=layer)


@pytest.mark.parametrize("layer", ["intersections", "crosswalks", "walkways", "carpark_areas",
                                   "generic_drivable_areas", "road_segments", "traffic_lights", "boundaries"])
def test_a_layer_no_stage_uses_may_be_missing(broken, layer):
    """Issue 16 case 8: the devkit reads a map without these; so do we (the layer reads as empty;
    each is a NuPlanMap field of the same name)."""
    fx.drop_layer(broken, layer)
    m = read_map(broken, "us-nv-las-vegas-strip")
    assert len(getattr(m, layer).id) == 0 and len(m.lanes.id) > 0


def test_a_column_no_stage_uses_may_be_missing(broken):
    fx.drop_column(broken, "lanes_polygons", "right_boundary_fid")
    fx.drop_column(broken, "boundaries", "boundary_type_fid")
    m = read_map(broken, "us-nv-las-vegas-strip")
    assert len(m.lanes.id) > 0 and (m.boundaries.type_id == -1).all()


@pytest.mark.parametrize(
    "layer, column",
    [
        ("lanes_polygons", "lane_group_fid"),
        ("lanes_polygons", "speed_limit_mps"),
        ("baseline_paths", "lane_connector_fid"),
        ("lane_connectors", "traffic_light_stop_line_fids"),
        ("lane_group_connectors", "to_lane_group_fid"),
        ("stop_polygons", "stop_polygon_type_fid"),
        ("meta", "key"),
    ],
)
def test_column_missing(broken, layer, column):
    fx.drop_column(broken, layer, column)
    expect_error(broken, path=fx.vegas_gpkg(broken), reason="column missing", table=layer, column=column)


def test_fid_column_missing(broken):
    fx.execute(broken, "ALTER TABLE walkways RENAME COLUMN fid TO id")
    expect_error(broken, path=fx.vegas_gpkg(broken), reason="column missing", table="walkways", column="fid")


@pytest.mark.parametrize(
    "layer, column, fid",
    [
        ("lanes_polygons", "lane_index", 2),
        ("lanes_polygons", "left_boundary_fid", 3),  # checked although the reader does not use it
        ("lane_connectors", "entry_lane_fid", 2001),
        ("lane_group_connectors", "intersection_fid", 1100),
        ("stop_polygons", "stop_polygon_type_fid", 4001),
    ],
)
def test_null_id(broken, layer, column, fid):
    fx.set_null(broken, layer, column, fid)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="NULL where an integer is required in every row",
        table=layer,
        column=column,
        row=fid,
    )


@pytest.mark.parametrize(
    "layer, column, fid, value, reason",
    [
        (
            "lanes_polygons",
            "lane_group_fid",
            1,
            "r1000",
            "text value where an integer (NOT NULL) is required",
        ),
        ("lanes_polygons", "lane_index", 4, 1.5, "real value where an integer (NOT NULL) is required"),
        ("baseline_paths", "lane_fid", 8002, "lane 2", "text value where an integer or NULL is required"),
        ("lanes_polygons", "speed_limit_mps", 1, "fast", "text value where a number or NULL is required"),
    ],
)
def test_wrong_storage_class(broken, layer, column, fid, value, reason):
    fx.set_value(broken, layer, column, fid, value)
    expect_error(broken, path=fx.vegas_gpkg(broken), reason=reason, table=layer, column=column, row=fid)


def test_null_stop_line_list(broken):
    fx.set_value(broken, "lane_connectors", "traffic_light_stop_line_fids", 2002, None)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="NULL where a string is required",
        table="lane_connectors",
        column="traffic_light_stop_line_fids",
        row=2002,
    )


def test_lane_fid_differs_from_fid(broken):
    fx.set_value(broken, "lanes_polygons", "lane_fid", 2, 99)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="lane_fid 99 differs from fid",
        table="lanes_polygons",
        column="lane_fid",
        row=2,
    )


def test_negative_fid(broken):
    fx.set_value(broken, "walkways", "fid", 5100, -5)
    expect_error(
        broken, path=fx.vegas_gpkg(broken), reason="negative fid", table="walkways", column="fid", row=-5
    )


def test_wrong_magic(broken):
    blob = fx.geometry_blob(broken, "lanes_polygons", 3)
    fx.set_geometry_blob(broken, "lanes_polygons", 3, b"XX" + blob[2:])
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="bad GeoPackage geometry magic b'XX'",
        table="lanes_polygons",
        column="geom",
        row=3,
    )


def test_truncated_blob(broken):
    blob = fx.geometry_blob(broken, "stop_polygons", 4001)
    fx.set_geometry_blob(broken, "stop_polygons", 4001, blob[:-10])
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="invalid WKB",
        table="stop_polygons",
        column="geom",
        row=4001,
    )


def test_null_lane_geometry(broken):
    fx.set_geometry_blob(broken, "gen_lane_connectors_scaled_width_polygons", 9001, None)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="geometry is NULL",
        table="gen_lane_connectors_scaled_width_polygons",
        column="geom",
        row=9001,
    )


def test_baseline_path_must_be_a_linestring(broken):
    multi = shapely.MultiLineString([[(X0, Y0), (X0 + 50, Y0)], [(X0 + 50, Y0), (X0 + 100, Y0)]])
    lonlat = project_geometries(np.array([multi], dtype=object), VEGAS.epsg, 4326)
    fx.set_geometry_blob(broken, "baseline_paths", 8002, encode_gpb(lonlat)[0])
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="baseline path is a MultiLineString",
        table="baseline_paths",
        row=8002,
    )


@pytest.mark.parametrize("srs_id", [-1, 0])
def test_undefined_srs(broken, srs_id):
    fx.set_srs(broken, "lanes_polygons", srs_id)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason=f"srs_id {srs_id} is not a defined geographic CRS",
        table="lanes_polygons",
        column="srs_id",
    )


def test_srs_not_in_table(broken):
    fx.set_srs(broken, "walkways", 32611)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="srs_id 32611 not in gpkg_spatial_ref_sys",
        table="walkways",
        column="srs_id",
    )


def test_srs_projected_is_refused(broken):
    fx.execute(broken, "INSERT INTO gpkg_spatial_ref_sys VALUES ('UTM 11N', 32611, 'EPSG', 32611, 'x', NULL)")
    fx.set_srs(broken, "walkways", 32611)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="srs_id 32611 is not a defined geographic CRS",
        table="walkways",
        column="srs_id",
    )


def test_layer_without_geometry_columns_row(broken):
    fx.execute(broken, "DELETE FROM gpkg_geometry_columns WHERE table_name = 'crosswalks'")
    expect_error(
        broken, path=fx.vegas_gpkg(broken), reason="no gpkg_geometry_columns row", table="crosswalks"
    )


def test_geometry_columns_table_missing(broken):
    fx.execute(broken, "DROP TABLE gpkg_geometry_columns")
    expect_error(
        broken, path=fx.vegas_gpkg(broken), reason="metadata table missing", table="gpkg_geometry_columns"
    )


def test_meta_row_missing(broken):
    fx.delete_meta(broken, "projectedCoordSystem")
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="no row with key 'projectedCoordSystem'",
        table="meta",
        column="key",
    )


@pytest.mark.parametrize("value", ["utm please", "epsg:4326"])
def test_meta_value_not_projected(broken, value):
    fx.execute(broken, "UPDATE meta SET value = ? WHERE key = 'projectedCoordSystem'", (value,))
    expect_error(
        broken, path=fx.vegas_gpkg(broken), reason="is not a projected CRS", table="meta", column="value"
    )


@pytest.mark.parametrize(
    "layer, column, fid, value, target",
    [
        ("lane_connectors", "exit_lane_fid", 2001, 99, "lanes_polygons"),
        ("lane_connectors", "entry_lane_fid", 2000, 2002, "lanes_polygons"),
        ("lanes_polygons", "lane_group_fid", 3, 1100, "lane_groups_polygons"),
        ("lane_connectors", "lane_group_connector_fid", 2002, 1000, "lane_group_connectors"),
        ("lane_group_connectors", "from_lane_group_fid", 1100, 7, "lane_groups_polygons"),
        ("lane_group_connectors", "to_lane_group_fid", 1100, 8, "lane_groups_polygons"),
    ],
)
def test_dangling_reference(broken, layer, column, fid, value, target):
    fx.set_value(broken, layer, column, fid, value)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason=f"{value} is not a fid of {target}",
        table=layer,
        column=column,
        row=fid,
    )


def test_dangling_stop_line(broken):
    fx.set_value(broken, "lane_connectors", "traffic_light_stop_line_fids", 2001, "4000, 4999")
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="stop line 4999 is not a fid of stop_polygons",
        table="lane_connectors",
        column="traffic_light_stop_line_fids",
        row=2001,
    )


def test_garbage_stop_line_list(broken):
    fx.set_value(broken, "lane_connectors", "traffic_light_stop_line_fids", 2000, "40a0")
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="'40a0' is not an integer id",
        table="lane_connectors",
        column="traffic_light_stop_line_fids",
        row=2000,
    )


def test_several_stop_lines_are_listed(broken):
    fx.set_value(broken, "lane_connectors", "traffic_light_stop_line_fids", 2002, "4001,4000")
    lanes = read_map(broken, VEGAS.map_name).lanes
    assert lanes.stop_lines_of(6).tolist() == [4000, 4001]
    assert lanes.has_traffic_light.tolist()[4:] == [True, True, True]


def test_unknown_stop_line_type(broken):
    fx.set_value(broken, "stop_polygons", "stop_polygon_type_fid", 4001, 9)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="unknown stop line type 9",
        table="stop_polygons",
        column="stop_polygon_type_fid",
        row=4001,
    )


def test_duplicate_baseline_path(broken):
    fx.duplicate_row(broken, "baseline_paths", 8001)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="lanes_polygons 1 has 2 baseline_paths rows",
        table="baseline_paths",
        column="lane_fid",
        row=8008,
    )


def test_lane_without_baseline_path(broken):
    fx.execute(broken, "DELETE FROM baseline_paths WHERE fid = 8003")
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="no baseline_paths row has lane_fid = 3",
        table="lanes_polygons",
        row=3,
    )


def test_connector_without_baseline_path(broken):
    fx.execute(broken, "DELETE FROM baseline_paths WHERE fid = 8007")
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="no baseline_paths row has lane_connector_fid = 2002",
        table="lane_connectors",
        row=2002,
    )


def test_connector_without_polygon(broken):
    fx.execute(broken, "DELETE FROM gen_lane_connectors_scaled_width_polygons WHERE fid = 9001")
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="no gen_lane_connectors_scaled_width_polygons row has lane_connector_fid = 2001",
        table="lane_connectors",
        row=2001,
    )


def test_lane_and_connector_ids_overlap(broken):
    fx.set_value(broken, "lane_connectors", "fid", 2002, 4)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="fid also used in lanes_polygons",
        table="lane_connectors",
        column="fid",
        row=4,
    )


def test_roadblock_ids_overlap(broken):
    fx.set_value(broken, "lane_group_connectors", "fid", 1100, 1001)
    expect_error(
        broken,
        path=fx.vegas_gpkg(broken),
        reason="fid also used in lane_groups_polygons",
        table="lane_group_connectors",
        column="fid",
        row=1001,
    )


def test_repeated_lane_index_resolves_to_lowest_id(tmp_path):
    layers = fx.tiny_vegas_layers()
    extra = layer_data(
        "lanes_polygons",
        [1, 2, 3, 4, 5],
        list(layers["lanes_polygons"].geometry) + [box(0, 0, 100, 3.5)],
        lane_fid=[1, 2, 3, 4, 5],
        lane_group_fid=[1000, 1000, 1001, 1001, 1000],
        lane_index=[0, 1, 0, 1, 1],
        left_boundary_fid=[0] * 5,
        right_boundary_fid=[0] * 5,
        speed_limit_mps=[None] * 5,
    )
    layers["lanes_polygons"] = extra
    layers["baseline_paths"] = layer_data(
        "baseline_paths",
        [8001, 8002, 8003, 8004, 8005, 8006, 8007, 8008],
        list(layers["baseline_paths"].geometry) + [fx.line((0, 1.0), (100, 1.0))],
        lane_fid=[1, 2, 3, 4, None, None, None, 5],
        lane_connector_fid=[None] * 4 + [2000, 2001, 2002, None],
    )
    write_map_gpkg(tmp_path / "map.gpkg", VEGAS, layers)
    fx.make_tiny_map_root(tmp_path / "maps")
    (tmp_path / "map.gpkg").replace(fx.vegas_gpkg(tmp_path / "maps"))
    lanes = read_map(tmp_path / "maps", VEGAS.map_name).lanes
    assert lanes.right_id[:5].tolist() == [2, -1, 4, -1, -1]
    assert lanes.left_id[:5].tolist() == [-1, 1, -1, 3, 1]


# --------------------------------------------------------------------------- random networks


@st.composite
def networks(draw):
    """Roadblocks in a row, 1-3 lanes each (lane_index in random order), random connectors between
    lanes of consecutive roadblocks."""
    n_rb = draw(st.integers(1, 4))
    lanes = []  # (lane id, roadblock index, lane_index)
    for r in range(n_rb):
        k = draw(st.integers(1, 3))
        order = draw(st.permutations(range(k)))
        lanes += [(10 * (r + 1) + j, r, order[j]) for j in range(k)]
    pairs = [(a[0], b[0]) for a in lanes for b in lanes if b[1] == a[1] + 1]
    connectors = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=6)) if pairs else []
    return n_rb, lanes, connectors


def _network_layers(n_rb, lanes, connectors):
    lane_ids = [lane for lane, _, _ in lanes]
    rb_of = {lane: r for lane, r, _ in lanes}
    idx_of = {lane: i for lane, _, i in lanes}

    def lane_box(lane):
        x, y = 120.0 * rb_of[lane], 3.5 * idx_of[lane]
        return box(x, -y - 3.5, x + 100, -y)

    conn_ids = list(range(500, 500 + len(connectors)))
    n_c = len(connectors)
    conn_lines = [fx.line((120.0 * rb_of[a] + 100, 0), (120.0 * rb_of[b], 1)) for a, b in connectors]
    return {
        "lanes_polygons": layer_data(
            "lanes_polygons",
            lane_ids,
            [lane_box(lane) for lane in lane_ids],
            lane_fid=lane_ids,
            lane_group_fid=[1000 + rb_of[lane] for lane in lane_ids],
            lane_index=[idx_of[lane] for lane in lane_ids],
            left_boundary_fid=[0] * len(lane_ids),
            right_boundary_fid=[0] * len(lane_ids),
        ),
        "baseline_paths": layer_data(
            "baseline_paths",
            list(range(800, 800 + len(lane_ids) + n_c)),
            [shapely.LineString(lane_box(lane).exterior.coords[:2]) for lane in lane_ids] + conn_lines,
            lane_fid=lane_ids + [None] * n_c,
            lane_connector_fid=[None] * len(lane_ids) + conn_ids,
        ),
        "lane_connectors": layer_data(
            "lane_connectors",
            conn_ids,
            conn_lines,
            exit_lane_fid=[a for a, _ in connectors],
            entry_lane_fid=[b for _, b in connectors],
            lane_group_connector_fid=[2000 + rb_of[a] for a, _ in connectors],
            intersection_fid=[0] * n_c,
            traffic_light_stop_line_fids=[""] * n_c,
        ),
        "gen_lane_connectors_scaled_width_polygons": layer_data(
            "gen_lane_connectors_scaled_width_polygons",
            list(range(900, 900 + n_c)),
            [g.buffer(1.0) for g in conn_lines],
            lane_connector_fid=conn_ids,
            left_boundary_fid=[0] * n_c,
            right_boundary_fid=[0] * n_c,
        ),
        "lane_groups_polygons": layer_data(
            "lane_groups_polygons",
            [1000 + r for r in range(n_rb)],
            [box(120.0 * r, -11, 120.0 * r + 100, 0) for r in range(n_rb)],
        ),
        "lane_group_connectors": layer_data(
            "lane_group_connectors",
            [2000 + r for r in range(n_rb - 1)],
            [box(120.0 * r + 100, -11, 120.0 * r + 120, 0) for r in range(n_rb - 1)],
            from_lane_group_fid=[1000 + r for r in range(n_rb - 1)],
            to_lane_group_fid=[1001 + r for r in range(n_rb - 1)],
            intersection_fid=[0] * (n_rb - 1),
        ),
    }


@settings(max_examples=20, deadline=None)
@given(networks())
def test_random_network_topology_matches_brute_force(tiny_root, network):
    n_rb, lanes, connectors = network
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        shutil.copy(tiny_root / MAPS_JSON_NAME, root / MAPS_JSON_NAME)
        gpkg = fx.vegas_gpkg(root)
        gpkg.parent.mkdir(parents=True)
        write_map_gpkg(gpkg, VEGAS, _network_layers(n_rb, lanes, connectors))
        m = read_map(root, VEGAS.map_name)
    t = m.lanes
    conn_ids = list(range(500, 500 + len(connectors)))
    exits = dict(zip(conn_ids, (a for a, _ in connectors)))
    entries = dict(zip(conn_ids, (b for _, b in connectors)))
    slot = {(r, i): lane for lane, r, i in lanes}
    for row, lid in enumerate(t.id.tolist()):
        succ = sorted(t.id[t.successors(row)].tolist())
        pred = sorted(t.id[t.predecessors(row)].tolist())
        if lid in exits:
            assert (succ, pred) == ([entries[lid]], [exits[lid]])
            continue
        assert succ == sorted(c for c, a in exits.items() if a == lid)
        assert pred == sorted(c for c, b in entries.items() if b == lid)
        (r, i) = next((r, i) for lane, r, i in lanes if lane == lid)
        assert t.left_id[row] == slot.get((r, i - 1), -1)
        assert t.right_id[row] == slot.get((r, i + 1), -1)
    rb = m.roadblocks
    for row in range(n_rb):
        in_rb = sorted((i, lane) for lane, r, i in lanes if r == row)
        assert t.id[rb.lanes_of(row)].tolist() == [lane for _, lane in in_rb]
