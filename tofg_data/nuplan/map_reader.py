"""Read a nuPlan map (maps root JSON + GeoPackage) into a ``NuPlanMap`` in UTM metres.

Follows docs/NUPLAN_FORMAT.md §2.1-§2.4 and §8: the maps JSON names the version, and so the
``map.gpkg``; ``gpkg_reader.py`` reads its layers (read-only sqlite3, no GDAL, geometry projected
to the CRS named by ``meta.projectedCoordSystem``); this module checks them against each other
(ids, references, one baseline per lane) and builds the lane graph and the tables. The reader is
as strict as the devkit where the devkit would break or silently return wrong data: every such
problem is a NuPlanFormatError naming the file, layer, column and fid.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import shapely

from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.gpkg_reader import (
    BASELINES,
    CONNECTOR_POLYGONS,
    CONNECTORS,
    LANES,
    ROADBLOCK_CONNECTORS,
    ROADBLOCKS,
    STOP_LINE_LIST,
    STOP_LINES,
    Layer,
    read_layers,
)
from tofg_data.nuplan.locations import MAPS_JSON_NAME
from tofg_data.nuplan.map_layers import STOP_LINE_TYPES
from tofg_data.nuplan.map_model import (
    NO_ID,
    FeatureTable,
    LaneTable,
    NuPlanMap,
    RoadblockTable,
    StopLineTable,
)


def read_map(maps_root: Path, map_name: str) -> NuPlanMap:
    """Read ``<maps_root>/<map_name>/<version>/map.gpkg``, the version taken from the maps JSON.

    Raises NuPlanFormatError (naming the JSON or gpkg path, layer, column and fid) for a missing
    or malformed JSON entry, a missing file, missing layers or columns, an undefined geometry
    CRS, a missing ``meta.projectedCoordSystem``, undecodable geometry, NULL ids, and broken
    references of the lane graph.
    """
    root = Path(maps_root)
    version = _map_version(root, map_name)
    gpkg = map_gpkg_path(root, map_name)
    epsg, layers = read_layers(gpkg)
    return _build_map(gpkg, map_name, version, epsg, layers)


def map_gpkg_path(maps_root: Path, map_name: str) -> Path:
    """``<maps_root>/<map_name>/<version>/map.gpkg``, checked to be listed and to exist."""
    root = Path(maps_root)
    version = _map_version(root, map_name)
    gpkg = root / map_name / version / "map.gpkg"
    if not gpkg.is_file():
        raise NuPlanFormatError(gpkg, f"map file missing (listed as {map_name} version {version})")
    return gpkg


def _map_version(root: Path, map_name: str) -> str:
    path = root / MAPS_JSON_NAME
    if not path.is_file():
        raise NuPlanFormatError(path, "maps JSON missing")
    try:
        listing = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NuPlanFormatError(path, f"not a readable JSON file: {exc}") from None
    if not isinstance(listing, dict) or map_name not in listing:
        raise NuPlanFormatError(path, f"map {map_name!r} is not listed")
    entry = listing[map_name]
    version = entry.get("version") if isinstance(entry, dict) else None
    if not isinstance(version, str):
        raise NuPlanFormatError(path, f"map {map_name!r} has no string 'version'")
    for part in (map_name, version):
        # both become path components: nothing may climb out of the maps root
        if part in ("", ".", "..") or "/" in part or "\\" in part:
            raise NuPlanFormatError(path, f"map {map_name!r}: {part!r} is not a plain folder name")
    return version


# ---------------------------------------------------------------------------------------------
# building the model


def _rows_in(sorted_ids: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of ``query`` in ``sorted_ids`` and whether each was found."""
    if len(sorted_ids) == 0:
        return np.zeros(len(query), dtype=np.int64), np.zeros(len(query), dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_ids, query), len(sorted_ids) - 1)
    return pos.astype(np.int64), sorted_ids[pos] == query


def _csr(
    src: np.ndarray, dst: np.ndarray, n: int, key: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """CSR (indptr, index) of edges src -> dst over ``n`` rows, items sorted by ``key`` then dst."""
    order = np.lexsort((dst, dst if key is None else key, src))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    return indptr, dst[order].astype(np.int64)


class _Builder:
    """Cross-layer checks and the assembly of the model tables."""

    def __init__(self, path: Path, layers: dict[str, Layer]) -> None:
        self.path, self.layers = path, layers

    def error(self, reason: str, table: str, column: str | None, row: int | None) -> NuPlanFormatError:
        return NuPlanFormatError(self.path, reason, table=table, column=column, row=row)

    def refs(self, layer: str, column: str, target: str, values: np.ndarray | None = None) -> np.ndarray:
        """Rows in ``target`` of ``layer.column`` (every value must be a fid of ``target``)."""
        src = self.layers[layer]
        vals = src.cols[column] if values is None else values
        pos, found = _rows_in(self.layers[target].fid, vals)
        if not found.all():
            i = int(np.argmax(~found))
            raise self.error(f"{int(vals[i])} is not a fid of {target}", layer, column, int(src.fid[i]))
        return pos

    def one_each(self, owner: str, layer: str, column: str) -> np.ndarray:
        """For every feature of ``owner``, the row of ``layer`` whose ``column`` is its fid;
        exactly one such row must exist (rows pointing elsewhere are ignored)."""
        owners = self.layers[owner].fid
        src = self.layers[layer]
        vals = src.cols[column]
        pos, found = _rows_in(owners, vals)
        rows = np.flatnonzero(found)
        counts = np.bincount(pos[rows], minlength=len(owners))
        if (counts == 0).any():
            oid = int(owners[np.argmax(counts == 0)])
            raise self.error(f"no {layer} row has {column} = {oid}", owner, None, oid)
        if (counts > 1).any():
            k = int(np.argmax(counts > 1))
            second = rows[pos[rows] == k][1]
            raise self.error(
                f"{owner} {int(owners[k])} has {counts[k]} {layer} rows", layer, column, int(src.fid[second])
            )
        match = np.empty(len(owners), dtype=np.int64)
        match[pos[rows]] = rows
        return match

    def disjoint(self, a: str, b: str) -> None:
        both = np.intersect1d(self.layers[a].fid, self.layers[b].fid)
        if both.size:
            raise self.error(
                f"fid also used in {a}; the two id spaces must not overlap", b, "fid", int(both[0])
            )

    def stop_line_lists(self) -> tuple[np.ndarray, np.ndarray]:
        """(connector row, stop polygon id) for every id listed in traffic_light_stop_line_fids."""
        conn = self.layers[CONNECTORS]
        frame = (
            pl.DataFrame(
                {
                    "row": np.arange(len(conn.fid)),
                    "ids": pl.Series(conn.cols[STOP_LINE_LIST], dtype=pl.String),
                }
            )
            .with_columns(pl.col("ids").str.split(","))
            .explode("ids")
            .with_columns(pl.col("ids").str.strip_chars())
            .filter(pl.col("ids") != "")
            .with_columns(pl.col("ids").cast(pl.Int64, strict=False).alias("id"))
        )
        garbage = frame.filter(pl.col("id").is_null())
        if garbage.height:
            row = garbage["row"][0]
            raise self.error(
                f"{garbage['ids'][0]!r} is not an integer id", CONNECTORS, STOP_LINE_LIST, int(conn.fid[row])
            )
        rows, ids = frame["row"].to_numpy().astype(np.int64), frame["id"].to_numpy().astype(np.int64)
        _, found = _rows_in(self.layers[STOP_LINES].fid, ids)
        if not found.all():
            i = int(np.argmax(~found))
            raise self.error(
                f"stop line {int(ids[i])} is not a fid of {STOP_LINES}",
                CONNECTORS,
                STOP_LINE_LIST,
                int(conn.fid[rows[i]]),
            )
        return rows, ids


def _neighbours(lanes: Layer) -> tuple[np.ndarray, np.ndarray]:
    """Left / right neighbour ids: same roadblock, lane_index - 1 / + 1 (-1 if none).

    A repeated (roadblock, lane_index) slot resolves to its lowest lane id, deterministically.
    """
    frame = pl.DataFrame(
        {
            "row": np.arange(len(lanes.fid)),
            "rb": lanes.cols["lane_group_fid"],
            "idx": lanes.cols["lane_index"],
            "id": lanes.fid,
        }
    )
    slots = frame.group_by("rb", "idx").agg(pl.col("id").min().alias("nb"))
    out = []
    for shift in (1, -1):  # the lane at idx - 1 is found under idx after shifting its slot by +1
        joined = frame.join(slots.with_columns(pl.col("idx") + shift), on=["rb", "idx"], how="left")
        out.append(joined.sort("row")["nb"].fill_null(NO_ID).to_numpy().astype(np.int64))
    return out[0], out[1]


def _feature(layer: Layer, type_column: str | None = None) -> FeatureTable:
    n = len(layer.fid)
    type_id = layer.cols[type_column] if type_column else np.full(n, NO_ID, dtype=np.int64)
    return FeatureTable(layer.fid, type_id, layer.geometry)


def _build_map(gpkg: Path, map_name: str, version: str, epsg: int, layers: dict[str, Layer]) -> NuPlanMap:
    b = _Builder(gpkg, layers)
    lanes, conn = layers[LANES], layers[CONNECTORS]
    rb, rbc = layers[ROADBLOCKS], layers[ROADBLOCK_CONNECTORS]
    bp, stops = layers[BASELINES], layers[STOP_LINES]
    n_lanes, n_conn, n_rb, n_rbc = len(lanes.fid), len(conn.fid), len(rb.fid), len(rbc.fid)

    # --- checks, each naming the first offending row
    mismatch = lanes.cols["lane_fid"] != lanes.fid
    if mismatch.any():
        i = int(np.argmax(mismatch))
        lane_fid = int(lanes.cols["lane_fid"][i])
        raise b.error(f"lane_fid {lane_fid} differs from fid", LANES, "lane_fid", int(lanes.fid[i]))
    b.disjoint(LANES, CONNECTORS)
    b.disjoint(ROADBLOCKS, ROADBLOCK_CONNECTORS)
    not_line = shapely.get_type_id(bp.geometry) != shapely.GeometryType.LINESTRING
    if not_line.any():
        i = int(np.argmax(not_line))
        got = bp.geometry[i].geom_type
        raise b.error(f"baseline path is a {got}, expected a LineString", BASELINES, None, int(bp.fid[i]))
    lane_bp = b.one_each(LANES, BASELINES, "lane_fid")
    conn_bp = b.one_each(CONNECTORS, BASELINES, "lane_connector_fid")
    conn_poly = b.one_each(CONNECTORS, CONNECTOR_POLYGONS, "lane_connector_fid")
    exit_row = b.refs(CONNECTORS, "exit_lane_fid", LANES)
    entry_row = b.refs(CONNECTORS, "entry_lane_fid", LANES)
    lane_rb = b.refs(LANES, "lane_group_fid", ROADBLOCKS)
    conn_rbc = b.refs(CONNECTORS, "lane_group_connector_fid", ROADBLOCK_CONNECTORS)
    rbc_from = b.refs(ROADBLOCK_CONNECTORS, "from_lane_group_fid", ROADBLOCKS)
    rbc_to = b.refs(ROADBLOCK_CONNECTORS, "to_lane_group_fid", ROADBLOCKS)
    stop_rows, stop_ids = b.stop_line_lists()
    stop_codes = np.array(sorted(STOP_LINE_TYPES), dtype=np.int64)
    stop_type = stops.cols["stop_polygon_type_fid"]
    pos, known = _rows_in(stop_codes, stop_type)
    if not known.all():
        i = int(np.argmax(~known))
        raise b.error(
            f"unknown stop line type {int(stop_type[i])}",
            STOP_LINES,
            "stop_polygon_type_fid",
            int(stops.fid[i]),
        )
    stop_names = np.array([STOP_LINE_TYPES[int(c)] for c in stop_codes], dtype=object)[pos]

    # --- lanes, then connectors
    n = n_lanes + n_conn
    conn_rows = n_lanes + np.arange(n_conn, dtype=np.int64)
    none_l = np.full(n_lanes, NO_ID, dtype=np.int64)
    none_c = np.full(n_conn, NO_ID, dtype=np.int64)
    left_id, right_id = _neighbours(lanes)
    stop_indptr, stop_line_ids = _csr(n_lanes + stop_rows, stop_ids, n)
    centerline = np.concatenate([bp.geometry[lane_bp], bp.geometry[conn_bp]])
    polygon = np.concatenate([lanes.geometry, layers[CONNECTOR_POLYGONS].geometry[conn_poly]])
    length = shapely.length(centerline)
    with np.errstate(divide="ignore", invalid="ignore"):
        width = np.where(length > 0, shapely.area(polygon) / length, np.nan)
    succ_src = np.concatenate([exit_row, conn_rows])  # lane -> connector, then connector -> lane
    succ_dst = np.concatenate([conn_rows, entry_row])
    succ_indptr, succ_index = _csr(succ_src, succ_dst, n)
    pred_indptr, pred_index = _csr(succ_dst, succ_src, n)
    lane_index = np.concatenate([lanes.cols["lane_index"], none_c])
    lane_table = LaneTable(
        id=np.concatenate([lanes.fid, conn.fid]),
        is_connector=np.arange(n) >= n_lanes,
        roadblock_id=np.concatenate([lanes.cols["lane_group_fid"], conn.cols["lane_group_connector_fid"]]),
        lane_index=lane_index,
        speed_limit_mps=np.concatenate([lanes.cols["speed_limit_mps"], conn.cols["speed_limit_mps"]]),
        left_id=np.concatenate([left_id, none_c]),
        right_id=np.concatenate([right_id, none_c]),
        intersection_id=np.concatenate([none_l, conn.cols["intersection_fid"]]),
        turn_type_fid=np.concatenate([none_l, conn.cols["turn_type_fid"]]),
        has_traffic_light=np.diff(stop_indptr) > 0,
        stop_line_indptr=stop_indptr,
        stop_line_ids=stop_line_ids,
        centerline=centerline,
        polygon=polygon,
        width_m=width,
        succ_indptr=succ_indptr,
        succ_index=succ_index,
        pred_indptr=pred_indptr,
        pred_index=pred_index,
    )

    # --- roadblocks, then roadblock connectors
    m = n_rb + n_rbc
    rbc_rows = n_rb + np.arange(n_rbc, dtype=np.int64)
    lane_indptr, lane_rows = _csr(
        np.concatenate([lane_rb, n_rb + conn_rbc]), np.arange(n, dtype=np.int64), m, key=lane_index
    )
    rb_src = np.concatenate([rbc_from, rbc_rows])  # roadblock -> connector, then connector -> roadblock
    rb_dst = np.concatenate([rbc_rows, rbc_to])
    rb_succ_indptr, rb_succ_index = _csr(rb_src, rb_dst, m)
    rb_pred_indptr, rb_pred_index = _csr(rb_dst, rb_src, m)
    roadblock_table = RoadblockTable(
        id=np.concatenate([rb.fid, rbc.fid]),
        is_connector=np.arange(m) >= n_rb,
        intersection_id=np.concatenate([np.full(n_rb, NO_ID, dtype=np.int64), rbc.cols["intersection_fid"]]),
        polygon=np.concatenate([rb.geometry, rbc.geometry]),
        lane_indptr=lane_indptr,
        lane_rows=lane_rows,
        succ_indptr=rb_succ_indptr,
        succ_index=rb_succ_index,
        pred_indptr=rb_pred_indptr,
        pred_index=rb_pred_index,
    )

    return NuPlanMap(
        map_name=map_name,
        version=version,
        path=gpkg,
        epsg=epsg,
        lanes=lane_table,
        roadblocks=roadblock_table,
        stop_lines=StopLineTable(stops.fid, stop_type, stops.geometry, stop_names),
        intersections=_feature(layers["intersections"], "intersection_type_fid"),
        crosswalks=_feature(layers["crosswalks"]),
        walkways=_feature(layers["walkways"]),
        carpark_areas=_feature(layers["carpark_areas"]),
        generic_drivable_areas=_feature(layers["generic_drivable_areas"]),
        road_segments=_feature(layers["road_segments"]),
        traffic_lights=_feature(layers["traffic_lights"]),
        boundaries=_feature(layers["boundaries"], "boundary_type_fid"),
    )
