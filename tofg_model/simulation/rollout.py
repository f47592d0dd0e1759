"""One scenario driven by one planner: replan every ``replan_s`` on what the planner has at that
time (``observe``: the log up to the current frame with the ego's simulated past, the map, the
route, the mission goal), follow the plan (perfectly, or by nuPlan's controller; corrected if
unsafe) to the next replan, record everything. The expert, an oracle, replays the log on a path
of its own, never tracked."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.correction import follow
from tofg_model.simulation.ego_log import observed_log
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace
from tofg_model.simulation.planners.base import Planner, PlannerInput
from tofg_model.simulation.planners.expert import ExpertPlanner
from tofg_model.simulation.tracking import VehicleState
from tofg_model.simulation.world import ScenarioWorld


@dataclass(frozen=True, eq=False)
class Rollout:
    """The simulated drive (``ego``, S + 1 states with their speed) and, per replan, its step, the
    fraction of the plan taken (1 unless corrected) and the time spent building inputs and
    planning."""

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


def observe(world: ScenarioWorld, step: int, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> PlannerInput:
    """What a planner has at simulation step ``step``, the ego having been at ``x, y, yaw`` (rear
    axle) at steps 0 .. step: nothing logged after the step's lidar frame."""
    return PlannerInput(step=step, log=observed_log(world.log, world.frames[:step + 1], x[:step + 1], y[:step + 1],
                                                    yaw[:step + 1]),
                        lanes=world.lanes, route=world.route, goal=world.mission_goal)


def state_speed_mps(world: ScenarioWorld, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(S + 1,) the speed of each simulated state: the log's at the start, then that of the straight,
    constant-speed motion that reached the state (the simulator's motion between steps; the
    velocity the next replan sees, ego_log.simulated_log)."""
    return np.concatenate([[start_speed_mps(world)], np.hypot(np.diff(x), np.diff(y)) / np.diff(world.time_s)])


def start_speed_mps(world: ScenarioWorld) -> float:
    """The logged ego's speed at the drive's first frame."""
    f0 = world.frames[0]
    return float(np.hypot(world.log.ego_vx[f0], world.log.ego_vy[f0]))


def roll_out(world: ScenarioWorld, planner: Planner | ExpertPlanner, config: SimulationConfig,
             on_replan: Callable[[int, int], None] | None = None) -> Rollout:
    """Drive ``world`` with ``planner``; ``on_replan(done, total)`` after each replan. A causal
    planner gets ``observe``'s input only; the expert oracle replays the logged drive."""
    steps, every = config.steps, config.steps_per_replan
    expert = world.expert
    x, y, yaw = np.empty(steps + 1), np.empty(steps + 1), np.empty(steps + 1)
    x[0], y[0], yaw[0] = expert.x[0], expert.y[0], expert.yaw[0]
    replans = list(range(0, steps, every))
    fraction, build_s, inference_s = np.ones(len(replans)), np.zeros(len(replans)), np.zeros(len(replans))
    reasons = []
    correction = config.correction if planner.corrected else replace(config.correction, mode="off")
    vehicle = None  # the bicycle's state, when the ego is driven by nuPlan's controller; the log is not
    if config.controller == "lqr" and not isinstance(planner, ExpertPlanner):
        vehicle = VehicleState(x=float(x[0]), y=float(y[0]), yaw=float(yaw[0]), speed_mps=start_speed_mps(world))
    for r, k in enumerate(replans):
        if isinstance(planner, ExpertPlanner):
            plan, timing = planner.replay(expert, k)
        else:
            plan, timing = planner.plan(observe(world, k, x, y, yaw))
        n = min(every, steps - k)
        moved = follow(plan, world, k, n, correction, vehicle, config.tracker)
        vehicle = moved.vehicle
        x[k + 1:k + n + 1], y[k + 1:k + n + 1], yaw[k + 1:k + n + 1] = moved.x, moved.y, moved.yaw
        fraction[r], build_s[r], inference_s[r] = moved.fraction, timing.build_s, timing.inference_s
        reasons.append(moved.reason)
        if on_replan is not None:
            on_replan(r + 1, len(replans))
    ego = EgoTrace(time_s=world.time_s, x=x, y=y, yaw=yaw, speed_mps=state_speed_mps(world, x, y))
    return Rollout(ego=ego, replan_step=np.array(replans),
                   fraction=fraction, reason=tuple(reasons), build_s=build_s, inference_s=inference_s)
