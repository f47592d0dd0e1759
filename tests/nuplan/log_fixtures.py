"""A small valid nuPlan log DB, written through ``write_log_db``, and its broken variants.

``make_minimal_log`` gives a log whose every table is populated the way real files are (8-byte
UUID-v5-shaped tokens, microsecond timestamps, pickled calibration, 20 Hz lidar_pc with a
prev/next chain, ~100 Hz ego poses, tracks with box chains). The helpers below each copy a log
and break one thing with SQL, for tests of the reader's errors.
"""

from __future__ import annotations

import re
import shutil
import sqlite3
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from tofg_data.nuplan import schema
from tofg_data.nuplan.calibration import dump_distortion, dump_intrinsic, dump_rotation, dump_translation
from tofg_data.nuplan.locations import location
from tofg_data.nuplan.log_writer import write_log_db
from tofg_data.nuplan.quaternion import quaternion_from_yaw

LOG_NAME_RE = re.compile(r"^(\d{4})\.(\d{2})\.(\d{2})\.(\d{2})\.(\d{2})\.(\d{2})_veh-(\d{2})_(\d{5})_(\d{5})$")
# 5 s of 20 Hz lidar: (EEEEE - SSSSS) * 20 = 100 lidar_pc rows, as in real names
DEFAULT_LOG_NAME = "2021.05.12.22.00.38_veh-35_01008_01013"
TOKEN_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "https://tofg.invalid/tests/nuplan-log")
ROADBLOCK_IDS = "66034 66749 66033"
CAMERA_CHANNELS = ("CAM_F0", "CAM_B0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2")
LANE_CONNECTORS = (5001, 5002)
EGO_SPEED = 5.0  # m/s
# (category, first lidar_pc, last lidar_pc, offset from ego (m), speed (m/s)) of each track
TRACKS = (
    ("vehicle", 0, 99, (12.0, 0.0), 5.0),
    ("vehicle", 10, 79, (-8.0, 3.5), 6.0),
    ("vehicle", 30, 99, (25.0, -3.5), 4.0),
    ("pedestrian", 0, 59, (6.0, 6.0), 1.2),
    ("bicycle", 40, 99, (3.0, -5.0), 3.0),
    ("traffic_cone", 0, 99, (15.0, 2.0), 0.0),
)
SIZES = {
    "vehicle": (1.9, 4.6, 1.6),
    "pedestrian": (0.6, 0.6, 1.7),
    "bicycle": (0.7, 1.8, 1.5),
    "traffic_cone": (0.4, 0.4, 0.8),
}


def token(log_name: str, table: str, index: int) -> bytes:
    """An 8-byte token shaped like real ones: the first 8 bytes of a UUID v5 (13th hex digit 5)."""
    return uuid.uuid5(TOKEN_NAMESPACE, f"{log_name}/{table}/{index}").bytes[:8]


def tokens(log_name: str, table: str, n: int) -> list[bytes]:
    return [token(log_name, table, i) for i in range(n)]


def _token_array(values: list[bytes | None]) -> pa.Array:
    return pa.array(values, type=pa.binary(schema.TOKEN_BYTES))


def _log_start_us(log_name: str) -> tuple[int, int]:
    """(log timestamp, first lidar_pc timestamp) in us: the name's UTC time, plus SSSSS seconds."""
    m = LOG_NAME_RE.match(log_name)
    if m is None:
        raise ValueError(f"{log_name!r} is not a nuPlan log name (YYYY.MM.DD.HH.MM.SS_veh-NN_SSSSS_EEEEE)")
    y, mo, d, h, mi, s = (int(g) for g in m.groups()[:6])
    start = int(datetime(y, mo, d, h, mi, s, tzinfo=UTC).timestamp()) * 1_000_000
    return start, start + int(m.group(8)) * 1_000_000 + 651_124


def minimal_log_tables(
    log_name: str = DEFAULT_LOG_NAME,
    *,
    map_version: str = "us-nv-las-vegas-strip",
    n_lidar_pc: int = 100,
    n_scenes: int = 5,
    lidar_period_us: int = schema.LIDAR_PERIOD_US,
    seed: int = 0,
) -> dict[str, pa.Table]:
    """All 12 tables of a small valid log (image empty), as ``write_log_db`` takes them."""
    rng = np.random.default_rng(seed)
    loc = location(map_version)
    log_ts, t0 = _log_start_us(log_name)
    log_token = token(log_name, "log", 0)
    tables: dict[str, pa.Table] = {}
    tables["log"] = pa.table(
        {
            "token": _token_array([log_token]),
            "vehicle_name": [f"veh-{LOG_NAME_RE.match(log_name).group(7)}"],
            "date": [datetime.fromtimestamp(log_ts / 1e6, tz=UTC).strftime("%Y-%m-%d")],
            "timestamp": pa.array([log_ts], pa.int64()),
            "logfile": [log_name],
            "location": [loc.log_location],
            "map_version": [map_version],
        }
    )

    # ego: 100 Hz poses covering the lidar span plus 0.5 s, on a gentle left arc at 5 m/s
    duration_us = n_lidar_pc * lidar_period_us + 500_000
    n_pose = duration_us // 10_000
    pose_ts = t0 - 20_000 + np.arange(n_pose, dtype=np.int64) * 10_000 + rng.integers(-500, 500, n_pose)
    t = (pose_ts - t0) / 1e6
    speed, yaw_rate, yaw0 = EGO_SPEED, 0.05, 0.3
    yaw = yaw0 + yaw_rate * t
    x0, y0 = _utm_origin(map_version)
    px = x0 + speed / yaw_rate * (np.sin(yaw) - np.sin(yaw0))
    py = y0 - speed / yaw_rate * (np.cos(yaw) - np.cos(yaw0))
    pz = np.full(n_pose, loc.altitude_m) + 0.01 * np.sin(t)
    qw, qx, qy, qz = quaternion_from_yaw(yaw)
    pose_tokens = tokens(log_name, "ego_pose", n_pose)
    zeros = np.zeros(n_pose)
    tables["ego_pose"] = pa.table(
        {
            "token": _token_array(pose_tokens),
            "timestamp": pa.array(pose_ts, pa.int64()),
            "x": px,
            "y": py,
            "z": pz,
            "qw": qw,
            "qx": qx,
            "qy": qy,
            "qz": qz,
            "vx": np.full(n_pose, speed),
            "vy": zeros,
            "vz": zeros,
            "acceleration_x": zeros,
            "acceleration_y": np.full(n_pose, speed * yaw_rate),
            "acceleration_z": zeros,
            "angular_rate_x": zeros,
            "angular_rate_y": zeros,
            "angular_rate_z": np.full(n_pose, yaw_rate),
            "epsg": pa.array(np.full(n_pose, loc.epsg), pa.int64()),
            "log_token": _token_array([log_token] * n_pose),
        }
    )

    lidar_token = token(log_name, "lidar", 0)
    tables["lidar"] = pa.table(
        {
            "token": _token_array([lidar_token]),
            "log_token": _token_array([log_token]),
            "channel": [schema.LIDAR_CHANNEL],
            "model": ["merged"],
            "translation": pa.array([dump_translation([1.5, 0.0, 1.9])], pa.binary()),
            "rotation": pa.array([dump_rotation([1.0, 0.0, 0.0, 0.0])], pa.binary()),
        }
    )

    n_cam = len(CAMERA_CHANNELS)
    cam_yaw = np.arange(n_cam) * (2 * np.pi / n_cam)
    tables["camera"] = pa.table(
        {
            "token": _token_array(tokens(log_name, "camera", n_cam)),
            "log_token": _token_array([log_token] * n_cam),
            "channel": list(CAMERA_CHANNELS),
            "model": ["camera"] * n_cam,
            "translation": pa.array(
                [dump_translation([1.0 * np.cos(a), 0.5 * np.sin(a), 1.6]) for a in cam_yaw], pa.binary()
            ),
            "rotation": pa.array([dump_rotation(np.array(quaternion_from_yaw(a))) for a in cam_yaw], pa.binary()),
            "intrinsic": pa.array(
                [dump_intrinsic([[1545.0, 0.0, 960.0], [0.0, 1545.0, 560.0], [0.0, 0.0, 1.0]])] * n_cam, pa.binary()
            ),
            "distortion": pa.array([dump_distortion([-0.356, 0.172, 0.00031, 0.00018, -0.045])] * n_cam, pa.binary()),
            "width": pa.array([1920] * n_cam, pa.int64()),
            "height": pa.array([1080] * n_cam, pa.int64()),
        }
    )

    # lidar_pc: 20 Hz with a little jitter, each linked to its nearest pose and to its scene
    lidar_ts = t0 + np.arange(n_lidar_pc, dtype=np.int64) * lidar_period_us + rng.integers(-300, 300, n_lidar_pc)
    pc_tokens = tokens(log_name, "lidar_pc", n_lidar_pc)
    nearest = _nearest(pose_ts, lidar_ts)
    per_scene = -(-n_lidar_pc // n_scenes)
    scene_of_pc = np.arange(n_lidar_pc) // per_scene
    scene_tokens = tokens(log_name, "scene", n_scenes)
    tables["lidar_pc"] = pa.table(
        {
            "token": _token_array(pc_tokens),
            "next_token": _token_array([*pc_tokens[1:], None]),
            "prev_token": _token_array([None, *pc_tokens[:-1]]),
            "ego_pose_token": _token_array([pose_tokens[i] for i in nearest]),
            "lidar_token": _token_array([lidar_token] * n_lidar_pc),
            "scene_token": _token_array([scene_tokens[s] for s in scene_of_pc]),
            "filename": [f"{log_name}/{schema.LIDAR_CHANNEL}/{tok.hex()}.pcd" for tok in pc_tokens],
            "timestamp": pa.array(lidar_ts, pa.int64()),
        }
    )

    # scenes: the goal is the pose 0.5 s after the scene's last lidar_pc (within the pose span)
    scene_end = np.array([lidar_ts[min((s + 1) * per_scene, n_lidar_pc) - 1] for s in range(n_scenes)])
    goals = _nearest(pose_ts, scene_end + 500_000)
    tables["scene"] = pa.table(
        {
            "token": _token_array(scene_tokens),
            "log_token": _token_array([log_token] * n_scenes),
            "name": [f"scene-{s + 1:04d}" for s in range(n_scenes)],
            "goal_ego_pose_token": _token_array([pose_tokens[g] for g in goals]),
            "roadblock_ids": [ROADBLOCK_IDS] * n_scenes,
        }
    )

    tables["image"] = pa.table({c.name: pa.array([], _arrow_type(c)) for c in schema.IMAGE.columns})

    n_cat = len(schema.CATEGORIES)
    category_tokens = dict(zip(schema.CATEGORIES, tokens(log_name, "category", n_cat), strict=False))
    tables["category"] = pa.table(
        {
            "token": _token_array(list(category_tokens.values())),
            "name": list(schema.CATEGORIES),
            "description": [f"{name}." for name in schema.CATEGORIES],
        }
    )

    tracks = [tr for tr in TRACKS if tr[1] < n_lidar_pc]
    track_tokens = tokens(log_name, "track", len(tracks))
    tables["track"] = pa.table(
        {
            "token": _token_array(track_tokens),
            "category_token": _token_array([category_tokens[tr[0]] for tr in tracks]),
            "width": [SIZES[tr[0]][0] for tr in tracks],
            "length": [SIZES[tr[0]][1] for tr in tracks],
            "height": [SIZES[tr[0]][2] for tr in tracks],
        }
    )
    tables["lidar_box"] = _boxes(log_name, tracks, track_tokens, pc_tokens, lidar_ts, pose_ts, px, py, pz, yaw, rng)

    tag_rows = [  # (lidar_pc index, type, agent: track index, None, or -1 for a dangling token)
        (min(30, n_lidar_pc - 1), "following_lane_with_lead", 0),
        (min(50, n_lidar_pc - 1), "near_multiple_vehicles", None),
        (min(50, n_lidar_pc - 1), "on_intersection", None),
        (min(70, n_lidar_pc - 1), "changing_lane", -1),
    ]
    tables["scenario_tag"] = pa.table(
        {
            "token": _token_array(tokens(log_name, "scenario_tag", len(tag_rows))),
            "lidar_pc_token": _token_array([pc_tokens[i] for i, _, _ in tag_rows]),
            "type": [kind for _, kind, _ in tag_rows],
            "agent_track_token": _token_array(
                [
                    None if a is None else token(log_name, "no-such-track", 0) if a < 0 else track_tokens[a]
                    for _, _, a in tag_rows
                ]
            ),
        }
    )

    # traffic lights: connector 5001 cycles green -> yellow -> red, 5002 stays red, on frames 40-59
    frames = [i for i in range(40, 60) if i < n_lidar_pc]
    statuses = {5001: ["green"] * 8 + ["yellow"] * 4 + ["red"] * 8, 5002: ["red"] * 19 + ["unknown"]}
    light_rows = [(i, lc, statuses[lc][k]) for k, i in enumerate(frames) for lc in LANE_CONNECTORS]
    tables["traffic_light_status"] = pa.table(
        {
            "token": _token_array(tokens(log_name, "traffic_light_status", len(light_rows))),
            "lidar_pc_token": _token_array([pc_tokens[i] for i, _, _ in light_rows]),
            "lane_connector_id": pa.array([lc for _, lc, _ in light_rows], pa.int64()),
            "status": [s for _, _, s in light_rows],
        }
    )
    return tables


def _boxes(
    log_name: str,
    tracks: list[tuple],
    track_tokens: list[bytes],
    pc_tokens: list[bytes],
    lidar_ts: np.ndarray,
    pose_ts: np.ndarray,
    px: np.ndarray,
    py: np.ndarray,
    pz: np.ndarray,
    yaw: np.ndarray,
    rng: np.random.Generator,
) -> pa.Table:
    """Boxes of each track on each of its frames, frame-major, chained prev/next along the track."""
    n_pc = len(pc_tokens)
    rows = [(f, k) for f in range(n_pc) for k, tr in enumerate(tracks) if tr[1] <= f <= min(tr[2], n_pc - 1)]
    box_tokens = tokens(log_name, "lidar_box", len(rows))
    index = {row: i for i, row in enumerate(rows)}
    ego = _nearest(pose_ts, lidar_ts)
    cols: dict[str, list] = {c.name: [] for c in schema.LIDAR_BOX.columns}
    for i, (f, k) in enumerate(rows):
        category, first, _, (dx, dy), speed = tracks[k]
        heading = yaw[ego[f]]
        # along the ego's heading, drifting at the speed difference from where the track starts
        along = dx + (speed - EGO_SPEED) * (lidar_ts[f] - lidar_ts[first]) / 1e6
        c, s = np.cos(heading), np.sin(heading)
        cols["token"].append(box_tokens[i])
        cols["lidar_pc_token"].append(pc_tokens[f])
        cols["track_token"].append(track_tokens[k])
        cols["next_token"].append(box_tokens[index[(f + 1, k)]] if (f + 1, k) in index else None)
        cols["prev_token"].append(box_tokens[index[(f - 1, k)]] if (f - 1, k) in index else None)
        cols["x"].append(float(px[ego[f]] + c * along - s * dy))
        cols["y"].append(float(py[ego[f]] + s * along + c * dy))
        cols["z"].append(float(pz[ego[f]] - 0.3 + SIZES[category][2] / 2))
        cols["width"].append(SIZES[category][0])
        cols["length"].append(SIZES[category][1])
        cols["height"].append(SIZES[category][2])
        cols["vx"].append(float(speed * c))
        cols["vy"].append(float(speed * s))
        cols["vz"].append(0.0)
        cols["yaw"].append(float(heading))
        cols["confidence"].append(float(rng.uniform(0.58, 0.75)))
    return pa.table(
        {
            name: _token_array(v) if schema.LIDAR_BOX.column(name).is_token else pa.array(v, pa.float64())
            for name, v in cols.items()
        }
    )


def _nearest(sorted_ts: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index of the value of ``sorted_ts`` nearest to each query time."""
    right = np.clip(np.searchsorted(sorted_ts, query), 1, len(sorted_ts) - 1)
    left = right - 1
    return np.where(np.abs(sorted_ts[left] - query) <= np.abs(sorted_ts[right] - query), left, right)


def _utm_origin(map_version: str) -> tuple[float, float]:
    """A UTM point in the city (Vegas near the devkit's test coordinates)."""
    return {
        "us-nv-las-vegas-strip": (664_650.0, 3_999_260.0),
        "us-ma-boston": (331_000.0, 4_690_000.0),
        "us-pa-pittsburgh-hazelwood": (587_000.0, 4_474_000.0),
        "sg-one-north": (365_000.0, 143_000.0),
    }[map_version]


def _arrow_type(column: schema.Column) -> pa.DataType:
    if column.sql_type == schema.TOKEN:
        return pa.binary(schema.TOKEN_BYTES) if column.is_token else pa.binary()
    return {schema.INT: pa.int64(), schema.FLOAT: pa.float64()}.get(column.sql_type, pa.string())


def make_minimal_log(path: Path, **overrides: Any) -> Path:
    """Write a small valid log and return its path.

    ``path`` is either a ``.db`` file whose stem is a nuPlan log name (it becomes ``log.logfile``),
    or a directory, which gets ``DEFAULT_LOG_NAME + ".db"``. ``overrides`` are keyword arguments
    of ``minimal_log_tables`` (``map_version``, ``n_lidar_pc``, ``n_scenes``, ``lidar_period_us``,
    ``seed``) and/or table names mapped to replacement ``pa.Table``s.
    """
    path = Path(path)
    if path.suffix != ".db":
        path.mkdir(parents=True, exist_ok=True)
        path = path / f"{DEFAULT_LOG_NAME}.db"
    replaced = {k: overrides.pop(k) for k in list(overrides) if k in schema.TABLES_BY_NAME}
    tables = minimal_log_tables(path.stem, **overrides)
    tables.update(replaced)
    write_log_db(path, tables)
    return path


# ---- broken variants: each copies ``src`` to ``dst`` and breaks one thing ----------------------


def mutated_copy(src: Path, dst: Path, *statements: str, params: tuple = ()) -> Path:
    """Copy ``src`` to ``dst`` and run SQL statements on the copy (``params`` bind the last)."""
    shutil.copyfile(src, dst)
    con = sqlite3.connect(dst)
    try:
        for i, statement in enumerate(statements):
            con.execute(statement, params if i == len(statements) - 1 else ())
        con.commit()
    finally:
        con.close()
    return dst


def relaxed_copy(
    src: Path, dst: Path, table: str, *statements: str, params: tuple = (), column_types: dict[str, str] | None = None
) -> Path:
    """Like ``mutated_copy``, after rebuilding ``table`` without NOT NULL / PRIMARY KEY constraints
    (and with ``column_types`` replacing declared types), so that statements can store what a
    schema-identical file cannot (NULL or duplicate tokens, REAL values kept by REAL affinity)."""
    types = column_types or {}
    columns = ", ".join(f"{c.name} {types.get(c.name, c.sql_type)}" for c in schema.TABLES_BY_NAME[table].columns)
    return mutated_copy(
        src,
        dst,
        f"CREATE TABLE relaxed ({columns})",
        f"INSERT INTO relaxed SELECT * FROM {table} ORDER BY rowid",
        f"DROP TABLE {table}",
        f"ALTER TABLE relaxed RENAME TO {table}",
        *statements,
        params=params,
    )


def drop_table(src: Path, dst: Path, table: str) -> Path:
    return mutated_copy(src, dst, f"DROP TABLE {table}")


def drop_column(src: Path, dst: Path, table: str, column: str) -> Path:
    return mutated_copy(src, dst, f"ALTER TABLE {table} DROP COLUMN {column}")


def null_value(src: Path, dst: Path, table: str, column: str, rowid: int) -> Path:
    """Set one value to NULL, relaxing NOT NULL first where the schema declares it."""
    return relaxed_copy(src, dst, table, f"UPDATE {table} SET {column} = NULL WHERE rowid = ?", params=(rowid,))


def set_value(src: Path, dst: Path, table: str, column: str, rowid: int, value: Any) -> Path:
    """Store ``value`` (any SQLite storage class: bytes, str, int, float) in one cell."""
    return mutated_copy(src, dst, f"UPDATE {table} SET {column} = ? WHERE rowid = ?", params=(value, rowid))


def text_token(src: Path, dst: Path, table: str, column: str, rowid: int) -> Path:
    """Store one token as 16-char hex TEXT instead of an 8-byte BLOB (what the devkit cannot read)."""
    return mutated_copy(
        src, dst, f"UPDATE {table} SET {column} = lower(hex({column})) WHERE rowid = ?", params=(rowid,)
    )


def swap_timestamps(src: Path, dst: Path, table: str, rowid_a: int, rowid_b: int) -> Path:
    """Exchange the timestamps of two rows (read first: an UPDATE's subqueries see its own writes)."""
    con = sqlite3.connect(src)
    try:
        ts = dict(
            con.execute(f"SELECT rowid, timestamp FROM {table} WHERE rowid IN (?, ?)", (rowid_a, rowid_b)).fetchall()
        )
    finally:
        con.close()
    return mutated_copy(
        src,
        dst,
        f"UPDATE {table} SET timestamp = CASE rowid WHEN ? THEN ? ELSE ? END WHERE rowid IN (?, ?)",
        params=(rowid_a, ts[rowid_b], ts[rowid_a], rowid_a, rowid_b),
    )


def dangling_token(src: Path, dst: Path, table: str, column: str, rowid: int) -> Path:
    """Point one foreign key at a token that exists nowhere."""
    return set_value(src, dst, table, column, rowid, token("nowhere", "dangling", 0))


def truncated_copy(src: Path, dst: Path, keep_fraction: float = 0.5) -> Path:
    data = Path(src).read_bytes()
    Path(dst).write_bytes(data[: int(len(data) * keep_fraction)])
    return dst


def not_sqlite_file(dst: Path) -> Path:
    Path(dst).write_bytes(b"PK\x03\x04 this is a zip archive, not a log database" * 40)
    return dst
