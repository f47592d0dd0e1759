import sqlite3
from pathlib import Path

import pyarrow as pa
import pytest

from tests.nuplan.log_fixtures import minimal_log_tables
from tofg_data.nuplan import schema
from tofg_data.nuplan.log_writer import write_log_db

T1, T2, T3 = b"\x01" * 8, b"\x02" * 8, b"\x03" * 8


def category_table(**columns) -> pa.Table:
    data = {
        "token": pa.array([T1, T2], pa.binary(8)),
        "name": ["vehicle", "pedestrian"],
        "description": ["vehicle.", None],
    }
    data.update(columns)
    return pa.table(data)


def lidar_pc_table(**columns) -> pa.Table:
    data = {
        "token": pa.array([T1, T2], pa.binary()),
        "next_token": pa.array([T2, None], pa.binary(8)),
        "prev_token": pa.array([None, T1], pa.binary(8)),
        "ego_pose_token": pa.array([T3, T3], pa.binary(8)),
        "lidar_token": pa.array([T3, T3], pa.binary(8)),
        "scene_token": pa.array([T3, T3], pa.binary(8)),
        "filename": ["a.pcd", "b.pcd"],
        "timestamp": pa.array([1_620_857_889_651_124, 1_620_857_889_701_124], pa.int64()),
    }
    data.update(columns)
    return pa.table(data)


def rows(path: Path, sql: str) -> list[tuple]:
    con = sqlite3.connect(path)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_creates_all_tables_with_schema_ddl(tmp_path):
    path = tmp_path / "log.db"
    write_log_db(path, {"category": category_table()})
    ddl = dict(rows(path, "SELECT name, sql FROM sqlite_master WHERE type = 'table'"))
    assert ddl == {t.name: t.ddl() for t in schema.TABLES}
    # the primary keys' automatic indexes, and nothing else
    assert rows(path, "SELECT name FROM sqlite_master WHERE type = 'index' ORDER BY name") == [
        (f"sqlite_autoindex_{t.name}_1",) for t in sorted(schema.TABLES, key=lambda t: t.name)
    ]
    counts = {t.name: rows(path, f"SELECT count(*) FROM {t.name}")[0][0] for t in schema.TABLES}
    assert counts == {t.name: (2 if t.name == "category" else 0) for t in schema.TABLES}


def test_values_and_storage_classes(tmp_path):
    path = tmp_path / "log.db"
    # columns in another order than the schema's
    table = lidar_pc_table().select(
        ["timestamp", "filename", "token", "prev_token", "next_token", "ego_pose_token", "lidar_token", "scene_token"]
    )
    write_log_db(path, {"lidar_pc": table, "category": category_table()})
    assert rows(
        path, "SELECT rowid, token, next_token, prev_token, timestamp, filename FROM lidar_pc ORDER BY rowid"
    ) == [
        (1, T1, T2, None, 1_620_857_889_651_124, "a.pcd"),
        (2, T2, None, T1, 1_620_857_889_701_124, "b.pcd"),
    ]
    assert rows(
        path, "SELECT DISTINCT typeof(token), typeof(ego_pose_token), typeof(timestamp), typeof(filename) FROM lidar_pc"
    ) == [("blob", "blob", "integer", "text")]
    assert rows(path, "SELECT name, description FROM category ORDER BY rowid") == [
        ("vehicle", "vehicle."),
        ("pedestrian", None),
    ]


def test_float_int_and_pickle_columns(tmp_path):
    path = tmp_path / "log.db"
    track = pa.table(
        {
            "token": pa.array([T1], pa.binary(8)),
            "category_token": pa.array([T2], pa.binary(8)),
            "width": pa.array([1.9], pa.float32()),
            "length": [4.6],
            "height": pa.array([None], pa.float64()),
        }
    )
    tl = pa.table(
        {
            "token": pa.array([T1], pa.binary(8)),
            "lidar_pc_token": pa.array([T2], pa.binary(8)),
            "lane_connector_id": pa.array([5001], pa.int32()),
            "status": ["green"],
        }
    )
    lidar = pa.table(
        {
            "token": pa.array([T1], pa.binary(8)),
            "log_token": pa.array([T2], pa.binary(8)),
            "channel": ["MergedPointCloud"],
            "model": pa.nulls(1),
            "translation": pa.array([b"\x80\x05."], pa.binary()),
            "rotation": pa.array([b"\x80\x05."], pa.large_binary()),
        }
    )
    write_log_db(path, {"track": track, "traffic_light_status": tl, "lidar": lidar})
    assert rows(path, "SELECT typeof(width), width, length, height FROM track") == [
        ("real", float(pa.scalar(1.9, pa.float32()).as_py()), 4.6, None)
    ]
    assert rows(path, "SELECT typeof(lane_connector_id), lane_connector_id FROM traffic_light_status") == [
        ("integer", 5001)
    ]
    assert rows(path, "SELECT model, typeof(translation), rotation FROM lidar") == [(None, "blob", b"\x80\x05.")]


def test_deterministic_bytes(tmp_path):
    tables = minimal_log_tables()
    write_log_db(tmp_path / "a.db", tables)
    write_log_db(tmp_path / "b.db", minimal_log_tables())
    assert (tmp_path / "a.db").read_bytes() == (tmp_path / "b.db").read_bytes()


def test_ordinary_rollback_journal_file(tmp_path):
    path = tmp_path / "2021.05.12.22.00.38_veh-35_01008_01013.db"
    write_log_db(path, minimal_log_tables(path.stem))
    header = path.read_bytes()[:100]
    assert header[:16] == b"SQLite format 3\x00"
    assert header[18:20] == b"\x01\x01"  # file format versions 1 = rollback journal; WAL writes 2
    assert rows(path, "PRAGMA journal_mode") == [("delete",)]
    assert rows(path, "PRAGMA integrity_check") == [("ok",)]
    assert rows(path, "PRAGMA foreign_keys") == [(0,)]
    assert leftovers(tmp_path) == [path.name]


def test_replaces_existing_file_atomically(tmp_path):
    path = tmp_path / "log.db"
    path.write_bytes(b"old")
    write_log_db(path, {"category": category_table()})
    assert rows(path, "SELECT count(*) FROM category") == [(2,)]
    assert leftovers(tmp_path) == ["log.db"]


@pytest.mark.parametrize(
    "tables, message",
    [
        ({"categories": category_table()}, "unknown nuPlan table 'categories'"),
        ({"category": category_table().drop_columns(["description"])}, "table category: missing column 'description'"),
        (
            {"category": category_table(colour=["red", "blue"])},
            "table category: unexpected column 'colour' \\(not in the nuPlan schema\\)",
        ),
        (
            {"category": category_table(token=pa.array([T1, None], pa.binary(8)))},
            "table category, column token: NULL at row 1, but the column is NOT NULL",
        ),
        (
            {"lidar_pc": lidar_pc_table(ego_pose_token=pa.array([T3, None], pa.binary()))},
            "table lidar_pc, column ego_pose_token: NULL at row 1, but the column is NOT NULL",
        ),
        (
            {"lidar_pc": lidar_pc_table(next_token=pa.array([b"\x01\x02\x03\x04", None], pa.binary()))},
            "table lidar_pc, column next_token: token at row 0 has 4 bytes, expected 8",
        ),
        (
            {"lidar_pc": lidar_pc_table(token=pa.array([b"\x01" * 4, b"\x02" * 4], pa.binary(4)))},
            "table lidar_pc, column token: tokens are 4 bytes wide, expected 8",
        ),
        (
            {"lidar_pc": lidar_pc_table(token=pa.array([T1.hex(), T2.hex()]))},
            "table lidar_pc, column token: Arrow type string cannot hold SQL BLOB",
        ),
        (
            {"lidar_pc": lidar_pc_table(timestamp=pa.array([1.5, 2.5]))},
            "table lidar_pc, column timestamp: Arrow type double cannot hold SQL INTEGER",
        ),
        (
            {"lidar_pc": lidar_pc_table(timestamp=pa.array([1, 2**64 - 1], pa.uint64()))},
            "table lidar_pc, column timestamp: cannot store as SQL INTEGER",
        ),
        (
            {"category": category_table(name=pa.array([1, 2]))},
            "table category, column name: Arrow type int64 cannot hold SQL VARCHAR\\(64\\)",
        ),
        (
            {
                "track": pa.table(
                    {
                        "token": pa.array([T1], pa.binary(8)),
                        "category_token": pa.array([T2], pa.binary(8)),
                        "width": [float("nan")],
                        "length": [4.6],
                        "height": [1.5],
                    }
                )
            },
            "table track, column width: NaN at row 0; SQLite stores NaN as NULL, pass a null instead",
        ),
        (
            {"category": category_table(token=pa.array([T1, T1], pa.binary(8)))},
            "table category: SQLite refused the rows: .*UNIQUE constraint failed",
        ),
    ],
)
def test_rejects_bad_tables_and_leaves_nothing(tmp_path, tables, message):
    path = tmp_path / "log.db"
    with pytest.raises(ValueError, match=message):
        write_log_db(path, tables)
    assert leftovers(tmp_path) == []


def test_failure_keeps_previous_file(tmp_path):
    path = tmp_path / "log.db"
    write_log_db(path, {"category": category_table()})
    before = path.read_bytes()
    with pytest.raises(ValueError, match="UNIQUE constraint failed"):
        write_log_db(path, {"category": category_table(token=pa.array([T1, T1], pa.binary(8)))})
    assert path.read_bytes() == before
    assert leftovers(tmp_path) == ["log.db"]


def test_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="parent directory does not exist"):
        write_log_db(tmp_path / "nowhere" / "log.db", {})


def test_empty_and_all_null_columns(tmp_path):
    path = tmp_path / "log.db"
    empty = pa.table(
        {c.name: pa.array([], pa.binary(8) if c.is_token else pa.string()) for c in schema.CATEGORY.columns}
    )
    tags = pa.table(
        {
            "token": pa.array([T1, T2], pa.binary(8)),
            "lidar_pc_token": pa.array([T3, T3], pa.binary(8)),
            "type": ["stationary", "on_intersection"],
            "agent_track_token": pa.nulls(2),
        }
    )
    write_log_db(path, {"category": empty, "scenario_tag": tags})
    assert rows(path, "SELECT count(*) FROM category") == [(0,)]
    assert rows(path, "SELECT type, agent_track_token FROM scenario_tag ORDER BY rowid") == [
        ("stationary", None),
        ("on_intersection", None),
    ]
