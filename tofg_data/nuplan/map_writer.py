"""Write nuPlan map GeoPackages and a maps root from columnar layer data in UTM metres.

The synthetic city generator builds its map as ``LayerData`` per layer of ``map_layers.LAYERS``;
this module checks the columns against the layer definitions, projects UTM -> WGS84 lon/lat, and
writes a GeoPackage laid out like a real nuPlan map (docs/NUPLAN_FORMAT.md §2.1-§2.4).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import shapely

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.nuplan.geopackage import GpkgTable, write_geopackage
from tofg_data.nuplan.locations import LOCATIONS, MAPS_JSON_NAME, Location
from tofg_data.nuplan.map_layers import INT, LAYERS, LAYERS_BY_NAME, REAL, WGS84_SRS_ID, Layer
from tofg_data.nuplan.projection import project_geometries

META_LAYER = "meta"
PROJECTED_CRS_KEY = "projectedCoordSystem"
GEOGRAPHIC_CRS_KEY = "geographicCoordSystem"

_ARROW_TYPES = {INT: pa.int64(), REAL: pa.float64()}  # everything else is TEXT
# geometry_type_name -> shapely type ids accepted: the type and its multi form (GDAL also writes
# multi geometries into single-type layers, and real lanes are reported as MultiPolygon at times)
_GEOMETRY_TYPE_IDS = {"POINT": (0, 4), "LINESTRING": (1, 5), "POLYGON": (3, 6)}


@dataclass
class LayerData:
    """The features of one map layer, columnar.

    ``fid``: int64 feature ids, unique (for lanes, ``lanes_polygons.fid == lane_fid``).
    ``geometry``: shapely geometries (object array) in UTM metres of the location.
    ``columns``: every attribute column of the layer by name; None/NaN only where nullable.
    """

    fid: np.ndarray
    geometry: np.ndarray
    columns: dict[str, np.ndarray | list]


def write_map_gpkg(path: Path, location: Location, layers: Mapping[str, LayerData]) -> None:
    """Write one city's ``map.gpkg``: every layer of ``LAYERS`` (absent ones empty) plus ``meta``.

    Raises ValueError naming the layer (and column) for an unknown layer, a missing or extra
    column, a NULL in a NOT NULL column, duplicate fids, or geometries of the wrong type.
    Geometry is projected from ``location.epsg`` to EPSG:4326. Atomic and deterministic.
    """
    if META_LAYER in layers:
        raise ValueError(f"{META_LAYER}: written from the location, not given as a layer")
    unknown = sorted(set(layers) - set(LAYERS_BY_NAME))
    if unknown:
        raise ValueError(f"{unknown[0]}: not a layer of a nuPlan map")
    tables = []
    for layer in LAYERS:
        if layer.name == META_LAYER:
            tables.append(_meta_table(layer, location))
        elif layer.name in layers:
            tables.append(_feature_table(layer, layers[layer.name], location.epsg))
        else:
            tables.append(
                GpkgTable(
                    layer.name,
                    layer.geometry_type,
                    layer.columns,
                    np.zeros(0, np.int64),
                    tuple([] for _ in layer.columns),
                    np.zeros(0, dtype=object),
                )
            )
    write_geopackage(Path(path), tables)


def write_maps_root(root: Path, maps: Mapping[str, Mapping[str, LayerData]]) -> None:
    """Write a maps root: ``<map_name>/<map_version>/map.gpkg`` for all four locations + the JSON.

    All four are always written because the devkit opens every location at start; a location
    missing from ``maps`` gets a GeoPackage with empty layers.
    """
    root = Path(root)
    known = {loc.map_name for loc in LOCATIONS}
    unknown = sorted(set(maps) - known)
    if unknown:
        raise ValueError(f"unknown map name {unknown[0]!r}; expected one of {', '.join(sorted(known))}")
    for loc in LOCATIONS:
        folder = root / loc.map_name / loc.map_version
        folder.mkdir(parents=True, exist_ok=True)
        write_map_gpkg(folder / "map.gpkg", loc, maps.get(loc.map_name, {}))
    listing = {loc.map_name: {"version": loc.map_version, "layers": {}} for loc in LOCATIONS}
    write_text_atomic(root / MAPS_JSON_NAME, json_text(listing, sort_keys=True, indent=2) + "\n")


def _meta_table(layer: Layer, location: Location) -> GpkgTable:
    keys = [PROJECTED_CRS_KEY, GEOGRAPHIC_CRS_KEY]
    values = [location.projected_crs, f"epsg:{WGS84_SRS_ID}"]
    return GpkgTable(layer.name, None, layer.columns, np.arange(1, 3, dtype=np.int64), (keys, values))


def _feature_table(layer: Layer, data: LayerData, epsg: int) -> GpkgTable:
    name = layer.name
    fid = np.asarray(data.fid)
    if fid.ndim != 1 or not (np.issubdtype(fid.dtype, np.integer) or fid.size == 0):
        raise ValueError(f"{name}: fid must be a 1-d integer array")
    fid = fid.astype(np.int64)
    n = len(fid)
    uniq, counts = np.unique(fid, return_counts=True)
    if (counts > 1).any():
        raise ValueError(f"{name}: duplicate fid {int(uniq[np.argmax(counts > 1)])}")

    given, expected = set(data.columns), set(layer.column_names)
    missing, extra = sorted(expected - given), sorted(given - expected)
    if missing:
        raise ValueError(f"{name}: column {missing[0]} is missing")
    if extra:
        raise ValueError(f"{name}: column {extra[0]} is not a column of this layer")
    values = tuple(
        _column_values(name, col.name, col.sql_type, col.not_null, data.columns[col.name], fid)
        for col in layer.columns
    )

    geoms = np.asarray(data.geometry, dtype=object)
    if geoms.shape != (n,):
        raise ValueError(f"{name}: geometry has shape {geoms.shape}, expected ({n},) like fid")
    type_ids = shapely.get_type_id(geoms)  # -1 for None
    wrong = ~np.isin(type_ids, _GEOMETRY_TYPE_IDS[layer.geometry_type])
    if wrong.any():
        i = int(np.argmax(wrong))
        got = "None" if geoms[i] is None else geoms[i].geom_type
        raise ValueError(f"{name}: fid {int(fid[i])} has a {got} geometry, expected {layer.geometry_type}")
    lonlat = project_geometries(geoms, epsg, WGS84_SRS_ID)
    return GpkgTable(name, layer.geometry_type, layer.columns, fid, values, lonlat)


def _column_values(
    layer: str, column: str, sql_type: str, not_null: bool, values: np.ndarray | list, fid: np.ndarray
) -> list:
    """One column as a list of Python values for sqlite (None = NULL), converted by Arrow in C."""
    try:
        # from_pandas: NaN counts as NULL; a float that is not a whole number cannot become INTEGER
        arr = pa.array(values, type=_ARROW_TYPES.get(sql_type, pa.string()), from_pandas=True)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as exc:
        raise ValueError(f"{layer}: column {column} is not {sql_type}: {exc}") from None
    if len(arr) != len(fid):
        raise ValueError(f"{layer}: column {column} has {len(arr)} values for {len(fid)} fids")
    if not_null and arr.null_count:
        i = int(np.argmax(~arr.is_valid().to_numpy(zero_copy_only=False)))
        raise ValueError(f"{layer}: column {column} is NULL at fid {int(fid[i])} but must be NOT NULL")
    return arr.to_pylist()
