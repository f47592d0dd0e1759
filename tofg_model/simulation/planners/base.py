"""What a planner sees at a replan and what it returns."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from tofg_data.scenes.scene_log import SceneLog
from tofg_model.simulation.plan import Plan
from tofg_model.simulation.world import ScenarioWorld


@dataclass(frozen=True, eq=False)
class PlannerInput:
    """The state at simulation step ``step``: the world, the log with the ego's simulated past
    (``ego_log.simulated_log``) and the current lidar frame of it."""

    world: ScenarioWorld
    step: int
    log: SceneLog

    @property
    def frame(self) -> int:
        return int(self.world.frames[self.step])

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
    corrected: bool  # whether the auto-correction applies (all but the expert, which is the log)

    def prepare(self, world: ScenarioWorld) -> None:
        """Load what the scenario needs before the clock runs (a static map), so that replan
        times are the replans'."""

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]: ...

