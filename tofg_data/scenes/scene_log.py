"""One ingested log as flat arrays, the input of the TOFG builder: lidar frames with the ego state,
the ego pose stream, boxes and traffic-light statuses grouped by frame (CSR), scene routes.

Tracks are indexed by their token in sorted order, and the boxes of a frame are sorted by that
index: a track's index is the stable tie-breaker of the builder (docs/TOFG_SPEC.md §10.6).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

LIGHT_STATUSES = ("red", "yellow", "green", "unknown")  # status codes 0..3


@dataclass(frozen=True, eq=False)
class SceneLog:
    log: str
    location: str
    # lidar frames, strictly increasing time; ego state at the rear axle, velocity in the body frame
    frame_token: np.ndarray  # (F,) str
    frame_timestamp_us: np.ndarray  # (F,) int64
    frame_scene: np.ndarray  # (F,) int64 index into scene_route, -1 if none
    ego_x: np.ndarray
    ego_y: np.ndarray
    ego_yaw: np.ndarray
    ego_vx: np.ndarray
    ego_vy: np.ndarray
    # ego poses (~100 Hz), increasing time, for the future targets
    pose_timestamp_us: np.ndarray
    pose_x: np.ndarray
    pose_y: np.ndarray
    pose_yaw: np.ndarray
    # tracks, sorted by token
    track_token: np.ndarray  # (K,) str
    track_category: np.ndarray  # (K,) str
    # boxes of frame f: rows box_start[f]:box_start[f + 1], sorted by track index
    box_start: np.ndarray  # (F + 1,) int64
    box_track: np.ndarray  # (B,) int64
    box_x: np.ndarray  # centre, global frame
    box_y: np.ndarray
    box_yaw: np.ndarray
    box_vx: np.ndarray  # global frame
    box_vy: np.ndarray
    box_length: np.ndarray
    box_width: np.ndarray
    # traffic-light statuses of frame f: rows light_start[f]:light_start[f + 1]
    light_start: np.ndarray  # (F + 1,) int64
    light_connector_id: np.ndarray  # (L,) int64
    light_status: np.ndarray  # (L,) int8 index into LIGHT_STATUSES
    scene_route: tuple[np.ndarray, ...]  # per scene: roadblock ids (int64) of its route

    def __post_init__(self) -> None:
        f = len(self.frame_timestamp_us)
        if f == 0:
            raise ValueError(f"log {self.log}: no lidar frames")
        if np.any(np.diff(self.frame_timestamp_us) <= 0):
            raise ValueError(f"log {self.log}: frame timestamps are not strictly increasing")
        if len(self.box_start) != f + 1 or len(self.light_start) != f + 1:
            raise ValueError(f"log {self.log}: box_start / light_start must have one entry per frame plus one")
        if len(self.pose_timestamp_us) < 2 or np.any(np.diff(self.pose_timestamp_us) <= 0):
            raise ValueError(f"log {self.log}: ego pose timestamps are not strictly increasing")

    def frame_of_token(self, token: str) -> int:
        """Index of the lidar frame with this token (hex)."""
        hit = np.flatnonzero(self.frame_token == token)
        if len(hit) != 1:
            raise KeyError(f"log {self.log}: no lidar frame with token {token}")
        return int(hit[0])

    @classmethod
    def read(cls, scenes: Path, location: str, log: str) -> SceneLog:
        """Load one log's tables from a scenes folder (ingest's layout)."""
        def table(name: str, columns: list[str]) -> pl.DataFrame:
            path = Path(scenes) / name / f"location={location}" / f"log={log}" / "part-0.parquet"
            try:
                return pl.read_parquet(path, columns=columns)
            except (OSError, pl.exceptions.PolarsError) as exc:
                raise ValueError(f"{path}: {exc}") from None

        frames = table("frames", ["token", "timestamp_us", "scene_token", "x", "y", "yaw", "vx", "vy"]) \
            .sort("timestamp_us")
        poses = table("ego_poses", ["timestamp_us", "x", "y", "yaw"]).sort("timestamp_us")
        tracks = table("tracks", ["token", "category"]).sort("token")
        scene_rows = table("scenes", ["token", "roadblock_ids"])
        boxes = table("boxes", ["frame_token", "track_token", "x", "y", "yaw", "vx", "vy", "length", "width"])
        lights = table("traffic_lights", ["frame_token", "lane_connector_id", "status"])

        frame_index = pl.DataFrame({"frame_token": frames["token"], "frame": np.arange(len(frames), dtype=np.int64)})
        track_index = pl.DataFrame({"track_token": tracks["token"], "track": np.arange(len(tracks), dtype=np.int64)})
        boxes = boxes.join(frame_index, on="frame_token", how="inner").join(track_index, on="track_token", how="inner") \
            .sort(["frame", "track"])
        lights = lights.join(frame_index, on="frame_token", how="inner") \
            .with_columns(pl.col("status").replace_strict({s: i for i, s in enumerate(LIGHT_STATUSES)}, default=3,
                                                          return_dtype=pl.Int8)).sort("frame", maintain_order=True)
        scene_index = {t: i for i, t in enumerate(scene_rows["token"].to_list())}
        routes = tuple(np.array([int(r) for r in ids], dtype=np.int64) for ids in scene_rows["roadblock_ids"].to_list())

        def starts(frame_col: pl.Series) -> np.ndarray:
            return np.searchsorted(frame_col.to_numpy(), np.arange(len(frames) + 1)).astype(np.int64)

        return cls(
            log=log, location=location,
            frame_token=frames["token"].to_numpy(), frame_timestamp_us=frames["timestamp_us"].to_numpy(),
            frame_scene=np.array([scene_index.get(t, -1) for t in frames["scene_token"].to_list()], dtype=np.int64),
            ego_x=frames["x"].to_numpy(), ego_y=frames["y"].to_numpy(), ego_yaw=frames["yaw"].to_numpy(),
            ego_vx=frames["vx"].to_numpy(), ego_vy=frames["vy"].to_numpy(),
            pose_timestamp_us=poses["timestamp_us"].to_numpy(), pose_x=poses["x"].to_numpy(),
            pose_y=poses["y"].to_numpy(), pose_yaw=poses["yaw"].to_numpy(),
            track_token=tracks["token"].to_numpy(), track_category=tracks["category"].to_numpy(),
            box_start=starts(boxes["frame"]), box_track=boxes["track"].to_numpy(),
            box_x=boxes["x"].to_numpy(), box_y=boxes["y"].to_numpy(), box_yaw=boxes["yaw"].to_numpy(),
            box_vx=boxes["vx"].to_numpy(), box_vy=boxes["vy"].to_numpy(),
            box_length=boxes["length"].to_numpy(), box_width=boxes["width"].to_numpy(),
            light_start=starts(lights["frame"]), light_connector_id=lights["lane_connector_id"].to_numpy(),
            light_status=lights["status"].to_numpy(), scene_route=routes,
        )
