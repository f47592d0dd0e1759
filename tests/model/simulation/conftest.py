"""A synthetic world over all four cities, ingested, with split random anchors: the closed-loop tests'
scenes (generated once per session)."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest

from tofg_data.ingest.run import ingest
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.nuplan.locations import LOCATIONS
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate

# one exact (noise-free) 40 s log per city
FOUR_CITIES = SynthConfig(logs=4, duration_s=40, seed=8, locations=tuple(loc.map_name for loc in LOCATIONS),
                          noise=False)


@pytest.fixture(scope="session")
def city_scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("four_cities")
    generate(root / "world", FOUR_CITIES)
    summary = ingest([root / "world" / LOGS_DIR], root / "world" / MAPS_DIR, root / "scenes")
    assert not summary.failed
    return root / "scenes"


@pytest.fixture(scope="session")
def city_scenarios(city_scenes) -> Path:
    """Random anchors of every log, all in the ``test`` split (the draw is what is tested)."""
    table = mine(city_scenes, MineConfig(kind="random", spacing_s=2.0)).scenarios
    path = city_scenes.parent / "random.parquet"
    write_scenarios(table.with_columns(pl.lit("test").alias("split")), path)
    return path
