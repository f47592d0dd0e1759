"""`tofg-data split`: a train/val/test column for a scenario table, leak-free (whole logs by
default), stratified by location and kind, deterministic for a seed, and stable when logs are
added (pass the earlier split as ``previous``). How: ``assign.py``'s docstring."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from tofg_data.atomic_files import atomic_output

from tofg_data.split.assign import SPLITS, SplitConfig, assign_splits
from tofg_data.split.report import SplitReport, SplitShare, StratumShare, split_report

__all__ = ["SPLITS", "SPLIT_TABLE_COLUMNS", "SplitConfig", "SplitReport", "SplitShare", "StratumShare", "assign_splits",
           "check_split_columns", "read_table", "split_file", "split_report"]

# what a split scenario table holds for every row, and what the stages after split read of it
SPLIT_TABLE_COLUMNS = ("log", "location", "anchor_token", "anchor_timestamp_us", "kind", "split")


def read_table(path: Path) -> pl.DataFrame:
    """A scenario table; ValueError naming ``path`` if it is not readable Parquet (a missing file
    stays FileNotFoundError)."""
    try:
        return pl.read_parquet(path)
    except FileNotFoundError:
        raise
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise ValueError(f"{path}: not a readable Parquet file: {exc}") from None


def check_split_columns(df: pl.DataFrame, columns: tuple[str, ...], name: str) -> None:
    """ValueError naming the table ``name`` if it lacks any of ``columns`` (a table that lacks only
    ``split`` is told to go through tofg-data split)."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        hint = " (run tofg-data split on it first)" if missing == ["split"] else ""
        raise ValueError(f"{name}: scenario table lacks column(s) {', '.join(missing)}{hint}")


def split_file(in_path: Path, out_path: Path, config: SplitConfig, previous: Path | None = None) -> SplitReport:
    """Read the scenario table ``in_path``, add ``split`` (groups in the earlier split file
    ``previous`` keep theirs), write it to ``out_path`` (which may be ``in_path``) atomically as
    zstd Parquet, and return the report. Bad input raises ``ValueError`` naming the file; nothing
    is written then."""
    in_path, out_path = Path(in_path), Path(out_path)
    scenarios = read_table(in_path)
    earlier = read_table(Path(previous)) if previous is not None else None
    with_split = assign_splits(scenarios, config, earlier, name=str(in_path), previous_name=str(previous))
    report = split_report(with_split, config, name=str(in_path))
    with atomic_output(out_path) as tmp:
        with_split.write_parquet(tmp, compression="zstd", statistics=True)
    return report
