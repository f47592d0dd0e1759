"""The paper's Table IV metrics of one simulated drive against the expert's (section IV.B).

- ``M_L2``: per step the position error (m) and the position error plus 2.5 x the absolute heading
  error (rad), the devkit's "displacement error with yaw"; reported per scenario as the max and the
  mean over steps, and the paper's formula, the sum over steps (with yaw).
- Distance to goal (the expert's final position): max, min and mean over the steps.
- Progress to goal: the distance to the goal at the start minus at the end (m), and that over the
  expert's (which ends at the goal), the relative progress; that ratio is left undefined (NaN)
  where the expert itself gets less than ``MIN_EXPERT_PROGRESS_M`` nearer (it waited: a ratio to
  a few centimetres says nothing, and one such drive would swamp the mean).
- Progress along the expert route: ``nuplan_metrics.progress`` (total in m and the ratio).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace

HEADING_WEIGHT = 2.5  # the devkit's heading_diff_weight
MIN_EXPERT_PROGRESS_M = 5.0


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


def table_iv_metrics(ego: EgoTrace, expert: EgoTrace) -> TableIvMetrics:
    """The metrics of ``ego`` against ``expert`` at the same steps."""
    l2 = np.hypot(ego.x - expert.x, ego.y - expert.y)
    with_yaw = l2 + HEADING_WEIGHT * np.abs(wrap_angle(ego.yaw - expert.yaw))
    goal = np.hypot(ego.x - expert.x[-1], ego.y - expert.y[-1])
    start_to_goal = float(np.hypot(expert.x[0] - expert.x[-1], expert.y[0] - expert.y[-1]))
    progress = float(goal[0] - goal[-1])
    return TableIvMetrics(
        l2_max_m=float(l2.max()), l2_mean_m=float(l2.mean()), l2_yaw_max=float(with_yaw.max()),
        l2_yaw_mean=float(with_yaw.mean()), l2_yaw_sum=float(with_yaw.sum()), goal_max_m=float(goal.max()),
        goal_min_m=float(goal.min()), goal_mean_m=float(goal.mean()), progress_to_goal_m=progress,
        progress_to_goal_ratio=progress / start_to_goal if start_to_goal >= MIN_EXPERT_PROGRESS_M else float("nan"),
    )
