"""Per-log statistics of a nuPlan-format log: what `tofg-data synth --report` prints.

Computed from the files a user has (the DB, its map and, for synthetic logs, the ground-truth
sidecars), not from simulator internals, so the same report describes a real nuPlan log too
(lane-change columns then stay empty).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_model import NuPlanMap
from tofg_data.nuplan.map_reader import read_map
from tofg_data.nuplan.schema import TRAFFIC_LIGHT_STATUSES
from tofg_data.synth.ground_truth import sidecar_paths

HOUR_S = 3600.0


@dataclass(frozen=True)
class LogReport:
    log_name: str
    location: str
    duration_s: float
    frames: int
    objects_per_frame_mean: float
    objects_per_frame_max: int
    vehicles_per_frame_mean: float
    ego_speed_mean_mps: float
    vehicle_speed_mean_mps: float
    ego_lane_changes_per_hour: float | None
    other_lane_changes_per_hour: float | None
    ego_intersections: int | None
    light_states: dict[str, int]
    db_bytes: int


def log_reports(db_paths: list[Path], maps_root: Path | None = None) -> list[LogReport]:
    """Reports of many logs, each city's map read once (if ``maps_root`` is given)."""
    maps: dict[str, NuPlanMap] = {}
    out = []
    for path in db_paths:
        if maps_root is not None:
            with LogDB(path) as db:
                name = db.log().map_version
            if name not in maps:
                maps[name] = read_map(Path(maps_root), name)
        out.append(log_report(path, maps))
    return out


def log_report(db_path: Path, maps: dict[str, NuPlanMap] | None = None) -> LogReport:
    """Statistics of one log; ``maps`` (by map name) lets it count intersections traversed."""
    db_path = Path(db_path)
    with LogDB(db_path) as db:
        info = db.log()
        pcs = db.lidar_pcs()
        boxes = db.boxes()
        ego = db.ego_poses()
        lights = db.traffic_lights()
    ts = pcs["timestamp_us"].to_numpy()
    duration_s = float(ts[-1] - ts[0]) / 1e6 if len(ts) > 1 else 0.0
    per_frame = boxes.group_by("lidar_pc_token").len()["len"].to_numpy()
    per_frame = np.concatenate([per_frame, np.zeros(len(pcs) - len(per_frame), dtype=per_frame.dtype)])
    vehicles = boxes.filter(pl.col("category") == "vehicle")
    veh_speed = np.hypot(vehicles["vx"].to_numpy(), vehicles["vy"].to_numpy())
    counts = dict(lights.group_by("status").len().iter_rows())
    ego_lc = other_lc = inters = None
    lanes_path, changes_path = sidecar_paths(db_path)
    if changes_path.exists():
        changes = pl.read_parquet(changes_path).filter(pl.col("complete"))
        hours = max(duration_s, 1e-9) / HOUR_S
        ego_lc = changes.filter(pl.col("is_ego")).height / hours
        other_lc = changes.filter(~pl.col("is_ego")).height / hours
    if lanes_path.exists() and maps and info.map_version in maps:
        lane_table = maps[info.map_version].lanes
        ego_lanes = pl.read_parquet(lanes_path).filter(pl.col("is_ego")).sort("timestamp_us")["lane_id"].to_numpy()
        on_conn = lane_table.is_connector[lane_table.row_of(ego_lanes)]
        inters = int(np.count_nonzero(on_conn[1:] & ~on_conn[:-1]) + int(on_conn[:1].sum()))
    return LogReport(
        log_name=info.logfile, location=info.map_version, duration_s=duration_s, frames=len(pcs),
        objects_per_frame_mean=float(per_frame.mean()) if len(per_frame) else 0.0,
        objects_per_frame_max=int(per_frame.max()) if len(per_frame) else 0,
        vehicles_per_frame_mean=vehicles.height / max(len(pcs), 1),
        ego_speed_mean_mps=float(np.hypot(ego["vx"].to_numpy(), ego["vy"].to_numpy()).mean()),
        vehicle_speed_mean_mps=float(veh_speed.mean()) if len(veh_speed) else 0.0,
        ego_lane_changes_per_hour=ego_lc, other_lane_changes_per_hour=other_lc, ego_intersections=inters,
        light_states={s: int(counts.get(s, 0)) for s in TRAFFIC_LIGHT_STATUSES},
        db_bytes=db_path.stat().st_size,
    )
