"""Ingest one log: the unit of work a local process or a Ray task runs."""

from __future__ import annotations

import resource
import shutil
import sqlite3
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tofg_data.ingest import layout
from tofg_data.ingest import scene_schema as S
from tofg_data.ingest.fingerprint import Fingerprint, fingerprint
from tofg_data.ingest.scene_tables import READ_STEPS, log_scene_tables
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_reader import map_gpkg_path

OK, SKIPPED, FAILED = "ok", "skipped", "failed"
WRITE_THREADS = 2


@dataclass(frozen=True)
class LogJob:
    db_path: Path
    maps_root: Path
    out: Path
    force: bool = False
    # where to report progress: anything with put((log, steps done, steps in all, stage)), e.g. a
    # multiprocessing manager's queue; None reports nothing
    progress: Any = None


STEPS = len(READ_STEPS) + 2  # the source tables, writing, publishing


def _report(job: LogJob, done: int, stage: str) -> None:
    if job.progress is not None:
        job.progress.put((job.db_path.stem, done, STEPS, stage))


@dataclass(frozen=True)
class LogOutcome:
    log: str
    db_path: str
    status: str
    location: str | None = None
    rows: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    peak_rss_mb: float = 0.0  # of the process that ran it
    # a failure: the reader's error fields
    reason: str | None = None
    table: str | None = None
    column: str | None = None
    row: str | None = None


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def check_map(out: Path, maps_root: Path, map_name: str, force: bool) -> tuple[Path, Fingerprint, dict | None]:
    """The map's gpkg, its fingerprint and the scenes folder's map marker; refuses a gpkg other
    than the one already in ``out`` for this location (its logs were matched to that one)
    unless ``force``. Unchanged size and mtime skip re-hashing a large map on every run."""
    gpkg = map_gpkg_path(maps_root, map_name)
    marker = layout.read_marker(out, f"map.{map_name}")
    known = Fingerprint.from_json(marker["fingerprint"]) if marker else None
    fp = fingerprint(gpkg, known)
    if known is not None and not fp.same_content(known) and not force:
        raise NuPlanFormatError(gpkg, f"{out} already holds another map of {map_name} (a different gpkg); "
                                      "ingest logs of this maps root into another --out, or pass --force")
    return gpkg, fp, marker


def _up_to_date(job: LogJob, log: str, hasher: ThreadPoolExecutor) -> tuple[bool, Future[Fingerprint], dict | None]:
    """Whether the log is already ingested from this content, and its fingerprint (a future:
    a log seen for the first time is hashed on a thread while it is being read)."""
    marker = layout.read_marker(job.out, log)
    known = None
    if marker and marker.get("format_version") == S.INGEST_FORMAT_VERSION:
        known = Fingerprint.from_json(marker["fingerprint"])
    current = hasher.submit(fingerprint, job.db_path, known)
    if known is None or job.force:
        return False, current, marker
    return current.result().same_content(known), current, marker


def ingest_log(job: LogJob) -> LogOutcome:
    """Ingest ``job.db_path`` unless already ingested from the same content; never raises for a
    bad log, it reports it."""
    t0 = time.perf_counter()
    log = job.db_path.stem
    hasher = ThreadPoolExecutor(max_workers=1)
    try:
        fresh, fp_future, marker = _up_to_date(job, log, hasher)
        if fresh:
            return LogOutcome(log, str(job.db_path), SKIPPED, marker.get("location"), marker.get("rows", {}),
                              time.perf_counter() - t0, _peak_rss_mb())
        with LogDB(job.db_path) as db:
            info = db.log()
            if info.logfile != log:
                raise NuPlanFormatError(job.db_path, f"log.logfile is {info.logfile!r} but the file is named {log!r}",
                                        table="log", column="logfile")
            # the map must exist, and be the one this scenes folder holds: fail now, not downstream
            check_map(job.out, job.maps_root, info.map_version, job.force)
            steps = iter(range(1, len(READ_STEPS) + 1))
            tables = log_scene_tables(db, lambda: fp_future.result().text,
                                      lambda table: _report(job, next(steps), f"read {table}"))
        fp = fp_future.result()
        staged = layout.staging_dir(job.out, log)
        schemas = {t.name: t for t in S.LOG_TABLES}
        try:
            # Arrow releases the GIL while encoding: the tables' files are written side by side
            with ThreadPoolExecutor(max_workers=WRITE_THREADS) as pool:
                list(pool.map(lambda item: layout.write_parquet(item[1], staged / item[0] / layout.PART,
                                                                schemas[item[0]], fp.text), tables.items()))
        except BaseException:
            shutil.rmtree(staged, ignore_errors=True)
            raise
        _report(job, STEPS - 1, "written")
        rows = {name: t.num_rows for name, t in tables.items()}
        layout.publish_log(job.out, staged, info.map_version, log, {
            "log": log, "location": info.map_version, "format_version": S.INGEST_FORMAT_VERSION,
            "fingerprint": fp.to_json(), "rows": rows,
        })
        _report(job, STEPS, "published")
        return LogOutcome(log, str(job.db_path), OK, info.map_version, rows, time.perf_counter() - t0, _peak_rss_mb())
    except NuPlanFormatError as exc:
        return LogOutcome(log, str(job.db_path), FAILED, seconds=time.perf_counter() - t0, peak_rss_mb=_peak_rss_mb(),
                          reason=exc.reason, table=exc.table, column=exc.column,
                          row=None if exc.row is None else str(exc.row))
    except Exception as exc:  # noqa: BLE001 - any other failure of one log is reported, not fatal
        kind = "" if isinstance(exc, (OSError, sqlite3.Error)) else "unexpected "
        return LogOutcome(log, str(job.db_path), FAILED, seconds=time.perf_counter() - t0,
                          peak_rss_mb=_peak_rss_mb(), reason=f"{kind}{type(exc).__name__}: {exc}")
    finally:
        hasher.shutdown(wait=True)
