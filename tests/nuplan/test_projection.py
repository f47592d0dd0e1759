"""Lon/lat <-> UTM projection against known values."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_data.nuplan.locations import LOCATIONS
from tofg_data.nuplan.projection import lonlat_to_utm, project_geometries, transformer, utm_to_lonlat

# central meridians of the four zones (docs/NUPLAN_FORMAT.md §2.2)
CENTRAL_MERIDIAN = {32611: -117.0, 32619: -69.0, 32617: -81.0, 32648: 105.0}
VEGAS_TEST_POINT = (664777.776, 3999698.364)  # nuplan/database/maps_db/test/test_map_api.py


@pytest.mark.parametrize("epsg", sorted(CENTRAL_MERIDIAN))
def test_central_meridian_gives_false_easting_and_equator_zero(epsg):
    x, y = lonlat_to_utm([CENTRAL_MERIDIAN[epsg]] * 2, [0.0, 30.0], epsg)
    assert x.tolist() == pytest.approx([500000.0, 500000.0], abs=1e-6)
    assert y[0] == pytest.approx(0.0, abs=1e-6)


def test_45_north_on_the_central_meridian_is_the_scaled_meridian_arc():
    # WGS84 meridian arc to 45 N is 4,984,944.378 m; times k0 = 0.9996
    _, y = lonlat_to_utm(-117.0, 45.0, 32611)
    assert float(y) == pytest.approx(4_982_950.40, abs=0.01)


def test_vegas_devkit_point_round_trip_within_a_millimetre():
    lon, lat = utm_to_lonlat(*VEGAS_TEST_POINT, 32611)
    assert -115.2 < float(lon) < -115.1 and 36.1 < float(lat) < 36.2
    x, y = lonlat_to_utm(lon, lat, 32611)
    assert float(x) == pytest.approx(VEGAS_TEST_POINT[0], abs=1e-3)
    assert float(y) == pytest.approx(VEGAS_TEST_POINT[1], abs=1e-3)


def test_vectorised_shapes():
    x, y = lonlat_to_utm(np.full(5, -115.17), np.linspace(36.0, 36.2, 5), 32611)
    assert x.shape == y.shape == (5,)
    assert np.all(np.diff(y) > 0)


def test_transformers_are_cached():
    assert transformer(4326, 32611) is transformer(4326, 32611)


@settings(max_examples=50, deadline=None)
@given(
    st.sampled_from(LOCATIONS),
    st.floats(-2.5, 2.5),
    st.floats(-0.5, 0.5),
)
def test_round_trip_property(loc, dlon, dlat):
    lon0, lat0 = loc.origin_lon_lat
    x, y = lonlat_to_utm(lon0 + dlon, lat0 + dlat, loc.epsg)
    lon, lat = utm_to_lonlat(x, y, loc.epsg)
    assert float(lon) == pytest.approx(lon0 + dlon, abs=1e-9)
    assert float(lat) == pytest.approx(lat0 + dlat, abs=1e-9)


def test_project_geometries_keeps_z_none_and_types():
    geoms = np.array(
        [
            shapely.Point(-117.0, 0.0),
            None,
            shapely.LineString([(-117.0, 45.0, 600.0), (-117.0, 0.0, 601.5)]),
            shapely.box(-115.2, 36.1, -115.1, 36.2),
        ],
        dtype=object,
    )
    out = project_geometries(geoms, 4326, 32611)
    assert out[1] is None
    assert out[0].x == pytest.approx(500000.0, abs=1e-6) and out[0].y == pytest.approx(0.0, abs=1e-6)
    coords = shapely.get_coordinates(out[2], include_z=True)
    assert coords[:, 2].tolist() == [600.0, 601.5]
    assert coords[0, 1] == pytest.approx(4_982_950.40, abs=0.01)
    assert not out[3].has_z and out[3].geom_type == "Polygon"
    back = project_geometries(out, 32611, 4326)
    assert shapely.equals_exact(back[3], geoms[3], tolerance=1e-9)


def test_project_empty_array():
    assert project_geometries(np.zeros(0, dtype=object), 4326, 32611).shape == (0,)
