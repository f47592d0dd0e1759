"""A map's lane graph as ingest wrote it (scenes/maps/location=<name>/lanes.parquet): geometry
decoded once, neighbours and successors as row-index arrays. Read by mining and the TOFG builder."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import polars as pl
import shapely


@dataclass(frozen=True, eq=False)
class SceneMap:
    id: np.ndarray
    is_connector: np.ndarray
    roadblock_id: np.ndarray
    left: np.ndarray  # row of the left neighbour lane, -1 if none
    right: np.ndarray
    successors: list[np.ndarray]  # rows
    predecessors: list[np.ndarray]
    centerline: np.ndarray  # shapely LineStrings, UTM
    polygon: np.ndarray
    width_m: np.ndarray
    # NaN where the map has none; last and optional so hand-built maps that predate it still construct
    speed_limit_mps: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.speed_limit_mps is None:
            object.__setattr__(self, "speed_limit_mps", np.full(len(self.id), np.nan))

    @cached_property
    def tree(self) -> shapely.STRtree:
        return shapely.STRtree(self.polygon)

    @classmethod
    def read(cls, scenes: Path, location: str) -> SceneMap:
        path = Path(scenes) / "maps" / f"location={location}" / "lanes.parquet"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no ingested map for location {location!r} (run tofg-data ingest)")
        df = pl.read_parquet(path)
        ids = df["id"].to_numpy()
        order = np.argsort(ids)

        def rows(values: np.ndarray) -> np.ndarray:
            pos = np.clip(np.searchsorted(ids[order], values), 0, len(ids) - 1)
            return np.where((values >= 0) & (ids[order][pos] == values), order[pos], -1)

        return cls(
            id=ids, is_connector=df["is_connector"].to_numpy(), roadblock_id=df["roadblock_id"].to_numpy(),
            left=rows(df["left_id"].to_numpy()), right=rows(df["right_id"].to_numpy()),
            successors=[rows(np.asarray(v, dtype=np.int64)) for v in df["successor_ids"].to_list()],
            predecessors=[rows(np.asarray(v, dtype=np.int64)) for v in df["predecessor_ids"].to_list()],
            centerline=shapely.from_wkb(df["centerline_wkb"].to_numpy()),
            polygon=shapely.from_wkb(df["polygon_wkb"].to_numpy()),
            width_m=df["width_m"].to_numpy(),
            speed_limit_mps=df["speed_limit_mps"].to_numpy().astype(np.float64),
        )
