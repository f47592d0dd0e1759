"""How far a drive's heading strays: a closed-loop diagnostic, not a nuPlan metric.

Two angles per moving state:
- from the direction the rear axle moved over the last step. A vehicle's rear axle moves along its
  heading, so this is ~0 for the log and for nuPlan's tracked bicycle; under perfect tracking it is
  the plan's own inconsistency (its heading against its path), which the next replan then reads as
  an ego sliding sideways;
- from the direction of the lane the box centre is in (the metrics' lane, ``lanes.route_rows``),
  per stretch of the drive. One that grows along the drive is a heading drifting off the road.

Each is a median over the drive's states; ``simulate.md`` averages them over the drives."""

from __future__ import annotations

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.lanes import route_directions
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace

MOVING_MPS = 2.0  # slower, a step's direction of motion is mostly noise
STRETCHES_S = (0.0, 5.0, 10.0)  # the lane angle's stretches: 0-5 s, 5-10 s, from 10 s on


def heading_drift(ego: EgoTrace, lanes: SceneMap) -> dict[str, float | None | list[float | None]]:
    """``vs_motion_deg``: the median over the moving states of |heading - direction of the last
    step's motion|; ``vs_lane_deg``: per ``STRETCHES_S`` stretch, the median over its moving states
    in a lane of |heading - the lane's direction|. Degrees; None where no state qualifies."""
    step_x, step_y = np.diff(ego.x), np.diff(ego.y)
    moving = np.hypot(step_x, step_y) > MOVING_MPS * np.diff(ego.time_s)  # (S - 1,): states 1..S-1
    yaw = ego.yaw[1:]
    vs_motion = np.abs(wrap_angle(yaw - np.arctan2(step_y, step_x)))[moving]
    vs_lane = np.abs(wrap_angle(yaw - route_directions(lanes, ego.center_xy()[1:], yaw)))
    time_s = ego.time_s[1:] - ego.time_s[0]
    bounds = (*STRETCHES_S, np.inf)
    return {"vs_motion_deg": _median_deg(vs_motion),
            "vs_lane_deg": [_median_deg(vs_lane[moving & (time_s >= lo) & (time_s < hi) & np.isfinite(vs_lane)])
                            for lo, hi in zip(bounds[:-1], bounds[1:])]}


def _median_deg(radians: np.ndarray) -> float | None:
    return float(np.degrees(np.median(radians))) if len(radians) else None
