"""Constant velocity: the ego keeps its current velocity and heading for the plan's 12 steps, the
closed-loop form of the ``constant-velocity`` reference predictor (the same rule on the same
state: the ego's velocity at t0 in its own frame)."""

from __future__ import annotations

import time

import numpy as np

from tofg_model.models.kinematic import FUTURE_STEP_S
from tofg_model.simulation.plan import Plan, plan_from_ego_frame
from tofg_model.simulation.planners.base import PlannerInput, PlanTiming

PLAN_STEPS = 12


def constant_velocity_poses(vx: float, vy: float, steps: int, step_s: float) -> np.ndarray:
    """(steps, 3) ego-frame poses moving at body velocity (vx, vy), heading held."""
    t = np.arange(1, steps + 1) * step_s
    return np.stack([vx * t, vy * t, np.zeros(steps)], axis=1)


class ConstantVelocityPlanner:
    name = "constant-velocity"
    corrected = True

    def prepare(self, location: str) -> None:
        pass

    def plan(self, state: PlannerInput) -> tuple[Plan, PlanTiming]:
        start = time.perf_counter()
        poses = constant_velocity_poses(*state.ego_velocity, PLAN_STEPS, FUTURE_STEP_S)
        plan = plan_from_ego_frame(poses, FUTURE_STEP_S, *state.ego_pose)
        return plan, PlanTiming(inference_s=time.perf_counter() - start)
