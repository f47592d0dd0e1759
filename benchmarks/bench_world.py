"""The synthetic world the TOFG, shard and model benchmarks share: logs in Las Vegas and
Singapore, ingested, with random anchors mined from them."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from tofg_data.ingest.run import ingest
from tofg_data.mining.mine import MineConfig, mine
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate


def random_anchor_world(root: Path, logs: int, duration_s: int, seed: int) -> tuple[Path, pl.DataFrame]:
    """(scenes folder, scenario table of random anchors 1 s apart) of a fresh world under ``root``."""
    generate(root / "world", SynthConfig(logs=logs, duration_s=duration_s, seed=seed,
                                         locations=("us-nv-las-vegas-strip", "sg-one-north")))
    ingest([root / "world" / LOGS_DIR], root / "world" / MAPS_DIR, root / "scenes")
    return root / "scenes", mine(root / "scenes", MineConfig(kind="random", spacing_s=1.0, seed=0)).scenarios
