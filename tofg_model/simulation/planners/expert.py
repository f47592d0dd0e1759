"""The expert: the log replayed, an oracle and deliberately not a ``Planner``. Its plan is the
logged ego at the remaining steps, so it reads the future by definition; it therefore takes the
expert's logged drive (``replay(expert, step)``), never a ``PlannerInput``, and the rollout calls it
on a path of its own. It is never auto-corrected (it is the log, noise and all), so perfect
tracking reproduces the log exactly: M_L2 = 0, the check of the whole loop, and the floor of every
metric (nuPlan's expert does not score 1 either)."""

from __future__ import annotations

import time

from tofg_model.simulation.nuplan_metrics.trace import EgoTrace
from tofg_model.simulation.plan import Plan
from tofg_model.simulation.planners.base import PlanTiming


class ExpertPlanner:
    name = "expert"
    corrected = False

    def prepare(self, location: str) -> None:
        pass

    def replay(self, expert: EgoTrace, step: int) -> tuple[Plan, PlanTiming]:
        """The plan at simulation step ``step``: the logged ego from there to the end."""
        start = time.perf_counter()
        k = step
        plan = Plan(time_s=expert.time_s[k:] - expert.time_s[k], x=expert.x[k:], y=expert.y[k:], yaw=expert.yaw[k:])
        return plan, PlanTiming(inference_s=time.perf_counter() - start)
