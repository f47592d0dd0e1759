"""The four nuPlan locations: map names, log location strings, UTM zones, map versions."""

from __future__ import annotations

from dataclasses import dataclass

MAPS_JSON_NAME = "nuplan-maps-v1.0.json"


@dataclass(frozen=True)
class Location:
    map_name: str  # log.map_version, the maps root folder name and the JSON key
    log_location: str  # log.location as real files spell it
    epsg: int  # UTM zone of meta.projectedCoordSystem and of ego_pose.epsg
    map_version: str  # the folder below the map name
    left_hand_traffic: bool
    # a point in the city (lon, lat) and its ground altitude, where synthetic cities are placed
    origin_lon_lat: tuple[float, float]
    altitude_m: float

    @property
    def projected_crs(self) -> str:
        return f"epsg:{self.epsg}"


LOCATIONS: tuple[Location, ...] = (
    Location("us-nv-las-vegas-strip", "las_vegas", 32611, "9.15.1915", False, (-115.1705, 36.1140), 606.0),
    Location("us-ma-boston", "us-ma-boston", 32619, "9.12.1817", False, (-71.0480, 42.3440), 5.0),
    Location(
        "us-pa-pittsburgh-hazelwood", "us-pa-pittsburgh-hazelwood", 32617, "9.17.1937", False,
        (-79.9440, 40.4100), 235.0,
    ),
    Location("sg-one-north", "sg-one-north", 32648, "9.17.1964", True, (103.7870, 1.2990), 20.0),
)
LOCATIONS_BY_MAP_NAME: dict[str, Location] = {loc.map_name: loc for loc in LOCATIONS}


def location(map_name: str) -> Location:
    """The location of a map name, with an error that lists the valid names."""
    try:
        return LOCATIONS_BY_MAP_NAME[map_name]
    except KeyError:
        names = ", ".join(LOCATIONS_BY_MAP_NAME)
        raise ValueError(f"unknown nuPlan location {map_name!r}; expected one of {names}") from None
