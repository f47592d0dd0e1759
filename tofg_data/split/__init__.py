"""`tofg-data split`: a train/val/test column for a scenario table, leak-free (whole logs by
default), stratified by location and kind, deterministic for a seed, and stable when logs are
added (pass the earlier split as ``previous``). How: ``assign.py``'s docstring."""

from __future__ import annotations

import os
from pathlib import Path

import polars as pl

from tofg_data.split.assign import SPLITS, SplitConfig, assign_splits
from tofg_data.split.report import SplitReport, SplitShare, StratumShare, split_report

__all__ = ["SPLITS", "SplitConfig", "SplitReport", "SplitShare", "StratumShare", "assign_splits", "split_file",
           "split_report"]


def _read(path: Path) -> pl.DataFrame:
    try:
        return pl.read_parquet(path)
    except FileNotFoundError:
        raise
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise ValueError(f"{path}: not a readable Parquet file: {exc}") from None


def _write_atomic(df: pl.DataFrame, path: Path) -> None:
    """zstd Parquet under a temporary name in the target folder, fsynced, then renamed over
    ``path``: readers see the old file or the whole new one, never part of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            df.write_parquet(f, compression="zstd", statistics=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)  # the rename itself survives a crash only once the folder is synced
    finally:
        os.close(fd)


def split_file(in_path: Path, out_path: Path, config: SplitConfig, previous: Path | None = None) -> SplitReport:
    """Read the scenario table ``in_path``, add ``split`` (groups in the earlier split file
    ``previous`` keep theirs), write it to ``out_path`` (which may be ``in_path``) atomically as
    zstd Parquet, and return the report. Bad input raises ``ValueError`` naming the file; nothing
    is written then."""
    in_path, out_path = Path(in_path), Path(out_path)
    scenarios = _read(in_path)
    earlier = _read(Path(previous)) if previous is not None else None
    with_split = assign_splits(scenarios, config, earlier, name=str(in_path), previous_name=str(previous))
    report = split_report(with_split, config, name=str(in_path))
    _write_atomic(with_split, out_path)
    return report
