"""One log DB (and one map) as the Parquet scene tables of scene_schema.py.

Pure transforms: the DB is read and validated by LogDB (whole tables, one log in memory at a
time), the result is one Arrow table per scene table, columns in schema order.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import polars as pl
import pyarrow as pa
import shapely

from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_model import NuPlanMap
from tofg_data.ingest import scene_schema as S


def _arrow(df: pl.DataFrame, table: S.SceneTable) -> pa.Table:
    """The frame's columns in schema order, cast to the schema's types."""
    return df.select([c.name for c in table.columns]).to_arrow().cast(table.arrow_schema())


READ_STEPS = ("log", "ego_pose", "lidar_pc", "scene", "track", "lidar_box", "traffic_light_status", "scenario_tag")


def log_scene_tables(db: LogDB, fingerprint: Callable[[], str],
                     on_read: Callable[[str], None] = lambda table: None) -> dict[str, pa.Table]:
    """Every log-level scene table of one validated log. ``fingerprint`` gives the source's
    fingerprint text when the tables are built (the hash may still be running while the DB is
    read); ``on_read`` hears of each source table read (READ_STEPS, in order), for progress."""
    readers = (db.log, db.ego_poses, db.lidar_pcs, db.scenes, db.tracks, db.boxes, db.traffic_lights,
               db.scenario_tags)
    read = []
    for name, reader in zip(READ_STEPS, readers):
        read.append(reader())
        on_read(name)
    info, poses, frames, scenes, tracks, boxes, lights, tags = read
    epsg = poses["epsg"].drop_nulls()
    time_of = frames.select(pl.col("token").alias("frame_token"), "timestamp_us")

    ego = poses.rename({
        "acceleration_x": "ax", "acceleration_y": "ay", "acceleration_z": "az",
        "angular_rate_x": "roll_rate", "angular_rate_y": "pitch_rate", "angular_rate_z": "yaw_rate",
    })
    frame_table = frames.join(
        ego.select(pl.col("token").alias("ego_pose_token"), "x", "y", "z", "yaw", "vx", "vy", "ax", "ay", "yaw_rate"),
        on="ego_pose_token", how="left",
    ).sort("timestamp_us")
    per_scene = frames.group_by("scene_token").agg(
        pl.col("timestamp_us").min().alias("start_timestamp_us"),
        pl.col("timestamp_us").max().alias("end_timestamp_us"),
        pl.len().alias("frames"),
    )
    scene_table = scenes.join(per_scene, left_on="token", right_on="scene_token", how="left").join(
        ego.select(pl.col("token").alias("goal_ego_pose_token"), pl.col("x").alias("goal_x"),
                   pl.col("y").alias("goal_y"), pl.col("yaw").alias("goal_yaw")),
        on="goal_ego_pose_token", how="left",
    ).with_columns(pl.col("frames").fill_null(0)).sort("name")
    # stable sort on time alone: within a frame, boxes keep the DB's order (cheaper than a
    # string sort on tokens, and deterministic all the same)
    box_table = boxes.rename({"lidar_pc_token": "frame_token"}).join(time_of, on="frame_token", how="left") \
        .sort("timestamp_us", maintain_order=True)
    track_stats = box_table.group_by("track_token").agg(
        pl.col("timestamp_us").min().alias("first_timestamp_us"),
        pl.col("timestamp_us").max().alias("last_timestamp_us"),
        pl.len().alias("boxes"),
    )
    track_table = tracks.join(track_stats, left_on="token", right_on="track_token", how="left") \
        .with_columns(pl.col("boxes").fill_null(0)).sort("token")
    ts = frames["timestamp_us"]
    log_row = pl.DataFrame({
        "token": [info.token], "log_name": [info.logfile], "vehicle_name": [info.vehicle_name],
        "date": [info.date], "timestamp_us": [info.timestamp_us], "log_location": [info.location],
        "map_name": [info.map_version], "epsg": [int(epsg[0]) if len(epsg) else None],
        "duration_s": [float(ts[-1] - ts[0]) / 1e6 if len(ts) else 0.0], "frames": [frames.height],
        "source_fingerprint": [fingerprint()],
    })

    def timed(df: pl.DataFrame) -> pl.DataFrame:
        return df.rename({"lidar_pc_token": "frame_token"}).join(time_of, on="frame_token", how="left") \
            .sort("timestamp_us", maintain_order=True)

    return {
        "logs": _arrow(log_row, S.LOGS),
        "scenes": _arrow(scene_table, S.SCENES),
        "frames": _arrow(frame_table, S.FRAMES),
        "ego_poses": _arrow(ego, S.EGO_POSES),
        "tracks": _arrow(track_table, S.TRACKS),
        "boxes": _arrow(box_table, S.BOXES),
        "traffic_lights": _arrow(timed(lights), S.TRAFFIC_LIGHTS),
        "tags": _arrow(timed(tags), S.TAGS),
    }


def _csr_lists(indptr: np.ndarray, index: np.ndarray, ids: np.ndarray) -> pa.ListArray:
    return pa.ListArray.from_arrays(pa.array(indptr.astype(np.int32)), pa.array(ids[index], pa.int64()))


def map_scene_tables(m: NuPlanMap) -> dict[str, pa.Table]:
    """The lane graph and roadblocks of one map, geometry as WKB in UTM metres."""
    lanes, rbs = m.lanes, m.roadblocks
    lane_table = pa.table({
        "id": lanes.id, "is_connector": lanes.is_connector, "roadblock_id": lanes.roadblock_id,
        "lane_index": lanes.lane_index, "left_id": lanes.left_id, "right_id": lanes.right_id,
        "successor_ids": _csr_lists(lanes.succ_indptr, lanes.succ_index, lanes.id),
        "predecessor_ids": _csr_lists(lanes.pred_indptr, lanes.pred_index, lanes.id),
        "intersection_id": lanes.intersection_id,
        "stop_line_ids": pa.ListArray.from_arrays(pa.array(lanes.stop_line_indptr.astype(np.int32)),
                                                  pa.array(lanes.stop_line_ids, pa.int64())),
        "speed_limit_mps": lanes.speed_limit_mps, "width_m": lanes.width_m, "length_m": lanes.length_m,
        "centerline_wkb": shapely.to_wkb(lanes.centerline), "polygon_wkb": shapely.to_wkb(lanes.polygon),
    })
    rb_table = pa.table({
        "id": rbs.id, "is_connector": rbs.is_connector, "intersection_id": rbs.intersection_id,
        "lane_ids": _csr_lists(rbs.lane_indptr, rbs.lane_rows, lanes.id),
        "successor_ids": _csr_lists(rbs.succ_indptr, rbs.succ_index, rbs.id),
        "polygon_wkb": shapely.to_wkb(rbs.polygon),
    })
    return {"lanes": lane_table.cast(S.MAP_LANES.arrow_schema()),
            "roadblocks": rb_table.cast(S.MAP_ROADBLOCKS.arrow_schema())}
