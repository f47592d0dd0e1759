"""Samples for rows of a scenario table, built from a scenes folder: each map's static half is built
once, each log is read once while its scenarios are built (callers pass rows grouped by log)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.augment.perturbed_copies import PERTURBATION_COLUMN
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.perturbation import EgoPerturbation, effective_lateral_m, perturb_ego
from tofg_data.tofg.sample import decode_provenance, encode_provenance
from tofg_data.tofg.static_cache import cached_static_map
from tofg_data.tofg.static_map import StaticMap, build_static_map


class ScenarioSampler:
    """Build samples for scenario rows (``log``, ``location``, ``anchor_token``, ``kind``, and
    optionally ``perturb_lateral_m``)."""

    def __init__(self, scenes: Path, config: TofgConfig, cache_dir: Path | None = None) -> None:
        self.scenes = Path(scenes)
        self.config = config
        self.cache_dir = cache_dir  # static maps kept on disk between processes (static_cache.py)
        self._maps: dict[str, StaticMap] = {}
        self._log: SceneLog | None = None

    def static_map(self, location: str) -> StaticMap:
        if location not in self._maps:
            self._maps[location] = (
                cached_static_map(self.scenes, location, self.config, self.cache_dir) if self.cache_dir
                else build_static_map(SceneMap.read(self.scenes, location), self.config))
        return self._maps[location]

    def scene_log(self, location: str, log: str) -> SceneLog:
        if self._log is None or self._log.log != log:
            self._log = SceneLog.read(self.scenes, location, log)
        return self._log

    def build(self, row: dict) -> dict[str, np.ndarray]:
        """The sample of one scenario row; SampleError names the scenario if it cannot be built. A
        row with a non-zero ``perturb_lateral_m`` is built on the displaced ego (perturbation.py),
        and its provenance says by how much the ego was displaced at the anchor."""
        log = self.scene_log(row["location"], row["log"])
        try:
            frame = log.frame_of_token(row["anchor_token"])
        except KeyError as exc:
            raise SampleError(str(exc.args[0])) from None
        lateral_m = row.get(PERTURBATION_COLUMN) or 0.0
        if not lateral_m:
            return build_tofg(self.static_map(row["location"]), log, frame, self.config, kind=row.get("kind", ""))
        perturbation = EgoPerturbation(lateral_m=float(lateral_m))
        sample = build_tofg(self.static_map(row["location"]), perturb_ego(log, frame, perturbation), frame,
                            self.config, kind=row.get("kind", ""))
        provenance = decode_provenance(sample["provenance"])
        provenance[PERTURBATION_COLUMN] = round(effective_lateral_m(log, frame, perturbation), 6)
        sample["provenance"] = encode_provenance(**provenance)
        return sample


def select_scenario(scenarios: pl.DataFrame, scenario: str) -> dict:
    """The row named by ``scenario``: a row number of the table, or an anchor token (hex)."""
    if scenario.isdigit() and int(scenario) < len(scenarios):
        return scenarios.row(int(scenario), named=True)
    hits = scenarios.filter(pl.col("anchor_token") == scenario)
    if len(hits) == 0:
        raise KeyError(f"no scenario {scenario!r}: give a row number below {len(scenarios)} or an anchor token")
    return hits.row(0, named=True)
