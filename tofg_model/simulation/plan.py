"""A plan: the poses a planner wants the ego (rear axle) at, at times after the replan, in the
global frame; the ego tracks it perfectly (paper IV.B), linearly between its poses, or as
nuPlan's controller drives it (tracking.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.tofg.geometry import rotate


@dataclass(frozen=True, eq=False)
class Plan:
    """``time_s`` (P,) seconds after the replan, increasing, starting at 0 (the pose the ego is at)."""

    time_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def __post_init__(self) -> None:
        if len(self.time_s) < 2 or self.time_s[0] != 0 or np.any(np.diff(self.time_s) <= 0):
            raise ValueError("a plan needs >= 2 poses at increasing times from 0")
        if not all(np.isfinite(v).all() for v in (self.x, self.y, self.yaw)):
            raise ValueError("the planner returned a plan with NaN or infinite poses")

    def slowed(self, fraction: float) -> Plan:
        """This plan at ``fraction`` (0..1) of its pace: its pose at t is this plan's at fraction x t;
        at 0, held at its start for as long as this plan lasts."""
        if fraction == 1.0:
            return self
        if fraction == 0.0:
            return Plan(time_s=self.time_s, x=np.full_like(self.x, self.x[0]), y=np.full_like(self.y, self.y[0]),
                        yaw=np.full_like(self.yaw, self.yaw[0]))
        return Plan(time_s=self.time_s / fraction, x=self.x, y=self.y, yaw=self.yaw)

    def pose_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y, yaw at times ``t_s`` (held at the last pose past the plan's end)."""
        t = np.clip(t_s, 0.0, self.time_s[-1])
        i = np.clip(np.searchsorted(self.time_s, t, side="right") - 1, 0, len(self.time_s) - 2)
        frac = (t - self.time_s[i]) / (self.time_s[i + 1] - self.time_s[i])
        x = self.x[i] + (self.x[i + 1] - self.x[i]) * frac
        y = self.y[i] + (self.y[i + 1] - self.y[i]) * frac
        return x, y, wrap_angle(self.yaw[i] + wrap_angle(self.yaw[i + 1] - self.yaw[i]) * frac)


def plan_from_ego_frame(poses: np.ndarray, step_s: float, x0: float, y0: float, yaw0: float) -> Plan:
    """The plan of a model's prediction: ``poses`` (steps, 3) x, y, yaw at ``step_s, 2 step_s, ...``
    in the ego frame at the replan (the ego at (x0, y0, yaw0)), after the ego's own pose at 0."""
    poses = np.asarray(poses, dtype=np.float64)
    gx, gy = rotate(poses[:, 0], poses[:, 1], yaw0)
    time_s = np.arange(len(poses) + 1) * step_s
    return Plan(time_s=time_s, x=np.concatenate([[x0], x0 + gx]), y=np.concatenate([[y0], y0 + gy]),
                yaw=np.concatenate([[yaw0], wrap_angle(yaw0 + poses[:, 2])]))
