"""The simulation's output the metrics read: the ego's rear-axle poses and the other agents' boxes,
both at the simulation's time points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M

# nuPlan's agent categories; the rest (traffic_cone, barrier, czone_sign, generic_object) are static
# objects, which the devkit never treats as moving (speed 0, always "stopped": idm/utils.is_track_stopped)
AGENT_CATEGORIES = ("vehicle", "bicycle", "pedestrian")
VRU_CATEGORIES = ("pedestrian", "bicycle")


@dataclass(frozen=True, eq=False)
class EgoTrace:
    """The ego at the simulation's time points (10 Hz, 0.1 s apart), global UTM, rear axle pose, and
    the state's own speed where the trace has one.

    ``speed_mps``: the rear-axle speed of each state, as the devkit's metrics read it
    (dynamic_car_state.speed, state_extractors.py:177 extract_ego_velocity); the simulator's
    states carry it (rollout.py). None for a trace of poses alone (a hand-built one), whose speed
    is then the Savitzky-Golay derivative of the poses (kinematics.ego_speed_mps)."""

    time_s: np.ndarray  # (S,) seconds from the scenario start, increasing
    x: np.ndarray  # (S,) rear axle
    y: np.ndarray
    yaw: np.ndarray
    speed_mps: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return len(self.time_s)

    def center_xy(self) -> np.ndarray:
        """(S, 2) the box centre, EGO_REAR_AXLE_TO_CENTER_M ahead of the rear axle."""
        return np.column_stack([self.x + EGO_REAR_AXLE_TO_CENTER_M * np.cos(self.yaw),
                                self.y + EGO_REAR_AXLE_TO_CENTER_M * np.sin(self.yaw)])


@dataclass(frozen=True, eq=False)
class AgentTrace:
    """Other agents at the same time points, CSR by step: rows start[s]:start[s+1] are step s's boxes."""

    start: np.ndarray  # (S+1,) int64
    track: np.ndarray  # (B,) int64 track index
    category: np.ndarray  # (B,) str, nuPlan's categories
    x: np.ndarray  # (B,) box centre, global frame
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray  # (B,) velocity, global frame
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray

    def step(self) -> np.ndarray:
        """(B,) the step of each box."""
        return np.repeat(np.arange(len(self.start) - 1), np.diff(self.start))

    def is_agent(self) -> np.ndarray:
        """(B,) a vehicle, bicycle or pedestrian (the devkit's Agent); static objects are not."""
        return np.isin(self.category, AGENT_CATEGORIES)

    def speed_mps(self) -> np.ndarray:
        """(B,) |velocity| for agents, 0 for static objects (as the devkit's collision and TTC code)."""
        return np.where(self.is_agent(), np.hypot(self.vx, self.vy), 0.0)
