"""Where scene files live, and how one log's files are put in place without ever showing half
a log.

::

    scenes/<table>/location=<map name>/log=<log name>/part-0.parquet
    scenes/maps/location=<map name>/{lanes,roadblocks,drivable_area}.parquet
    scenes/_logs/<log name>.json        written last: the log is complete (format, fingerprint, rows, and
                                        the synth.json of a synthetic world, else null)
    scenes/_staging/<log name>.<pid>/   a log being written (ignored by readers: leading underscore)

A log is written whole into its staging folder, each file fsynced; its partitions are then
renamed into place and the marker is written last. A reader that only trusts logs with a
marker never sees a partial log; a run killed between the renames leaves partitions without a
marker, which the next run replaces. Folders starting with ``_`` or ``.`` are skipped by Arrow,
polars and DuckDB dataset discovery.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from tofg_data.atomic_files import fsync_path, json_text, write_text_atomic
from tofg_data.ingest import scene_schema as S

PART = "part-0.parquet"
MARKERS = "_logs"
STAGING = "_staging"
MAPS = "maps"


def partition(root: Path, table: str, location: str, log: str) -> Path:
    return root / table / f"location={location}" / f"log={log}"


def require_scenes(root: Path) -> None:
    """Refuse (``FileNotFoundError`` naming it) a folder that ingest has not written: no ``_logs``."""
    if not (Path(root) / MARKERS).is_dir():
        raise FileNotFoundError(f"{root}: not a scenes folder (no {MARKERS}/ of ingested logs); run tofg-data ingest")


def marker_path(root: Path, log: str) -> Path:
    return root / MARKERS / f"{log}.json"


def read_marker(root: Path, log: str) -> dict | None:
    path = marker_path(root, log)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def write_parquet(table: pa.Table, path: Path, schema: S.SceneTable, fingerprint: str) -> None:
    """One Parquet file, zstd, statistics, row groups for scanning, our metadata stamped."""
    meta = {S.METADATA_VERSION_KEY: str(S.INGEST_FORMAT_VERSION).encode(),
            S.METADATA_SCHEMA_KEY: schema.describe().encode(), S.METADATA_SOURCE_KEY: fingerprint.encode()}
    table = table.replace_schema_metadata(meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        # dictionaries only where values repeat: on unique tokens and noisy floats they cost
        # 4x the write time and make files larger
        pq.write_table(table, f, compression="zstd", row_group_size=S.ROW_GROUP_ROWS, write_statistics=True,
                       use_dictionary=schema.dictionary_columns or False)
        f.flush()
        os.fsync(f.fileno())


def write_atomic_json(path: Path, data: dict) -> None:
    write_text_atomic(path, json_text(data, indent=1, sort_keys=True) + "\n")


def staging_dir(root: Path, log: str) -> Path:
    return root / STAGING / f"{log}.{os.getpid()}"


def publish_log(root: Path, staged: Path, location: str, log: str, marker: dict) -> None:
    """Move a staged log's partitions into place, replacing any old ones, then write its marker."""
    old = marker_path(root, log)
    old.unlink(missing_ok=True)  # from here until the new marker, the log counts as absent
    remove_log_partitions(root, log)
    for table_dir in sorted(p for p in staged.iterdir() if p.is_dir()):
        target = partition(root, table_dir.name, location, log)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(table_dir, target)
        fsync_path(target.parent)
    shutil.rmtree(staged)
    write_atomic_json(old, marker)


def remove_log_partitions(root: Path, log: str) -> None:
    """Every partition of ``log`` in any table and location (a log's location may have changed)."""
    for table in S.LOG_TABLES:
        base = root / table.name
        if base.is_dir():
            for loc in base.iterdir():
                target = loc / f"log={log}"
                if target.exists():
                    shutil.rmtree(target)


def clean_stale_staging(root: Path) -> None:
    """Staging folders of runs whose process is gone (killed runs leave them behind)."""
    base = root / STAGING
    if not base.is_dir():
        return
    for d in base.iterdir():
        pid = d.name.rsplit(".", 1)[-1]
        if not pid.isdigit() or not _alive(int(pid)) or int(pid) == os.getpid():
            shutil.rmtree(d, ignore_errors=True)
    try:
        base.rmdir()
    except OSError:
        pass


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
