"""Perturbed copies of a split scenario table's training rows (ChauffeurNet's synthesised
perturbations; the displacement itself is ``tofg_data/tofg/perturbation.py``, applied by
``build``).

Several split tables (say lane changes and random anchors of the same logs) are joined into one;
each row of the chosen splits (train only, by default: validation and test measure on logged
states) gets ``copies`` more rows with a column ``perturb_lateral_m``, the sideways displacement
of the ego at the anchor. Its size is uniform in [min, max] and its side is random, both drawn from
a hash of (seed, log, anchor token, kind, copy number), so a row's copies do not change when other
rows or tables are added. Original rows hold 0."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.atomic_files import atomic_output
from tofg_data.split import SPLIT_TABLE_COLUMNS, SPLITS, check_split_columns, read_table

PERTURBATION_COLUMN = "perturb_lateral_m"  # the column build reads (tofg_data/tofg/scenario_samples.py)
MAX_LATERAL_M = 5.0  # more than a lane width is not a perturbation of the same drive


@dataclass(frozen=True)
class PerturbConfig:
    """One perturbation run; the displacement range follows ChauffeurNet's (a fraction of a lane)."""

    copies: int = 1
    min_lateral_m: float = 0.5
    max_lateral_m: float = 1.5
    splits: tuple[str, ...] = ("train",)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.copies, int) and 1 <= self.copies <= 16):
            raise ValueError(f"--copies must be an int in [1, 16], got {self.copies!r}")
        for name in ("min_lateral_m", "max_lateral_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= MAX_LATERAL_M):
                raise ValueError(f"--{name.replace('_', '-')} must be in [0, {MAX_LATERAL_M:g}], got {value!r}")
        if self.min_lateral_m > self.max_lateral_m:
            raise ValueError(f"--min-lateral-m is above --max-lateral-m ({self.min_lateral_m:g} > "
                             f"{self.max_lateral_m:g})")
        unknown = sorted(set(self.splits) - set(SPLITS))
        if not self.splits or unknown:
            raise ValueError(f"--splits must name some of {', '.join(SPLITS)}, got {', '.join(self.splits) or 'none'}")


@dataclass(frozen=True)
class PerturbReport:
    rows_in: int  # rows of the joined tables, duplicates dropped
    duplicates: int  # rows that were in more than one table
    perturbed: int  # copies added
    mean_abs_lateral_m: float  # over the copies
    per_split: dict[str, tuple[int, int]]  # split -> (original rows, copies)


def _unit_draws(rows: pl.DataFrame, seed: int, copy: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row: a uniform in [0, 1) and a side (+1 or -1), from a hash of the row's identity."""
    u, side = np.empty(rows.height), np.empty(rows.height)
    for i, (log, token, kind) in enumerate(rows.select("log", "anchor_token", "kind").iter_rows()):
        digest = hashlib.blake2b(f"{seed}/{log}/{token}/{kind}/{copy}".encode(), digest_size=8).digest()
        value = int.from_bytes(digest, "little")
        u[i], side[i] = (value >> 1) / 2.0**63, 1.0 if value & 1 else -1.0
    return u, side


def with_perturbed_copies(tables: list[tuple[str, pl.DataFrame]], config: PerturbConfig) -> tuple[pl.DataFrame,
                                                                                                     PerturbReport]:
    """``tables`` (name, split scenario table) joined, with the perturbed copies; ValueError naming
    the table when one lacks a column, is perturbed already, or puts a log in another split than an
    earlier table does (that would leak a log across splits)."""
    parts, seen_split = [], {}
    for name, df in tables:
        check_split_columns(df, SPLIT_TABLE_COLUMNS, name)
        if PERTURBATION_COLUMN in df.columns:
            raise ValueError(f"{name}: has a {PERTURBATION_COLUMN} column already (tofg-data perturb wrote it); "
                             f"give the tables it was made from")
        for log, split in df.select("log", "split").unique().iter_rows():
            if seen_split.setdefault(log, (split, name))[0] != split:
                raise ValueError(f"{name}: log {log} is in split {split}, but in {seen_split[log][0]} in "
                                 f"{seen_split[log][1]}; split both with the same --previous")
        parts.append(df)
    joined = pl.concat(parts, how="diagonal_relaxed") if parts else pl.DataFrame()
    unique = joined.unique(subset=["log", "anchor_token", "kind"], keep="first", maintain_order=True)
    originals = unique.with_columns(pl.lit(0.0).alias(PERTURBATION_COLUMN))
    chosen = originals.filter(pl.col("split").is_in(list(config.splits)))
    copies = []
    for copy in range(config.copies):
        u, side = _unit_draws(chosen, config.seed, copy)
        lateral = side * (config.min_lateral_m + u * (config.max_lateral_m - config.min_lateral_m))
        copies.append(chosen.with_columns(pl.Series(PERTURBATION_COLUMN, lateral)))
    out = pl.concat([originals, *copies]).sort(["split", "log", "anchor_timestamp_us", "kind", PERTURBATION_COLUMN])
    lateral_all = np.concatenate([c[PERTURBATION_COLUMN].to_numpy() for c in copies]) if copies else np.zeros(0)
    per_split = {s: (int((originals["split"] == s).sum()), int((chosen["split"] == s).sum()) * config.copies)
                 for s in SPLITS if (originals["split"] == s).any()}
    report = PerturbReport(rows_in=unique.height, duplicates=joined.height - unique.height,
                           perturbed=len(lateral_all),
                           mean_abs_lateral_m=float(np.abs(lateral_all).mean()) if len(lateral_all) else 0.0,
                           per_split=per_split)
    return out, report


def perturb_tables(inputs: list[Path], out: Path, config: PerturbConfig) -> PerturbReport:
    """Read the split scenario tables ``inputs``, write the joined table with perturbed copies to
    ``out`` atomically as zstd Parquet; bad input raises ValueError naming the file (nothing is
    written then)."""
    table, report = with_perturbed_copies([(str(path), read_table(path)) for path in inputs], config)
    with atomic_output(Path(out)) as tmp:
        table.write_parquet(tmp, compression="zstd", statistics=True)
    return report
