"""The GeoPackage reader of a nuPlan map: schema checks and bulk reads of a ``map.gpkg``'s layers.

Follows docs/NUPLAN_FORMAT.md §2.2-§2.4 and §8: the GeoPackage is opened read-only with sqlite3 (no
GDAL); each layer's geometry column and CRS come from ``gpkg_geometry_columns`` and
``gpkg_spatial_ref_sys``; geometry is decoded in bulk and projected to the CRS named by
``meta.projectedCoordSystem``. Each layer comes back as arrays (``fid``, geometry, the columns
read); ``map_reader.py`` checks them against each other and builds the ``NuPlanMap``.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyproj
import shapely

from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.geopackage import decode_gpb
from tofg_data.nuplan.map_layers import INT, LAYERS_BY_NAME, REAL
from tofg_data.nuplan.map_model import NO_ID
from tofg_data.nuplan.projection import project_geometries

META = "meta"
PROJECTED_CRS_KEY = "projectedCoordSystem"
LANES = "lanes_polygons"
BASELINES = "baseline_paths"
CONNECTORS = "lane_connectors"
CONNECTOR_POLYGONS = "gen_lane_connectors_scaled_width_polygons"
ROADBLOCKS = "lane_groups_polygons"
ROADBLOCK_CONNECTORS = "lane_group_connectors"
STOP_LINES = "stop_polygons"
STOP_LINE_LIST = "traffic_light_stop_line_fids"

# layer -> (decode its geometry?, attribute columns we read). Columns marked required in
# map_layers must exist; the others we read are optional (NULL-filled when absent).
_READ: dict[str, tuple[bool, tuple[str, ...]]] = {
    LANES: (True, ("lane_fid", "lane_group_fid", "lane_index", "speed_limit_mps")),
    BASELINES: (True, ("lane_fid", "lane_connector_fid")),
    # the connector's centerline is its baseline path, so its own LINESTRING is not needed
    CONNECTORS: (
        False,
        (
            "exit_lane_fid",
            "entry_lane_fid",
            "lane_group_connector_fid",
            "intersection_fid",
            STOP_LINE_LIST,
            "speed_limit_mps",
            "turn_type_fid",
        ),
    ),
    CONNECTOR_POLYGONS: (True, ("lane_connector_fid",)),
    ROADBLOCKS: (True, ()),
    ROADBLOCK_CONNECTORS: (True, ("from_lane_group_fid", "to_lane_group_fid", "intersection_fid")),
    "intersections": (True, ("intersection_type_fid",)),
    STOP_LINES: (True, ("stop_polygon_type_fid",)),
    "crosswalks": (True, ()),
    "walkways": (True, ()),
    "carpark_areas": (True, ()),
    "generic_drivable_areas": (True, ()),
    "road_segments": (True, ()),
    "traffic_lights": (True, ()),
    "boundaries": (True, ("boundary_type_fid",)),
}
# layers no stage uses (kept for plots and reports): read when present, empty when absent, so a map
# the devkit reads is never refused for one of them
_OPTIONAL_LAYERS = {"intersections", "crosswalks", "walkways", "carpark_areas", "generic_drivable_areas",
                    "road_segments", "traffic_lights", "boundaries"}
# geometry that must be present in every row (the lane graph is built from it)
_GEOMETRY_REQUIRED = {LANES, BASELINES, CONNECTOR_POLYGONS}
# text columns the devkit needs as a non-NULL string in every row
_NON_NULL_TEXT = {(CONNECTORS, STOP_LINE_LIST)}


def read_layers(gpkg: Path) -> tuple[int, dict[str, Layer]]:
    """The projected EPSG code of ``gpkg`` and every layer map_reader builds from (``_READ``), each
    checked and read in bulk; a missing layer of ``_OPTIONAL_LAYERS`` comes back empty.

    Raises NuPlanFormatError (naming the gpkg path, layer, column and fid) for a file that cannot
    be opened or is not a GeoPackage, missing layers or columns, an undefined geometry CRS, a
    missing ``meta.projectedCoordSystem``, undecodable geometry and NULL ids."""
    try:
        con = sqlite3.connect(gpkg.resolve().as_uri() + "?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise NuPlanFormatError(gpkg, f"cannot open: {exc}") from None
    try:
        reader = _GpkgReader(con, gpkg)
        epsg = reader.projected_epsg()
        layers = {name: _empty_layer(cols) if name in _OPTIONAL_LAYERS and name not in reader.tables
                  else reader.layer(name, geom, cols, epsg) for name, (geom, cols) in _READ.items()}
    except sqlite3.DatabaseError as exc:
        raise NuPlanFormatError(gpkg, f"not a readable GeoPackage: {exc}") from None
    finally:
        con.close()
    return epsg, layers


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


@dataclass(frozen=True)
class Layer:
    fid: np.ndarray
    geometry: np.ndarray  # projected; all None where the geometry is not decoded
    cols: dict[str, np.ndarray]


class _GpkgReader:
    """Schema checks and bulk reads over one open GeoPackage connection."""

    def __init__(self, con: sqlite3.Connection, path: Path) -> None:
        self.con, self.path = con, path
        self.tables = {
            r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type IN ('table', 'view')")
        }
        for required in ("gpkg_geometry_columns", "gpkg_spatial_ref_sys"):
            if required not in self.tables:
                raise NuPlanFormatError(path, "GeoPackage metadata table missing", table=required)
        self.geometry_columns = {
            r[0]: (r[1], r[2])
            for r in con.execute("SELECT table_name, column_name, srs_id FROM gpkg_geometry_columns")
        }
        self.srs = {
            r[0]: (r[1], r[2], r[3])
            for r in con.execute(
                "SELECT srs_id, organization, organization_coordsys_id, definition FROM gpkg_spatial_ref_sys"
            )
        }
        self._srs_epsg: dict[int, int] = {}

    def error(
        self, reason: str, table: str | None = None, column: str | None = None, row: int | None = None
    ) -> NuPlanFormatError:
        return NuPlanFormatError(self.path, reason, table=table, column=column, row=row)

    def columns_of(self, layer: str) -> set[str]:
        if layer not in self.tables:
            raise self.error("layer missing", table=layer)
        return {r[1] for r in self.con.execute(f"PRAGMA table_info({_quote(layer)})")}

    def projected_epsg(self) -> int:
        """The EPSG code of ``meta.projectedCoordSystem`` (must be a projected CRS)."""
        cols = self.columns_of(META)
        for col in ("key", "value"):
            if col not in cols:
                raise self.error("column missing", table=META, column=col)
        rows = self.con.execute(
            "SELECT value FROM meta WHERE key = ? ORDER BY rowid", (PROJECTED_CRS_KEY,)
        ).fetchall()
        if not rows:
            raise self.error(f"no row with key {PROJECTED_CRS_KEY!r}", table=META, column="key")
        value = rows[0][0]
        try:
            crs = pyproj.CRS.from_user_input(value)
        except (pyproj.exceptions.CRSError, TypeError):
            crs = None
        epsg = crs.to_epsg() if crs is not None and crs.is_projected else None
        if epsg is None:
            raise self.error(
                f"{PROJECTED_CRS_KEY} = {value!r} is not a projected CRS with an EPSG code",
                table=META,
                column="value",
            )
        return epsg

    def source_epsg(self, layer: str, srs_id: int) -> int:
        """The EPSG code of a layer's geographic CRS (srs -1 / 0 are 'undefined' and refused)."""
        if srs_id in self._srs_epsg:
            return self._srs_epsg[srs_id]
        if srs_id not in self.srs:
            raise self.error(f"srs_id {srs_id} not in gpkg_spatial_ref_sys", table=layer, column="srs_id")
        org, code, definition = self.srs[srs_id]
        crs = None
        if srs_id not in (-1, 0):
            try:
                if isinstance(org, str) and org.upper() == "EPSG" and isinstance(code, int):
                    crs = pyproj.CRS.from_epsg(code)
                else:
                    crs = pyproj.CRS.from_wkt(definition)
            except (pyproj.exceptions.CRSError, TypeError):
                crs = None
        epsg = crs.to_epsg() if crs is not None and crs.is_geographic else None
        if epsg is None:
            raise self.error(
                f"srs_id {srs_id} is not a defined geographic CRS with an EPSG code",
                table=layer,
                column="srs_id",
            )
        self._srs_epsg[srs_id] = epsg
        return epsg

    def layer(self, name: str, with_geometry: bool, read: tuple[str, ...], epsg: int) -> Layer:
        """Check a layer's schema and values, then read ``fid``, the geometry and ``read`` columns."""
        spec = LAYERS_BY_NAME[name]
        present = self.columns_of(name)
        if "fid" not in present:
            raise self.error("column missing", table=name, column="fid")
        # required by the devkit and read here; one the devkit needs but no stage uses may be absent
        for col in spec.required_columns:
            if col in read and col not in present:
                raise self.error("column missing", table=name, column=col)
        if name not in self.geometry_columns:
            raise self.error("layer has no gpkg_geometry_columns row", table=name)
        geom_col, srs_id = self.geometry_columns[name]
        if geom_col not in present:
            raise self.error(
                "geometry column named in gpkg_geometry_columns missing", table=name, column=geom_col
            )
        src_epsg = self.source_epsg(name, srs_id)

        types = {c.name: c for c in spec.columns}
        # allowed SQLite storage classes per checked column; one scan finds the first bad value
        allowed: dict[str, tuple[str, ...]] = {"fid": ("integer",)}
        for c in spec.columns:
            if c.not_null and c.name in present:
                allowed[c.name] = ("integer",)
        for col in read:
            if col in allowed or col not in present:
                continue
            if (name, col) in _NON_NULL_TEXT:
                allowed[col] = ("text",)
            elif types[col].sql_type == INT:
                allowed[col] = ("integer", "null")
            elif types[col].sql_type == REAL:
                allowed[col] = ("integer", "real", "null")
        self._check_storage(name, allowed)

        selected = [col for col in read if col in present]
        sql = ", ".join(_quote(c) for c in ["fid", geom_col, *selected])
        rows = self.con.execute(f"SELECT {sql} FROM {_quote(name)} ORDER BY fid").fetchall()
        n = len(rows)
        columns = list(zip(*rows)) if n else [()] * (2 + len(selected))
        fid = np.fromiter(columns[0], dtype=np.int64, count=n)
        if (fid < 0).any():
            raise self.error(
                "negative fid (-1 means 'none' in this toolkit)",
                table=name,
                column="fid",
                row=int(fid[np.argmax(fid < 0)]),
            )
        dup = np.flatnonzero(np.diff(fid) == 0)
        if dup.size:
            raise self.error("duplicate fid", table=name, column="fid", row=int(fid[dup[0]]))

        geometry = np.full(n, None, dtype=object)
        if with_geometry:
            decoded = decode_gpb(columns[1], path=self.path, layer=name, column=geom_col, fids=fid)
            if name in _GEOMETRY_REQUIRED and shapely.is_missing(decoded).any():
                i = int(np.argmax(shapely.is_missing(decoded)))
                raise self.error("geometry is NULL", table=name, column=geom_col, row=int(fid[i]))
            geometry = project_geometries(decoded, src_epsg, epsg)

        values = dict(zip(selected, columns[2:]))
        cols: dict[str, np.ndarray] = {}
        for col in read:
            sql_type = types[col].sql_type
            raw = values.get(col, [None] * n)
            if sql_type == INT:
                cols[col] = pa.array(raw, type=pa.int64()).fill_null(NO_ID).to_numpy()
            elif sql_type == REAL:
                cols[col] = pa.array(raw, type=pa.float64()).to_numpy(zero_copy_only=False)
            else:
                cols[col] = np.array(raw, dtype=object)
        return Layer(fid, geometry, cols)

    def _check_storage(self, layer: str, allowed: dict[str, tuple[str, ...]]) -> None:
        cases = " ".join(
            f"WHEN typeof({_quote(c)}) NOT IN ({', '.join(repr(t) for t in kinds)}) "
            f"THEN {_sql_text(c)} || ':' || typeof({_quote(c)})"
            for c, kinds in allowed.items()
        )
        bad = self.con.execute(
            f"SELECT fid, bad FROM (SELECT fid, CASE {cases} END AS bad FROM {_quote(layer)}) "
            "WHERE bad IS NOT NULL ORDER BY fid LIMIT 1"
        ).fetchone()
        if bad is None:
            return
        fid, what = bad
        col, kind = what.rsplit(":", 1)
        kinds = allowed[col]
        expected = "a number" if "real" in kinds else "a string" if "text" in kinds else "an integer"
        not_null = "null" not in kinds
        reason = (
            f"NULL where {expected} is required in every row"
            if kind == "null"
            else f"{kind} value where {expected}{' (NOT NULL)' if not_null else ' or NULL'} is required"
        )
        raise self.error(reason, table=layer, column=col, row=fid)


def _sql_text(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def _empty_layer(read: tuple[str, ...]) -> Layer:
    """A layer with no rows: what a map without one of ``_OPTIONAL_LAYERS`` holds of it."""
    types = {c.name: c.sql_type for layer in LAYERS_BY_NAME.values() for c in layer.columns}
    empty = {INT: np.zeros(0, np.int64), REAL: np.zeros(0, np.float64)}
    return Layer(np.zeros(0, np.int64), np.zeros(0, dtype=object),
                  {col: empty.get(types[col], np.zeros(0, dtype=object)) for col in read})
