"""Our log DB reader and writer beside the plain sqlite3 ways, on one real-sized lidar_box.

Side by side in one run: ``LogDB.read_table`` (ADBC, type checks, hex tokens) against a raw
ADBC scan and against ``sqlite3`` fetchall + pyarrow; ``write_log_db`` (ADBC ingest) against
``sqlite3.executemany``. Ratios are what to compare across machines.

    .venv/bin/python benchmarks/bench_log_db.py [--rows 1300000]
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
import time
from pathlib import Path

import adbc_driver_sqlite.dbapi as adbc_sqlite
import numpy as np
import pyarrow as pa

from tofg_data.nuplan import schema
from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.log_writer import write_log_db


def boxes(n: int) -> pa.Table:
    rng = np.random.default_rng(0)
    cols = {}
    for c in schema.LIDAR_BOX.columns:
        if c.is_token:
            raw = rng.integers(0, 256, n * 8, dtype=np.uint8).tobytes()
            cols[c.name] = pa.FixedSizeBinaryArray.from_buffers(pa.binary(8), n, [None, pa.py_buffer(raw)])
        else:
            cols[c.name] = pa.array(rng.normal(size=n))
    return pa.table(cols)


def executemany(path: Path, table: pa.Table) -> None:
    con = sqlite3.connect(path)
    con.execute("PRAGMA journal_mode=OFF")
    con.execute("PRAGMA synchronous=OFF")
    for t in schema.TABLES:
        con.execute(t.ddl())
    cols = [table.column(c).to_pylist() for c in schema.LIDAR_BOX.column_names]
    con.executemany(f"INSERT INTO lidar_box VALUES ({','.join('?' * len(cols))})", zip(*cols))
    con.commit()
    con.close()


def fetchall(path: Path) -> pa.Table:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    cols = list(zip(*con.execute("SELECT * FROM lidar_box").fetchall()))
    con.close()
    return pa.table({c.name: pa.array(v, pa.binary() if c.is_token else pa.float64())
                     for c, v in zip(schema.LIDAR_BOX.columns, cols)})


def adbc_raw(path: Path) -> pa.Table:
    with adbc_sqlite.connect(f"file:{path}?mode=ro") as con, con.cursor() as cur:
        cur.execute("SELECT * FROM lidar_box")
        return cur.fetch_arrow_table()


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_300_000)
    args = parser.parse_args()
    n = args.rows
    table = boxes(n)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        w_ours = timed(lambda: write_log_db(d / "ours.db", {"lidar_box": table}))
        w_base = timed(lambda: executemany(d / "base.db", table))
        with LogDB(d / "ours.db") as db:
            r_ours = timed(lambda: db.read_table("lidar_box"))
        r_adbc = timed(lambda: adbc_raw(d / "ours.db"))
        r_base = timed(lambda: fetchall(d / "ours.db"))
    print(f"lidar_box, {n:,} rows")
    print(f"{'operation':<48} {'s':>7} {'k rows/s':>9} {'ratio':>7}")
    for name, t, base in (
        ("write_log_db (ADBC ingest)", w_ours, w_base),
        ("sqlite3 executemany", w_base, w_base),
        ("LogDB.read_table (checked, hex tokens)", r_ours, r_base),
        ("ADBC SELECT * -> Arrow (raw)", r_adbc, r_base),
        ("sqlite3 fetchall + pyarrow (raw)", r_base, r_base),
    ):
        print(f"{name:<48} {t:7.2f} {n / t / 1e3:9.0f} {base / t:6.2f}x")


if __name__ == "__main__":
    main()
