import re
import shutil
import sqlite3
from collections.abc import Callable
from contextlib import closing
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.nuplan import log_fixtures as fx
from tofg_data.nuplan import schema
from tofg_data.nuplan.calibration import dump_translation
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.log_db import LidarInfo, LogDB, LogInfo
from tofg_data.nuplan.quaternion import wrap_angle

LOG = fx.DEFAULT_LOG_NAME


def tok(table: str, rowid: int) -> str:
    """Hex token of a fixture row (rows are written in index order, rowid = index + 1)."""
    return fx.token(LOG, table, rowid - 1).hex()


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return fx.make_minimal_log(tmp_path_factory.mktemp("base"))


@pytest.fixture
def bad(base, tmp_path) -> Callable[..., Path]:
    """Apply a log_fixtures helper to a fresh copy of the base log."""

    def make(helper, *args) -> Path:
        return helper(base, tmp_path / f"{LOG}.db", *args)

    return make


# ---- a valid log --------------------------------------------------------------------------------


def test_valid_log_validates(base):
    with LogDB(base) as db:
        db.validate()


def test_log_and_lidar(base):
    with LogDB(base) as db:
        assert db.log() == LogInfo(
            token=tok("log", 1),
            vehicle_name="veh-35",
            date="2021-05-12",
            timestamp_us=1_620_856_838_000_000,
            logfile=LOG,
            location="las_vegas",
            map_version="us-nv-las-vegas-strip",
        )
        assert db.lidar() == LidarInfo(
            token=tok("lidar", 1),
            log_token=tok("log", 1),
            channel="MergedPointCloud",
            model="merged",
            translation=(1.5, 0.0, 1.9),
            rotation=(1.0, 0.0, 0.0, 0.0),
        )


def test_lidar_pcs(base):
    with LogDB(base) as db:
        pcs = db.lidar_pcs()
    assert pcs.columns == [
        "token",
        "next_token",
        "prev_token",
        "ego_pose_token",
        "lidar_token",
        "scene_token",
        "filename",
        "timestamp_us",
    ]
    assert pcs.height == 100
    assert pcs.schema["timestamp_us"] == pl.Int64 and pcs.schema["token"] == pl.Utf8
    assert pcs["token"].to_list() == [tok("lidar_pc", r) for r in range(1, 101)]
    assert pcs["next_token"].to_list() == [*pcs["token"].to_list()[1:], None]
    assert all(re.fullmatch(r"[0-9a-f]{12}5[0-9a-f]{3}", t) for t in pcs["token"])
    dt = pcs["timestamp_us"].diff().drop_nulls()
    assert dt.min() > 49_000 and dt.max() < 51_000
    assert pcs["filename"][0] == f"{LOG}/MergedPointCloud/{tok('lidar_pc', 1)}.pcd"
    assert pcs["scene_token"].unique(maintain_order=True).to_list() == [tok("scene", r) for r in range(1, 6)]


def test_ego_poses_yaw(base):
    with LogDB(base) as db:
        poses = db.ego_poses()
        raw = db.read_table("ego_pose", ["timestamp", "qw", "qz"])
    assert poses.height == 550
    assert poses["timestamp_us"].is_sorted()
    assert "timestamp" not in poses.columns and poses.columns[-1] == "yaw"
    # the fixture's heading: 0.3 rad + 0.05 rad/s from the first lidar_pc on
    t0 = 1_620_856_838_000_000 + 1008 * 1_000_000 + 651_124
    expected = wrap_angle(0.3 + 0.05 * (poses["timestamp_us"].to_numpy() - t0) / 1e6)
    np.testing.assert_allclose(poses["yaw"].to_numpy(), expected, atol=1e-12)
    np.testing.assert_allclose(raw["qz"].to_numpy() ** 2 + raw["qw"].to_numpy() ** 2, 1.0, atol=1e-15)


def test_boxes_tracks_categories(base):
    with LogDB(base) as db:
        boxes = db.boxes()
        tracks = db.tracks()
        categories = db.categories()
    assert categories["name"].to_list() == list(schema.CATEGORIES)
    assert tracks["category"].to_list() == [t[0] for t in fx.TRACKS]
    assert boxes.height == sum(last - first + 1 for _, first, last, _, _ in fx.TRACKS)
    counts = dict(boxes.group_by("category").len().iter_rows())
    assert counts == {"vehicle": 100 + 70 + 70, "pedestrian": 60, "bicycle": 60, "traffic_cone": 100}
    assert boxes.columns == [*schema.LIDAR_BOX.column_names, "category"]
    first_car = boxes.filter(pl.col("track_token") == tok("track", 1))
    assert first_car["prev_token"][0] is None and first_car["next_token"][-1] is None
    assert first_car["next_token"].to_list()[:-1] == first_car["token"].to_list()[1:]


def test_boxes_read_the_asked_columns_and_always_the_validated_ones(base):
    with LogDB(base) as db:
        every = db.boxes()
        some = db.boxes(["vx", "token"])
        with pytest.raises(ValueError, match="table lidar_box has no column 'speed'"):
            db.boxes(["speed"])
    assert some.columns == ["token", "lidar_pc_token", "track_token", "x", "y", "width", "length", "height", "vx",
                            "yaw", "category"]
    assert some.equals(every.select(some.columns))


def test_scenes_tags_lights_cameras(base):
    with LogDB(base) as db:
        scenes = db.scenes()
        tags = db.scenario_tags()
        lights = db.traffic_lights()
        cameras = db.cameras()
    assert scenes["name"].to_list() == [f"scene-{i:04d}" for i in range(1, 6)]
    assert scenes["roadblock_ids"].to_list() == [["66034", "66749", "66033"]] * 5
    assert scenes.schema["roadblock_ids"] == pl.List(pl.Utf8)
    assert tags["type"].to_list() == [
        "following_lane_with_lead",
        "near_multiple_vehicles",
        "on_intersection",
        "changing_lane",
    ]
    assert tags["agent_track_token"].to_list() == [tok("track", 1), None, None, fx.token(LOG, "no-such-track", 0).hex()]
    assert lights.height == 40
    assert dict(lights.group_by("status").len().iter_rows()) == {"green": 8, "yellow": 4, "red": 27, "unknown": 1}
    assert cameras["channel"].to_list() == list(fx.CAMERA_CHANNELS)
    assert cameras["intrinsic"][0].to_list() == [[1545.0, 0.0, 960.0], [0.0, 1545.0, 560.0], [0.0, 0.0, 1.0]]
    assert cameras["distortion"][0].to_list() == [-0.356, 0.172, 0.00031, 0.00018, -0.045]
    assert cameras["translation"][0].to_list() == [1.0, 0.0, 1.6]
    assert cameras["rotation"][0].to_list() == [1.0, 0.0, 0.0, 0.0]
    assert cameras.schema["intrinsic"] == pl.Array(pl.Float64, (3, 3))


def test_read_table_raw(base):
    with LogDB(base) as db:
        lidar = db.read_table("lidar")
        subset = db.read_table("lidar_pc", ["timestamp", "token"])
        images = db.read_table("image")
        with pytest.raises(ValueError, match="table lidar_pc has no column 'yaw'"):
            db.read_table("lidar_pc", ["yaw"])
        with pytest.raises(ValueError, match="unknown nuPlan table 'lidar_pcs'"):
            db.read_table("lidar_pcs")
    assert lidar["translation"].to_list() == [dump_translation([1.5, 0.0, 1.9])]
    assert lidar.schema["translation"] == pl.Binary
    assert subset.columns == ["timestamp", "token"]
    assert images.height == 0 and images.schema["token"] == pl.Utf8 and images.schema["timestamp"] == pl.Int64


def test_empty_cameras_allowed(bad):
    with LogDB(bad(fx.mutated_copy, "DELETE FROM camera")) as db:
        cameras = db.cameras()
        db.validate()
    assert cameras.height == 0 and cameras.schema["intrinsic"] == pl.Array(pl.Float64, (3, 3))


def test_real_timestamps_tolerated_when_integral(base, tmp_path):
    with LogDB(base) as db:
        expected = db.lidar_pcs()["timestamp_us"].to_list()
    # INTEGER affinity would turn integral REALs back into integers: declare the column FLOAT
    path = fx.relaxed_copy(
        base,
        tmp_path / f"{LOG}.db",
        "lidar_pc",
        "UPDATE lidar_pc SET timestamp = timestamp + 0.0",
        column_types={"timestamp": "FLOAT"},
    )
    with closing(sqlite3.connect(path)) as con:
        assert con.execute("SELECT DISTINCT typeof(timestamp) FROM lidar_pc").fetchall() == [("real",)]
    with LogDB(path) as db:
        pcs = db.lidar_pcs()
        db.validate()
    assert pcs.schema["timestamp_us"] == pl.Int64
    assert pcs["timestamp_us"].to_list() == expected


def test_null_goal_pose_allowed(bad):
    with LogDB(bad(fx.null_value, "scene", "goal_ego_pose_token", 2)) as db:
        assert db.scenes()["goal_ego_pose_token"][1] is None
        db.validate()


def test_ignores_extra_tables_and_columns(bad):
    path = bad(fx.mutated_copy, "CREATE TABLE extra (a INTEGER)", "ALTER TABLE lidar_pc ADD COLUMN extra_col TEXT")
    with LogDB(path) as db:
        db.validate()
        assert "extra_col" not in db.lidar_pcs().columns


def test_opens_read_only(base, tmp_path):
    path = Path(shutil.copy(base, tmp_path / "ro.db"))
    before = path.read_bytes()
    with LogDB(path) as db:
        db.validate()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ro.db"]


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    n_lidar_pc=st.integers(min_value=2, max_value=120),
    n_scenes=st.integers(min_value=1, max_value=6),
    seed=st.integers(0, 2**16),
)
def test_generated_logs_validate(tmp_path, n_lidar_pc, n_scenes, seed):
    n_scenes = min(n_scenes, n_lidar_pc)
    path = fx.make_minimal_log(
        tmp_path / f"{seed}-{n_lidar_pc}-{n_scenes}", n_lidar_pc=n_lidar_pc, n_scenes=n_scenes, seed=seed
    )
    with LogDB(path) as db:
        db.validate()
        pcs = db.lidar_pcs()
        assert pcs.height == n_lidar_pc
        assert pcs["timestamp_us"].diff().drop_nulls().min() > 0
        # every scene row is returned; frames fill ceil(n / per_scene) of them (the rest are empty)
        assert db.scenes().height == n_scenes
        assert pcs["scene_token"].n_unique() == -(-n_lidar_pc // -(-n_lidar_pc // n_scenes))


def test_make_minimal_log_names_and_overrides(tmp_path):
    path = fx.make_minimal_log(
        tmp_path / "2022.01.02.03.04.05_veh-12_00100_00103.db", map_version="us-ma-boston", n_lidar_pc=60
    )
    with LogDB(path) as db:
        info = db.log()
        assert (info.logfile, info.location, info.map_version, info.vehicle_name) == (
            path.stem,
            "us-ma-boston",
            "us-ma-boston",
            "veh-12",
        )
        assert db.ego_poses()["epsg"].unique().to_list() == [32619]
    with pytest.raises(ValueError, match="is not a nuPlan log name"):
        fx.make_minimal_log(tmp_path / "log.db")


# ---- bad inputs: one test per failure mode --------------------------------------------------------

CASES = [
    # (id, helper and args, reader method, table, column, row, reason pattern)
    (
        "missing-table",
        (fx.drop_table, "traffic_light_status"),
        None,
        "traffic_light_status",
        None,
        None,
        "table is missing",
    ),
    ("missing-column", (fx.drop_column, "ego_pose", "qz"), None, "ego_pose", "qz", None, "column is missing"),
    (
        "null-primary-key",
        (fx.null_value, "lidar_pc", "token", 7),
        "lidar_pcs",
        "lidar_pc",
        "token",
        7,
        "is NULL, but the column is NOT NULL",
    ),
    (
        "null-foreign-key",
        (fx.null_value, "lidar_pc", "ego_pose_token", 7),
        "lidar_pcs",
        "lidar_pc",
        "ego_pose_token",
        tok("lidar_pc", 7),
        "is NULL, but the column is NOT NULL",
    ),
    (
        "text-primary-key",
        (fx.text_token, "lidar_pc", "token", 5),
        "lidar_pcs",
        "lidar_pc",
        "token",
        5,
        f"value '{tok('lidar_pc', 5)}' is stored as TEXT, expected an 8-byte BLOB",
    ),
    (
        "text-foreign-key",
        (fx.text_token, "lidar_box", "track_token", 3),
        "boxes",
        "lidar_box",
        "track_token",
        tok("lidar_box", 3),
        "is stored as TEXT, expected an 8-byte BLOB",
    ),
    (
        "integer-token",
        (fx.set_value, "scene", "goal_ego_pose_token", 2, 12345678),
        "scenes",
        "scene",
        "goal_ego_pose_token",
        tok("scene", 2),
        "value 12345678 is stored as INTEGER, expected an 8-byte BLOB",
    ),
    (
        "short-token",
        (fx.set_value, "ego_pose", "token", 4, b"\x00\x00\x00\x04"),
        "ego_poses",
        "ego_pose",
        "token",
        4,
        "token has 4 bytes \\(00000004\\), expected 8",
    ),
    (
        "duplicate-token",
        (fx.relaxed_copy, "category", "INSERT INTO category SELECT * FROM category WHERE rowid = 2"),
        "categories",
        "category",
        "token",
        tok("category", 2),
        "duplicate token",
    ),
    (
        "swapped-timestamps",
        (fx.swap_timestamps, "lidar_pc", 40, 41),
        "lidar_pcs",
        "lidar_pc",
        "timestamp",
        tok("lidar_pc", 40),
        r"timestamp \d+ is not before timestamp \d+ of its next lidar_pc " + tok("lidar_pc", 41),
    ),
    (
        "equal-timestamps",
        (
            fx.mutated_copy,
            "UPDATE lidar_pc SET timestamp = (SELECT timestamp FROM lidar_pc WHERE rowid = 9) WHERE rowid = 10",
        ),
        "lidar_pcs",
        "lidar_pc",
        "timestamp",
        tok("lidar_pc", 10),
        r"timestamp (\d+) is not after timestamp \1 of lidar_pc " + tok("lidar_pc", 9),
    ),
    (
        "null-timestamp",
        (fx.null_value, "lidar_pc", "timestamp", 3),
        "lidar_pcs",
        "lidar_pc",
        "timestamp",
        tok("lidar_pc", 3),
        "is NULL",
    ),
    (
        "fractional-timestamp",
        (fx.set_value, "ego_pose", "timestamp", 6, 1620857846691474.5),
        "ego_poses",
        "ego_pose",
        "timestamp",
        tok("ego_pose", 6),
        "REAL timestamp 1620857846691474.5 is not a whole number of microseconds",
    ),
    (
        "broken-next-chain",
        (fx.mutated_copy, f"UPDATE lidar_pc SET next_token = X'{tok('lidar_pc', 30)}' WHERE rowid = 20"),
        "lidar_pcs",
        "lidar_pc",
        "next_token",
        tok("lidar_pc", 20),
        f"is {tok('lidar_pc', 30)}, expected {tok('lidar_pc', 21)}, the next lidar_pc in time",
    ),
    (
        "broken-prev-chain",
        (fx.null_value, "lidar_pc", "prev_token", 50),
        "lidar_pcs",
        "lidar_pc",
        "prev_token",
        tok("lidar_pc", 50),
        f"is NULL, expected {tok('lidar_pc', 49)}, the previous lidar_pc in time",
    ),
    (
        "chain-end-not-null",
        (fx.mutated_copy, f"UPDATE lidar_pc SET next_token = X'{tok('lidar_pc', 1)}' WHERE rowid = 100"),
        "lidar_pcs",
        "lidar_pc",
        "timestamp",
        tok("lidar_pc", 100),
        "is not before timestamp",
    ),
    (
        "ten-hertz",
        (fx.mutated_copy, "UPDATE lidar_pc SET timestamp = timestamp + (rowid - 1) * 50000"),
        "lidar_pcs",
        "lidar_pc",
        "timestamp",
        None,
        "median lidar_pc spacing is 1000\\d\\d us; nuPlan logs are 20 Hz",
    ),
    (
        "dangling-ego-pose",
        (fx.dangling_token, "lidar_pc", "ego_pose_token", 12),
        "lidar_pcs",
        "lidar_pc",
        "ego_pose_token",
        tok("lidar_pc", 12),
        f"{fx.token('nowhere', 'dangling', 0).hex()} is not a token of table ego_pose",
    ),
    (
        "dangling-scene",
        (fx.dangling_token, "lidar_pc", "scene_token", 12),
        "lidar_pcs",
        "lidar_pc",
        "scene_token",
        tok("lidar_pc", 12),
        "is not a token of table scene",
    ),
    (
        "dangling-lidar",
        (fx.dangling_token, "lidar_pc", "lidar_token", 1),
        "lidar_pcs",
        "lidar_pc",
        "lidar_token",
        tok("lidar_pc", 1),
        "is not a token of table lidar",
    ),
    (
        "null-pose",
        (fx.null_value, "ego_pose", "x", 9),
        "ego_poses",
        "ego_pose",
        "x",
        tok("ego_pose", 9),
        "NULL is not a finite number",
    ),
    (
        "infinite-pose",
        (fx.set_value, "ego_pose", "qx", 9, float("inf")),
        "ego_poses",
        "ego_pose",
        "qx",
        tok("ego_pose", 9),
        "inf is not a finite number",
    ),
    (
        "zero-quaternion",
        (fx.mutated_copy, "UPDATE ego_pose SET qw = 0, qx = 0, qy = 0, qz = 0 WHERE rowid = 11"),
        "ego_poses",
        "ego_pose",
        "qw",
        tok("ego_pose", 11),
        r"quaternion \(qw, qx, qy, qz\) has zero norm",
    ),
    (
        "text-in-float",
        (fx.set_value, "ego_pose", "y", 2, "north"),
        "ego_poses",
        "ego_pose",
        "y",
        tok("ego_pose", 2),
        "value 'north' is stored as TEXT, expected REAL",
    ),
    (
        "dangling-pose-log",
        (fx.dangling_token, "ego_pose", "log_token", 5),
        "ego_poses",
        "ego_pose",
        "log_token",
        tok("ego_pose", 5),
        "is not a token of table log",
    ),
    (
        "unknown-category",
        (fx.set_value, "category", "name", 3, "animal"),
        "categories",
        "category",
        "name",
        tok("category", 3),
        "unknown category name 'animal'; expected one of vehicle, bicycle",
    ),
    (
        "blob-in-text",
        (fx.set_value, "category", "name", 3, b"vehicle"),
        "categories",
        "category",
        "name",
        tok("category", 3),
        "value b'vehicle' is stored as BLOB, expected TEXT",
    ),
    (
        "dangling-category",
        (fx.dangling_token, "track", "category_token", 2),
        "tracks",
        "track",
        "category_token",
        tok("track", 2),
        "is not a token of table category",
    ),
    (
        "null-box-track",
        (fx.null_value, "lidar_box", "track_token", 17),
        "boxes",
        "lidar_box",
        "track_token",
        tok("lidar_box", 17),
        "is NULL \\(the devkit silently drops such boxes\\)",
    ),
    (
        "dangling-box-track",
        (fx.dangling_token, "lidar_box", "track_token", 17),
        "boxes",
        "lidar_box",
        "track_token",
        tok("lidar_box", 17),
        "is not a token of table track",
    ),
    (
        "dangling-box-lidar-pc",
        (fx.dangling_token, "lidar_box", "lidar_pc_token", 17),
        "boxes",
        "lidar_box",
        "lidar_pc_token",
        tok("lidar_box", 17),
        "is not a token of table lidar_pc",
    ),
    (
        "null-box-yaw",
        (fx.null_value, "lidar_box", "yaw", 8),
        "boxes",
        "lidar_box",
        "yaw",
        tok("lidar_box", 8),
        "NULL is not a finite number",
    ),
    (
        "infinite-box-size",
        (fx.set_value, "lidar_box", "length", 8, float("-inf")),
        "boxes",
        "lidar_box",
        "length",
        tok("lidar_box", 8),
        "-inf is not a finite number",
    ),
    (
        "null-roadblocks",
        (fx.null_value, "scene", "roadblock_ids", 4),
        "scenes",
        "scene",
        "roadblock_ids",
        tok("scene", 4),
        r"is NULL \(the devkit would read it as \['None'\]\)",
    ),
    (
        "empty-roadblock",
        (fx.set_value, "scene", "roadblock_ids", 4, "66034  66749"),
        "scenes",
        "scene",
        "roadblock_ids",
        tok("scene", 4),
        "roadblock_ids '66034  66749' has an empty id",
    ),
    (
        "dangling-goal",
        (fx.dangling_token, "scene", "goal_ego_pose_token", 1),
        "scenes",
        "scene",
        "goal_ego_pose_token",
        tok("scene", 1),
        "is not a token of table ego_pose",
    ),
    (
        "tag-dangling-lidar-pc",
        (fx.dangling_token, "scenario_tag", "lidar_pc_token", 2),
        "scenario_tags",
        "scenario_tag",
        "lidar_pc_token",
        tok("scenario_tag", 2),
        "is not a token of table lidar_pc",
    ),
    (
        "upper-case-status",
        (fx.set_value, "traffic_light_status", "status", 6, "GREEN"),
        "traffic_lights",
        "traffic_light_status",
        "status",
        tok("traffic_light_status", 6),
        "traffic light status 'GREEN' is not one of green, yellow, red, unknown",
    ),
    (
        "null-connector",
        (fx.null_value, "traffic_light_status", "lane_connector_id", 6),
        "traffic_lights",
        "traffic_light_status",
        "lane_connector_id",
        tok("traffic_light_status", 6),
        "is NULL",
    ),
    (
        "real-connector",
        (fx.set_value, "traffic_light_status", "lane_connector_id", 6, 5001.5),
        "traffic_lights",
        "traffic_light_status",
        "lane_connector_id",
        tok("traffic_light_status", 6),
        "value 5001.5 is stored as REAL, expected INTEGER",
    ),
    (
        "light-dangling-lidar-pc",
        (fx.dangling_token, "traffic_light_status", "lidar_pc_token", 6),
        "traffic_lights",
        "traffic_light_status",
        "lidar_pc_token",
        tok("traffic_light_status", 6),
        "is not a token of table lidar_pc",
    ),
    (
        "no-merged-lidar",
        (fx.set_value, "lidar", "channel", 1, "LIDAR_TOP"),
        "lidar",
        "lidar",
        "channel",
        None,
        "expected exactly one lidar with channel 'MergedPointCloud', found 0",
    ),
    (
        "two-merged-lidars",
        (
            fx.mutated_copy,
            f"INSERT INTO lidar SELECT X'{'00' * 8}', log_token, channel, model, translation, rotation FROM lidar",
        ),
        "lidar",
        "lidar",
        "channel",
        "0000000000000000",
        "found 2",
    ),
    (
        "evil-calibration",
        (fx.set_value, "lidar", "translation", 1, b"cos\nsystem\n(S'echo owned'\ntR."),
        "lidar",
        "lidar",
        "translation",
        tok("lidar", 1),
        "forbidden global os.system",
    ),
    (
        "bad-distortion",
        (fx.set_value, "camera", "distortion", 3, dump_translation([0.1, 0.2, 0.3])),
        "cameras",
        "camera",
        "distortion",
        tok("camera", 3),
        r"shape \(3,\), expected \(5,\)",
    ),
    (
        "null-intrinsic",
        (fx.null_value, "camera", "intrinsic", 2),
        "cameras",
        "camera",
        "intrinsic",
        tok("camera", 2),
        "calibration blob is NULL",
    ),
    (
        "two-logs",
        (
            fx.mutated_copy,
            f"INSERT INTO log SELECT X'{'11' * 8}', vehicle_name, date, timestamp, logfile, location, map_version "
            "FROM log",
        ),
        "log",
        "log",
        None,
        None,
        "expected exactly one log row, found 2",
    ),
    (
        "unknown-map",
        (fx.set_value, "log", "map_version", 1, "9.15.1915"),
        "log",
        "log",
        "map_version",
        tok("log", 1),
        "unknown map name '9.15.1915'",
    ),
]


@pytest.mark.parametrize(
    ("value", "storage"), [("abcdefgh", "TEXT"), (7, "INTEGER"), (1.5, "REAL")], ids=["text", "integer", "real"]
)
def test_a_token_of_another_storage_class_is_found_beside_nulls(bad, value, storage):
    # rows 2 and 3 of agent_track_token are NULL: the per-row flag is NULL there, 1 on row 4
    path = bad(fx.set_value, "scenario_tag", "agent_track_token", 4, value)
    with pytest.raises(NuPlanFormatError) as info:
        with LogDB(path) as db:
            db.scenario_tags()
    err = info.value
    assert (err.table, err.column, err.row) == ("scenario_tag", "agent_track_token", tok("scenario_tag", 4))
    assert f"is stored as {storage}, expected an 8-byte BLOB" in err.reason


def test_duplicate_tokens_are_found_when_no_index_keeps_the_key_unique(bad):
    # a UNIQUE index on (token, name) does not make the token unique: the check must still run
    path = bad(fx.relaxed_copy, "category", "CREATE UNIQUE INDEX token_name ON category (token, name)",
               "INSERT INTO category SELECT token, 'other', description FROM category WHERE rowid = 3")
    with pytest.raises(NuPlanFormatError, match="duplicate token") as info:
        with LogDB(path) as db:
            db.categories()
    assert (info.value.table, info.value.row) == ("category", tok("category", 3))


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_named(bad, case):
    _, (helper, *args), method, table, column, row, reason = case
    path = bad(helper, *args)
    with pytest.raises(NuPlanFormatError) as info:
        with LogDB(path) as db:
            getattr(db, method)()
    err = info.value
    assert (err.path, err.table, err.column, err.row) == (str(path), table, column, row)
    assert re.search(reason, err.reason), err.reason
    assert str(err).startswith(str(path) + ", table " + table)
    # validate() finds the same problem
    if method is not None:
        with pytest.raises(NuPlanFormatError) as again:
            with LogDB(path) as db:
                db.validate()
        assert (again.value.table, again.value.column, again.value.row) == (table, column, row)


def test_missing_file(tmp_path):
    path = tmp_path / f"{LOG}.db"
    with pytest.raises(NuPlanFormatError) as info:
        LogDB(path)
    assert str(info.value) == f"{path}: file not found"


def test_directory_is_not_a_log(tmp_path):
    with pytest.raises(NuPlanFormatError, match="not a regular file") as info:
        LogDB(tmp_path)
    assert info.value.path == str(tmp_path)


def test_not_an_sqlite_file(tmp_path):
    path = fx.not_sqlite_file(tmp_path / f"{LOG}.db")
    with pytest.raises(NuPlanFormatError) as info:
        LogDB(path)
    assert str(info.value) == f"{path}: not an SQLite database (no SQLite header; 1840 bytes)"


def test_empty_file(tmp_path):
    path = tmp_path / f"{LOG}.db"
    path.write_bytes(b"")
    with pytest.raises(
        NuPlanFormatError, match=re.escape(f"{path}: not an SQLite database (no SQLite header; 0 bytes)")
    ):
        LogDB(path)


def test_truncated_file(base, tmp_path):
    path = fx.truncated_copy(base, tmp_path / f"{LOG}.db", keep_fraction=0.5)
    size = base.stat().st_size
    with pytest.raises(NuPlanFormatError) as info:
        LogDB(path)
    assert str(info.value) == (
        f"{path}: truncated SQLite file: the header says {size // 4096} pages of 4096 bytes ({size} bytes), "
        f"the file has {size // 2}"
    )


def test_corrupt_page_is_named(base, tmp_path):
    """Damage inside a table (not the header) surfaces as a named error, not a crash."""
    path = Path(shutil.copy(base, tmp_path / f"{LOG}.db"))
    with closing(sqlite3.connect(path)) as con:
        (root,) = con.execute("SELECT rootpage FROM sqlite_master WHERE name = 'ego_pose'").fetchone()
    data = bytearray(path.read_bytes())
    data[(root - 1) * 4096 : root * 4096] = b"\xff" * 4096
    path.write_bytes(bytes(data))
    with pytest.raises(NuPlanFormatError, match="SQLite could not read the table") as info:
        with LogDB(path) as db:
            db.ego_poses()
    assert (info.value.path, info.value.table) == (str(path), "ego_pose")
