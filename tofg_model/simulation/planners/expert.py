"""The expert: the log replayed. Its plan is the logged drive from the ego's pose on: while the
ego is on the log (every step, unless a correction held it back), that is the logged ego at the
remaining steps, so perfect tracking reproduces the log exactly (M_L2 = 0: the check of the whole
loop). After a correction the replay resumes from the logged pose nearest the ego, at the log's
pace from there."""

from __future__ import annotations

import time

import numpy as np

from tofg_model.simulation.plan import Plan
from tofg_model.simulation.planners.base import PlannerInput, PlanTiming
from tofg_model.simulation.world import ScenarioWorld


class ExpertPlanner:
    name = "expert"

    def prepare(self, world: ScenarioWorld) -> None:
        pass

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]:
        start = time.perf_counter()
        expert = state.world.expert
        x0, y0, yaw0 = state.ego_pose
        # the nearest logged pose up to now, the latest of equals (a wait repeats a pose): the
        # current step while the ego is on the log
        k = state.step
        j = k - int(np.argmin(np.hypot(expert.x[k::-1] - x0, expert.y[k::-1] - y0)))
        plan = Plan(time_s=expert.time_s[j:] - expert.time_s[j], x=np.concatenate([[x0], expert.x[j + 1:]]),
                    y=np.concatenate([[y0], expert.y[j + 1:]]), yaw=np.concatenate([[yaw0], expert.yaw[j + 1:]]))
        return plan, PlanTiming(inference_s=time.perf_counter() - start)
