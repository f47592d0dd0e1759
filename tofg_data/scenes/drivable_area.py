"""A map's drivable area as ingest wrote it (scenes/maps/location=<name>/drivable_area.parquet):
the polygons whose union is the devkit's DRIVABLE_AREA, with the queries closed-loop scoring needs
(how far points are outside it, whether polygons lie inside it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import shapely
import shapely.errors

from tofg_data.ingest import layout
from tofg_data.ingest import scene_schema as S

FILE_NAME = f"{S.MAP_DRIVABLE_AREA.name}.parquet"


@dataclass(frozen=True, eq=False)
class DrivableArea:
    """The drivable-area polygons of one map, UTM metres; row ``i`` is polygon ``id[i]`` of ``layer[i]``.

    A map without any of the four layers has an empty area: every point is outside it (distance
    inf) and no polygon is inside it.
    """

    layer: np.ndarray  # (P,) str: road_segment / intersection / generic_drivable_area / carpark_area
    id: np.ndarray  # (P,) int64, the fid in its layer
    polygon: np.ndarray  # (P,) shapely polygons, UTM
    _buffered: dict[float, shapely.Geometry] = field(default_factory=dict, init=False, repr=False)

    @cached_property
    def union(self) -> shapely.Geometry:
        """The devkit's DRIVABLE_AREA (the union of all polygons), prepared for fast predicates."""
        area = shapely.union_all(self.polygon)
        shapely.prepare(area)
        return area

    @cached_property
    def _tree(self) -> shapely.STRtree:
        # nearest polygon = distance to the union, without measuring against the union's long rings
        return shapely.STRtree(self.polygon)

    def distance_outside_m(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Per point (x, y in UTM metres, any equal shapes): 0 inside the area or on its boundary,
        else the distance to it in metres; inf everywhere for an empty area."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if len(self.polygon) == 0:
            return np.full(x.shape, np.inf)
        hits, distance_m = self._tree.query_nearest(shapely.points(x.ravel(), y.ravel()), return_distance=True,
                                                    all_matches=False)
        out = np.full(x.size, np.nan)  # a NaN coordinate is no point: it stays NaN
        out[hits[0]] = distance_m
        return out.reshape(x.shape)

    def contains_polygons(self, polygons: np.ndarray, tolerance_m: float = 0.0) -> np.ndarray:
        """Per polygon: whether it lies entirely inside the area grown by ``tolerance_m`` metres.

        A small tolerance (1e-6 m) absorbs round-off where a polygon shares an edge with the area
        (map files round-trip through lon/lat). The grown area is built once per tolerance; its
        round corners are polylines, so it is up to 2 % of ``tolerance_m`` short at convex corners.
        """
        if tolerance_m < 0:
            raise ValueError(f"tolerance_m must be >= 0, got {tolerance_m}")
        polygons = np.asarray(polygons, dtype=object)
        if len(self.polygon) == 0:
            return np.zeros(polygons.shape, dtype=bool)
        return shapely.covers(self._grown(tolerance_m), polygons)

    def _grown(self, tolerance_m: float) -> shapely.Geometry:
        if tolerance_m == 0:
            return self.union
        if tolerance_m not in self._buffered:
            grown = shapely.buffer(self.union, tolerance_m)
            shapely.prepare(grown)
            self._buffered[tolerance_m] = grown
        return self._buffered[tolerance_m]

    @classmethod
    def read(cls, scenes: Path, location: str) -> DrivableArea:
        """The drivable area ingest wrote for ``location`` under the scenes folder ``scenes``.

        FileNotFoundError (naming the file) if it is missing, e.g. a scenes folder ingested before
        the table existed: rerunning `tofg-data ingest` on it adds the table. ValueError naming the
        file if it is damaged (not Parquet, other columns, an unknown layer, invalid WKB).
        """
        path = Path(scenes) / layout.MAPS / f"location={location}" / FILE_NAME
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no drivable area ingested for location {location!r}; "
                                    "re-run `tofg-data ingest` on this scenes folder to add it")
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as e:
            raise ValueError(f"{path}: not a readable Parquet file ({e})") from e
        expected = S.MAP_DRIVABLE_AREA.arrow_schema()
        if not table.schema.remove_metadata().equals(expected):
            raise ValueError(f"{path}: columns {table.schema.names} {table.schema.types} are not the "
                             f"drivable_area schema {expected.names} {expected.types}")
        nulls = [c for c in expected.names if table[c].null_count]
        if nulls:
            raise ValueError(f"{path}: NULL in column {nulls[0]}")
        layer = np.asarray(table["layer"].to_pylist(), dtype=object)
        unknown = sorted(set(layer) - set(S.DRIVABLE_AREA_LAYERS))
        if unknown:
            raise ValueError(f"{path}: unknown layer {unknown[0]!r}; expected one of "
                             f"{', '.join(S.DRIVABLE_AREA_LAYERS)}")
        try:
            polygon = shapely.from_wkb(np.asarray(table["polygon_wkb"].to_pylist(), dtype=object))
        except shapely.errors.GEOSException as e:
            raise ValueError(f"{path}: polygon_wkb is not valid WKB ({e})") from e
        if not np.isin(shapely.get_type_id(polygon), (3, 6)).all():  # Polygon, MultiPolygon
            raise ValueError(f"{path}: polygon_wkb holds geometry other than polygons")
        return cls(layer=layer.astype(str), id=table["id"].to_numpy().astype(np.int64), polygon=polygon)
