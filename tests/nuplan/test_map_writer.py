"""Map GeoPackage writer and maps root layout."""

from __future__ import annotations

import json
import sqlite3
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.nuplan.map_fixtures import VEGAS, X0, Y0, box, layer_data, make_tiny_map_root, tiny_vegas_layers
from tofg_data.nuplan.geopackage import decode_gpb
from tofg_data.nuplan.locations import LOCATIONS, LOCATIONS_BY_MAP_NAME, MAPS_JSON_NAME
from tofg_data.nuplan.map_layers import LAYERS
from tofg_data.nuplan.map_writer import LayerData, write_map_gpkg, write_maps_root
from tofg_data.nuplan.projection import lonlat_to_utm


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return make_tiny_map_root(tmp_path_factory.mktemp("maps"))


def _query(path: Path, sql: str, params: tuple = ()) -> list[tuple]:
    with closing(sqlite3.connect(path)) as con:
        return con.execute(sql, params).fetchall()


def _gpkg(root: Path, map_name: str) -> Path:
    loc = LOCATIONS_BY_MAP_NAME[map_name]
    return root / loc.map_name / loc.map_version / "map.gpkg"


def test_json_lists_all_four_locations(root):
    text = (root / MAPS_JSON_NAME).read_text()
    assert json.loads(text) == {
        "sg-one-north": {"version": "9.17.1964", "layers": {}},
        "us-ma-boston": {"version": "9.12.1817", "layers": {}},
        "us-nv-las-vegas-strip": {"version": "9.15.1915", "layers": {}},
        "us-pa-pittsburgh-hazelwood": {"version": "9.17.1937", "layers": {}},
    }
    assert text == json.dumps(json.loads(text), sort_keys=True, indent=2) + "\n"


@pytest.mark.parametrize("loc", LOCATIONS, ids=lambda loc: loc.map_name)
def test_every_city_has_every_layer_and_meta(root, loc):
    gpkg = _gpkg(root, loc.map_name)
    tables = {r[0] for r in _query(gpkg, "SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {layer.name for layer in LAYERS} <= tables
    contents = dict(_query(gpkg, "SELECT table_name, data_type FROM gpkg_contents"))
    assert contents == {
        layer.name: "attributes" if layer.geometry_type is None else "features" for layer in LAYERS
    }
    geometry_columns = _query(
        gpkg, "SELECT table_name, column_name, geometry_type_name, srs_id, z, m FROM gpkg_geometry_columns"
    )
    assert geometry_columns == [
        (la.name, "geom", la.geometry_type, 4326, 0, 0) for la in LAYERS if la.geometry_type
    ]
    assert _query(gpkg, "SELECT key, value FROM meta ORDER BY fid") == [
        ("projectedCoordSystem", f"epsg:{loc.epsg}"),
        ("geographicCoordSystem", "epsg:4326"),
    ]


def test_other_cities_are_empty(root):
    for name in ("us-ma-boston", "sg-one-north", "us-pa-pittsburgh-hazelwood"):
        assert _query(_gpkg(root, name), "SELECT COUNT(*) FROM lanes_polygons") == [(0,)]


def test_columns_types_and_not_null_follow_map_layers(root):
    gpkg = _gpkg(root, VEGAS.map_name)
    for layer in LAYERS:
        info = _query(gpkg, f'PRAGMA table_info("{layer.name}")')  # cid, name, type, notnull, dflt, pk
        expected = [("fid", "INTEGER", 1, 1)]
        if layer.geometry_type:
            expected.append(("geom", layer.geometry_type, 0, 0))
        expected += [(c.name, c.sql_type, int(c.not_null), 0) for c in layer.columns]
        assert [(r[1], r[2], r[3], r[5]) for r in info] == expected, layer.name


def test_geometry_is_stored_in_lon_lat_and_projects_back(root):
    gpkg = _gpkg(root, VEGAS.map_name)
    fids, blobs = zip(*_query(gpkg, "SELECT fid, geom FROM lanes_polygons ORDER BY fid"))
    geoms = decode_gpb(blobs, path=gpkg, layer="lanes_polygons", column="geom", fids=fids)
    lon, lat = shapely.get_coordinates(geoms).T
    assert np.all(np.abs(lon) <= 180) and np.all((lat > 36) & (lat < 36.3))
    x, y = lonlat_to_utm(lon, lat, VEGAS.epsg)
    expected = shapely.get_coordinates(tiny_vegas_layers()["lanes_polygons"].geometry)
    np.testing.assert_allclose(np.column_stack([x, y]), expected, atol=1e-6)


def test_values_nan_becomes_null(root):
    gpkg = _gpkg(root, VEGAS.map_name)
    assert _query(
        gpkg, "SELECT fid, lane_fid, lane_group_fid, lane_index, speed_limit_mps, name FROM lanes_polygons"
    ) == [
        (1, 1, 1000, 0, 13.4112, None),
        (2, 2, 1000, 1, None, None),
        (3, 3, 1001, 0, 13.4112, None),
        (4, 4, 1001, 1, 11.176, None),
    ]
    assert _query(
        gpkg,
        "SELECT fid, typeof(lane_fid), typeof(lane_connector_fid) FROM baseline_paths "
        "WHERE fid IN (8001, 8005)",
    ) == [
        (8001, "integer", "null"),
        (8005, "null", "integer"),
    ]


def test_deterministic_bytes(tmp_path):
    a = make_tiny_map_root(tmp_path / "a")
    b = make_tiny_map_root(tmp_path / "b")
    for loc in LOCATIONS:
        assert _gpkg(a, loc.map_name).read_bytes() == _gpkg(b, loc.map_name).read_bytes()
    assert (a / MAPS_JSON_NAME).read_bytes() == (b / MAPS_JSON_NAME).read_bytes()


def test_rewrite_leaves_no_temp_files(tmp_path):
    r = make_tiny_map_root(tmp_path / "r")
    make_tiny_map_root(r)
    names = sorted(p.name for p in r.rglob("*") if p.is_file())
    assert names == ["map.gpkg"] * 4 + [MAPS_JSON_NAME]


# --------------------------------------------------------------------------- bad input


def _walkways(**changes) -> LayerData:
    data = layer_data("walkways", [1, 2], [box(0, 0, 1, 1), box(2, 2, 3, 3)], creator_id=["a", "b"])
    for key, value in changes.items():
        setattr(data, key, value)
    return data


def _lanes(**columns) -> LayerData:
    base = tiny_vegas_layers()["lanes_polygons"]
    base.columns.update(columns)
    return base


@pytest.mark.parametrize(
    "layers, message",
    [
        ({"walkway": _walkways()}, "walkway: not a layer of a nuPlan map"),
        ({"meta": _walkways()}, "meta: written from the location"),
        ({"walkways": _walkways(columns={})}, "walkways: column creator_id is missing"),
        (
            {"walkways": _walkways(columns={"creator_id": ["a", "b"], "x": [1, 2]})},
            "walkways: column x is not a column",
        ),
        ({"walkways": _walkways(fid=np.array([3, 3]))}, "walkways: duplicate fid 3"),
        ({"walkways": _walkways(fid=np.array([1.0, 2.0]))}, "walkways: fid must be a 1-d integer array"),
        (
            {"walkways": _walkways(geometry=np.array([box(0, 0, 1, 1)], dtype=object))},
            "walkways: geometry has shape (1,)",
        ),
        (
            {
                "walkways": _walkways(
                    geometry=np.array([box(0, 0, 1, 1), shapely.Point(X0, Y0)], dtype=object)
                )
            },
            "walkways: fid 2 has a Point geometry, expected POLYGON",
        ),
        (
            {"walkways": _walkways(geometry=np.array([None, box(0, 0, 1, 1)], dtype=object))},
            "walkways: fid 1 has a None geometry",
        ),
        (
            {"walkways": _walkways(columns={"creator_id": ["a"]})},
            "walkways: column creator_id has 1 values for 2 fids",
        ),
        ({"walkways": _walkways(columns={"creator_id": [1, 2]})}, "walkways: column creator_id is not TEXT"),
        (
            {"lanes_polygons": _lanes(lane_index=[0, None, 0, 1])},
            "lanes_polygons: column lane_index is NULL at fid 2",
        ),
        (
            {"lanes_polygons": _lanes(lane_group_fid=np.array([1000, np.nan, 1, 1]))},
            "column lane_group_fid is NULL at fid 2",
        ),
        (
            {"lanes_polygons": _lanes(lane_index=np.array([0, 1.5, 0, 1]))},
            "lanes_polygons: column lane_index is not INTEGER",
        ),
        (
            {"lanes_polygons": _lanes(speed_limit_mps=["fast"] * 4)},
            "lanes_polygons: column speed_limit_mps is not REAL",
        ),
    ],
    ids=[
        "unknown-layer",
        "meta",
        "missing-column",
        "extra-column",
        "duplicate-fid",
        "float-fid",
        "geometry-count",
        "geometry-type",
        "null-geometry",
        "short-column",
        "text-type",
        "null-id",
        "nan-id",
        "fractional-int",
        "text-real",
    ],
)
def test_bad_layer_data_raises_naming_layer_and_column(tmp_path, layers, message):
    path = tmp_path / "map.gpkg"
    with pytest.raises(ValueError) as info:
        write_map_gpkg(path, VEGAS, layers)
    assert message in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_unknown_map_name(tmp_path):
    with pytest.raises(ValueError, match="unknown map name 'us-nv-las-vegas'"):
        write_maps_root(tmp_path, {"us-nv-las-vegas": {}})


def test_multi_geometry_is_accepted_in_a_single_type_layer(tmp_path):
    multi = shapely.MultiPolygon([box(0, 0, 1, 1), box(2, 0, 3, 1)])
    path = tmp_path / "map.gpkg"
    write_map_gpkg(
        path, VEGAS, {"walkways": _walkways(geometry=np.array([multi, box(0, 0, 1, 1)], dtype=object))}
    )
    (blob,) = _query(path, "SELECT geom FROM walkways WHERE fid = 1")[0]
    assert decode_gpb([blob], path=path, layer="walkways", column="geom")[0].geom_type == "MultiPolygon"


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    speeds=st.lists(st.one_of(st.none(), st.floats(0, 40)), min_size=1, max_size=8),
    name=st.text(max_size=5),
)
def test_attribute_values_round_trip(tmp_path, speeds, name):
    n = len(speeds)
    fids = np.arange(10, 10 + n)
    data = layer_data(
        "lanes_polygons",
        fids,
        [box(i, 0, i + 1, 1) for i in range(n)],
        lane_fid=fids,
        lane_group_fid=np.full(n, 7),
        lane_index=np.arange(n),
        left_boundary_fid=np.zeros(n, np.int64),
        right_boundary_fid=np.ones(n, np.int64),
        speed_limit_mps=speeds,
        name=[name] * n,
    )
    path = tmp_path / "map.gpkg"
    write_map_gpkg(path, VEGAS, {"lanes_polygons": data})
    rows = _query(path, "SELECT fid, lane_index, speed_limit_mps, name FROM lanes_polygons ORDER BY fid")
    assert rows == [(int(f), i, s, name) for i, (f, s) in enumerate(zip(fids, speeds))]


def test_a_given_empty_layer_is_written_empty(tmp_path):
    empty = layer_data("dubins_nodes", np.zeros(0, np.int64), np.zeros(0, dtype=object))
    path = tmp_path / "map.gpkg"
    write_map_gpkg(path, VEGAS, {"dubins_nodes": empty})
    assert _query(path, "SELECT COUNT(*) FROM dubins_nodes") == [(0,)]
    assert _query(path, "SELECT min_x FROM gpkg_contents WHERE table_name = 'dubins_nodes'") == [(None,)]
