"""The devkit's DRIVABLE_AREA (union of road segments, intersections, generic drivable areas and car
parks) of every synthetic city holds every lane and connector whole, and the expert's own drive
passes drivable-area compliance (every ego box corner within 0.3 m of it).

Maps go through the real exporter and are read back by our reader, so what is checked is what the
devkit would see (UTM round trip through lon/lat included)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from tofg_data.nuplan.locations import LOCATIONS
from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_reader import read_map
from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR

# A shared edge between a lane and its road segment comes back from the lon/lat round trip a few
# nanometres apart, which leaves micrometre-square slivers (at most ~5e-6 m2 seen); a real gap
# along a lane is at least centimetres wide over metres, i.e. >= 1e-2 m2.
AREA_OUTSIDE_TOLERANCE_M2 = 1e-3
# drivable_area_compliance.py: max_violation_threshold (docs/NUPLAN_FORMAT.md §5)
COMPLIANCE_DISTANCE_M = 0.3
def _ego_corners(x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(4 N, 2) corners of the ego box at rear-axle poses (x, y, yaw)."""
    c, s = np.cos(yaw), np.sin(yaw)
    cx, cy = x + EGO_REAR_AXLE_TO_CENTER_M * c, y + EGO_REAR_AXLE_TO_CENTER_M * s
    along = np.array([1, 1, -1, -1]) * EGO_LENGTH_M / 2
    across = np.array([1, -1, -1, 1]) * EGO_WIDTH_M / 2
    px = cx[:, None] + along * c[:, None] - across * s[:, None]
    py = cy[:, None] + along * s[:, None] + across * c[:, None]
    return np.column_stack([px.ravel(), py.ravel()])


@pytest.mark.parametrize("map_name", [loc.map_name for loc in LOCATIONS])
def test_every_lane_and_connector_lies_in_the_drivable_area(four_cities, map_name):
    city = read_map(four_cities / MAPS_DIR, map_name)
    area = city.drivable_area
    shapely.prepare(area)
    outside_m2 = shapely.area(shapely.difference(city.lanes.polygon, area))
    for kind, rows in (("lane", ~city.lanes.is_connector), ("connector", city.lanes.is_connector)):
        assert rows.any()
        bad = np.nonzero(rows & (outside_m2 > AREA_OUTSIDE_TOLERANCE_M2))[0]
        assert bad.size == 0, (f"{map_name}: {bad.size} {kind}s outside the drivable area, e.g. "
                               f"{city.lanes.id[bad[0]]} by {outside_m2[bad[0]]:.3f} m2")


@pytest.mark.parametrize("log_index", range(len(LOCATIONS)))
def test_the_expert_drive_complies_with_the_drivable_area(four_cities, log_index):
    path = sorted((four_cities / LOGS_DIR).glob("*.db"))[log_index]
    with LogDB(path) as db:
        map_name = db.log().map_version
        poses = db.ego_poses()
    area = read_map(four_cities / MAPS_DIR, map_name).drivable_area
    corners = _ego_corners(poses["x"].to_numpy(), poses["y"].to_numpy(), poses["yaw"].to_numpy())
    distance_m = shapely.distance(shapely.points(corners), area)
    worst = int(np.argmax(distance_m))
    assert distance_m[worst] < COMPLIANCE_DISTANCE_M, (
        f"{path.name} ({map_name}): ego corner {corners[worst]} is {distance_m[worst]:.2f} m off the drivable area")
