"""`tofg-data ingest` end to end beside the fastest plain scan of the same tables.

Side by side in one run, on the same log DBs, best of ROUNDS alternating rounds: the ingest (read,
validate, transform, write Parquet, one worker) against a raw ADBC ``SELECT *`` of the same source
tables into Arrow (the fastest full-table scan in Python we know; ``sqlite3`` fetchall is ~6x
slower, see bench_log_db.py), and against the same scan of only the columns ingest reads. Rows
are source rows of the eight tables ingested. Wall and CPU seconds (all threads of the process:
one ingest worker overlaps its boxes with the rest on a second thread, so with as many workers as
cores the CPU ratio is the one that holds). Also: peak RSS of the ingesting process and CPU
seconds per hour of log.

    .venv/bin/python benchmarks/bench_ingest.py [--logs 2] [--duration-s 600]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import adbc_driver_sqlite.dbapi as adbc_sqlite

from tofg_data.ingest.layout import MAPS, MARKERS
from tofg_data.ingest.run import IngestConfig, ingest
from tofg_data.ingest.scene_tables import BOX_SOURCE_COLUMNS
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate

ROUNDS = 3
SOURCE_TABLES = ("log", "scene", "lidar_pc", "ego_pose", "track", "lidar_box", "traffic_light_status", "scenario_tag")


def raw_scan(db: Path, columns: dict[str, tuple[str, ...]] | None = None) -> int:
    """Rows of SOURCE_TABLES read into Arrow: every column, or ``columns`` of the tables named."""
    rows = 0
    with adbc_sqlite.connect(f"file:{db}?mode=ro") as con, con.cursor() as cur:
        for table in SOURCE_TABLES:
            cur.execute(f"SELECT count(*) FROM {table}")
            (count,) = cur.fetchone()
            # one batch, as LogDB reads: ADBC infers a column's type from its first batch, and a
            # column that starts with NULLs would otherwise fail on its first blob
            cur.adbc_statement.set_options(**{"adbc.sqlite.query.batch_rows": str(max(count, 1))})
            select = ", ".join((columns or {}).get(table, ("*",)))
            cur.execute(f"SELECT {select} FROM {table}")
            rows += cur.fetch_arrow_table().num_rows
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=2)
    parser.add_argument("--duration-s", type=int, default=600)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "world"
        generate(root, SynthConfig(logs=args.logs, duration_s=args.duration_s, density="busy", seed=1), workers=2)
        dbs = sorted((root / LOGS_DIR).glob("*.db"))
        full = Path(tmp) / "full"
        ingest(dbs, root / MAPS_DIR, full)
        out_mb = sum(p.stat().st_size for p in full.rglob("*.parquet") if not p.is_relative_to(full / MAPS)) / 1e6
        source_mb = sum(db.stat().st_size for db in dbs) / 1e6
        maps_ready = Path(tmp) / "maps_ready"  # a scenes folder with the maps and no log
        shutil.copytree(full / MAPS, maps_ready / MAPS)
        (maps_ready / MARKERS).mkdir()
        for marker in (full / MARKERS).glob("map.*.json"):
            shutil.copy(marker, maps_ready / MARKERS)
        best: dict[str, tuple[float, float]] = {}

        def keep(name: str, wall: float, cpu: float) -> None:
            if name not in best or wall < best[name][0]:
                best[name] = (wall, cpu)

        for i in range(ROUNDS):  # alternate, keep the best of each: the machine is noisy
            for name, columns in (("scan", None), ("scan_read", {"lidar_box": BOX_SOURCE_COLUMNS})):
                t, c = time.perf_counter(), time.process_time()
                rows = sum(raw_scan(db, columns) for db in dbs)
                keep(name, time.perf_counter() - t, time.process_time() - c)
            # a fresh folder each round, holding only the maps (written once per location, timed
            # in bench_maps.py): a first ingest of every log, content hashing included
            out = Path(tmp) / f"scenes{i}"
            shutil.copytree(maps_ready, out)
            t, c = time.perf_counter(), time.process_time()
            summary = ingest(dbs, root / MAPS_DIR, out, IngestConfig(workers=1))
            keep("ingest", time.perf_counter() - t, time.process_time() - c)
            assert all(o.status == "ok" for o in summary.outcomes)
    hours = args.logs * args.duration_s / 3600
    peak = max(o.peak_rss_mb for o in summary.outcomes)
    print(f"{args.logs} busy logs of {args.duration_s} s: {rows:,} source rows, {source_mb:.0f} MB of DB -> "
          f"{out_mb:.0f} MB of Parquet")
    scan_wall, scan_cpu = best["scan"]
    print("| | wall s | CPU s | k rows/s | wall ratio | CPU ratio |\n|---|---|---|---|---|---|")
    for name, label in (("scan", "raw ADBC scan, every column"),
                        ("scan_read", "raw ADBC scan, the columns ingest reads"),
                        ("ingest", "ingest, 1 worker (read, validate, transform, write)")):
        wall, cpu = best[name]
        print(f"| {label} | {wall:.2f} | {cpu:.2f} | {rows / wall / 1e3:.0f} | {scan_wall / wall:.2f} | "
              f"{scan_cpu / cpu:.2f} |")
    print(f"peak RSS per worker {peak:.0f} MB; {best['ingest'][1] / hours:.0f} CPU s per hour of log")


if __name__ == "__main__":
    main()
