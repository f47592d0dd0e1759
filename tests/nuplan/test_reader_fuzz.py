"""Fuzzing the nuPlan readers (issue 16): mutated log DBs and map GeoPackages (truncated, bytes
flipped, a value swapped for one of another type) are read as ingest reads them. Each either
reads or fails with one NuPlanFormatError: no other exception, and no large allocation. The
mutants are read in one subprocess, whose peak RSS (getrusage) is compared with its peak after
reading the valid file first: Arrow and SQLite allocate outside tracemalloc's sight."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import numpy as np

from tests.nuplan import log_fixtures as log_fx
from tests.nuplan import map_fixtures as map_fx

# each mutant may take this much more memory than reading the valid file did (the files are
# about 0.1 to 1 MB: an unbounded allocation would be far larger)
MAX_EXTRA_RSS_MB = 64
MUTANTS = 40

READ_ALL = r"""
import json, resource, sys, traceback
from pathlib import Path
from tofg_data.nuplan.errors import NuPlanFormatError

kind, paths = sys.argv[1], [Path(p) for p in sys.argv[2:]]
if kind == "log":
    from tofg_data.ingest.scene_tables import read_boxes, read_source
    from tofg_data.nuplan.log_db import LogDB

    def read(path):
        with LogDB(path) as db:
            read_source(db)
            db.lidar()
            db.cameras()
        read_boxes(path)
else:
    from tofg_data.ingest.scene_tables import map_scene_tables
    from tofg_data.nuplan.map_reader import read_map

    def read(path):  # path: a maps root
        map_scene_tables(read_map(path, "us-nv-las-vegas-strip"))

def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

outcomes = []
for i, path in enumerate(paths):
    try:
        read(path)
        outcomes.append("ok")
    except NuPlanFormatError as exc:
        outcomes.append("named" if str(exc).startswith(str(path)) else f"unnamed: {exc}")
    except Exception:
        outcomes.append(traceback.format_exc())
    if i == 0:
        honest_mb = peak_mb()
print(json.dumps({"outcomes": outcomes, "honest_mb": honest_mb, "peak_mb": peak_mb()}))
"""


def swap_type(path: Path, rng: np.random.Generator) -> None:
    """Set one value of a random table and column, in a random row, to one of another type."""
    with closing(sqlite3.connect(path)) as con:
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                            "AND name NOT LIKE 'sqlite_%' AND name NOT LIKE 'rtree_%'")]
        table = tables[rng.integers(len(tables))]
        columns = [r[1] for r in con.execute(f'PRAGMA table_info("{table}")')]
        column = columns[rng.integers(len(columns))]
        values = [None, "text", b"\x00\xff" * 4, 1.5e308, -(1 << 62), float("nan"), "x" * 5000, 0]
        value = values[rng.integers(len(values))]
        rows = [r[0] for r in con.execute(f'SELECT rowid FROM "{table}"')]
        if rows:
            try:
                row = rows[rng.integers(len(rows))]
                con.execute(f'UPDATE "{table}" SET "{column}" = ? WHERE rowid = ?', (value, row))
                con.commit()
            except sqlite3.Error:  # a constraint refuses it: the file stays valid
                pass


def mutate(src: Path, dst: Path, rng: np.random.Generator) -> None:
    """``dst``: ``src`` truncated, with a few bytes flipped, or with a value's type swapped."""
    shutil.copy(src, dst)
    how = rng.integers(3)
    data = bytearray(dst.read_bytes())
    if how == 0:
        dst.write_bytes(data[:rng.integers(len(data))])
    elif how == 1:
        for at in rng.integers(len(data), size=rng.integers(1, 8)):
            data[at] ^= 1 << rng.integers(8)
        dst.write_bytes(data)
    else:
        swap_type(dst, rng)


def read_in_subprocess(kind: str, paths: list[Path]) -> dict:
    done = subprocess.run([sys.executable, "-c", READ_ALL, kind, *map(str, paths)], capture_output=True, text=True,
                          timeout=600, cwd=Path(__file__).parents[2])
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def check(result: dict) -> None:
    outcomes = result["outcomes"]
    assert outcomes[0] == "ok"
    bad = [o for o in outcomes if o not in ("ok", "named")]
    assert not bad, bad[0]
    assert result["peak_mb"] - result["honest_mb"] < MAX_EXTRA_RSS_MB, result
    assert outcomes.count("named") >= len(outcomes) // 5  # the mutations do reach the checks


def test_mutated_log_dbs_fail_with_a_named_error(tmp_path):
    honest = log_fx.make_minimal_log(tmp_path / "honest")
    rng = np.random.default_rng(0)
    paths = [honest]
    for i in range(MUTANTS):
        path = tmp_path / f"m{i}" / honest.name  # the reader checks the file name against log.logfile
        path.parent.mkdir()
        mutate(honest, path, rng)
        paths.append(path)
    check(read_in_subprocess("log", paths))


def test_mutated_map_gpkgs_fail_with_a_named_error(tmp_path):
    honest = map_fx.make_tiny_map_root(tmp_path / "honest" / "maps")
    rng = np.random.default_rng(0)
    roots = [honest]
    for i in range(MUTANTS):
        root = map_fx.copy_root(honest, tmp_path / f"m{i}" / "maps")
        mutate(map_fx.vegas_gpkg(honest), map_fx.vegas_gpkg(root), rng)
        roots.append(root)
    check(read_in_subprocess("map", roots))  # a map's errors name its gpkg, under the root's path
