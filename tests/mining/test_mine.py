"""`tofg-data mine` on ingested synthetic logs: against ground truth, horizons, spacing, errors."""

from __future__ import annotations

import math
import sqlite3

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.data import app
from tofg_data.ingest.run import ingest
from tofg_data.mining.mine import MineConfig, mine
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate
from tofg_data.synth.ground_truth import sidecar_paths

# 150 s of Singapore whose ego changes lanes five times (left and right)
CHANGES = SynthConfig(logs=1, duration_s=150, seed=31, noise=False, locations=("sg-one-north",))


@pytest.fixture(scope="module")
def changes_world(tmp_path_factory):
    root = tmp_path_factory.mktemp("changes_world")
    generate(root, CHANGES)
    return root


@pytest.fixture(scope="module")
def scenes(changes_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("mine_scenes")
    ingest([changes_world / LOGS_DIR], changes_world / MAPS_DIR, out)
    return out


def _frames(scenes, log):
    return pl.concat([pl.read_parquet(p) for p in scenes.glob(f"frames/location=*/log={log}/part-0.parquet")])


def test_mined_ego_lane_changes_match_the_ground_truth(scenes, changes_world):
    mined = mine(scenes, MineConfig(history_s=0.0, future_s=0.0)).scenarios
    dbs = sorted((changes_world / LOGS_DIR).glob("*.db"))
    total = 0
    for db in dbs:
        truth = pl.read_parquet(sidecar_paths(db)[1]).filter(pl.col("is_ego") & pl.col("complete"))
        total += truth.height
        got = mined.filter(pl.col("log") == db.stem)
        assert got.height == truth.height
        for t, g in zip(truth.sort("crossing_us").iter_rows(named=True), got.sort("crossing_us").iter_rows(named=True)):
            assert (g["direction"], g["from_lane_id"], g["to_lane_id"]) == (t["direction"], t["from_lane_id"], t["to_lane_id"])
            assert abs(g["crossing_us"] - t["crossing_us"]) < 100_000
    assert total >= 5 and set(mined["direction"]) == {"left", "right"}


def test_every_anchor_has_its_history_and_future_inside_the_log(scenes):
    tags = pl.concat([pl.read_parquet(p) for p in scenes.glob("tags/*/*/part-0.parquet")])
    common = tags.group_by("type").len().sort("len", descending=True)["type"][0]
    for kind in ("lane-change", "departure", "random", f"tag:{common}"):
        result = mine(scenes, MineConfig(kind=kind))
        assert result.scenarios.height > 0, kind
        for (log,), rows in result.scenarios.group_by("log"):
            frames = _frames(scenes, log)
            t = frames["timestamp_us"]
            assert (rows["window_start_us"] >= t.min() - 25_000).all() and (rows["window_end_us"] <= t.max()).all()
            assert (rows["anchor_timestamp_us"] - rows["window_start_us"] == 1_500_000).all()
            assert (rows["window_end_us"] - rows["anchor_timestamp_us"] == 6_000_000).all()
            assert set(rows["anchor_token"]) <= set(frames["token"])


def test_random_anchors_are_spaced_seeded_and_counted(scenes):
    a = mine(scenes, MineConfig(kind="random", seed=1)).scenarios
    assert a.equals(mine(scenes, MineConfig(kind="random", seed=1)).scenarios)
    assert not a.equals(mine(scenes, MineConfig(kind="random", seed=2)).scenarios)
    for (_,), rows in a.group_by("log"):
        assert (np.diff(np.sort(rows["anchor_timestamp_us"].to_numpy())) >= 1_000_000).all()
    few = mine(scenes, MineConfig(kind="random", seed=1, count=5)).scenarios
    assert few.height == 5 and set(few["anchor_token"]) <= set(a["anchor_token"])


def test_lane_change_anchor_sits_before_the_crossing(scenes):
    rows = mine(scenes, MineConfig(anchor_offset_s=-1.0)).scenarios
    assert ((rows["crossing_us"] - rows["anchor_timestamp_us"]).abs() - 1_000_000).abs().max() <= 25_000


def test_several_anchors_per_lane_change_step_back_from_the_crossing(scenes):
    one = mine(scenes, MineConfig(anchor_offset_s=0.0)).scenarios
    many = mine(scenes, MineConfig(anchor_offset_s=0.0, anchors_per_change=12, anchor_spacing_s=0.5))
    rows = many.scenarios
    assert rows.select(["anchor_token", "actor"]).is_unique().all()
    for crossing, group in rows.group_by("crossing_us"):
        ahead_ms = np.sort(((group["crossing_us"] - group["anchor_timestamp_us"]) / 1000).to_numpy())
        # 0, 0.5, ..., 5.5 s before the crossing (each snapped to a 20 Hz frame), less those cut by the log's ends
        assert np.abs(ahead_ms - 500 * np.round(ahead_ms / 500)).max() <= 25
        assert set(np.round(ahead_ms / 500).astype(int)) <= set(range(12)) and len(group) <= 12
    changes = one.height
    assert changes >= 5 and rows.height + many.dropped >= 12 * changes - 2
    assert rows.height > 6 * changes
    with pytest.raises(ValueError, match="anchors-per-change"):
        MineConfig(anchors_per_change=0)


def _logged_departures_us(db) -> list[int]:
    """The ego's departures read straight from a log DB's ego_pose rows (~100 Hz): the first pose
    at or above 0.5 m/s after at least 1 s below it."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        rows = con.execute("SELECT timestamp, vx, vy FROM ego_pose ORDER BY timestamp").fetchall()
    out, stop_from = [], None
    for t, vx, vy in rows:
        if math.hypot(vx, vy) < 0.5:
            stop_from = t if stop_from is None else stop_from
        else:
            if stop_from is not None and t - stop_from >= 1_000_000:
                out.append(t)
            stop_from = None
    return out


def test_departures_match_the_logged_ego_speed_and_anchor_inside_their_stop(scenes, changes_world):
    rows = mine(scenes, MineConfig(kind="departure", anchors_per_change=4)).scenarios
    db = next((changes_world / LOGS_DIR).glob("*.db"))
    truth = _logged_departures_us(db)
    mined = np.unique(rows["end_us"].to_numpy())
    # this world's ego stops twice and drives off; a lidar frame is 50 ms
    assert len(truth) == 2 and len(mined) == 2
    assert np.abs(mined - np.array(truth)).max() <= 50_000
    frames = _frames(scenes, db.stem)
    speed = dict(zip(frames["timestamp_us"], np.hypot(frames["vx"], frames["vy"])))
    assert all(speed[t] < 0.5 for t in rows["anchor_timestamp_us"])  # the ego still stands
    assert ((rows["anchor_timestamp_us"] >= rows["start_us"]) & (rows["anchor_timestamp_us"] < rows["end_us"])).all()
    before_ms = ((rows["end_us"] - rows["anchor_timestamp_us"]) / 1000).to_numpy()
    assert sorted(np.round(before_ms / 500).astype(int)) == [2, 2, 3, 3, 4, 4, 5, 5]  # 1, 1.5, 2, 2.5 s before
    assert np.abs(before_ms - 500 * np.round(before_ms / 500)).max() <= 25
    assert set(rows["kind"]) == {"departure"} and set(rows["actor"]) == {"ego"}
    with pytest.raises(ValueError, match="departures only"):
        MineConfig(kind="departure", actors="all")


def test_bad_input_gives_clear_errors(tmp_path, scenes):
    with pytest.raises(FileNotFoundError, match="no ingested logs"):
        mine(tmp_path)
    with pytest.raises(ValueError, match="--kind"):
        MineConfig(kind="u-turn")
    broken = tmp_path / "broken"
    import shutil

    shutil.copytree(scenes, broken)
    frame_file = next(broken.glob("frames/location=*/log=*/part-0.parquet"))
    pl.read_parquet(frame_file).drop("yaw").write_parquet(frame_file)
    with pytest.raises(ValueError, match=str(frame_file.name)):
        mine(broken)
    result = CliRunner().invoke(app, ["mine", str(broken), "--out", str(tmp_path / "s.parquet")])
    assert result.exit_code == 2 and "yaw" in result.output


def test_mine_then_split_from_the_command_line(scenes, tmp_path):
    out = tmp_path / "random.parquet"
    result = CliRunner().invoke(app, ["mine", str(scenes), "--kind", "random", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "random" in result.output
    result = CliRunner().invoke(app, ["split", str(out), "--group-by", "scenario"])
    assert result.exit_code == 0, result.output
    split = pl.read_parquet(out)
    assert set(split["split"]) == {"train", "val", "test"}
    assert "overlap in time" in result.output
