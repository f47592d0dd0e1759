"""The log as the planner sees it at a replan: the recorded agents and lights up to and including
the current lidar frame, nothing after it (``log_until``), and the ego's *simulated* past in place
of the recorded one (``simulated_log``), so that the TOFG and every baseline's inputs are rebuilt
online by the same builder as ``build``, from what a real planner has at that time.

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
    the log's), in the frames and in the pose stream: the recorded poses between the start and the
    last step are the expert's, so they give way to the simulated frames' poses. Later frames and
    poses keep the log's (``observed_log`` drops them)."""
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

    ego_x = spliced(log.ego_x, x[j - 1] + (x[j] - x[j - 1]) * frac)
    ego_y = spliced(log.ego_y, y[j - 1] + (y[j] - y[j - 1]) * frac)
    ego_yaw = spliced(log.ego_yaw, fyaw)
    pt = log.pose_timestamp_us
    before, after = pt <= t[first - 1], pt > t[last - 1]

    def poses(column: np.ndarray, frames: np.ndarray) -> np.ndarray:
        return np.concatenate([column[before], frames[first:last], column[after]])

    return replace(log, ego_x=ego_x, ego_y=ego_y, ego_yaw=ego_yaw, ego_vx=spliced(log.ego_vx, bvx),
                   ego_vy=spliced(log.ego_vy, bvy), pose_timestamp_us=poses(pt, t),
                   pose_x=poses(log.pose_x, ego_x), pose_y=poses(log.pose_y, ego_y),
                   pose_yaw=poses(log.pose_yaw, ego_yaw))


def log_until(log: SceneLog, frame: int) -> SceneLog:
    """``log`` cut after lidar frame ``frame``: its frames, boxes and lights up to and including
    that frame, its poses up to that frame's time, and only the tracks and scenes seen by then. The
    tracks keep their relative (token) order, renumbered, so every builder's tie-breaks are the
    same as on the whole log."""
    end_box, end_light = int(log.box_start[frame + 1]), int(log.light_start[frame + 1])
    end_pose = int(np.searchsorted(log.pose_timestamp_us, log.frame_timestamp_us[frame], side="right"))
    seen = np.unique(log.box_track[:end_box])  # sorted, so the renumbering keeps the order
    scenes = int(log.frame_scene[:frame + 1].max()) + 1
    upto = slice(0, frame + 1)
    return replace(
        log, frame_token=log.frame_token[upto], frame_timestamp_us=log.frame_timestamp_us[upto],
        frame_scene=log.frame_scene[upto], ego_x=log.ego_x[upto], ego_y=log.ego_y[upto], ego_yaw=log.ego_yaw[upto],
        ego_vx=log.ego_vx[upto], ego_vy=log.ego_vy[upto], pose_timestamp_us=log.pose_timestamp_us[:end_pose],
        pose_x=log.pose_x[:end_pose], pose_y=log.pose_y[:end_pose], pose_yaw=log.pose_yaw[:end_pose],
        track_token=log.track_token[seen], track_category=log.track_category[seen],
        box_start=log.box_start[:frame + 2], box_track=np.searchsorted(seen, log.box_track[:end_box]),
        box_x=log.box_x[:end_box], box_y=log.box_y[:end_box], box_yaw=log.box_yaw[:end_box],
        box_vx=log.box_vx[:end_box], box_vy=log.box_vy[:end_box], box_length=log.box_length[:end_box],
        box_width=log.box_width[:end_box], light_start=log.light_start[:frame + 2],
        light_connector_id=log.light_connector_id[:end_light], light_status=log.light_status[:end_light],
        scene_route=log.scene_route[:scenes])


def observed_log(log: SceneLog, step_frames: np.ndarray, x: np.ndarray, y: np.ndarray,
                 yaw: np.ndarray) -> SceneLog:
    """What a planner has at the last of ``step_frames``: the log up to that lidar frame
    (``log_until``) with the simulated ego of the steps so far (``simulated_log``)."""
    return simulated_log(log_until(log, int(step_frames[-1])), step_frames, x, y, yaw)
