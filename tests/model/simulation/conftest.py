"""The four-city world, ingested, with split random anchors: the closed-loop tests' scenes (made
once per test run)."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest

from tofg_data.ingest.run import ingest
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR
from tests.conftest import made_once


@pytest.fixture(scope="session")
def city_scenes(four_cities, tmp_path_factory) -> Path:
    def make(out: Path) -> None:
        assert not ingest([four_cities / LOGS_DIR], four_cities / MAPS_DIR, out).failed

    return made_once(tmp_path_factory, "four_city_scenes", make)


@pytest.fixture(scope="session")
def city_scenarios(city_scenes, tmp_path_factory) -> Path:
    """Random anchors of every log, all in the ``test`` split (the draw is what is tested)."""
    table = mine(city_scenes, MineConfig(kind="random", spacing_s=2.0)).scenarios
    path = tmp_path_factory.mktemp("city_scenarios") / "random.parquet"
    write_scenarios(table.with_columns(pl.lit("test").alias("split")), path)
    return path


@pytest.fixture(scope="session")
def city_static(tmp_path_factory) -> Path:
    """This worker's static-map cache folder of ``city_scenes`` (``MapStore``'s, kept for the session)."""
    return tmp_path_factory.mktemp("city_static")
