"""Fixtures of the build tests: a scenario table of the ``exact_scenes`` world and its shards."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest

from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.mining.mine import MineConfig, mine, write_scenarios
from tofg_data.tofg.config import preset

FAST = preset("fast")
SHARD_MB = 0.05  # a few samples per shard: many shards from a small world


@pytest.fixture(scope="module")
def scenarios(exact_scenes, tmp_path_factory) -> Path:
    """Random anchors every 2 s, splits dealt in turn (the build only reads the column)."""
    table = mine(exact_scenes, MineConfig(kind="random", spacing_s=2.0, seed=0)).scenarios
    table = table.with_columns(pl.Series("split", [("train", "train", "val", "test")[i % 4] for i in range(len(table))]))
    path = tmp_path_factory.mktemp("scenarios") / "scenarios.parquet"
    write_scenarios(table, path)
    return path


@pytest.fixture(scope="module")
def built(exact_scenes, scenarios, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("built") / "shards"
    build_shards(exact_scenes, scenarios, out, BuildConfig(tofg=FAST, shard_size_mb=SHARD_MB))
    return out
