"""A map's lane graph as ingest wrote it (scenes/maps/location=<name>/lanes.parquet), ready for
map matching: geometry decoded once, neighbours and successors as index arrays."""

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
        )

    def neighbour_side(self, a: int, b: int) -> str | None:
        """'left' / 'right' if lane ``b`` is beside ``a``, directly or across a connector (a's
        neighbour continues into b, or a continues into b's neighbour); else None."""
        for side, arr in (("left", self.left), ("right", self.right)):
            if arr[a] == b:
                return side
            na = arr[a]
            if na >= 0 and _reach(self, na, b):
                return side
            if any(arr[x] >= 0 and arr[x] == b for x in _next_lanes(self, a)):
                return side
        return None


def _next_lanes(m: SceneMap, a: int) -> list[int]:
    """Lanes one connector ahead of ``a``."""
    out = []
    for c in m.successors[a]:
        out += [int(x) for x in m.successors[c]] if m.is_connector[c] else [int(c)]
    return out


def _reach(m: SceneMap, a: int, b: int) -> bool:
    """``b`` follows ``a`` through at most one connector."""
    return b in _next_lanes(m, a) or b in [int(c) for c in m.successors[a]]
