"""What a planner sees at a replan and what it returns.

Causal by construction: a planner is handed a ``PlannerInput`` and nothing else, no world. It holds
what a real planner has at time t: the log up to and including the current lidar frame, with the
ego's simulated past (``ego_log.observed_log``: no frame, box, light or pose after t), the map, the
route's roadblocks and the scene's mission goal. ``rollout.observe`` builds it. The expert, which
replays the log, is not a ``Planner``: it is an oracle with its own path (``planners/expert.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tofg_data.scenes.scene_log import SceneLog
from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.plan import Plan


@dataclass(frozen=True, eq=False)
class PlannerInput:
    """The state at simulation step ``step``: ``log`` ends at the current lidar frame."""

    step: int
    log: SceneLog
    lanes: SceneMap  # the location's lanes and connectors (the map is known in advance)
    route: np.ndarray  # roadblock ids of the scene's route (empty if none)
    goal: np.ndarray  # (3,) x, y, yaw (rear axle) of the scene's mission goal; NaN if it has none

    @property
    def frame(self) -> int:
        """The current lidar frame: the log's last."""
        return len(self.log.frame_timestamp_us) - 1

    @property
    def ego_pose(self) -> tuple[float, float, float]:
        f = self.frame
        return float(self.log.ego_x[f]), float(self.log.ego_y[f]), float(self.log.ego_yaw[f])

    @property
    def ego_velocity(self) -> tuple[float, float]:
        """The ego's velocity in its body frame (m/s), as the simulated log holds it."""
        f = self.frame
        return float(self.log.ego_vx[f]), float(self.log.ego_vy[f])


@dataclass(frozen=True)
class PlanTiming:
    """Seconds spent on one replan: building the inputs (the online TOFG rebuild) and the rest."""

    build_s: float = 0.0
    inference_s: float = 0.0

    @property
    def total_s(self) -> float:
        return self.build_s + self.inference_s


class Planner(Protocol):
    name: str
    corrected: bool  # whether the auto-correction applies (every causal planner's drive is checked)

    def prepare(self, location: str) -> None:
        """Load what the scenario's location needs before the clock runs (a static map), so that
        replan times are the replans'."""

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]: ...
