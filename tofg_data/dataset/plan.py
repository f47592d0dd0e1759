"""Which scenario goes into which shard: fixed before any work runs, from the inputs alone, so the
shards are the same whatever the number of workers or the executor, and a rerun knows which
shards are already done."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import polars as pl

from tofg_data.atomic_files import json_text
from tofg_data.augment.perturbed_copies import PERTURBATION_COLUMN
from tofg_data.split import SPLIT_TABLE_COLUMNS, check_split_columns

OPTIONAL_COLUMNS = (PERTURBATION_COLUMN,)  # kept when the table has them (tofg-data perturb)
SHARD_SUFFIX = ".tofg"


@dataclass(frozen=True)
class ShardPlan:
    """One shard to write: its file (relative to the output folder), split and scenario rows."""

    file: str
    split: str
    rows: tuple[dict, ...]

    def key(self, config_hash: str) -> str:
        """What the shard's content depends on: its rows and the build config."""
        text = json_text({"config": config_hash, "rows": list(self.rows)}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()


def read_scenarios(path: Path, splits: tuple[str, ...]) -> pl.DataFrame:
    """The scenario rows of ``splits`` in build order: by split (as listed), log, anchor time."""
    try:
        df = pl.read_parquet(path)
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise ValueError(f"{path}: cannot read the scenario table: {exc}") from None
    check_split_columns(df, SPLIT_TABLE_COLUMNS, str(path))
    unknown = sorted(set(splits) - set(df["split"].unique().to_list()))
    if len(unknown) == len(splits):
        raise ValueError(f"{path}: no scenarios in split(s) {', '.join(splits)}; "
                         f"the table has {', '.join(sorted(df['split'].unique().to_list()))}")
    order = {s: i for i, s in enumerate(splits)}
    # a table without the optional columns plans exactly as before they existed (same shard keys)
    optional = [c for c in OPTIONAL_COLUMNS if c in df.columns]
    return (df.select(*SPLIT_TABLE_COLUMNS, *optional).filter(pl.col("split").is_in(list(splits)))
            .with_columns(pl.col("split").replace_strict(order, return_dtype=pl.Int64).alias("_order"))
            .sort(["_order", "log", "anchor_timestamp_us", "anchor_token", "kind", *optional], nulls_last=False)
            .drop("_order"))


def plan_shards(scenarios: pl.DataFrame, samples_per_shard: int) -> list[ShardPlan]:
    """Consecutive runs of ``samples_per_shard`` rows per split: ``<split>/shard-00000.tofg``, ..."""
    plans = []
    for (split,), rows in scenarios.group_by("split", maintain_order=True):
        records = rows.to_dicts()
        for i in range(0, len(records), samples_per_shard):
            name = f"{split}/shard-{i // samples_per_shard:05d}{SHARD_SUFFIX}"
            plans.append(ShardPlan(name, split, tuple(records[i:i + samples_per_shard])))
    return plans
