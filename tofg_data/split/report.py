"""What a split achieved: ratios per split and per stratum, and leakage in time for test.

Counts are given in groups (what the balancing counts: logs for ``group_by="log"``, scenarios
for ``"scenario"``) and in scenarios. Strata are those the assignment used: (location, dominant
kind) per log, or (location, kind) per scenario.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from tofg_data.split.assign import (
    SPLITS,
    STRATUM,
    TEXT_COLUMNS,
    SplitConfig,
    check_columns,
    check_splits,
    check_unique,
    group_table,
)

WINDOW = ("window_start_us", "window_end_us")


@dataclass(frozen=True)
class SplitShare:
    """One split's share of the whole table."""

    split: str
    target: float
    groups: int
    scenarios: int
    group_ratio: float
    scenario_ratio: float


@dataclass(frozen=True)
class StratumShare:
    """One stratum's counts per split, in the order of SPLITS."""

    location: str
    kind: str
    groups: tuple[int, int, int]
    scenarios: tuple[int, int, int]
    deviation: float  # max over splits of |groups - ratio * groups in stratum|; < 1 unless groups were kept

    @property
    def group_ratios(self) -> tuple[float, float, float]:
        n = sum(self.groups)
        return tuple(g / n for g in self.groups)


@dataclass(frozen=True)
class SplitReport:
    """Achieved ratios overall and per stratum, and how many test scenarios overlap in time a
    train scenario of the same log (0 by construction for ``group_by="log"``)."""

    config: SplitConfig
    splits: tuple[SplitShare, ...]
    strata: tuple[StratumShare, ...]
    test_overlapping_train: int

    @property
    def groups(self) -> int:
        return sum(s.groups for s in self.splits)

    @property
    def scenarios(self) -> int:
        return sum(s.scenarios for s in self.splits)

    @property
    def max_deviation(self) -> float:
        """The largest stratum deviation, in groups."""
        return max(s.deviation for s in self.strata)


def count_test_overlapping_train(scenarios_with_split: pl.DataFrame) -> int:
    """Test scenarios whose closed interval [window_start_us, window_end_us] meets that of a
    train scenario of the same log.

    Per log, train intervals sorted by start carry the running maximum of their ends; a test
    interval [s, e] overlaps one iff that maximum, taken at the last train start <= e, is >= s.
    """
    df = scenarios_with_split.select(pl.col("log").cast(pl.String), pl.col("split").cast(pl.String), *WINDOW)
    train = (df.filter(pl.col("split") == "train")
             .group_by("log", "window_start_us").agg(pl.col("window_end_us").max())  # equal starts: one row
             .sort("log", "window_start_us")
             .select("log", pl.col("window_start_us").alias("train_start"),
                     pl.col("window_end_us").cum_max().over("log").alias("train_end_max")))
    test = df.filter(pl.col("split") == "test").sort("log", "window_end_us")
    # sorted within each log, which is what a join_asof with `by` needs; it cannot check that itself
    met = test.join_asof(train, left_on="window_end_us", right_on="train_start", by="log",
                         strategy="backward", check_sortedness=False)
    return int((met["train_end_max"] >= met["window_start_us"]).sum())


def split_report(scenarios_with_split: pl.DataFrame, config: SplitConfig, *, name: str = "scenarios") -> SplitReport:
    """Achieved ratios of a split table (one ``assign_splits`` made, or any with the same
    columns), with groups and strata as ``config.group_by`` defines them. ``ValueError`` naming ``name`` for
    missing columns, nulls, an empty table, duplicates, unknown split names, windows ending
    before they start, or (group_by=log) a log in several splits."""
    df = scenarios_with_split
    check_columns(df, name, (*TEXT_COLUMNS, "split"), WINDOW)
    check_unique(df, name)
    check_splits(df, name)
    backwards = df["window_end_us"] < df["window_start_us"]
    if backwards.any():
        raise ValueError(f"{name}: {int(backwards.sum())} scenario(s) end before they start "
                         f"(window_end_us < window_start_us), first in row {int(backwards.arg_true()[0])}")
    groups = group_table(df, config.group_by, name)
    if config.group_by == "log":
        log_split = df.select(pl.col("log", "split").cast(pl.String)).unique()
        torn = log_split.filter(pl.len().over("log") > 1)["log"].unique().sort()
        if torn.len():
            raise ValueError(f"{name}: {torn.len()} log(s) are in several splits, e.g. {torn[0]}; "
                             "not a split by log")
        groups = groups.join(log_split, on="log")
    else:  # one group per row, in row order
        groups = groups.with_columns(df["split"].cast(pl.String))

    ratios = config.normalised_ratios
    per_split = groups.group_by("split").agg(pl.len().alias("groups"), pl.col("scenarios").sum())
    counts = {r["split"]: (r["groups"], r["scenarios"]) for r in per_split.iter_rows(named=True)}
    n_groups, n_scenarios = groups.height, int(groups["scenarios"].sum())
    splits = []
    for s, target in zip(SPLITS, ratios, strict=True):
        g, sc = counts.get(s, (0, 0))
        splits.append(SplitShare(split=s, target=float(target), groups=g, scenarios=sc,
                                 group_ratio=g / n_groups, scenario_ratio=sc / n_scenarios))

    per_stratum = (groups.group_by(STRATUM)
                   .agg(*((pl.col("split") == s).sum().alias(f"g_{s}") for s in SPLITS),
                        *(pl.col("scenarios").filter(pl.col("split") == s).sum().alias(f"s_{s}") for s in SPLITS))
                   .sort(STRATUM))
    strata = []
    for row in per_stratum.iter_rows(named=True):
        g = tuple(int(row[f"g_{s}"]) for s in SPLITS)
        strata.append(StratumShare(
            location=row[STRATUM[0]], kind=row[STRATUM[1]], groups=g,
            scenarios=tuple(int(row[f"s_{s}"]) for s in SPLITS),
            deviation=float(np.abs(np.asarray(g) - ratios * sum(g)).max())))
    return SplitReport(config=config, splits=tuple(splits), strata=tuple(strata),
                       test_overlapping_train=count_test_overlapping_train(df))
