"""Synthesised perturbations of the ego's drive, after ChauffeurNet (Bansal et al., 2018, "Learning
to Drive by Imitating the Best and Synthesizing the Worst"): the ego's logged track is displaced
sideways around the anchor, smoothly, so that a planner trained on the sample sees itself off the
logged line (its history drifts away from it) and its target is the way back onto it.

The displacement d(t) is ``lateral_m`` times a smoothstep that rises from 0 at t0 - ``history_s``
to 1 at the anchor t0 and falls back to 0 at t0 + ``recovery_s``; it is applied along the left
normal of the logged heading, to the lidar frames' ego states and to the pose stream the targets
are read from. The heading turns with the displaced path: yaw + atan(d'(t) / v(t)). A sideways
displacement of a car that hardly moves would be a slide, so the amplitude shrinks linearly below
``min_speed_mps`` (the slowest logged speed in the window) and is 0 at a standstill.

Everything else (agents, lights, map) is the log's; the displaced ego may overlap a logged box,
which ChauffeurNet accepts as well for small displacements.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tofg_data.augment.perturbed_copies import MAX_LATERAL_M
from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.scenes.scene_log import SceneLog


@dataclass(frozen=True)
class EgoPerturbation:
    """One displacement of the ego around an anchor; ``lateral_m`` > 0 is to the ego's left."""

    lateral_m: float
    history_s: float = 1.5  # the displacement builds up over the history the TOFG reads (docs: §1)
    recovery_s: float = 3.0  # and is gone half-way through the 6 s future: the recovery target
    min_speed_mps: float = 2.0

    def __post_init__(self) -> None:
        if not (isinstance(self.lateral_m, (int, float)) and abs(self.lateral_m) <= MAX_LATERAL_M):
            raise ValueError(f"perturbation lateral_m must be within +-{MAX_LATERAL_M:g} m, got {self.lateral_m!r}")
        for name in ("history_s", "recovery_s", "min_speed_mps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value <= 60):
                raise ValueError(f"perturbation {name} must be in (0, 60], got {value!r}")


def lateral_offset_m(time_s: np.ndarray, p: EgoPerturbation, amplitude_m: float) -> tuple[np.ndarray, np.ndarray]:
    """d(t) and d'(t) (m, m/s) at ``time_s`` seconds from the anchor."""
    t = np.asarray(time_s, dtype=np.float64)
    before = t <= 0
    span = np.where(before, p.history_s, p.recovery_s)
    u = np.clip(np.where(before, (t + p.history_s) / p.history_s, 1.0 - t / p.recovery_s), 0.0, 1.0)
    # smoothstep 3u^2 - 2u^3; du/dt is +1/history_s before the anchor and -1/recovery_s after it
    du_dt = np.where(before, 1.0, -1.0) / span * ((u > 0) & (u < 1))
    return amplitude_m * u * u * (3 - 2 * u), amplitude_m * 6 * u * (1 - u) * du_dt


def effective_lateral_m(log: SceneLog, anchor_frame: int, p: EgoPerturbation) -> float:
    """The displacement actually applied at the anchor: ``lateral_m`` scaled down below
    ``min_speed_mps`` by the slowest logged ego speed in the perturbed window."""
    t = (log.frame_timestamp_us - log.frame_timestamp_us[anchor_frame]) / 1e6
    window = (t >= -p.history_s) & (t <= p.recovery_s)
    speed = float(np.hypot(log.ego_vx[window], log.ego_vy[window]).min())
    return float(p.lateral_m * min(1.0, speed / p.min_speed_mps))


def perturb_ego(log: SceneLog, anchor_frame: int, p: EgoPerturbation) -> SceneLog:
    """``log`` with the ego displaced around lidar frame ``anchor_frame`` (module docstring), in
    the lidar frames and in the pose stream; the log itself is not changed."""
    amplitude = effective_lateral_m(log, anchor_frame, p)
    t0_us = log.frame_timestamp_us[anchor_frame]
    frame_speed = np.hypot(log.ego_vx, log.ego_vy)

    def displaced(time_us: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                  speed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, d_dot = lateral_offset_m((time_us - t0_us) / 1e6, p, amplitude)
        turn = np.arctan2(d_dot, np.maximum(speed, 0.1))
        return x - d * np.sin(yaw), y + d * np.cos(yaw), wrap_angle(yaw + turn)

    ego_x, ego_y, ego_yaw = displaced(log.frame_timestamp_us, log.ego_x, log.ego_y, log.ego_yaw, frame_speed)
    pose_speed = np.interp(log.pose_timestamp_us, log.frame_timestamp_us, frame_speed)
    pose_x, pose_y, pose_yaw = displaced(log.pose_timestamp_us, log.pose_x, log.pose_y, log.pose_yaw, pose_speed)
    # the body-frame velocity turns with the heading, so it is kept as logged
    return replace(log, ego_x=ego_x, ego_y=ego_y, ego_yaw=ego_yaw, pose_x=pose_x, pose_y=pose_y, pose_yaw=pose_yaw)
