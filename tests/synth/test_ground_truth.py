"""The sidecar ground truth agrees with the log and the map (exact world: no noise)."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import shapely

from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_reader import read_map
from tofg_data.synth.ground_truth import sidecar_paths
from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M


@pytest.fixture(scope="module", params=[0, 1], ids=["log0", "log1"])
def log(request, exact_world):
    path = exact_world.logs[request.param]
    with LogDB(path) as db:
        info = db.log()
        boxes = db.boxes()
        ego = db.ego_poses()
        pcs = db.lidar_pcs()
        tags = db.scenario_tags()
    lanes_path, changes_path = sidecar_paths(path)
    return {
        "map": read_map(exact_world.maps, info.map_version), "boxes": boxes, "ego": ego, "pcs": pcs,
        "tags": tags, "lanes": pl.read_parquet(lanes_path), "changes": pl.read_parquet(changes_path),
    }


def test_every_vehicle_box_lies_in_its_true_lane(log):
    lanes = log["lanes"].filter(~pl.col("is_ego"))
    joined = lanes.join(log["boxes"], left_on="lidar_box_token", right_on="token", how="inner")
    assert joined.height == lanes.height > 0
    table = log["map"].lanes
    rows = table.row_of(joined["lane_id"].to_numpy())
    inside = shapely.dwithin(table.polygon[rows], shapely.points(joined["x"].to_numpy(), joined["y"].to_numpy()), 0.01)
    assert inside.all()
    # a box that straddles two lanes overlaps the second one too
    two = joined.filter(pl.col("other_lane_id") >= 0)
    other = table.row_of(two["other_lane_id"].to_numpy())
    assert two.height > 0
    assert shapely.intersects(table.polygon[other], _boxes(two)).all()


def _boxes(df: pl.DataFrame) -> np.ndarray:
    """Oriented box polygons of lidar_box rows."""
    x, y, yaw = (df[c].to_numpy() for c in ("x", "y", "yaw"))
    half_l, half_w = df["length"].to_numpy() / 2, df["width"].to_numpy() / 2
    c, s = np.cos(yaw), np.sin(yaw)
    corners = []
    for sl, sw in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
        corners.append(np.column_stack([x + sl * half_l * c - sw * half_w * s, y + sl * half_l * s + sw * half_w * c]))
    return shapely.polygons(np.stack(corners, axis=1))


def test_ego_pose_is_the_rear_axle_of_a_box_in_its_true_lane(log):
    ego = log["ego"]
    lanes = log["lanes"].filter(pl.col("is_ego")).sort("timestamp_us")
    pcs = log["pcs"].select("token", "ego_pose_token")
    joined = lanes.join(pcs, left_on="lidar_pc_token", right_on="token").join(
        ego, left_on="ego_pose_token", right_on="token")
    yaw = joined["yaw"].to_numpy()
    cx = joined["x"].to_numpy() + EGO_REAR_AXLE_TO_CENTER_M * np.cos(yaw)
    cy = joined["y"].to_numpy() + EGO_REAR_AXLE_TO_CENTER_M * np.sin(yaw)
    table = log["map"].lanes
    rows = table.row_of(joined["lane_id"].to_numpy())
    # the linked pose is up to 5 ms from the frame: allow the distance driven in that time
    assert shapely.dwithin(table.polygon[rows], shapely.points(cx, cy), 0.15).all()


def test_lane_changes_join_neighbour_lanes_and_take_3_to_5_s(log):
    changes = log["changes"]
    table = log["map"].lanes
    for row in changes.iter_rows(named=True):
        src = table.row_of([row["from_lane_id"]])[0]
        expected = table.left_id[src] if row["direction"] == "left" else table.right_id[src]
        assert expected == row["to_lane_id"]
        assert row["start_us"] < row["crossing_us"] < row["end_us"]
        assert 3.0 <= (row["end_us"] - row["start_us"]) / 1e6 <= 5.0 + 1e-6
        assert row["crossing_us"] - row["start_us"] == pytest.approx((row["end_us"] - row["start_us"]) / 2, abs=1)


def test_true_lane_switches_at_the_crossing(log):
    lanes = log["lanes"]
    for row in log["changes"].filter(pl.col("complete")).iter_rows(named=True):
        mine = lanes.filter(pl.col("actor_id") == row["actor_id"]).filter(
            pl.col("timestamp_us").is_between(row["start_us"], row["end_us"]))
        before = mine.filter(pl.col("timestamp_us") < row["crossing_us"] - 30_000)["lane_id"].unique().to_list()
        after = mine.filter(pl.col("timestamp_us") > row["crossing_us"] + 30_000)["lane_id"].unique().to_list()
        assert set(before) <= {row["from_lane_id"]} and set(after) <= {row["to_lane_id"]}
        straddle = mine.filter(pl.col("other_lane_id") >= 0)
        assert straddle.height > 0  # a 3-5 s manoeuvre is in two lanes for a while


def test_changing_lane_tags_are_the_frames_the_ego_is_in_two_lanes(log):
    ego = log["lanes"].filter(pl.col("is_ego"))
    two = set(ego.filter(pl.col("other_lane_id") >= 0)["lidar_pc_token"].to_list())
    tags = log["tags"]
    tagged = set(tags.filter(pl.col("type") == "changing_lane")["lidar_pc_token"].to_list())
    assert tagged == two
    left = set(tags.filter(pl.col("type") == "changing_lane_to_left")["lidar_pc_token"].to_list())
    right = set(tags.filter(pl.col("type") == "changing_lane_to_right")["lidar_pc_token"].to_list())
    assert left | right == tagged and not (left & right)


def test_worlds_have_lane_changes_to_mine(exact_world):
    changes = pl.concat([pl.read_parquet(sidecar_paths(p)[1]) for p in exact_world.logs])
    assert changes.filter(~pl.col("is_ego")).height > 10
