"""What the recorder wrote, our reader returns: every table and column, types and tokens."""

from __future__ import annotations

import sqlite3

import numpy as np
import polars as pl
import pytest

from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.quaternion import yaw_from_quaternion
from tofg_data.nuplan.schema import TABLES


@pytest.fixture(scope="module")
def path(exact_world):
    return exact_world.logs[0]


@pytest.mark.parametrize("table", [t for t in TABLES if t.name not in ("image",)], ids=lambda t: t.name)
def test_every_column_round_trips(path, table):
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    raw = con.execute(f"SELECT {', '.join(table.column_names)} FROM {table.name} ORDER BY rowid").fetchall()
    con.close()
    with LogDB(path) as db:
        df = db.read_table(table.name)
    assert df.height == len(raw) > 0
    for i, col in enumerate(table.columns):
        name = col.name
        values = df[name].to_list()
        expected = [r[i] for r in raw]
        if col.is_token:
            assert df[name].dtype == pl.Utf8
            assert values == [None if v is None else v.hex() for v in expected]
            assert all(v is None or len(v) == 16 for v in values)
        else:
            assert values == expected, (table.name, col.name)


def test_ego_yaw_from_quaternions_matches_box_frame_heading(path):
    with LogDB(path) as db:
        ego = db.ego_poses()
    yaw = yaw_from_quaternion(*(ego[c].to_numpy() for c in ("qw", "qx", "qy", "qz")))
    assert np.allclose(ego["yaw"].to_numpy(), yaw)
    # the rear axle travels along heading + atan2(vy, vx) (body-frame velocity)
    dx, dy = np.diff(ego["x"].to_numpy()), np.diff(ego["y"].to_numpy())
    moving = np.hypot(dx, dy) > 0.02  # faster than 2 m/s
    assert moving.sum() > 100
    vx, vy = ego["vx"].to_numpy(), ego["vy"].to_numpy()
    body = yaw + np.arctan2(vy, vx)
    mid = np.angle((np.exp(1j * body[:-1]) + np.exp(1j * body[1:])) / 2)
    err = np.angle(np.exp(1j * (np.arctan2(dy, dx) - mid)))[moving]
    # exact but where the path's curvature steps (a lane meeting a turn), which a finite
    # difference over 10 ms smooths
    assert np.percentile(np.abs(err), 99) < 0.005 and np.abs(err).max() < 0.05
    speed = np.hypot(dx, dy) / (np.diff(ego["timestamp_us"].to_numpy()) / 1e6)
    assert np.allclose(speed[moving], np.hypot(vx[:-1] + vx[1:], vy[:-1] + vy[1:])[moving] / 2, rtol=0.02)


def test_validate_accepts_synth_logs(exact_world, noisy_world):
    for p in exact_world.logs + noisy_world.logs:
        with LogDB(p) as db:
            db.validate()
