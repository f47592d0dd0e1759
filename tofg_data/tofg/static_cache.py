"""Static maps kept on disk between processes: a real map at the paper resolution takes a minute to
resample and connect, and every build worker needs it. Plain arrays in an .npz (no pickle, loaded
with ``allow_pickle=False``), named by the map's content hash and the config hash, written
atomically; a stale or damaged file is rebuilt, never trusted."""

from __future__ import annotations

import hashlib
import zipfile
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

from tofg_data.atomic_files import atomic_output
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.segments import Segments
from tofg_data.tofg.static_edges import EdgeTable
from tofg_data.tofg.static_map import LaneSegments, StaticMap, build_static_map

STATIC_CACHE_VERSION = 1


def static_map_key(scenes: Path, location: str, config: TofgConfig) -> str:
    """Content of the map's lanes file + the config + this cache's version."""
    lanes = Path(scenes) / "maps" / f"location={location}" / "lanes.parquet"
    digest = hashlib.sha256(lanes.read_bytes())
    digest.update(config.config_hash().encode())
    digest.update(str(STATIC_CACHE_VERSION).encode())
    return digest.hexdigest()[:24]


def cached_static_map(scenes: Path, location: str, config: TofgConfig, cache_dir: Path) -> StaticMap:
    """The static map from ``cache_dir`` if there, else built from the scenes and stored."""
    path = Path(cache_dir) / f"static-{location}-{static_map_key(scenes, location, config)}.npz"
    if path.is_file():
        try:
            return load_static_map(path)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            pass  # damaged (e.g. a disk error): rebuild below and replace it
    static = build_static_map(SceneMap.read(scenes, location), config)
    save_static_map(static, path)
    return static


def save_static_map(static: StaticMap, path: Path) -> None:
    arrays: dict[str, np.ndarray] = {}
    _flatten(static, "", arrays)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(Path(path)) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def load_static_map(path: Path) -> StaticMap:
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return StaticMap(segments=_lane_segments(arrays, "segments."), lane_graph=_lane_segments(arrays, "lane_graph."))


def _flatten(obj: object, prefix: str, out: dict[str, np.ndarray]) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if is_dataclass(value):
            _flatten(value, f"{prefix}{f.name}.", out)
        else:
            out[f"{prefix}{f.name}"] = np.asarray(value)


def _lane_segments(arrays: dict[str, np.ndarray], prefix: str) -> LaneSegments:
    def pick(cls, sub: str):
        return cls(**{f.name: arrays[f"{prefix}{sub}{f.name}"] for f in fields(cls)})

    return LaneSegments(segments=pick(Segments, "segments."), edges=pick(EdgeTable, "edges."),
                        **{f.name: arrays[f"{prefix}{f.name}"] for f in fields(LaneSegments)
                           if f.name not in ("segments", "edges")})
