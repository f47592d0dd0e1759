"""GeoPackage binary geometry codec and container writer."""

from __future__ import annotations

import sqlite3
import struct
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.geopackage import (
    GPKG_APPLICATION_ID,
    GPKG_USER_VERSION,
    WGS84_WKT,
    GpkgTable,
    connect_for_update,
    decode_gpb,
    encode_gpb,
    sqlite_has_rtree,
    write_geopackage,
)
from tofg_data.nuplan.map_layers import LAYERS_BY_NAME

WHERE = dict(path="maps/x/map.gpkg", layer="lanes_polygons", column="geom")


def decode(blobs, fids=None):
    return decode_gpb(blobs, fids=fids, **WHERE)


# --------------------------------------------------------------------------- encoding layout


def test_point_blob_is_byte_exact_and_has_no_envelope():
    (blob,) = encode_gpb([shapely.Point(-115.5, 36.25)])
    expected = (
        b"GP\x00\x01"
        + struct.pack("<i", 4326)
        + b"\x01"
        + struct.pack("<I", 1)
        + struct.pack("<2d", -115.5, 36.25)
    )
    assert blob == expected


def test_polygon_blob_is_byte_exact_with_xy_envelope():
    poly = shapely.box(1.0, 2.0, 3.0, 5.0)
    (blob,) = encode_gpb([poly], srs_id=32611)
    expected = (
        b"GP\x00\x03"
        + struct.pack("<i", 32611)
        + struct.pack("<4d", 1.0, 3.0, 2.0, 5.0)  # minx, maxx, miny, maxy
        + shapely.to_wkb(poly, byte_order=1, flavor="iso")
    )
    assert blob == expected


def test_z_geometry_gets_xyz_envelope_and_iso_wkb():
    (blob,) = encode_gpb([shapely.LineString([(0, 1, 7), (2, 3, -4)])])
    assert blob[:4] == b"GP\x00\x05"
    assert struct.unpack("<6d", blob[8:56]) == (0.0, 2.0, 1.0, 3.0, -4.0, 7.0)
    assert struct.unpack("<I", blob[57:61]) == (1002,)  # ISO LineString Z


def test_z_point_has_no_envelope():
    (blob,) = encode_gpb([shapely.Point(1, 2, 3)])
    assert blob[:4] == b"GP\x00\x01" and struct.unpack("<I", blob[9:13]) == (1001,)


def test_empty_geometry_has_empty_flag_and_no_envelope():
    (blob,) = encode_gpb([shapely.Polygon()])
    assert blob[:4] == b"GP\x00\x11"
    assert blob[8:] == shapely.to_wkb(shapely.Polygon(), byte_order=1, flavor="iso")
    assert decode([blob])[0].equals(shapely.Polygon())


def test_encode_refuses_none():
    with pytest.raises(ValueError, match="None"):
        encode_gpb([None])


def test_encode_empty_list():
    assert encode_gpb([]) == []


# --------------------------------------------------------------------------- decoding


def test_decode_keeps_nulls_and_order():
    geoms = [shapely.Point(1, 2), shapely.LineString([(0, 0), (3, 4)]), shapely.box(0, 0, 1, 1)]
    blobs = encode_gpb(geoms)
    out = decode([blobs[0], None, blobs[1], blobs[2]])
    assert out[1] is None
    assert [g.wkt for g in out[[0, 2, 3]]] == [g.wkt for g in geoms]


def _header(flags: int, envelope: bytes, big_endian: bool = False, srs: int = 4326) -> bytes:
    return b"GP\x00" + bytes([flags]) + struct.pack(">i" if big_endian else "<i", srs) + envelope


@pytest.mark.parametrize(
    "code, n_doubles", [(0, 0), (1, 4), (2, 6), (3, 6), (4, 8)], ids=["none", "xy", "xyz", "xym", "xyzm"]
)
def test_decode_every_envelope_size(code, n_doubles):
    wkb = shapely.to_wkb(shapely.Point(3, 4, 5), flavor="iso")
    blob = _header(0x01 | (code << 1), struct.pack(f"<{n_doubles}d", *range(n_doubles))) + wkb
    (g,) = decode([blob])
    assert g.has_z and tuple(g.coords[0]) == (3.0, 4.0, 5.0)


def test_decode_big_endian_header_and_big_endian_wkb():
    wkb = shapely.to_wkb(shapely.Point(7, 8), byte_order=0)
    blob = _header(0x02, struct.pack(">4d", 7, 7, 8, 8), big_endian=True) + wkb
    assert decode([blob])[0].equals(shapely.Point(7, 8))


def test_decode_ewkb_z_multipolygon():
    mp = shapely.MultiPolygon([shapely.box(0, 0, 1, 1), shapely.box(2, 2, 3, 3)])
    mpz = shapely.force_3d(mp, 9.0)
    ewkb = shapely.to_wkb(mpz, flavor="extended", include_srid=False)
    (g,) = decode([_header(0x01, b"") + ewkb])
    assert g.geom_type == "MultiPolygon" and g.has_z and g.equals(mpz)


def test_decode_empty_flag_without_wkb():
    (g,) = decode([_header(0x11, b"")])
    assert g.is_empty


geometries = st.one_of(
    st.builds(
        lambda xs: shapely.LineString(xs),
        st.lists(st.tuples(st.floats(-180, 180), st.floats(-90, 90)), min_size=2, max_size=6),
    ),
    st.builds(lambda x, y: shapely.Point(x, y), st.floats(-180, 180), st.floats(-90, 90)),
    st.builds(
        lambda x, y, w, h, z: shapely.force_3d(shapely.box(x, y, x + w, y + h), z),
        st.floats(-170, 170),
        st.floats(-80, 80),
        st.floats(1e-6, 5),
        st.floats(1e-6, 5),
        st.floats(-100, 3000),
    ),
    st.just(shapely.Polygon()),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(geometries, st.none()), max_size=12))
def test_round_trip_property(geoms):
    arr = np.array(geoms + [None], dtype=object)[:-1]
    present = ~shapely.is_missing(arr)
    blobs = np.full(len(arr), None, dtype=object)
    blobs[present] = encode_gpb(arr[present])
    out = decode(list(blobs))
    assert shapely.is_missing(out).tolist() == (~present).tolist()
    for a, b in zip(arr[present], out[present]):
        assert shapely.to_wkb(a, flavor="iso") == shapely.to_wkb(b, flavor="iso")


# --------------------------------------------------------------------------- bad blobs


GOOD = encode_gpb([shapely.LineString([(1, 2), (3, 5)])])[0]  # 40-byte header


@pytest.mark.parametrize(
    "blob, message",
    [
        (GOOD[:5], "truncated: 5 bytes"),
        (b"XP" + GOOD[2:], "bad GeoPackage geometry magic b'XP'"),
        (GOOD[:2] + b"\x01" + GOOD[3:], "unsupported GeoPackage geometry version 1"),
        (GOOD[:3] + bytes([0x01 | (5 << 1)]) + GOOD[4:], "invalid GeoPackage envelope code 5"),
        (GOOD[:3] + bytes([0x03 | 0x20]) + GOOD[4:], "extended GeoPackage geometry"),
        (GOOD[:30], "truncated: 30 bytes, header and envelope need 40"),
        (GOOD[:40], "truncated: 40 bytes"),
        (GOOD[:-4], "invalid WKB"),
        ("POINT (1 2)", "bad GeoPackage geometry magic b'PO'"),
        (12, "geometry is a int"),
    ],
    ids=[
        "short-header",
        "magic",
        "version",
        "envelope-code",
        "extended",
        "short-envelope",
        "no-wkb",
        "short-wkb",
        "text",
        "integer",
    ],
)
def test_bad_blob_names_file_layer_column_and_fid(blob, message):
    with pytest.raises(NuPlanFormatError) as info:
        decode([GOOD, blob, GOOD], fids=[10, 11, 12])
    err = info.value
    assert (err.path, err.table, err.column, err.row) == ("maps/x/map.gpkg", "lanes_polygons", "geom", 11)
    assert message in str(err) and "maps/x/map.gpkg" in str(err)


def test_first_bad_row_is_reported():
    with pytest.raises(NuPlanFormatError) as info:
        decode([GOOD, GOOD[:2] + b"\x01" + GOOD[3:], b"XP" + GOOD[2:]], fids=[1, 2, 3])
    assert info.value.row == 2
    # header sizes are decoded in separate batches (8 bytes first); still the first row wins
    no_envelope = _header(0x01, b"") + shapely.to_wkb(shapely.Point(1, 2))
    with pytest.raises(NuPlanFormatError) as info:
        decode([GOOD, GOOD[:-4], no_envelope[:-4]], fids=[1, 2, 3])
    assert info.value.row == 2


# --------------------------------------------------------------------------- container


def _tables() -> list[GpkgTable]:
    walk = LAYERS_BY_NAME["walkways"]
    lanes = LAYERS_BY_NAME["baseline_paths"]
    meta = LAYERS_BY_NAME["meta"]
    return [
        GpkgTable(
            "walkways",
            "POLYGON",
            walk.columns,
            np.array([5, 9]),
            (["a", None],),
            np.array([shapely.box(0, 0, 1, 1), shapely.box(2, 3, 4, 5)], dtype=object),
        ),
        GpkgTable(
            "baseline_paths",
            "LINESTRING",
            lanes.columns,
            np.zeros(0, np.int64),
            tuple([] for _ in lanes.columns),
            np.zeros(0, dtype=object),
        ),
        GpkgTable("meta", None, meta.columns, np.array([1]), (["k"], ["v"])),
    ]


@pytest.fixture
def gpkg(tmp_path: Path) -> Path:
    path = tmp_path / "t.gpkg"
    write_geopackage(path, _tables())
    return path


def _query(path: Path, sql: str) -> list[tuple]:
    with closing(sqlite3.connect(path)) as con:
        return con.execute(sql).fetchall()


def test_pragmas(gpkg):
    assert _query(gpkg, "PRAGMA application_id") == [(GPKG_APPLICATION_ID,)]
    assert _query(gpkg, "PRAGMA user_version") == [(GPKG_USER_VERSION,)]


def test_spatial_ref_sys_rows(gpkg):
    rows = _query(
        gpkg, "SELECT srs_id, organization, organization_coordsys_id, definition FROM gpkg_spatial_ref_sys"
    )
    assert rows == [
        (-1, "NONE", -1, "undefined"),
        (0, "NONE", 0, "undefined"),
        (4326, "EPSG", 4326, WGS84_WKT),
    ]
    import pyproj

    assert pyproj.CRS.from_wkt(WGS84_WKT).to_epsg() == 4326


def test_contents_and_geometry_columns(gpkg):
    assert _query(
        gpkg, "SELECT table_name, data_type, min_x, min_y, max_x, max_y, srs_id FROM gpkg_contents"
    ) == [
        ("walkways", "features", 0.0, 0.0, 4.0, 5.0, 4326),
        ("baseline_paths", "features", None, None, None, None, 4326),
        ("meta", "attributes", None, None, None, None, None),
    ]
    assert _query(gpkg, "SELECT * FROM gpkg_geometry_columns") == [
        ("walkways", "geom", "POLYGON", 4326, 0, 0),
        ("baseline_paths", "geom", "LINESTRING", 4326, 0, 0),
    ]


def test_feature_table_ddl(gpkg):
    (ddl,) = _query(gpkg, "SELECT sql FROM sqlite_master WHERE name = 'walkways'")[0]
    assert ddl == (
        'CREATE TABLE "walkways" ( "fid" INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, '
        '"geom" POLYGON, "creator_id" TEXT)'
    )
    assert _query(gpkg, "SELECT fid, creator_id FROM walkways") == [(5, "a"), (9, None)]
    assert _query(gpkg, "SELECT fid, key, value FROM meta") == [(1, "k", "v")]


@pytest.mark.skipif(not sqlite_has_rtree(), reason="SQLite without R-tree")
def test_rtree_index_holds_the_envelopes(gpkg):
    assert _query(gpkg, "SELECT * FROM rtree_walkways_geom") == [
        (5, 0.0, 1.0, 0.0, 1.0),
        (9, 2.0, 4.0, 3.0, 5.0),
    ]
    assert _query(gpkg, "SELECT table_name, extension_name, scope FROM gpkg_extensions") == [
        ("walkways", "gpkg_rtree_index", "write-only"),
        ("baseline_paths", "gpkg_rtree_index", "write-only"),
    ]
    triggers = {r[0] for r in _query(gpkg, "SELECT name FROM sqlite_master WHERE type = 'trigger'")}
    assert {
        f"rtree_walkways_geom_{s}" for s in ("insert", "update1", "update2", "update3", "update4", "delete")
    } <= triggers


@pytest.mark.skipif(not sqlite_has_rtree(), reason="SQLite without R-tree")
def test_connect_for_update_keeps_the_index_current(gpkg):
    blob = encode_gpb([shapely.box(10, 11, 12, 13)])[0]
    with closing(connect_for_update(gpkg)) as con, con:
        con.execute("INSERT INTO walkways (geom, creator_id) VALUES (?, 'b')", (blob,))
        con.execute(
            "UPDATE walkways SET geom = ? WHERE fid = 5", (encode_gpb([shapely.box(-1, -2, 0, 0)])[0],)
        )
        con.execute("DELETE FROM walkways WHERE fid = 9")
    assert _query(gpkg, "SELECT * FROM rtree_walkways_geom ORDER BY id") == [
        (5, -1.0, 0.0, -2.0, 0.0),
        (10, 10.0, 12.0, 11.0, 13.0),
    ]


def test_plain_sqlite_insert_fails_without_the_functions(gpkg):
    if not sqlite_has_rtree():
        pytest.skip("no triggers without R-tree")
    with closing(sqlite3.connect(gpkg)) as con, pytest.raises(sqlite3.OperationalError, match="ST_IsEmpty"):
        con.execute("INSERT INTO walkways (geom) VALUES (?)", (GOOD,))


def test_bytes_are_deterministic(tmp_path):
    a, b = tmp_path / "a.gpkg", tmp_path / "b.gpkg"
    write_geopackage(a, _tables())
    write_geopackage(b, _tables())
    assert a.read_bytes() == b.read_bytes()


def test_atomic_failure_leaves_nothing(tmp_path):
    path = tmp_path / "t.gpkg"
    bad = GpkgTable(
        "walkways",
        "POLYGON",
        LAYERS_BY_NAME["walkways"].columns,
        np.array([1, 2]),
        (["a"],),
        np.array([shapely.box(0, 0, 1, 1)] * 2, dtype=object),
    )
    with pytest.raises(ValueError, match="one value per fid"):
        write_geopackage(path, [bad])
    assert list(tmp_path.iterdir()) == []


def test_rewrite_replaces_the_file(gpkg):
    write_geopackage(gpkg, _tables()[2:])
    assert _query(gpkg, "SELECT table_name FROM gpkg_contents") == [("meta",)]
    assert [p.name for p in gpkg.parent.iterdir()] == ["t.gpkg"]
