"""Perception noise touches only the reported boxes; the report reads real-format files."""

from __future__ import annotations

import numpy as np
import polars as pl
import shapely

from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_reader import read_map
from tofg_data.synth.ground_truth import sidecar_paths
from tofg_data.synth.report import log_report, log_reports


def test_noisy_boxes_scatter_around_true_lanes_and_tracks_break(noisy_world):
    path = noisy_world.logs[0]
    with LogDB(path) as db:
        info, boxes = db.log(), db.boxes()
    lanes = pl.read_parquet(sidecar_paths(path)[0]).filter(~pl.col("is_ego"))
    joined = lanes.join(boxes, left_on="lidar_box_token", right_on="token")
    table = read_map(noisy_world.maps, info.map_version).lanes
    rows = table.row_of(joined["lane_id"].to_numpy())
    d = shapely.distance(table.polygon[rows], shapely.points(joined["x"].to_numpy(), joined["y"].to_numpy()))
    assert (d > 0).any() and np.percentile(d, 99) < 0.5  # noise of 8 cm, never lanes apart
    # tracker breaks: some objects seen on consecutive frames carry several tracks
    per_actor = lanes.group_by("actor_id").agg(pl.col("track_token").n_unique())["track_token"]
    assert (per_actor > 1).any()
    assert set(boxes["category"].unique()) >= {"vehicle", "pedestrian", "bicycle", "traffic_cone"}


def test_busy_density_reaches_nuplan_like_object_counts(noisy_world):
    report = log_report(noisy_world.logs[0])
    assert report.objects_per_frame_mean > 60
    assert report.frames == 40 * 20
    assert abs(report.duration_s - 40.0) < 0.1
    assert sum(report.light_states.values()) > 0 and report.light_states["unknown"] > 0


def test_report_of_exact_world_counts_what_the_sidecars_say(exact_world):
    for path, report in zip(exact_world.logs, log_reports(exact_world.logs, exact_world.maps)):
        with LogDB(path) as db:
            n_boxes = db.boxes().height
            n_frames = db.lidar_pcs().height
        changes = pl.read_parquet(sidecar_paths(path)[1]).filter(pl.col("complete"))
        hours = report.duration_s / 3600
        assert report.objects_per_frame_mean * report.frames == n_boxes and report.frames == n_frames
        assert report.ego_lane_changes_per_hour * hours == changes.filter(pl.col("is_ego")).height
        assert report.ego_intersections is not None and report.light_states["unknown"] == 0
