"""One lidar frame of a nuPlan log on its map: what a person checks first.

Lanes and connectors (connectors coloured by their light at that frame), crosswalks, stop lines,
every box coloured by category with its heading, the ego's box and its path over the whole log.
Works on real and synthetic logs alike: it reads only the DB and the map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import shapely

from tofg_data.nuplan.log_db import LogDB
from tofg_data.nuplan.map_reader import read_map
from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M

CATEGORY_COLOURS = {
    "vehicle": "#1f77b4", "bicycle": "#9467bd", "pedestrian": "#d62728", "traffic_cone": "#ff7f0e",
    "barrier": "#8c564b", "czone_sign": "#e377c2", "generic_object": "#7f7f7f",
}
LIGHT_COLOURS = {"green": "#2ca02c", "yellow": "#ffbf00", "red": "#d62728"}


def _box(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]]) * [length / 2, width / 2]
    return corners @ np.array([[c, s], [-s, c]]) + [x, y]


def plot_log_frame(db_path: Path, maps_root: Path, out_png: Path, at_s: float | None = None,
                   radius_m: float = 80.0) -> Path:
    """Draw the frame ``at_s`` seconds into the log (default: the middle) to ``out_png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with LogDB(db_path) as db:
        info = db.log()
        frames = db.lidar_pcs()
        ego = db.ego_poses()
        t0 = frames["timestamp_us"][0]
        target = t0 + (frames["timestamp_us"][-1] - t0) / 2 if at_s is None else t0 + at_s * 1e6
        k = int(np.argmin(np.abs(frames["timestamp_us"].to_numpy() - target)))
        frame = frames.row(k, named=True)
        boxes = db.boxes().filter(pl.col("lidar_pc_token") == frame["token"])
        lights = db.traffic_lights().filter(pl.col("lidar_pc_token") == frame["token"])
    pose = ego.filter(pl.col("token") == frame["ego_pose_token"]).row(0, named=True)
    m = read_map(maps_root, info.map_version)
    cx = pose["x"] + EGO_REAR_AXLE_TO_CENTER_M * np.cos(pose["yaw"])
    cy = pose["y"] + EGO_REAR_AXLE_TO_CENTER_M * np.sin(pose["yaw"])
    view = shapely.box(cx - radius_m, cy - radius_m, cx + radius_m, cy + radius_m)

    fig, ax = plt.subplots(figsize=(9, 9))
    status = dict(zip(lights["lane_connector_id"].to_list(), lights["status"].to_list()))
    lanes = m.lanes
    visible = np.flatnonzero(shapely.intersects(lanes.polygon, view))
    for r in visible:
        poly = lanes.polygon[r]
        for part in getattr(poly, "geoms", [poly]):
            ax.fill(*part.exterior.xy, color="#e8e8e8" if not lanes.is_connector[r] else "#f4f4f4",
                    ec="#bdbdbd", lw=0.4, zorder=1)
    for r in visible:
        colour = LIGHT_COLOURS.get(status.get(int(lanes.id[r]), ""), "#9e9e9e")
        ax.plot(*np.asarray(lanes.centerline[r].coords)[:, :2].T, color=colour,
                lw=1.2 if colour != "#9e9e9e" else 0.5, zorder=2)
    for table, colour in ((m.crosswalks, "#fff59d"), (m.stop_lines, "#ce93d8")):
        for g in table.geometry[shapely.intersects(table.geometry, view)]:
            for part in getattr(g, "geoms", [g]):
                ax.fill(*part.exterior.xy, color=colour, zorder=3)
    path = ego.filter(pl.col("timestamp_us").is_between(frames["timestamp_us"][0], frames["timestamp_us"][-1]))
    ax.plot(path["x"].to_numpy(), path["y"].to_numpy(), color="#000000", lw=0.8, ls="--", zorder=4,
            label="ego path (rear axle)")
    for category, rows in boxes.group_by("category"):
        colour = CATEGORY_COLOURS.get(category[0], "#000000")
        for b in rows.iter_rows(named=True):
            ax.fill(*_box(b["x"], b["y"], b["yaw"], b["length"], b["width"]).T, color=colour, alpha=0.8, zorder=5)
        ax.plot([], [], "s", color=colour, label=f"{category[0]} ({rows.height})")
    ax.fill(*_box(cx, cy, pose["yaw"], EGO_LENGTH_M, EGO_WIDTH_M).T, color="#00c853", ec="k", zorder=6, label="ego")
    ax.set_xlim(cx - radius_m, cx + radius_m)
    ax.set_ylim(cy - radius_m, cy + radius_m)
    ax.set_aspect("equal")
    ax.set_xlabel(f"UTM x (m), EPSG:{m.epsg}")
    ax.set_ylabel("UTM y (m)")
    ax.set_title(f"{info.logfile}\n{info.map_version}, t = {(frame['timestamp_us'] - t0) / 1e6:.2f} s, "
                 f"{boxes.height} boxes, {lights.height} light states")
    ax.legend(loc="upper right", fontsize=8)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out_png
