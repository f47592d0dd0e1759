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

import pyarrow as pa

from tofg_data.ingest import layout
from tofg_data.ingest import scene_schema as S
from tofg_data.ingest.fingerprint import Fingerprint, fingerprint
from tofg_data.ingest.scene_tables import READ_STEPS, box_scene_tables, frame_scene_tables, read_boxes, read_source
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.log_db import LogDB, LogInfo
from tofg_data.nuplan.map_reader import map_gpkg_path
from tofg_data.synth.world_record import world_record_of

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


def check_map(out: Path, maps_root: Path, map_name: str, force: bool) -> tuple[Path, Fingerprint | None, dict | None]:
    """The map's gpkg, its fingerprint and the scenes folder's map marker; refuses a gpkg other
    than the one already in ``out`` for this location (its logs were matched to that one)
    unless ``force``. Unchanged size and mtime skip re-hashing a large map on every run; with no
    map in ``out`` yet there is nothing to compare and nothing is hashed (fingerprint None)."""
    gpkg = map_gpkg_path(maps_root, map_name)
    marker = layout.read_marker(out, f"map.{map_name}")
    if marker is None:
        return gpkg, None, None
    known = Fingerprint.from_json(marker["fingerprint"])
    fp = fingerprint(gpkg, known)
    if not fp.same_content(known) and not force:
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


def _read_and_write(job: LogJob, log: str, fp_future: Future[Fingerprint],
                    staged: Path) -> tuple[LogInfo, dict[str, pa.Table]]:
    """Read, validate and transform the log, writing each scene table into ``staged`` as soon as
    it is ready. lidar_box (most of the rows) is read on its own thread and connection while the
    other tables are read, transformed and written: a log takes about as long as its boxes."""
    schemas = {t.name: t for t in S.LOG_TABLES}
    steps = iter(range(1, len(READ_STEPS) + 1))
    with LogDB(job.db_path) as db, ThreadPoolExecutor(max_workers=1) as box_reader, \
            ThreadPoolExecutor(max_workers=WRITE_THREADS) as writer:
        info = db.log()
        if info.logfile != log:
            raise NuPlanFormatError(job.db_path, f"log.logfile is {info.logfile!r} but the file is named {log!r}",
                                    table="log", column="logfile")
        # the map must exist, and be the one this scenes folder holds: fail now, not downstream
        check_map(job.out, job.maps_root, info.map_version, job.force)
        boxes = box_reader.submit(read_boxes, job.db_path)
        src = read_source(db, lambda table: _report(job, next(steps), f"read {table}"))
        fp_text = fp_future.result().text

        def write(tables: dict[str, pa.Table]) -> list[Future[None]]:
            # Arrow releases the GIL while encoding: files are written beside the reads
            return [writer.submit(layout.write_parquet, table, staged / name / layout.PART, schemas[name], fp_text)
                    for name, table in tables.items()]

        tables = frame_scene_tables(src, fp_text)
        written = write(tables)
        # an error of the other tables is reported first, whatever the boxes hold (a fixed order)
        box_tables = box_scene_tables(src, boxes.result())
        _report(job, next(steps), "read lidar_box")
        written += write(box_tables)
        for future in written:
            future.result()
    return info, tables | box_tables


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
        staged = layout.staging_dir(job.out, log)
        try:
            info, tables = _read_and_write(job, log, fp_future, staged)
        except BaseException:
            shutil.rmtree(staged, ignore_errors=True)
            raise
        fp = fp_future.result()
        _report(job, STEPS - 1, "written")
        rows = {name: t.num_rows for name, t in tables.items()}
        layout.publish_log(job.out, staged, info.map_version, log, {
            "log": log, "location": info.map_version, "format_version": S.INGEST_FORMAT_VERSION,
            "fingerprint": fp.to_json(), "rows": rows, "synthetic": world_record_of(job.db_path),
        })
        _report(job, STEPS, "published")
        return LogOutcome(log, str(job.db_path), OK, info.map_version, rows, time.perf_counter() - t0, _peak_rss_mb())
    except NuPlanFormatError as exc:
        # the outcome is the log's: a fault of another file (the maps JSON, a map) names that file
        reason = exc.reason if Path(exc.path) == job.db_path else f"{exc.path}: {exc.reason}"
        return LogOutcome(log, str(job.db_path), FAILED, seconds=time.perf_counter() - t0, peak_rss_mb=_peak_rss_mb(),
                          reason=reason, table=exc.table, column=exc.column,
                          row=None if exc.row is None else str(exc.row))
    except Exception as exc:  # noqa: BLE001 - any other failure of one log is reported, not fatal
        kind = "" if isinstance(exc, (OSError, sqlite3.Error)) else "unexpected "
        return LogOutcome(log, str(job.db_path), FAILED, seconds=time.perf_counter() - t0,
                          peak_rss_mb=_peak_rss_mb(), reason=f"{kind}{type(exc).__name__}: {exc}")
    finally:
        hasher.shutdown(wait=True)
