"""Who occupies the graph at a frame (docs/TOFG_SPEC.md §1, §2, §4): the history frames of an anchor, and
per frame the ego and the boxes of occupant categories, in the ego frame at t0."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.geometry import rotate, to_frame


@dataclass(frozen=True)
class Origin:
    """The ego pose at t0 (rear axle): the frame everything is expressed in."""

    x: float
    y: float
    yaw: float
    timestamp_us: int


@dataclass(frozen=True, eq=False)
class Occupants:
    """Occupants in the ego frame at t0, frame by frame; ``index`` 0 is the ego, 1 + k is track k
    (tracks by token): the order of the tie-breaking rules of docs/TOFG_SPEC.md §4."""

    frame: np.ndarray  # (O,) history frame k of each occupant, ascending
    index: np.ndarray  # (O,) ascending within a frame
    x: np.ndarray  # box centre
    y: np.ndarray
    yaw: np.ndarray  # relative to the ego yaw at t0
    length: np.ndarray
    width: np.ndarray
    vx: np.ndarray  # velocity in the ego frame at t0
    vy: np.ndarray
    yaw_rate: np.ndarray  # rad/s, from the log's preceding frame (0 if unobserved there)

    def __len__(self) -> int:
        return len(self.index)

    @classmethod
    def concat(cls, frames: list[Occupants]) -> Occupants:
        """The occupants of several frames in one table (frame k = position in the list)."""
        columns = {f.name: np.concatenate([getattr(o, f.name) for o in frames]) for f in fields(cls) if f.name != "frame"}
        frame = np.repeat(np.arange(len(frames)), [len(o) for o in frames])
        return cls(frame=frame, **columns)


def origin_of(log: SceneLog, frame: int) -> Origin:
    return Origin(float(log.ego_x[frame]), float(log.ego_y[frame]), float(log.ego_yaw[frame]),
                  int(log.frame_timestamp_us[frame]))


def history_frames(log: SceneLog, anchor_frame: int, config: TofgConfig) -> np.ndarray:
    """(T,) lidar frames of the history, oldest first: nearest to t0 - k * step (ties: earlier)."""
    t = log.frame_timestamp_us
    step_us = config.history_step_s * 1e6
    wanted = t[anchor_frame] - np.round(np.arange(config.history_frames - 1, -1, -1) * step_us).astype(np.int64)
    k = np.clip(np.searchsorted(t, wanted), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(wanted), np.int64)
    k = k - ((wanted - t[k - 1]) <= (t[k] - wanted)) if len(t) > 1 else k
    off = np.abs(t[k] - wanted)
    if np.any(off > config.frame_tolerance_s * 1e6):
        worst = int(np.argmax(off))
        raise SampleError(f"log {log.log}: no lidar frame within {config.frame_tolerance_s * 1e3:.0f} ms of "
                          f"t0 - {(config.history_frames - 1 - worst) * config.history_step_s:.3f} s "
                          f"(nearest is {off[worst] / 1e3:.1f} ms away): history runs past the log's start or a gap")
    return k


def occupant_tracks(log: SceneLog, config: TofgConfig) -> np.ndarray:
    """(K,) mask of tracks whose category is an occupant category."""
    return np.isin(log.track_category, np.array(config.occupant_categories))


def frame_occupants(log: SceneLog, frame: int, origin: Origin, occupant_track: np.ndarray) -> Occupants:
    """The ego and the occupant-category boxes of ``frame``, in the ego frame at ``origin``."""
    lo, hi = log.box_start[frame], log.box_start[frame + 1]
    rows = lo + np.flatnonzero(occupant_track[log.box_track[lo:hi]])
    track = log.box_track[rows]
    ego_yaw = log.ego_yaw[frame]
    ego_cx = log.ego_x[frame] + EGO_REAR_AXLE_TO_CENTER_M * np.cos(ego_yaw)
    ego_cy = log.ego_y[frame] + EGO_REAR_AXLE_TO_CENTER_M * np.sin(ego_yaw)
    ego_vx, ego_vy = rotate(log.ego_vx[frame], log.ego_vy[frame], ego_yaw)
    gx = np.concatenate([[ego_cx], log.box_x[rows]])
    gy = np.concatenate([[ego_cy], log.box_y[rows]])
    gyaw = np.concatenate([[ego_yaw], log.box_yaw[rows]])
    gvx = np.concatenate([[ego_vx], log.box_vx[rows]])
    gvy = np.concatenate([[ego_vy], log.box_vy[rows]])
    x, y = to_frame(gx, gy, origin.x, origin.y, origin.yaw)
    vx, vy = rotate(gvx, gvy, -origin.yaw)
    return Occupants(
        frame=np.zeros(1 + len(track), dtype=np.int64), index=np.concatenate([[0], 1 + track]).astype(np.int64), x=x, y=y, yaw=wrap_angle(gyaw - origin.yaw),
        length=np.concatenate([[EGO_LENGTH_M], log.box_length[rows]]),
        width=np.concatenate([[EGO_WIDTH_M], log.box_width[rows]]),
        vx=vx, vy=vy, yaw_rate=_yaw_rates(log, frame, track, gyaw),
    )


def _yaw_rates(log: SceneLog, frame: int, track: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """wrap(yaw(t) - yaw(t_prev)) / dt against the log's preceding frame; 0 where unobserved."""
    rate = np.zeros(len(yaw))
    if frame == 0:
        return rate
    dt = (log.frame_timestamp_us[frame] - log.frame_timestamp_us[frame - 1]) / 1e6
    rate[0] = wrap_angle(yaw[0] - log.ego_yaw[frame - 1]) / dt
    lo, hi = log.box_start[frame - 1], log.box_start[frame]
    prev_track = log.box_track[lo:hi]
    pos = np.minimum(np.searchsorted(prev_track, track), max(len(prev_track) - 1, 0))
    seen = (prev_track[pos] == track) if len(prev_track) else np.zeros(len(track), dtype=bool)
    rate[1:][seen] = wrap_angle(yaw[1:][seen] - log.box_yaw[lo + pos[seen]]) / dt
    return rate
