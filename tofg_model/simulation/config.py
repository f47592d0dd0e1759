"""The one configuration of a closed-loop run (the paper's section IV.B protocol): frozen, hashable,
defaults from the paper and nuPlan."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from tofg_data.nuplan.vehicle import EGO_WHEEL_BASE_M


CORRECTION_MODES = ("causal", "oracle", "off")
GOALS = ("mission", "end-of-drive")
CONTROLLERS = ("perfect", "lqr")
PLAN_ROLLOUTS = ("none", "bicycle")


@dataclass(frozen=True)
class CorrectionConfig:
    """The auto-correction (paper IV.B adds one "to avoid collision or driving out of the road" and
    does not define it; README.md in this folder does). ``mode``: "causal" (the default) checks a
    step against the boxes of the current frame moved on at their logged velocity, what the ego
    sees now; "oracle" against the logged boxes of the frames the step spans (the future: a safety
    filter no real planner has, kept to compare with); "off". ``fractions``: the shortened steps
    tried along the plan, longest first; the last, 0, is a stop. ``tracked_lookahead_s``: how far
    ahead the tracked drive is checked when nuPlan's controller drives the ego."""

    mode: str = "causal"
    fractions: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)
    drivable_tolerance_m: float = 0.3  # nuPlan's drivable-area compliance threshold
    # with the ego driven by nuPlan's controller, a step is checked along the tracked drive this far
    # ahead, its last pose moved on to where a stop from there would come to rest: a car does not
    # stop within one replan (from 10 m/s the tracker brakes below 0.2 m/s in 3.5 s)
    tracked_lookahead_s: float = 3.0

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    def __post_init__(self) -> None:
        if self.mode not in CORRECTION_MODES:
            raise ValueError(f"CorrectionConfig.mode must be one of {', '.join(CORRECTION_MODES)}, not {self.mode!r}")
        f = self.fractions
        if not f or f[-1] != 0.0 or any(not 0 <= a <= 1 for a in f) or any(a <= b for a, b in zip(f, f[1:])):
            raise ValueError("CorrectionConfig.fractions must decrease strictly within [0, 1] and end at 0 (a stop)")
        if not self.drivable_tolerance_m >= 0:
            raise ValueError("CorrectionConfig.drivable_tolerance_m must be >= 0")
        if not 0 < self.tracked_lookahead_s <= 60:
            raise ValueError("CorrectionConfig.tracked_lookahead_s must be in (0, 60] s")


@dataclass(frozen=True)
class TrackerConfig:
    """The LQR tracker and kinematic bicycle model of ``controller="lqr"`` (tracking.py); the
    defaults are the devkit's ``lqr_tracker.yaml`` and ``KinematicBicycleModel``, with its Pacifica's
    wheel base."""

    q_speed: float = 10.0
    r_acceleration: float = 1.0
    q_lateral_error: float = 1.0
    q_heading_error: float = 10.0
    q_steering_angle: float = 0.0
    r_steering_rate: float = 1.0
    discretization_s: float = 0.1
    horizon_steps: int = 10
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_gain: float = 0.5
    stopping_speed_mps: float = 0.2
    wheel_base_m: float = EGO_WHEEL_BASE_M
    max_steering_rad: float = math.pi / 3
    accel_time_constant_s: float = 0.2
    steering_time_constant_s: float = 0.05

    def __post_init__(self) -> None:
        positive = ("r_acceleration", "r_steering_rate", "discretization_s", "jerk_penalty", "curvature_rate_penalty",
                    "stopping_gain", "stopping_speed_mps", "wheel_base_m", "max_steering_rad")
        costs = ("q_speed", "q_lateral_error", "q_heading_error", "q_steering_angle", "accel_time_constant_s",
                 "steering_time_constant_s")
        if any(not getattr(self, name) > 0 for name in positive) or any(not getattr(self, name) >= 0 for name in costs):
            raise ValueError(f"TrackerConfig: {', '.join(positive)} must be > 0 and {', '.join(costs)} >= 0")
        if not isinstance(self.horizon_steps, int) or self.horizon_steps < 2:
            raise ValueError("TrackerConfig.horizon_steps must be an int >= 2 (with one, the steering rate "
                             "cannot reach the lateral error)")


# the longest scenario, and so replan interval, simulated: an hour (a log is seldom longer)
MAX_DURATION_S = 3600.0


@dataclass(frozen=True)
class SimulationConfig:
    """``num`` scenarios of ``duration_s``, drawn from a split with ``seed``; the ego state is
    simulated every ``step_s`` (nuPlan's 10 Hz) and the planner replans every ``replan_s``.

    The default replan interval is 0.5 s, the planners' own output step: the pose reached at the
    next replan is then a point the model predicted, not an interpolation of it, and a run costs a
    fifth of replanning at every 0.1 s step (``replan_s=0.1``: nuPlan's cadence)."""

    num: int = 50
    duration_s: float = 20.0
    step_s: float = 0.1
    replan_s: float = 0.5
    seed: int = 0
    # the intra-op threads of each scenario's inference: fixed, so that the numbers do not depend
    # on how many workers run side by side (torch's CPU results can depend on its thread count)
    threads: int = 1
    correction: CorrectionConfig = field(default_factory=CorrectionConfig)
    # the goal Table IV's distance and progress to goal measure against: the scene's mission goal
    # (what the planners are given), or the expert's state at the end of the drive
    goal: str = "mission"
    # how the ego follows a plan: "perfect" (paper IV.B: onto the plan's poses) or "lqr" (nuPlan's
    # closed-loop two-stage controller: an LQR tracker driving a kinematic bicycle; tracking.py)
    controller: str = "perfect"
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    # what a learned planner hands over: "none", its prediction as it is (the paper's), or
    # "bicycle", that prediction as the tracker and bicycle would drive it from the ego's current
    # state (tracking.bicycle_plan): a plan a car can follow, whose heading is where it moves
    plan_rollout: str = "none"

    def __post_init__(self) -> None:
        if self.goal not in GOALS:
            raise ValueError(f"SimulationConfig.goal must be one of {', '.join(GOALS)}, not {self.goal!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"SimulationConfig.controller must be one of {', '.join(CONTROLLERS)}, "
                             f"not {self.controller!r}")
        if self.plan_rollout not in PLAN_ROLLOUTS:
            raise ValueError(f"SimulationConfig.plan_rollout must be one of {', '.join(PLAN_ROLLOUTS)}, "
                             f"not {self.plan_rollout!r}")
        if self.plan_rollout == "bicycle" and self.replan_s <= self.tracker.discretization_s + 1e-9:
            # the bicycle moves by the speed at a step's start: from rest a roll-out's first step stays put
            raise ValueError(f"SimulationConfig: plan_rollout 'bicycle' needs replan_s above the tracker's step "
                             f"({self.tracker.discretization_s:g} s): a roll-out from rest does not move in its first "
                             "step, so replanning every step would never leave a stop")
        if not isinstance(self.num, int) or self.num < 1 or not isinstance(self.threads, int) or self.threads < 1:
            raise ValueError("SimulationConfig: num and threads must be ints >= 1")
        for name in ("duration_s", "step_s", "replan_s"):  # the steps of a scenario are counted from them
            if not 0 < getattr(self, name) <= MAX_DURATION_S:
                raise ValueError(f"SimulationConfig.{name} is {getattr(self, name)!r}; it must be in "
                                 f"(0, {MAX_DURATION_S}] s")
        if not self.step_s > 0 or not self.duration_s >= self.step_s or not self.replan_s >= self.step_s:
            raise ValueError("SimulationConfig: need step_s > 0 and duration_s, replan_s >= step_s")
        for name in ("duration_s", "replan_s"):
            ratio = getattr(self, name) / self.step_s
            if abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(f"SimulationConfig.{name} ({getattr(self, name)}) must be a multiple of step_s "
                                 f"({self.step_s})")

    @property
    def steps(self) -> int:
        """Simulated steps after the start (the trace has ``steps + 1`` states)."""
        return int(round(self.duration_s / self.step_s))

    @property
    def steps_per_replan(self) -> int:
        return int(round(self.replan_s / self.step_s))

    def to_dict(self) -> dict:
        return asdict(self)

