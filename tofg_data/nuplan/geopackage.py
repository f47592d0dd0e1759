"""GeoPackage: the binary geometry codec (GPB) and a minimal, deterministic container writer.

GPB layout (OGC GeoPackage 1.2 section 2.1.3; docs/NUPLAN_FORMAT.md §2.3): ``b"GP"``,
version byte 0, a flags byte (bit 0 byte order of the header, bits 1-3 envelope code, bit 4 empty,
bit 5 extended), an int32 srs id, the envelope doubles, then standard (ISO or EWKB) WKB.

Decoding parses every header at once with numpy over the Arrow buffer of all blobs and hands all
WKB payloads to one ``shapely.from_wkb`` call per header size (at most five sizes exist).

The writer produces what GDAL produces for vector layers: the GeoPackage pragmas, the three core
metadata tables, one feature table per layer (``fid INTEGER PRIMARY KEY AUTOINCREMENT``), and the
``gpkg_rtree_index`` spatial index (virtual R-tree table and its triggers) where SQLite has R-tree.
Only WGS84 lon/lat (srs 4326) feature tables are written, as in nuPlan maps.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import shapely

from tofg_data.atomic_files import atomic_output
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.map_layers import GEOMETRY_COLUMN, WGS84_SRS_ID, LayerColumn

GPKG_APPLICATION_ID = 0x47504B47  # "GPKG"
GPKG_USER_VERSION = 10200  # GeoPackage 1.2.0

GPB_MAGIC = b"GP"
_FLAG_LITTLE_ENDIAN = 0x01
_FLAG_EMPTY = 0x10
_FLAG_EXTENDED = 0x20
# envelope code -> envelope bytes; codes 5..7 are invalid (-1)
_ENVELOPE_BYTES = np.array([0, 32, 48, 48, 64, -1, -1, -1], dtype=np.int64)
_HEADER_BYTES = 8
# the longest header encode_gpb writes (XYZ envelope); shorter ones are cut from it
_GDAL_HEADER = np.dtype(
    [("magic", "S2"), ("version", "u1"), ("flags", "u1"), ("srs_id", "<i4"), ("envelope", "<f8", (6,))]
)

# the WKT1 definition of EPSG:4326 given in the GeoPackage specification (Annex C)
WGS84_WKT = (
    'GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563,'
    'AUTHORITY["EPSG","7030"]],AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0,'
    'AUTHORITY["EPSG","8901"]],UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],'
    'AUTHORITY["EPSG","4326"]]'
)
# gpkg_contents.last_change of every table: a constant, so that the same content gives the same bytes
LAST_CHANGE = "1970-01-01T00:00:00.000Z"
RTREE_EXTENSION = "gpkg_rtree_index"
RTREE_DEFINITION = "http://www.geopackage.org/spec120/#extension_rtree"


# ---------------------------------------------------------------------------------------------
# GPB codec


def decode_gpb(
    blobs: Sequence[bytes | None],
    *,
    path: Path | str,
    layer: str,
    column: str,
    fids: npt.ArrayLike | None = None,
) -> np.ndarray:
    """Decode GeoPackage geometry blobs into an object array of shapely geometries.

    NULL blobs give None. ``fids`` (default: the position) name the row in errors. Raises
    NuPlanFormatError naming file, layer, column and fid for a blob that is not a geometry: bad
    magic or version, envelope code > 4, the extended flag, a truncated header or invalid WKB.
    """
    n = len(blobs)
    row_ids = np.arange(n) if fids is None else np.asarray(fids)
    out = np.full(n, None, dtype=object)
    if n == 0:
        return out

    def fail(i: int, reason: str) -> NuPlanFormatError:
        return NuPlanFormatError(path, reason, table=layer, column=column, row=int(row_ids[i]))

    try:
        arr = pa.array(blobs, type=pa.large_binary())
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        i = next(i for i, b in enumerate(blobs) if b is not None and not isinstance(b, (bytes, str)))
        raise fail(i, f"geometry is a {type(blobs[i]).__name__}, not a GeoPackage blob") from None
    valid = arr.is_valid().to_numpy(zero_copy_only=False)
    bufs = arr.buffers()
    offsets = np.frombuffer(bufs[1], dtype=np.int64)[arr.offset : arr.offset + n + 1]
    data = np.frombuffer(bufs[2], dtype=np.uint8) if bufs[2] is not None else np.zeros(0, np.uint8)
    starts, lengths = offsets[:-1], np.diff(offsets)

    # the 8 fixed header bytes of every blob, zero where the blob is shorter
    head = np.zeros((n, _HEADER_BYTES), dtype=np.uint8)
    for k in range(_HEADER_BYTES):
        ok = valid & (lengths > k)
        head[ok, k] = data[starts[ok] + k]
    flags = head[:, 3]
    env_code = (flags >> 1) & 7
    empty = (flags & _FLAG_EMPTY) != 0
    header_len = _HEADER_BYTES + _ENVELOPE_BYTES[env_code]
    payload_len = lengths - header_len

    checks: list[tuple[np.ndarray, Callable[[int], str]]] = [
        (lengths < _HEADER_BYTES, lambda i: f"GeoPackage geometry blob truncated: {lengths[i]} bytes"),
        (
            (head[:, 0] != GPB_MAGIC[0]) | (head[:, 1] != GPB_MAGIC[1]),
            lambda i: f"bad GeoPackage geometry magic {bytes(head[i, :2])!r}, expected b'GP'",
        ),
        (head[:, 2] != 0, lambda i: f"unsupported GeoPackage geometry version {head[i, 2]}"),
        (env_code > 4, lambda i: f"invalid GeoPackage envelope code {env_code[i]}"),
        (
            (flags & _FLAG_EXTENDED) != 0,
            lambda i: "extended GeoPackage geometry (flags bit 5) is not supported",
        ),
        (
            (payload_len < 0) | ((payload_len == 0) & ~empty),
            lambda i: (
                f"GeoPackage geometry blob truncated: {lengths[i]} bytes, "
                f"header and envelope need {header_len[i]} plus WKB"
            ),
        ),
    ]
    bad = np.zeros(n, dtype=bool)
    for mask, _ in checks:
        bad |= mask & valid
    if bad.any():
        i = int(np.argmax(bad))
        reason = next(msg for mask, msg in checks if mask[i])
        raise fail(i, reason(i))

    # an empty geometry may come without any WKB after its header
    bare_empty = valid & empty & (payload_len == 0)
    if bare_empty.any():
        out[bare_empty] = shapely.from_wkt("GEOMETRYCOLLECTION EMPTY")
    todo = valid & ~bare_empty
    invalid: list[int] = []
    for size in np.unique(header_len[todo]):
        idx = np.flatnonzero(todo & (header_len == size))
        # an explicit stop: pyarrow 26 miscomputes buffer sizes for stop=None
        payload = pc.binary_slice(arr.take(pa.array(idx)), int(size), int(lengths[idx].max()))
        geoms = shapely.from_wkb(payload.to_numpy(zero_copy_only=False), on_invalid="ignore")
        missing = shapely.is_missing(geoms)
        if missing.any():
            invalid.append(int(idx[np.argmax(missing)]))
        out[idx] = geoms
    if invalid:
        raise fail(min(invalid), "invalid WKB after the GeoPackage geometry header")
    return out


def encode_gpb(geoms: npt.ArrayLike, srs_id: int = WGS84_SRS_ID) -> list[bytes]:
    """Encode shapely geometries as GDAL writes them: a little-endian header + ISO WKB.

    Like GDAL (checked against GDAL 3.12): a point has no envelope, a Z geometry an XYZ envelope
    (code 2), any other an XY envelope (code 1), and an empty geometry the empty flag and no
    envelope. None is not encodable (store NULL instead).
    """
    arr = np.asarray(geoms, dtype=object)
    n = len(arr)
    if n == 0:
        return []
    if shapely.is_missing(arr).any():
        raise ValueError("encode_gpb: None is not a geometry; store NULL instead")
    empty = shapely.is_empty(arr)
    point = shapely.get_type_id(arr) == shapely.GeometryType.POINT
    xyz = shapely.has_z(arr) & ~empty & ~point
    code = np.where(empty | point, 0, np.where(xyz, 2, 1))
    header = np.zeros(n, dtype=_GDAL_HEADER)
    header["magic"] = GPB_MAGIC
    header["flags"] = _FLAG_LITTLE_ENDIAN | (code << 1) | np.where(empty, _FLAG_EMPTY, 0)
    header["srs_id"] = srs_id
    header["envelope"][:, :4] = shapely.bounds(arr)[:, [0, 2, 1, 3]]  # minx, maxx, miny, maxy
    if xyz.any():
        coords, index = shapely.get_coordinates(arr[xyz], include_z=True, return_index=True)
        zmin, zmax = np.full(int(xyz.sum()), np.inf), np.full(int(xyz.sum()), -np.inf)
        np.minimum.at(zmin, index, coords[:, 2])
        np.maximum.at(zmax, index, coords[:, 2])
        header["envelope"][xyz, 4], header["envelope"][xyz, 5] = zmin, zmax
    heads = pa.FixedSizeBinaryArray.from_buffers(
        pa.binary(_GDAL_HEADER.itemsize), n, [None, pa.py_buffer(header.tobytes())]
    ).cast(pa.binary())
    for c in (0, 1):  # cut the fixed-size header down to its envelope size
        if (code == c).any():
            short = pc.binary_slice(heads, 0, _HEADER_BYTES + int(_ENVELOPE_BYTES[c]))
            heads = pc.if_else(pa.array(code == c), short, heads)
    wkb = pa.array(shapely.to_wkb(arr, byte_order=1, flavor="iso"), type=pa.binary())
    return pc.binary_join_element_wise(heads, wkb, b"").to_numpy(zero_copy_only=False).tolist()


# ---------------------------------------------------------------------------------------------
# container writer


@dataclass(frozen=True)
class GpkgTable:
    """One table to write: a WGS84 feature table (geometry_type set) or an attributes table.

    ``values`` holds one Python list per column of ``columns`` (None = NULL), each as long as
    ``fid``; ``geometry`` holds lon/lat shapely geometries (None = NULL) for feature tables.
    """

    name: str
    geometry_type: str | None
    columns: tuple[LayerColumn, ...]
    fid: np.ndarray
    values: tuple[list, ...]
    geometry: np.ndarray | None = None


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def quote_identifier(name: str) -> str:
    """A double-quoted SQL identifier; only plain names are accepted (they come from code, not data)."""
    if not _IDENTIFIER.match(name):
        raise ValueError(f"not a plain SQL identifier: {name!r}")
    return f'"{name}"'


@lru_cache(maxsize=1)
def sqlite_has_rtree() -> bool:
    """Whether this SQLite build has the R-tree module (almost all do)."""
    con = sqlite3.connect(":memory:")
    try:
        con.execute("CREATE VIRTUAL TABLE t USING rtree(id, minx, maxx)")
        return True
    except sqlite3.OperationalError:
        return False
    finally:
        con.close()


_CORE_DDL = (
    """CREATE TABLE gpkg_spatial_ref_sys (
  srs_name TEXT NOT NULL,
  srs_id INTEGER NOT NULL PRIMARY KEY,
  organization TEXT NOT NULL,
  organization_coordsys_id INTEGER NOT NULL,
  definition TEXT NOT NULL,
  description TEXT
)""",
    """CREATE TABLE gpkg_contents (
  table_name TEXT NOT NULL PRIMARY KEY,
  data_type TEXT NOT NULL,
  identifier TEXT UNIQUE,
  description TEXT DEFAULT '',
  last_change DATETIME NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  min_x DOUBLE,
  min_y DOUBLE,
  max_x DOUBLE,
  max_y DOUBLE,
  srs_id INTEGER,
  CONSTRAINT fk_gc_r_srs_id FOREIGN KEY (srs_id) REFERENCES gpkg_spatial_ref_sys(srs_id)
)""",
    """CREATE TABLE gpkg_geometry_columns (
  table_name TEXT NOT NULL,
  column_name TEXT NOT NULL,
  geometry_type_name TEXT NOT NULL,
  srs_id INTEGER NOT NULL,
  z TINYINT NOT NULL,
  m TINYINT NOT NULL,
  CONSTRAINT pk_geom_cols PRIMARY KEY (table_name, column_name),
  CONSTRAINT uk_gc_table_name UNIQUE (table_name),
  CONSTRAINT fk_gc_tn FOREIGN KEY (table_name) REFERENCES gpkg_contents(table_name),
  CONSTRAINT fk_gc_srs FOREIGN KEY (srs_id) REFERENCES gpkg_spatial_ref_sys (srs_id)
)""",
    """CREATE TABLE gpkg_extensions (
  table_name TEXT,
  column_name TEXT,
  extension_name TEXT NOT NULL,
  definition TEXT NOT NULL,
  scope TEXT NOT NULL,
  CONSTRAINT ge_tce UNIQUE (table_name, column_name, extension_name)
)""",
)

_SRS_ROWS = (
    (
        "Undefined cartesian SRS",
        -1,
        "NONE",
        -1,
        "undefined",
        "undefined cartesian coordinate reference system",
    ),
    (
        "Undefined geographic SRS",
        0,
        "NONE",
        0,
        "undefined",
        "undefined geographic coordinate reference system",
    ),
    (
        "WGS 84 geodetic",
        WGS84_SRS_ID,
        "EPSG",
        WGS84_SRS_ID,
        WGS84_WKT,
        "longitude/latitude coordinates in decimal degrees on the WGS 84 spheroid",
    ),
)

# the six R-tree maintenance triggers of GeoPackage 1.2 (Annex F.3); {t} table, {c} geometry column
_RTREE_VALUES = "NEW.fid, ST_MinX(NEW.{c}), ST_MaxX(NEW.{c}), ST_MinY(NEW.{c}), ST_MaxY(NEW.{c})"
_RTREE_TRIGGERS = (
    "CREATE TRIGGER rtree_{t}_{c}_insert AFTER INSERT ON {t} "
    "WHEN (new.{c} NOT NULL AND NOT ST_IsEmpty(NEW.{c})) "
    "BEGIN INSERT OR REPLACE INTO rtree_{t}_{c} VALUES (" + _RTREE_VALUES + "); END",
    "CREATE TRIGGER rtree_{t}_{c}_update1 AFTER UPDATE OF {c} ON {t} "
    "WHEN OLD.fid = NEW.fid AND (NEW.{c} NOTNULL AND NOT ST_IsEmpty(NEW.{c})) "
    "BEGIN INSERT OR REPLACE INTO rtree_{t}_{c} VALUES (" + _RTREE_VALUES + "); END",
    "CREATE TRIGGER rtree_{t}_{c}_update2 AFTER UPDATE OF {c} ON {t} "
    "WHEN OLD.fid = NEW.fid AND (NEW.{c} ISNULL OR ST_IsEmpty(NEW.{c})) "
    "BEGIN DELETE FROM rtree_{t}_{c} WHERE id = OLD.fid; END",
    "CREATE TRIGGER rtree_{t}_{c}_update3 AFTER UPDATE ON {t} "
    "WHEN OLD.fid != NEW.fid AND (NEW.{c} NOTNULL AND NOT ST_IsEmpty(NEW.{c})) "
    "BEGIN DELETE FROM rtree_{t}_{c} WHERE id = OLD.fid; "
    "INSERT OR REPLACE INTO rtree_{t}_{c} VALUES (" + _RTREE_VALUES + "); END",
    "CREATE TRIGGER rtree_{t}_{c}_update4 AFTER UPDATE ON {t} "
    "WHEN OLD.fid != NEW.fid AND (NEW.{c} ISNULL OR ST_IsEmpty(NEW.{c})) "
    "BEGIN DELETE FROM rtree_{t}_{c} WHERE id IN (OLD.fid, NEW.fid); END",
    "CREATE TRIGGER rtree_{t}_{c}_delete AFTER DELETE ON {t} WHEN old.{c} NOT NULL "
    "BEGIN DELETE FROM rtree_{t}_{c} WHERE id = OLD.fid; END",
)


def write_geopackage(path: Path, tables: Sequence[GpkgTable]) -> None:
    """Write a GeoPackage holding ``tables``, atomically (temp name, fsync, rename).

    Same tables in the same order give byte-identical files with the same SQLite build.
    """
    with atomic_output(Path(path)) as tmp:
        con = sqlite3.connect(tmp, isolation_level=None)
        try:
            _write_all(con, tables)
        finally:
            con.close()


def _write_all(con: sqlite3.Connection, tables: Sequence[GpkgTable]) -> None:
    # a temp file needs no journal: a crash leaves only a temp file that is never renamed
    con.execute("PRAGMA journal_mode = OFF")
    con.execute("PRAGMA synchronous = OFF")
    con.execute(f"PRAGMA application_id = {GPKG_APPLICATION_ID}")
    con.execute(f"PRAGMA user_version = {GPKG_USER_VERSION}")
    rtree = sqlite_has_rtree()
    con.execute("BEGIN")
    for ddl in _CORE_DDL:
        con.execute(ddl)
    con.executemany("INSERT INTO gpkg_spatial_ref_sys VALUES (?, ?, ?, ?, ?, ?)", _SRS_ROWS)
    for table in tables:
        _write_table(con, table, rtree)
    con.execute("COMMIT")


def _write_table(con: sqlite3.Connection, table: GpkgTable, rtree: bool) -> None:
    name = quote_identifier(table.name)
    is_features = table.geometry_type is not None
    n = len(table.fid)
    if len(table.values) != len(table.columns) or any(len(v) != n for v in table.values):
        raise ValueError(f"{table.name}: every column needs one value per fid ({n})")
    defs = ['"fid" INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL']
    if is_features:
        defs.append(f"{quote_identifier(GEOMETRY_COLUMN)} {table.geometry_type}")
    for col in table.columns:
        defs.append(f"{quote_identifier(col.name)} {col.sql_type}{' NOT NULL' if col.not_null else ''}")
    con.execute(f"CREATE TABLE {name} ( " + ", ".join(defs) + ")")

    fids = np.asarray(table.fid, dtype=np.int64).tolist()
    columns: list[list] = [fids]
    bounds = None
    if is_features:
        geoms = np.asarray(table.geometry, dtype=object)
        present = ~shapely.is_missing(geoms)
        blobs = np.full(n, None, dtype=object)
        blobs[present] = encode_gpb(geoms[present])  # object target: bytes are kept as they are
        columns.append(blobs.tolist())
        bounds = shapely.bounds(geoms)  # NaN rows for None / empty
    columns.extend(table.values)
    marks = ", ".join("?" * len(columns))
    con.executemany(f"INSERT INTO {name} VALUES ({marks})", zip(*columns))

    if not is_features:
        con.execute(
            "INSERT INTO gpkg_contents (table_name, data_type, identifier, description, last_change) "
            "VALUES (?, 'attributes', ?, '', ?)",
            (table.name, table.name, LAST_CHANGE),
        )
        return
    has_env = ~np.isnan(bounds).any(axis=1)
    extent: tuple[float | None, ...] = (None, None, None, None)
    if has_env.any():
        lo, hi = bounds[has_env].min(axis=0), bounds[has_env].max(axis=0)
        extent = (float(lo[0]), float(lo[1]), float(hi[2]), float(hi[3]))
    con.execute(
        "INSERT INTO gpkg_contents VALUES (?, 'features', ?, '', ?, ?, ?, ?, ?, ?)",
        (table.name, table.name, LAST_CHANGE, *extent, WGS84_SRS_ID),
    )
    has_z = bool(shapely.has_z(geoms).any())
    con.execute(
        "INSERT INTO gpkg_geometry_columns VALUES (?, ?, ?, ?, ?, 0)",
        (table.name, GEOMETRY_COLUMN, table.geometry_type, WGS84_SRS_ID, int(has_z)),
    )
    if not rtree:
        return
    t, c = table.name, GEOMETRY_COLUMN  # both plain identifiers, checked above
    con.execute(f"CREATE VIRTUAL TABLE rtree_{t}_{c} USING rtree(id, minx, maxx, miny, maxy)")
    env_rows = np.column_stack([bounds[:, 0], bounds[:, 2], bounds[:, 1], bounds[:, 3]])[has_env]
    con.executemany(
        f"INSERT INTO rtree_{t}_{c} VALUES (?, ?, ?, ?, ?)",
        zip(np.asarray(fids)[has_env].tolist(), *env_rows.T.tolist()),
    )
    for trigger in _RTREE_TRIGGERS:
        con.execute(trigger.format(t=t, c=c))
    con.execute(
        "INSERT INTO gpkg_extensions VALUES (?, ?, ?, ?, 'write-only')",
        (t, c, RTREE_EXTENSION, RTREE_DEFINITION),
    )


def connect_for_update(path: Path | str) -> sqlite3.Connection:
    """Open a GeoPackage for editing with plain sqlite3.

    Registers the SQL functions the R-tree triggers call (``ST_IsEmpty``, ``ST_MinX`` ...), which
    GDAL provides and plain SQLite lacks; without them any INSERT or geometry UPDATE fails.
    An undecodable blob gives NULL, so the index skips it instead of the edit failing.
    """
    con = sqlite3.connect(path)

    def geometry(blob: bytes | None) -> shapely.Geometry | None:
        try:
            return decode_gpb([blob], path=path, layer="?", column="?")[0]
        except NuPlanFormatError:
            return None

    def is_empty(blob: bytes | None) -> int | None:
        g = geometry(blob)
        return None if g is None else int(g.is_empty)

    def bound(k: int) -> Callable[[bytes | None], float | None]:
        def f(blob: bytes | None) -> float | None:
            g = geometry(blob)
            return None if g is None or g.is_empty else float(g.bounds[k])

        return f

    con.create_function("ST_IsEmpty", 1, is_empty, deterministic=True)
    for name, k in (("ST_MinX", 0), ("ST_MinY", 1), ("ST_MaxX", 2), ("ST_MaxY", 3)):
        con.create_function(name, 1, bound(k), deterministic=True)
    return con
