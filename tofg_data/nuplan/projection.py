"""Lon/lat <-> UTM projection for nuPlan maps (docs/NUPLAN_FORMAT.md §2.2).

Map GeoPackages store WGS84 lon/lat; log DBs store UTM metres of the city's zone. Everything here
is vectorised over numpy arrays and always uses x = longitude / easting, y = latitude / northing
(``always_xy=True``), whatever axis order the EPSG definition declares.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import numpy.typing as npt
import shapely
from pyproj import Transformer

WGS84_EPSG = 4326


@lru_cache(maxsize=64)
def transformer(from_epsg: int, to_epsg: int) -> Transformer:
    """The cached ``always_xy`` transformer between two EPSG codes (thread-safe since pyproj 3.1)."""
    return Transformer.from_crs(from_epsg, to_epsg, always_xy=True)


def lonlat_to_utm(lon: npt.ArrayLike, lat: npt.ArrayLike, epsg: int) -> tuple[np.ndarray, np.ndarray]:
    """Project WGS84 degrees to (easting, northing) metres of the projected CRS ``epsg``."""
    x, y = transformer(WGS84_EPSG, epsg).transform(
        np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)
    )
    return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)


def utm_to_lonlat(x: npt.ArrayLike, y: npt.ArrayLike, epsg: int) -> tuple[np.ndarray, np.ndarray]:
    """Unproject (easting, northing) metres of ``epsg`` to WGS84 (lon, lat) degrees."""
    lon, lat = transformer(epsg, WGS84_EPSG).transform(
        np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    )
    return np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)


def project_geometries(geoms: npt.ArrayLike, from_epsg: int, to_epsg: int) -> np.ndarray:
    """Reproject an array of shapely geometries; Z values (if any) pass through unchanged.

    One ``shapely.transform`` call per dimensionality, so the whole array goes through pyproj in
    at most two batches. None entries stay None.
    """
    arr = np.asarray(geoms, dtype=object)
    out = np.empty(arr.shape, dtype=object)
    if arr.size == 0:
        return out
    tr = transformer(from_epsg, to_epsg)

    def xy_only(coords: np.ndarray) -> np.ndarray:
        # coords is a fresh array from shapely, so it can take the result; z stays as it is
        coords[:, 0], coords[:, 1] = tr.transform(coords[:, 0], coords[:, 1])
        return coords

    has_z = shapely.has_z(arr)  # False for None
    flat = ~shapely.is_missing(arr) & ~has_z
    if flat.any():
        out[flat] = shapely.transform(arr[flat], xy_only, include_z=False)
    if has_z.any():
        out[has_z] = shapely.transform(arr[has_z], xy_only, include_z=True)
    return out
