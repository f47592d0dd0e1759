"""The paper's Table IV metrics of one simulated drive against the expert's (section IV.B), at the
box centre, as the nuPlan devkit computes its expert comparisons (nuplan-devkit-v1.2; the centre
is EGO_REAR_AXLE_TO_CENTER_M ahead of the rear axle, the vehicle parameters the simulator uses).

- ``M_L2``: per step the centre's position error (m) and the position error plus 2.5 x the absolute
  heading error (rad): ego_expert_l2_error_with_yaw.py (extract_ego_center_with_heading, line 36)
  through expert_comparisons.compute_traj_errors (heading_diff_weight 2.5, discount 1); reported
  per scenario as the max and the mean over steps, and the paper's formula, the sum over steps
  (with yaw).
- Distance to goal: from the centre to the goal's position (state_extractors.get_ego_distance_to_goal);
  max, min and mean over the steps. The goal is the scene's mission goal, or the expert's state at
  the end of the drive (``ScenarioWorld.goal``), a rear-axle pose either way (nuPlan's mission goal
  is one), so the expert ends 1.461 m from an end-of-drive goal.
- Progress to goal: the distance to the goal at the start minus at the end (m,
  state_extractors.calculate_ego_progress_to_goal), and relative to the expert's by the devkit's
  calculate_relative_progress_to_goal (expert_comparisons.py:93): max(0.1, ego) / max(0.1,
  expert), defined for every drive (not capped at 1: an ego that gets nearer than the expert
  scores above 1, as in the devkit).
- Progress along the expert route: ``nuplan_metrics.progress`` (total in m and the ratio).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace

HEADING_WEIGHT = 2.5  # ego_expert_l2_error_with_yaw.py's heading_diff_weight
PROGRESS_TOLERANCE_M = 0.1  # calculate_relative_progress_to_goal's tolerance


@dataclass(frozen=True)
class TableIvMetrics:
    l2_max_m: float
    l2_mean_m: float
    l2_yaw_max: float
    l2_yaw_mean: float
    l2_yaw_sum: float
    goal_max_m: float
    goal_min_m: float
    goal_mean_m: float
    progress_to_goal_m: float
    progress_to_goal_ratio: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def progress_to_goal_m(trace: EgoTrace, goal_xy: np.ndarray) -> float:
    """The centre's distance to the goal at the start minus at the end."""
    distance = np.hypot(*(trace.center_xy()[[0, -1]] - goal_xy).T)
    return float(distance[0] - distance[1])


def table_iv_metrics(ego: EgoTrace, expert: EgoTrace, goal_xy: np.ndarray) -> TableIvMetrics:
    """The metrics of ``ego`` against ``expert`` at the same steps, towards ``goal_xy`` (2,)."""
    center, expert_center = ego.center_xy(), expert.center_xy()
    l2 = np.hypot(*(center - expert_center).T)
    with_yaw = l2 + HEADING_WEIGHT * np.abs(wrap_angle(ego.yaw - expert.yaw))
    goal = np.hypot(*(center - goal_xy).T)
    progress = float(goal[0] - goal[-1])
    ratio = max(PROGRESS_TOLERANCE_M, progress) / max(PROGRESS_TOLERANCE_M, progress_to_goal_m(expert, goal_xy))
    return TableIvMetrics(
        l2_max_m=float(l2.max()), l2_mean_m=float(l2.mean()), l2_yaw_max=float(with_yaw.max()),
        l2_yaw_mean=float(with_yaw.mean()), l2_yaw_sum=float(with_yaw.sum()), goal_max_m=float(goal.max()),
        goal_min_m=float(goal.min()), goal_mean_m=float(goal.mean()), progress_to_goal_m=progress,
        progress_to_goal_ratio=ratio,
    )
