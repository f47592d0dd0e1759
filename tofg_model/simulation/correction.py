"""The auto-correction (paper IV.B: "to avoid collision or driving out of the road", undefined there).

Defined here: before the ego moves along a plan to the next replan, the steps it would take are
checked against the boxes it expects at those steps. ``CorrectionConfig.mode`` says which:
"causal" (the default) takes the boxes of the current lidar frame and moves each on at its logged
velocity (a constant-velocity extrapolation: what the ego knows now); "oracle" takes the logged
boxes of the frames the steps span (the future, which no real planner has: a named option only, to
compare with); "off" does not check. The steps are unsafe if at some step the ego's box overlaps an
expected box (any category) that it would not overlap by staying where it is (an agent that drives
into a standing ego is not avoided by moving less) and does not overlap now, or a corner of the box
lies ``drivable_tolerance_m`` or more outside the drivable area (nuPlan's compliance threshold) and
farther than it lies now (so an ego already outside may still drive back). Unsafe steps are
shortened along the plan: the ego covers the fraction ``a`` of the planned motion (the plan
evaluated at ``a`` times the elapsed time), for each ``a`` of ``CorrectionConfig.fractions`` in
turn, and the first safe one is taken; the last, 0, is a stop. A correction fires when the
fraction taken is below 1, for the reason the full step was refused ("agent", "road" or both); a
stop is counted apart. The expert, the log itself, is never corrected.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely

from tofg_model.simulation.config import CorrectionConfig, TrackerConfig
from tofg_model.simulation.nuplan_metrics.boxes import box_corners, ego_corners_at, polygons
from tofg_model.simulation.plan import Plan
from tofg_model.simulation.tracking import VehicleState, rest_distance_m, track
from tofg_model.simulation.world import ScenarioWorld, box_rows


@dataclass(frozen=True)
class Corrected:
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    fraction: float  # of the planned motion taken (1: as planned, 0: stopped)
    reason: str  # why the plan as made was refused: "", "agent", "road" or "agent+road"
    vehicle: VehicleState | None = None  # the bicycle's state at the last step, when it is tracked


def follow(plan: Plan, world: ScenarioWorld, step: int, steps: int, config: CorrectionConfig,
           vehicle: VehicleState | None = None, tracker: TrackerConfig = TrackerConfig()) -> Corrected:
    """The ego's poses at steps ``step + 1 .. step + steps`` along ``plan`` (made at ``step``, whose
    pose at 0 is the ego's), corrected if ``config.enabled``. Placed on the plan's poses (perfect
    tracking), or, given the bicycle's ``vehicle`` state, driven along it by the LQR tracker
    (tracking.py). Then a shortened step is the plan slowed to that fraction of its pace, a stop
    is the plan held at its start, which the bicycle brakes to as it can, and each is checked
    along the tracked drive ``config.tracked_lookahead_s`` ahead (within the drive), not only to
    the next replan: braking takes longer than a replan. The drive's last pose is moved on to
    where a stop from it would come to rest (``rest_distance_m``), since the tracker's slow stop
    rolls on past the look-ahead."""
    t = world.time_s
    checked = steps
    if vehicle is not None and config.enabled:
        checked = max(steps, min(int(round(config.tracked_lookahead_s / (t[1] - t[0]))), len(t) - 1 - step))
    elapsed = t[step + 1:step + checked + 1] - t[step]

    def move(fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, VehicleState | None]:
        if vehicle is None:
            return (*plan.pose_at(fraction * elapsed), None)
        states = track(plan.slowed(fraction), vehicle, elapsed, tracker)
        if checked > steps:  # the last pose moved on to where a stop from it would come to rest
            last, rest_m = states[-1], rest_distance_m(states[-1], tracker)
            states[-1] = replace(last, x=last.x + rest_m * np.cos(last.yaw), y=last.y + rest_m * np.sin(last.yaw))
        return (np.array([s.x for s in states]), np.array([s.y for s in states]), np.array([s.yaw for s in states]),
                states[steps - 1])

    def taken(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, state: VehicleState | None, fraction: float,
              reason: str) -> Corrected:
        return Corrected(x[:steps], y[:steps], yaw[:steps], fraction, reason, state)

    if not config.enabled:
        return taken(*move(1.0), 1.0, "")
    checker = _Checker(world, step, checked, config.mode, *plan.pose_at(np.zeros(1)))
    reason = ""
    for fraction in config.fractions:
        x, y, yaw, state = move(fraction)
        if fraction == 0.0:
            return taken(x, y, yaw, state, fraction, reason)
        unsafe = checker.unsafe(x, y, yaw, config.drivable_tolerance_m)
        if not unsafe:
            return taken(x, y, yaw, state, fraction, reason)
        reason = reason or unsafe
    raise AssertionError("unreachable: the fractions end with a stop")


def expected_boxes(world: ScenarioWorld, step: int, steps: int, mode: str) -> tuple[np.ndarray, ...]:
    """The boxes the check expects at simulation steps ``step .. step + steps`` (index 0 = now):
    (step index, track, x, y, yaw, length, width) per box. "causal": the current frame's boxes,
    moved on at their logged (global) velocity over each step's elapsed time; "oracle": the
    logged boxes of each step's frame."""
    log = world.log
    if mode == "oracle":
        rows, counts = box_rows(log, world.frames[step:step + steps + 1])
        return (np.repeat(np.arange(steps + 1), counts), log.box_track[rows], log.box_x[rows], log.box_y[rows],
                log.box_yaw[rows], log.box_length[rows], log.box_width[rows])
    now, _ = box_rows(log, world.frames[step:step + 1])
    elapsed = world.time_s[step:step + steps + 1] - world.time_s[step]  # the clock's schedule, not an observation
    rows = np.tile(now, steps + 1)
    index = np.repeat(np.arange(steps + 1), len(now))
    return (index, log.box_track[rows], log.box_x[rows] + log.box_vx[rows] * elapsed[index],
            log.box_y[rows] + log.box_vy[rows] * elapsed[index], log.box_yaw[rows], log.box_length[rows],
            log.box_width[rows])


class _Checker:
    """The expected boxes of the steps ahead in one STRtree; per step, the tracks the ego would
    overlap if it stayed where it is (moving less cannot avoid those: they come to it); how far out
    the ego's corners are now."""

    def __init__(self, world: ScenarioWorld, step: int, steps: int, mode: str, x0: np.ndarray, y0: np.ndarray,
                 yaw0: np.ndarray) -> None:
        self.step, self.track, x, y, yaw, length, width = expected_boxes(world, step, steps, mode)
        self.tree = shapely.STRtree(polygons(box_corners(x, y, yaw, length, width)))
        self.drivable = world.drivable
        corners = ego_corners_at(x0, y0, yaw0)[0]
        self.outside_now_m = float(self.drivable.distance_outside_m(corners[:, 0], corners[:, 1]).max())
        box = self.tree.query(polygons(corners[None])[0], predicate="intersects")
        self.staying = set(zip(self.step[box].tolist(), self.track[box].tolist()))
        self.touching_now = set(self.track[box[self.step[box] == 0]].tolist())  # moving off one is fine

    def unsafe(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, tolerance_m: float) -> str:
        """Why these poses (steps 1, 2, ... ahead) are unsafe: "agent", "road", both, or ""."""
        corners = ego_corners_at(x, y, yaw)
        outside = float(self.drivable.distance_outside_m(corners[..., 0].ravel(), corners[..., 1].ravel()).max())
        road = outside >= tolerance_m and outside > self.outside_now_m  # ">=": the compliance metric's own test
        ego_i, box = self.tree.query(polygons(corners), predicate="intersects")
        at = self.step[box] == ego_i + 1
        agent = any(hit not in self.staying and hit[1] not in self.touching_now
                    for hit in zip(self.step[box[at]].tolist(), self.track[box[at]].tolist()))
        return "+".join(name for name, bad in (("agent", agent), ("road", road)) if bad)
