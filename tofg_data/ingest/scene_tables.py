"""One log DB (and one map) as the Parquet scene tables of scene_schema.py.

The DB is read and validated by LogDB (whole tables, one log in memory at a time): lidar_box,
most of a log's rows, apart from the rest so that the two reads can overlap. The transforms are
pure; the result is one Arrow table per scene table, columns in schema order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import shapely

from tofg_data.nuplan.log_db import LogDB, LogInfo
from tofg_data.nuplan.map_model import NuPlanMap
from tofg_data.ingest import scene_schema as S


def _arrow(df: pl.DataFrame, table: S.SceneTable) -> pa.Table:
    """The frame's columns in schema order, cast to the schema's types."""
    return df.select([c.name for c in table.columns]).to_arrow().cast(table.arrow_schema())


# the source tables but lidar_box, read in this order (and their errors reported in it)
SOURCE_READS = ("log", "ego_pose", "lidar_pc", "scene", "track", "traffic_light_status", "scenario_tag")
READ_STEPS = (*SOURCE_READS, "lidar_box")
# what the boxes table takes from lidar_box (next_token, prev_token and vz are not ingested)
BOX_SOURCE_COLUMNS = ("token", "lidar_pc_token", "track_token", "x", "y", "z", "length", "width", "height", "yaw",
                      "vx", "vy", "confidence")


@dataclass(frozen=True)
class LogSource:
    """The validated source tables of one log, but its boxes."""

    info: LogInfo
    poses: pl.DataFrame
    frames: pl.DataFrame
    scenes: pl.DataFrame
    tracks: pl.DataFrame
    lights: pl.DataFrame
    tags: pl.DataFrame


def read_source(db: LogDB, on_read: Callable[[str], None] = lambda table: None) -> LogSource:
    """Every source table but lidar_box; ``on_read`` hears of each (SOURCE_READS, in order)."""
    readers = (db.log, db.ego_poses, db.lidar_pcs, db.scenes, db.tracks, db.traffic_lights, db.scenario_tags)
    read = []
    for name, reader in zip(SOURCE_READS, readers):
        read.append(reader())
        on_read(name)
    return LogSource(*read)


def read_boxes(db_path: Path) -> pl.DataFrame:
    """The log's validated boxes, on a connection of their own: safe on another thread than the
    one reading the rest (ADBC and polars release the GIL, so the two reads overlap)."""
    with LogDB(db_path) as db:
        return db.boxes(BOX_SOURCE_COLUMNS)


def _ego(src: LogSource) -> pl.DataFrame:
    return src.poses.rename({
        "acceleration_x": "ax", "acceleration_y": "ay", "acceleration_z": "az",
        "angular_rate_x": "roll_rate", "angular_rate_y": "pitch_rate", "angular_rate_z": "yaw_rate",
    })


def _timed(df: pl.DataFrame, frames: pl.DataFrame) -> pl.DataFrame:
    """Rows of a per-frame table with their frame's time, stably sorted by it: within a frame,
    rows keep the DB's order (cheaper than a string sort on tokens, and deterministic all the
    same). Already time-ordered rows, as nuPlan writes them, are not sorted again."""
    time_of = frames.select(pl.col("token").alias("frame_token"), "timestamp_us")
    df = df.rename({"lidar_pc_token": "frame_token"}).join(time_of, on="frame_token", how="left")
    return df if df["timestamp_us"].is_sorted() else df.sort("timestamp_us", maintain_order=True)


def frame_scene_tables(src: LogSource, fingerprint: str) -> dict[str, pa.Table]:
    """The scene tables that do not need the boxes: logs, scenes, frames, ego_poses,
    traffic_lights, tags. ``fingerprint`` is the source's fingerprint text."""
    info, frames, ego = src.info, src.frames, _ego(src)
    epsg = src.poses["epsg"].drop_nulls()
    frame_table = frames.join(
        ego.select(pl.col("token").alias("ego_pose_token"), "x", "y", "z", "yaw", "vx", "vy", "ax", "ay", "yaw_rate"),
        on="ego_pose_token", how="left",
    ).sort("timestamp_us")
    per_scene = frames.group_by("scene_token").agg(
        pl.col("timestamp_us").min().alias("start_timestamp_us"),
        pl.col("timestamp_us").max().alias("end_timestamp_us"),
        pl.len().alias("frames"),
    )
    scene_table = src.scenes.join(per_scene, left_on="token", right_on="scene_token", how="left").join(
        ego.select(pl.col("token").alias("goal_ego_pose_token"), pl.col("x").alias("goal_x"),
                   pl.col("y").alias("goal_y"), pl.col("yaw").alias("goal_yaw")),
        on="goal_ego_pose_token", how="left",
    ).with_columns(pl.col("frames").fill_null(0)).sort("name")
    ts = frames["timestamp_us"]
    log_row = pl.DataFrame({
        "token": [info.token], "log_name": [info.logfile], "vehicle_name": [info.vehicle_name],
        "date": [info.date], "timestamp_us": [info.timestamp_us], "log_location": [info.location],
        "map_name": [info.map_version], "epsg": [int(epsg[0]) if len(epsg) else None],
        "duration_s": [float(ts[-1] - ts[0]) / 1e6 if len(ts) else 0.0], "frames": [frames.height],
        "source_fingerprint": [fingerprint],
    })
    return {
        "logs": _arrow(log_row, S.LOGS),
        "scenes": _arrow(scene_table, S.SCENES),
        "frames": _arrow(frame_table, S.FRAMES),
        "ego_poses": _arrow(ego, S.EGO_POSES),
        "traffic_lights": _arrow(_timed(src.lights, frames), S.TRAFFIC_LIGHTS),
        "tags": _arrow(_timed(src.tags, frames), S.TAGS),
    }


def box_scene_tables(src: LogSource, boxes: pl.DataFrame) -> dict[str, pa.Table]:
    """The boxes table and the tracks table (which counts each track's boxes)."""
    box_table = _timed(boxes, src.frames)
    track_stats = box_table.group_by("track_token").agg(
        pl.col("timestamp_us").min().alias("first_timestamp_us"),
        pl.col("timestamp_us").max().alias("last_timestamp_us"),
        pl.len().alias("boxes"),
    )
    track_table = src.tracks.join(track_stats, left_on="token", right_on="track_token", how="left") \
        .with_columns(pl.col("boxes").fill_null(0)).sort("token")
    return {"tracks": _arrow(track_table, S.TRACKS), "boxes": _arrow(box_table, S.BOXES)}


def _csr_lists(indptr: np.ndarray, index: np.ndarray, ids: np.ndarray) -> pa.ListArray:
    return pa.ListArray.from_arrays(pa.array(indptr.astype(np.int32)), pa.array(ids[index], pa.int64()))


def map_scene_tables(m: NuPlanMap) -> dict[str, pa.Table]:
    """The lane graph, roadblocks and drivable-area polygons of one map, geometry as WKB in UTM metres."""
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
    layers = [getattr(m, name) for name in S.DRIVABLE_AREA_LAYERS.values()]
    area_table = pa.table({
        "layer": [layer for layer, t in zip(S.DRIVABLE_AREA_LAYERS, layers) for _ in range(len(t.id))],
        "id": np.concatenate([t.id for t in layers]).astype(np.int64),
        "polygon_wkb": shapely.to_wkb(np.concatenate([t.geometry for t in layers])),
    })
    return {"lanes": lane_table.cast(S.MAP_LANES.arrow_schema()),
            "roadblocks": rb_table.cast(S.MAP_ROADBLOCKS.arrow_schema()),
            "drivable_area": area_table.cast(S.MAP_DRIVABLE_AREA.arrow_schema())}
