"""One scenario driven by one planner: replan every ``replan_s`` on the log with the ego's simulated
past, follow the plan perfectly (corrected if unsafe) to the next replan, record everything."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.correction import follow
from tofg_model.simulation.ego_log import simulated_log
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace
from tofg_model.simulation.planners.base import Planner, PlannerInput
from tofg_model.simulation.world import ScenarioWorld


@dataclass(frozen=True, eq=False)
class Rollout:
    """The simulated drive (``ego``, S + 1 states) and, per replan, its step, the fraction of the
    plan taken (1 unless corrected) and the time spent building inputs and planning."""

    ego: EgoTrace
    replan_step: np.ndarray  # (R,)
    fraction: np.ndarray  # (R,)
    reason: tuple[str, ...]  # (R,) why a correction fired: "agent", "road", "agent+road"; "" if none
    build_s: np.ndarray  # (R,)
    inference_s: np.ndarray  # (R,)

    @property
    def corrections(self) -> int:
        return int((self.fraction < 1).sum())

    @property
    def stops(self) -> int:
        return int((self.fraction == 0).sum())


def roll_out(world: ScenarioWorld, planner: Planner, config: SimulationConfig,
             on_replan: Callable[[int, int], None] | None = None) -> Rollout:
    """Drive ``world`` with ``planner``; ``on_replan(done, total)`` after each replan."""
    steps, every = config.steps, config.steps_per_replan
    expert = world.expert
    x, y, yaw = np.empty(steps + 1), np.empty(steps + 1), np.empty(steps + 1)
    x[0], y[0], yaw[0] = expert.x[0], expert.y[0], expert.yaw[0]
    replans = list(range(0, steps, every))
    fraction, build_s, inference_s = np.ones(len(replans)), np.zeros(len(replans)), np.zeros(len(replans))
    reasons = []
    correction = config.correction if planner.corrected else replace(config.correction, enabled=False)
    for r, k in enumerate(replans):
        log = simulated_log(world.log, world.frames[:k + 1], x[:k + 1], y[:k + 1], yaw[:k + 1])
        plan, timing = planner.plan(PlannerInput(world=world, step=k, log=log))
        n = min(every, steps - k)
        moved = follow(plan, world, k, n, correction)
        x[k + 1:k + n + 1], y[k + 1:k + n + 1], yaw[k + 1:k + n + 1] = moved.x, moved.y, moved.yaw
        fraction[r], build_s[r], inference_s[r] = moved.fraction, timing.build_s, timing.inference_s
        reasons.append(moved.reason)
        if on_replan is not None:
            on_replan(r + 1, len(replans))
    return Rollout(ego=EgoTrace(time_s=world.time_s, x=x, y=y, yaw=yaw), replan_step=np.array(replans),
                   fraction=fraction, reason=tuple(reasons), build_s=build_s, inference_s=inference_s)
