"""The log as the planner sees it at a replan: the recorded agents, lights and map, and the ego's
*simulated* past in place of the recorded one, so that the TOFG and every baseline's inputs are
rebuilt online by the same builder as ``build``.

Between two simulation steps the ego moves in a straight line at constant speed (perfect tracking
of a plan interpolated linearly), so a lidar frame between steps j - 1 and j gets the interpolated
pose and the velocity of that interval: what a state estimator on the simulated drive reports.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.geometry import rotate


def simulated_log(log: SceneLog, step_frames: np.ndarray, x: np.ndarray, y: np.ndarray,
                  yaw: np.ndarray) -> SceneLog:
    """``log`` with the ego of frames ``step_frames[0] + 1 .. step_frames[-1]`` replaced by the
    simulated states ``x, y, yaw`` (rear axle) of those steps (``step_frames[0]``, the start, keeps
    the log's). Later frames keep the log's too: no builder reads past the anchor."""
    if len(step_frames) < 2:
        return log
    t = log.frame_timestamp_us
    first, last = int(step_frames[0]) + 1, int(step_frames[-1]) + 1
    frame_t = t[first:last].astype(np.float64)
    step_t = t[step_frames].astype(np.float64)
    j = np.searchsorted(step_t, frame_t, side="left")  # frame in (step j - 1, step j]
    frac = (frame_t - step_t[j - 1]) / (step_t[j] - step_t[j - 1])
    dt_s = (step_t[j] - step_t[j - 1]) / 1e6
    gvx, gvy = (x[j] - x[j - 1]) / dt_s, (y[j] - y[j - 1]) / dt_s
    fyaw = wrap_angle(yaw[j - 1] + wrap_angle(yaw[j] - yaw[j - 1]) * frac)
    bvx, bvy = rotate(gvx, gvy, -fyaw)  # the log keeps the ego's velocity in its body frame

    def spliced(column: np.ndarray, values: np.ndarray) -> np.ndarray:
        out = column.astype(np.float64, copy=True)
        out[first:last] = values
        return out

    return replace(log, ego_x=spliced(log.ego_x, x[j - 1] + (x[j] - x[j - 1]) * frac),
                   ego_y=spliced(log.ego_y, y[j - 1] + (y[j] - y[j - 1]) * frac),
                   ego_yaw=spliced(log.ego_yaw, fyaw), ego_vx=spliced(log.ego_vx, bvx),
                   ego_vy=spliced(log.ego_vy, bvy))
