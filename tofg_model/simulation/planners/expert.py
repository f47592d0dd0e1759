"""The expert: the log replayed. Its plan is the logged ego at the remaining steps, and it is never
auto-corrected (it is the log, noise and all), so perfect tracking reproduces the log exactly:
M_L2 = 0, the check of the whole loop, and the floor of every metric (nuPlan's expert does not
score 1 either)."""

from __future__ import annotations

import time

from tofg_model.simulation.plan import Plan
from tofg_model.simulation.planners.base import PlannerInput, PlanTiming
from tofg_model.simulation.world import ScenarioWorld


class ExpertPlanner:
    name = "expert"
    corrected = False

    def prepare(self, world: ScenarioWorld) -> None:
        pass

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]:
        start = time.perf_counter()
        expert, k = state.world.expert, state.step
        plan = Plan(time_s=expert.time_s[k:] - expert.time_s[k], x=expert.x[k:], y=expert.y[k:], yaw=expert.yaw[k:])
        return plan, PlanTiming(inference_s=time.perf_counter() - start)
