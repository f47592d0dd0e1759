"""Which scenarios a closed-loop run drives: ``num`` rows of one split of a scenario table (from
``tofg-data mine`` and ``split``), drawn with a seed, among those the log can hold (a full history
before the anchor and the whole duration after it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.ingest.layout import partition
from tofg_data.tofg.config import TofgConfig
from tofg_model.simulation.config import SimulationConfig

SLACK_US = 50_000  # a frame's jitter (20 Hz lidar)


def draw_scenarios(scenes: Path, scenarios: Path, split: str, config: SimulationConfig,
                   tofg: TofgConfig) -> list[dict]:
    """Up to ``config.num`` rows (log, location, anchor_token, ...) of ``split``, in a seeded random
    order. A row is taken if its log holds the history before the anchor and the whole duration
    after it, and its drive does not overlap one already taken on the same log (random anchors
    seconds apart would otherwise repeat one drive). The same inputs give the same list;
    ValueError if no row fits."""
    try:
        table = pl.read_parquet(scenarios)
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise ValueError(f"{scenarios}: cannot read a scenario table: {exc}") from None
    needed = {"log", "location", "anchor_token", "anchor_timestamp_us", "split"}
    missing = sorted(needed - set(table.columns))
    if missing:
        raise ValueError(f"{scenarios}: not a split scenario table (missing {', '.join(missing)}; "
                         "run tofg-data mine, then tofg-data split)")
    rows = table.filter(pl.col("split") == split).sort(["log", "anchor_timestamp_us"])
    if len(rows) == 0:
        raise ValueError(f"{scenarios}: no scenarios in split {split!r} "
                         f"(splits: {', '.join(sorted(table['split'].unique().to_list()))})")
    history_us, duration_us = int(tofg.history_s * 1e6), int(config.duration_s * 1e6)
    spans: dict[str, tuple[int, int] | None] = {}
    taken: dict[str, list[int]] = {}
    chosen = []
    for i in np.random.default_rng(config.seed).permutation(len(rows)):
        row = rows.row(int(i), named=True)
        if row["log"] not in spans:
            spans[row["log"]] = _log_span(scenes, row["location"], row["log"])
        if spans[row["log"]] is None:  # no lidar frames: no scenario of the log can be simulated
            continue
        first, last = spans[row["log"]]
        t0 = row["anchor_timestamp_us"]
        fits = t0 - history_us >= first - SLACK_US and t0 + duration_us <= last + SLACK_US
        if fits and all(abs(t0 - t) >= duration_us for t in taken.get(row["log"], [])):
            taken.setdefault(row["log"], []).append(t0)
            chosen.append(row)
            if len(chosen) == config.num:
                break
    if not chosen:
        raise ValueError(f"{scenarios}: no scenario of split {split!r} fits {config.duration_s:g} s in its log")
    return chosen


def _log_span(scenes: Path, location: str, log: str) -> tuple[int, int] | None:
    """The first and last lidar frame times of a log (us); None for a log without frames."""
    path = partition(Path(scenes), "frames", location, log) / "part-0.parquet"
    try:
        t = pl.read_parquet(path, columns=["timestamp_us"])["timestamp_us"]
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise ValueError(f"{path}: cannot read the log's frames: {exc}") from None
    return (int(t.min()), int(t.max())) if len(t) else None
