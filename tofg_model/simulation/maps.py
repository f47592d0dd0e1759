"""Each location's maps, loaded once per worker: the lane graph, the drivable area, and the
static TOFG map of each TOFG configuration (from ``build``'s on-disk cache, so a scenario
rebuilds its graphs from exactly the segments and edges ``build`` uses)."""

from __future__ import annotations

from pathlib import Path

from tofg_data.scenes.drivable_area import DrivableArea
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.static_cache import cached_static_map
from tofg_data.tofg.static_map import StaticMap


class MapStore:
    def __init__(self, scenes: Path, cache_dir: Path) -> None:
        self.scenes, self.cache_dir = Path(scenes), Path(cache_dir)
        self._static: dict[tuple[str, str], StaticMap] = {}
        self._lanes: dict[str, SceneMap] = {}
        self._drivable: dict[str, DrivableArea] = {}

    def static(self, location: str, tofg: TofgConfig) -> StaticMap:
        key = (location, tofg.config_hash())
        if key not in self._static:
            self._static[key] = cached_static_map(self.scenes, location, tofg, self.cache_dir)
        return self._static[key]

    def lanes(self, location: str) -> SceneMap:
        if location not in self._lanes:
            self._lanes[location] = SceneMap.read(self.scenes, location)
        return self._lanes[location]

    def drivable(self, location: str) -> DrivableArea:
        if location not in self._drivable:
            self._drivable[location] = DrivableArea.read(self.scenes, location)
        return self._drivable[location]
