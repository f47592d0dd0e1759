"""DrivableArea: the drivable_area table ingest writes, read back, and its two queries."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely

from tofg_data.ingest import layout
from tofg_data.ingest import scene_schema as S
from tofg_data.ingest.scene_tables import map_scene_tables
from tofg_data.nuplan.map_reader import read_map
from tofg_data.scenes.drivable_area import FILE_NAME, DrivableArea
from tests.nuplan.map_fixtures import INTERSECTION_ID, VEGAS, X0, Y0, make_tiny_map_root

SQUARE = shapely.box(0.0, 0.0, 10.0, 10.0)


def _square() -> DrivableArea:
    return DrivableArea(layer=np.array(["road_segment"]), id=np.array([7], dtype=np.int64),
                        polygon=np.array([SQUARE], dtype=object))


def _write(scenes, location: str, table: pa.Table) -> None:
    path = scenes / layout.MAPS / f"location={location}" / FILE_NAME
    layout.write_parquet(table, path, S.MAP_DRIVABLE_AREA, "sha256:test:0")


@pytest.mark.parametrize("location", ["us-nv-las-vegas-strip", "sg-one-north"])
def test_ingest_writes_every_drivable_polygon_and_the_reader_gives_the_devkits_area(
        exact_world, exact_scenes, location):
    source = read_map(exact_world.maps, location)
    area = DrivableArea.read(exact_scenes, location)
    for layer, gpkg_layer in S.DRIVABLE_AREA_LAYERS.items():
        expected = getattr(source, gpkg_layer)
        np.testing.assert_array_equal(area.id[area.layer == layer], expected.id)
        assert shapely.equals_exact(area.polygon[area.layer == layer], expected.geometry, 0.0).all()
    assert area.id.dtype == np.int64 and len(area.id) == len(area.polygon)
    assert shapely.area(shapely.symmetric_difference(area.union, source.drivable_area)) < 1e-6
    # the lanes of a synthetic city lie in it (tests/synth/test_drivable_area.py checks all four)
    assert area.contains_polygons(source.lanes.polygon, tolerance_m=1e-6).all()


def test_distance_outside_is_zero_inside_and_on_the_boundary_and_exact_outside():
    area = _square()
    x = np.array([5.0, 10.0, 12.0, 13.0, -2.0])
    y = np.array([5.0, 5.0, 5.0, 14.0, 5.0])
    np.testing.assert_allclose(area.distance_outside_m(x, y), [0.0, 0.0, 2.0, 5.0, 2.0], rtol=0, atol=1e-12)
    # any shape in, the same shape out
    assert area.distance_outside_m(x.reshape(5, 1), y.reshape(5, 1)).shape == (5, 1)


def test_contains_polygons_with_and_without_tolerance():
    area = _square()
    inside, edge, poking = shapely.box(1, 1, 9, 9), shapely.box(5, 0, 10, 10), shapely.box(8, 4, 10.5, 6)
    polygons = np.array([inside, edge, poking], dtype=object)
    np.testing.assert_array_equal(area.contains_polygons(polygons), [True, True, False])
    np.testing.assert_array_equal(area.contains_polygons(polygons, tolerance_m=0.6), [True, True, True])
    np.testing.assert_array_equal(area.contains_polygons(polygons, tolerance_m=0.4), [True, True, False])
    with pytest.raises(ValueError, match="tolerance_m"):
        area.contains_polygons(polygons, tolerance_m=-1.0)


def test_an_empty_area_has_everything_outside(tmp_path):
    _write(tmp_path, "sg-one-north", pa.table({"layer": pa.array([], pa.string()), "id": pa.array([], pa.int64()),
                                               "polygon_wkb": pa.array([], pa.binary())}))
    area = DrivableArea.read(tmp_path, "sg-one-north")
    assert len(area.id) == 0 and area.union.is_empty
    np.testing.assert_array_equal(area.distance_outside_m(np.zeros(3), np.zeros(3)), np.full(3, np.inf))
    assert not area.contains_polygons(np.array([SQUARE], dtype=object)).any()


def test_read_round_trips_what_was_written(tmp_path):
    area = _square()
    _write(tmp_path, "us-ma-boston", pa.table({"layer": area.layer.tolist(), "id": area.id,
                                               "polygon_wkb": shapely.to_wkb(area.polygon)}).cast(
        S.MAP_DRIVABLE_AREA.arrow_schema()))
    back = DrivableArea.read(tmp_path, "us-ma-boston")
    assert back.layer.tolist() == ["road_segment"] and back.id.tolist() == [7]
    assert back.polygon[0].equals_exact(SQUARE, 0.0)


def test_a_missing_table_says_to_rerun_ingest(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"drivable_area\.parquet.*re-run `tofg-data ingest`"):
        DrivableArea.read(tmp_path, "us-ma-boston")


@pytest.mark.parametrize("damage", ["truncated", "columns", "layer", "wkb"])
def test_a_damaged_table_is_a_value_error_naming_the_file(tmp_path, damage):
    good = pa.table({"layer": ["road_segment"], "id": pa.array([7], pa.int64()),
                     "polygon_wkb": shapely.to_wkb(np.array([SQUARE], dtype=object))})
    path = tmp_path / layout.MAPS / "location=us-ma-boston" / FILE_NAME
    if damage == "truncated":
        _write(tmp_path, "us-ma-boston", good)
        path.write_bytes(path.read_bytes()[:40])
    elif damage == "columns":
        path.parent.mkdir(parents=True)
        pq.write_table(good.drop_columns(["id"]), path)
    elif damage == "layer":
        _write(tmp_path, "us-ma-boston", good.set_column(0, "layer", pa.array(["lane"])))
    else:
        _write(tmp_path, "us-ma-boston", good.set_column(2, "polygon_wkb", pa.array([b"\x01\x03garbage"])))
    with pytest.raises(ValueError, match=FILE_NAME):
        DrivableArea.read(tmp_path, "us-ma-boston")


def test_the_table_of_a_hand_made_map_has_one_row_per_polygon_of_the_four_layers(tmp_path):
    maps = make_tiny_map_root(tmp_path / "maps")
    table = map_scene_tables(read_map(maps, VEGAS.map_name))["drivable_area"]
    _write(tmp_path / "scenes", VEGAS.map_name, table)
    area = DrivableArea.read(tmp_path / "scenes", VEGAS.map_name)
    assert sorted(zip(area.layer.tolist(), area.id.tolist())) == [
        ("carpark_area", 5200), ("generic_drivable_area", 5300), ("intersection", INTERSECTION_ID),
        ("road_segment", 5400), ("road_segment", 5401)]
    # in the generic drivable area (y 0..7); 3 m north of it; on the walkway, 1 m north of the road
    x = X0 + np.array([225.0, 225.0, 50.0])
    y = Y0 + np.array([3.0, 10.0, 8.0])
    np.testing.assert_allclose(area.distance_outside_m(x, y), [0.0, 3.0, 1.0], atol=1e-6)
