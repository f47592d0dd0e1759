"""The typed, columnar nuPlan map: numpy + shapely arrays in UTM metres of the city.

Built by ``map_reader.read_map``. Every table is a frozen dataclass of equal-length arrays (one row
per feature); ids are the GeoPackage ``fid``s, ``-1`` means "none". Variable-length relations
(successors, lanes of a roadblock, stop lines of a connector) are CSR pairs: the items of row ``r``
are ``index[indptr[r]:indptr[r + 1]]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import numpy.typing as npt
import shapely

NO_ID = -1


class _IdLookup:
    """``row_of`` over an ``id`` column (a mixin for the table dataclasses)."""

    id: np.ndarray

    @cached_property
    def _id_order(self) -> tuple[np.ndarray, np.ndarray]:
        order = np.argsort(self.id, kind="stable")
        return order, self.id[order]

    def __len__(self) -> int:
        return len(self.id)

    def row_of(self, ids: npt.ArrayLike, *, default: int | None = None) -> np.ndarray:
        """Rows of ``ids`` (vectorised). Unknown ids raise KeyError, or map to ``default`` if given."""
        query = np.asarray(ids, dtype=np.int64)
        order, sorted_ids = self._id_order
        rows = np.full(query.shape, NO_ID if default is None else default, dtype=np.int64)
        found = np.zeros(query.shape, dtype=bool)
        if len(sorted_ids):
            pos = np.minimum(np.searchsorted(sorted_ids, query), len(sorted_ids) - 1)
            found = sorted_ids[pos] == query
            rows[found] = order[pos[found]]
        if default is None and not found.all():
            raise KeyError(f"unknown id {int(query[~found].flat[0])}")
        return rows


def _csr_items(indptr: np.ndarray, index: np.ndarray, row: int) -> np.ndarray:
    return index[indptr[row] : indptr[row + 1]]


@dataclass(frozen=True, eq=False)
class LaneTable(_IdLookup):
    """Lanes and lane connectors in one table (both are centerlines to a lane graph).

    Lanes come first (sorted by id), then connectors (sorted by id).

    - ``roadblock_id``: ``lane_group_fid`` of a lane, ``lane_group_connector_fid`` of a connector.
    - ``lane_index``: 0 = leftmost lane of its roadblock; -1 for connectors.
    - ``left_id`` / ``right_id``: the lane of the same roadblock with ``lane_index`` - 1 / + 1
      (the lowest id if a file repeats an index); -1 if none and for connectors.
    - ``intersection_id``: ``lane_connectors.intersection_fid``; -1 for lanes.
    - ``turn_type_fid``: ``lane_connectors.turn_type_fid`` (-1 if NULL or absent, and for lanes).
    - ``speed_limit_mps``: NaN where NULL.
    - ``stop_line_indptr`` / ``stop_line_ids``: CSR of the ``stop_polygons`` ids listed in a
      connector's ``traffic_light_stop_line_fids``; ``has_traffic_light`` = that list is non-empty.
    - ``centerline``: the ``baseline_paths`` LineString, in driving direction.
    - ``polygon``: ``lanes_polygons`` / ``gen_lane_connectors_scaled_width_polygons`` geometry.
    - ``width_m``: mean width = polygon area / centerline length (NaN for a zero-length line).
    - ``succ_*`` / ``pred_*``: CSR into rows of this table. A lane's successors are the connectors
      whose ``exit_lane_fid`` is the lane; a connector's successor is its ``entry_lane_fid``.
      Predecessors are the reverse edges. Items are sorted by row.
    """

    id: np.ndarray
    is_connector: np.ndarray
    roadblock_id: np.ndarray
    lane_index: np.ndarray
    speed_limit_mps: np.ndarray
    left_id: np.ndarray
    right_id: np.ndarray
    intersection_id: np.ndarray
    turn_type_fid: np.ndarray
    has_traffic_light: np.ndarray
    stop_line_indptr: np.ndarray
    stop_line_ids: np.ndarray
    centerline: np.ndarray
    polygon: np.ndarray
    width_m: np.ndarray
    succ_indptr: np.ndarray
    succ_index: np.ndarray
    pred_indptr: np.ndarray
    pred_index: np.ndarray

    @cached_property
    def length_m(self) -> np.ndarray:
        """Centerline lengths in metres (2-D)."""
        return shapely.length(self.centerline)

    @cached_property
    def polygon_tree(self) -> shapely.STRtree:
        """An STRtree over ``polygon``; tree indices are table rows."""
        return shapely.STRtree(self.polygon)

    def successors(self, row: int) -> np.ndarray:
        """Rows that follow ``row`` in driving direction."""
        return _csr_items(self.succ_indptr, self.succ_index, row)

    def predecessors(self, row: int) -> np.ndarray:
        """Rows that lead into ``row``."""
        return _csr_items(self.pred_indptr, self.pred_index, row)

    def stop_lines_of(self, row: int) -> np.ndarray:
        """The traffic-light stop line ids of ``row`` (empty for lanes)."""
        return _csr_items(self.stop_line_indptr, self.stop_line_ids, row)


@dataclass(frozen=True, eq=False)
class RoadblockTable(_IdLookup):
    """Roadblocks (``lane_groups_polygons``) then roadblock connectors (``lane_group_connectors``).

    - ``intersection_id``: -1 for roadblocks.
    - ``lane_indptr`` / ``lane_rows``: CSR of the rows of ``NuPlanMap.lanes`` in each roadblock,
      ordered by ``lane_index`` (then id).
    - ``succ_*`` / ``pred_*``: CSR into rows of this table: a roadblock is followed by the
      roadblock connectors whose ``from_lane_group_fid`` it is, a connector by its
      ``to_lane_group_fid``.
    """

    id: np.ndarray
    is_connector: np.ndarray
    intersection_id: np.ndarray
    polygon: np.ndarray
    lane_indptr: np.ndarray
    lane_rows: np.ndarray
    succ_indptr: np.ndarray
    succ_index: np.ndarray
    pred_indptr: np.ndarray
    pred_index: np.ndarray

    def lanes_of(self, row: int) -> np.ndarray:
        """Lane-table rows of the lanes (or lane connectors) of roadblock ``row``."""
        return _csr_items(self.lane_indptr, self.lane_rows, row)

    def successors(self, row: int) -> np.ndarray:
        """Roadblock rows that follow ``row``."""
        return _csr_items(self.succ_indptr, self.succ_index, row)

    def predecessors(self, row: int) -> np.ndarray:
        """Roadblock rows that lead into ``row``."""
        return _csr_items(self.pred_indptr, self.pred_index, row)


@dataclass(frozen=True, eq=False)
class FeatureTable(_IdLookup):
    """A plain layer: ids, an integer type code (-1 where the layer has none or it is NULL), geometry."""

    id: np.ndarray
    type_id: np.ndarray
    geometry: np.ndarray


@dataclass(frozen=True, eq=False)
class StopLineTable(FeatureTable):
    """``stop_polygons``; ``type_name`` is the devkit's StopLineType name of ``type_id``."""

    type_name: np.ndarray


@dataclass(frozen=True, eq=False)
class NuPlanMap:
    """One city's vector map in UTM metres (EPSG ``epsg``)."""

    map_name: str
    version: str
    path: Path
    epsg: int
    lanes: LaneTable
    roadblocks: RoadblockTable
    stop_lines: StopLineTable
    intersections: FeatureTable
    crosswalks: FeatureTable
    walkways: FeatureTable
    carpark_areas: FeatureTable
    generic_drivable_areas: FeatureTable
    road_segments: FeatureTable
    traffic_lights: FeatureTable
    boundaries: FeatureTable

    @cached_property
    def drivable_area(self) -> shapely.Geometry:
        """The devkit's DRIVABLE_AREA: union of road segments, intersections, generic drivable
        areas and car parks (lanes are not part of it)."""
        parts = np.concatenate(
            [
                self.road_segments.geometry,
                self.intersections.geometry,
                self.generic_drivable_areas.geometry,
                self.carpark_areas.geometry,
            ]
        )
        return shapely.union_all(parts)

    def lanes_containing(self, points: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Which lane / connector polygons contain (or touch) each point.

        ``points``: an (N, 2) array of UTM x, y or an array of shapely Points. Returns
        ``(point_index, lane_row)``, one pair per hit, sorted by point then lane row.
        """
        arr = np.asarray(points)
        geoms = shapely.points(arr) if arr.dtype != object else arr
        hits = self.lanes.polygon_tree.query(np.atleast_1d(geoms), predicate="intersects")
        order = np.lexsort((hits[1], hits[0]))
        return hits[0][order].astype(np.int64), hits[1][order].astype(np.int64)
