"""The ingest run: find logs, ingest each (locally or on Ray), write each used map once, and
summarise. Incremental: a log already ingested from the same content and format is skipped."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from tofg_data.atomic_files import atomic_output
from tofg_data.executors import make_executor
from tofg_data.executors.progress import ProgressCallback, progress_queue
from tofg_data.ingest import layout
from tofg_data.ingest import scene_schema as S
from tofg_data.ingest.fingerprint import Fingerprint, fingerprint
from tofg_data.output_folders import claim_folder
from tofg_data.ingest.ingest_log import FAILED, OK, SKIPPED, LogJob, LogOutcome, check_map, ingest_log
from tofg_data.ingest.scene_tables import map_scene_tables
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.map_reader import read_map


@dataclass(frozen=True)
class IngestConfig:
    """One ingest run's settings."""

    workers: int = 1
    executor: str = "local"
    address: str | None = None
    force: bool = False
    keep_going: bool = True


@dataclass(frozen=True)
class IngestSummary:
    outcomes: tuple[LogOutcome, ...]
    map_failures: tuple[tuple[str, str], ...]  # (map name, reason)
    seconds: float

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> bool:
        return self.count(FAILED) > 0 or bool(self.map_failures)

    def rows(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for o in self.outcomes:
            if o.status == OK:
                for k, v in o.rows.items():
                    total[k] = total.get(k, 0) + v
        return total


def find_logs(inputs: Sequence[Path]) -> list[Path]:
    """``.db`` files given or found below given folders, sorted; log names must be unique."""
    found: dict[str, Path] = {}
    for p in inputs:
        p = Path(p)
        if p.is_dir():
            paths = sorted(p.rglob("*.db"))
        elif p.is_file():
            paths = [p]
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
        for path in paths:
            if path.stem in found and found[path.stem].resolve() != path.resolve():
                raise ValueError(f"two logs named {path.stem}: {found[path.stem]} and {path}")
            found[path.stem] = path
    return [found[k] for k in sorted(found)]


def _ingest_map(maps_root: Path, out: Path, map_name: str, force: bool) -> None:
    """Write one map's scene tables unless already written from the same gpkg content (one map
    per location in a scenes folder: see ``check_map``)."""
    gpkg, fp, marker = check_map(out, maps_root, map_name, force)
    fp = fp or fingerprint(gpkg)
    folder = out / layout.MAPS / f"location={map_name}"
    if marker and Fingerprint.from_json(marker["fingerprint"]).same_content(fp) and \
            marker.get("format_version") == S.INGEST_FORMAT_VERSION and not force and \
            marker.get("map_tables_version") == S.MAP_TABLES_VERSION and \
            all((folder / f"{t.name}.parquet").is_file() for t in S.MAP_TABLES):
        return
    tables = map_scene_tables(read_map(maps_root, map_name))
    for t in S.MAP_TABLES:
        with atomic_output(folder / f"{t.name}.parquet") as tmp:
            layout.write_parquet(tables[t.name], tmp, t, fp.text)
    layout.write_atomic_json(layout.marker_path(out, f"map.{map_name}"), {
        "map": map_name, "format_version": S.INGEST_FORMAT_VERSION, "map_tables_version": S.MAP_TABLES_VERSION,
        "fingerprint": fp.to_json(),
        "rows": {t.name: tables[t.name].num_rows for t in S.MAP_TABLES},
    })


def ingest(inputs: Sequence[Path], maps_root: Path, out: Path, config: IngestConfig = IngestConfig(),
           on_log_done: Callable[[LogOutcome], None] | None = None,
           on_progress: ProgressCallback | None = None) -> IngestSummary:
    """Ingest every log of ``inputs`` into ``out``; bad logs are reported, not raised."""
    t0 = time.perf_counter()
    out, maps_root = Path(out), Path(maps_root)
    logs = find_logs(inputs)
    claim_folder(out, "tofg-data ingest")  # it replaces and removes log partitions: only in a folder of ours
    layout.clean_stale_staging(out)
    outcomes = []
    maps: dict[str, Future[None]] = {}
    executor = make_executor(config.executor, config.workers, config.address)
    # a location's map is written (on a thread of this process) as soon as one of its logs is in,
    # while the workers go on with the other logs
    with progress_queue(config.executor == "local", config.workers, on_progress) as progress, \
            ThreadPoolExecutor(max_workers=1) as map_writer:
        jobs = [LogJob(p, maps_root, out, config.force, progress) for p in logs]
        for outcome in executor.map_unordered(ingest_log, jobs):
            outcomes.append(outcome)
            if on_log_done:
                on_log_done(outcome)
            if outcome.status in (OK, SKIPPED) and outcome.location and outcome.location not in maps:
                maps[outcome.location] = map_writer.submit(_ingest_map, maps_root, out, outcome.location, config.force)
            if outcome.status == FAILED and not config.keep_going:
                break
    map_failures = []
    for name in sorted(maps):
        try:
            maps[name].result()
        except NuPlanFormatError as exc:
            map_failures.append((name, str(exc)))
    layout.clean_stale_staging(out)
    return IngestSummary(tuple(sorted(outcomes, key=lambda o: o.log)), tuple(map_failures), time.perf_counter() - t0)
