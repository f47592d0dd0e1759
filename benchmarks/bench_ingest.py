"""`tofg-data ingest` end to end beside the fastest plain scan of the same tables.

Side by side in one run, on the same log DBs, best of ROUNDS alternating rounds: the ingest (read, validate, transform, write
Parquet, one worker) against a raw ADBC ``SELECT *`` of the same source tables into Arrow (the
fastest full-table scan in Python we know; ``sqlite3`` fetchall is ~6x slower, see
bench_log_db.py). Rows are source rows of the eight tables ingested. Also: peak RSS of the
ingesting process and wall seconds per hour of log.

    .venv/bin/python benchmarks/bench_ingest.py [--logs 2] [--duration-s 600]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import adbc_driver_sqlite.dbapi as adbc_sqlite

from tofg_data.ingest.run import IngestConfig, ingest
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate

ROUNDS = 3
SOURCE_TABLES = ("log", "scene", "lidar_pc", "ego_pose", "track", "lidar_box", "traffic_light_status", "scenario_tag")


def raw_scan(db: Path) -> int:
    rows = 0
    with adbc_sqlite.connect(f"file:{db}?mode=ro") as con, con.cursor() as cur:
        for table in SOURCE_TABLES:
            cur.execute(f"SELECT count(*) FROM {table}")
            (count,) = cur.fetchone()
            # one batch, as LogDB reads: ADBC infers a column's type from its first batch, and a
            # column that starts with NULLs would otherwise fail on its first blob
            cur.adbc_statement.set_options(**{"adbc.sqlite.query.batch_rows": str(max(count, 1))})
            cur.execute(f"SELECT * FROM {table}")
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
        t_scan = t_ingest = float("inf")
        for i in range(ROUNDS):  # alternate, keep the best of each: the machine is noisy
            t = time.perf_counter()
            rows = sum(raw_scan(db) for db in dbs)
            t_scan = min(t_scan, time.perf_counter() - t)
            # a fresh folder each round: a first ingest, content hashing included
            summary = ingest(dbs, root / MAPS_DIR, Path(tmp) / f"scenes{i}", IngestConfig(workers=1))
            t_ingest = min(t_ingest, sum(o.seconds for o in summary.outcomes))
        hours = args.logs * args.duration_s / 3600
        source_mb = sum(db.stat().st_size for db in dbs) / 1e6
        out_mb = sum(p.stat().st_size for p in (Path(tmp) / "scenes0").rglob("*.parquet")) / 1e6
    peak = max(o.peak_rss_mb for o in summary.outcomes)
    print(f"{args.logs} busy logs of {args.duration_s} s: {rows:,} source rows, {source_mb:.0f} MB of DB -> "
          f"{out_mb:.0f} MB of Parquet")
    print(f"{'':<36} {'s':>7} {'k rows/s':>9} {'ratio':>6}")
    print(f"{'raw ADBC scan of the same tables':<36} {t_scan:7.2f} {rows / t_scan / 1e3:9.0f} {1.0:6.2f}")
    print(f"{'ingest, 1 worker (read+check+write)':<36} {t_ingest:7.2f} {rows / t_ingest / 1e3:9.0f} "
          f"{t_scan / t_ingest:6.2f}")
    print(f"peak RSS per worker {peak:.0f} MB; {t_ingest / hours:.0f} s of one core per hour of log")


if __name__ == "__main__":
    main()
