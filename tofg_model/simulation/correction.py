"""The auto-correction (paper IV.B: "to avoid collision or driving out of the road", undefined there).

Defined here: before the ego moves along a plan to the next replan, the steps it would take are
checked against the boxes it expects at those steps. ``CorrectionConfig.mode`` says which: "causal"
(the default) takes the boxes of the current lidar frame and moves each on at its logged velocity (a
constant-velocity extrapolation: what the ego knows now); "oracle" takes the logged boxes of the
frames the steps span (the future, which no real planner has: a named option only, to compare with);
"off" does not check. The steps are unsafe if at some step the ego's box overlaps an expected box
(any category) that it does not overlap now and that is not behind it (its centre more than nuPlan's
150 degrees from the ego's heading: an agent running into the ego from behind is at fault, and
braking cannot avoid it; anything else that would reach the ego is met standing, where nuPlan does
not blame it), or a corner of the box lies ``drivable_tolerance_m`` or more outside the drivable
area (nuPlan's compliance threshold) and farther than it lies now (so an ego already outside may
still drive back). Unsafe steps are shortened along the plan: the ego covers the fraction ``a`` of
the planned motion (the plan evaluated at ``a`` times the elapsed time), for each ``a`` of
``CorrectionConfig.fractions`` in turn, and the first safe one is taken; the last, 0, is a stop. A
correction fires when the fraction taken is below 1, for the reason the full step was refused
("agent", "road" or both); a stop is counted apart. The expert, the log itself, is never corrected.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely

from tofg_model.simulation.config import CorrectionConfig, TrackerConfig
from tofg_model.simulation.nuplan_metrics.boxes import box_corners, ego_corners_at, polygons
from tofg_model.simulation.nuplan_metrics.collisions import relative_angle_rad
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG
from tofg_model.simulation.plan import Plan
from tofg_model.simulation.tracking import VehicleState, rest_distance_m, track
from tofg_model.simulation.world import ScenarioWorld, box_rows

# a box whose centre is this far round from the ego's heading is behind it: nuPlan's ACTIVE_REAR
BEHIND_RAD = float(np.deg2rad(DEFAULT_CONFIG.behind_angle_deg))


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
    is the plan held at its start, which the bicycle brakes to as it can, and a step is safe if,
    tracked to ``config.tracked_lookahead_s`` ahead (within the drive), the ego can still stop after
    it (the plan held where the step ends, checked to where that stop comes to rest) or carry on
    with the plan. Braking takes longer than a replan, so the stop must be there; a stop can also
    leave the ego in a crossing car's way, which carrying on would have cleared."""
    t = world.time_s
    checked = steps
    if vehicle is not None and config.enabled:
        checked = max(steps, min(int(round(config.tracked_lookahead_s / (t[1] - t[0]))), len(t) - 1 - step))
    elapsed = t[step + 1:step + checked + 1] - t[step]

    def drives(fraction: float) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], VehicleState | None]:
        """The drives a step at ``fraction`` is checked along (each begins with the step) and the
        state it ends in."""
        if vehicle is None:
            return [plan.pose_at(fraction * elapsed)], None
        slowed = plan.slowed(fraction)
        carried_on = track(slowed, vehicle, elapsed, tracker)
        end = carried_on[steps - 1]
        if checked == steps:
            return [_poses(carried_on)], end
        # the stop the next replan must still have, checked to where it comes to rest
        stop = carried_on[:steps] + track(plan.held_at(end.x, end.y, end.yaw), end,
                                          elapsed[steps:] - elapsed[steps - 1], tracker)
        last, rest_m = stop[-1], rest_distance_m(stop[-1], tracker)
        stop[-1] = replace(last, x=last.x + rest_m * np.cos(last.yaw), y=last.y + rest_m * np.sin(last.yaw))
        return [_poses(stop), _poses(carried_on)], end

    def taken(drive: tuple[np.ndarray, np.ndarray, np.ndarray], state: VehicleState | None, fraction: float,
              reason: str) -> Corrected:
        x, y, yaw = drive
        return Corrected(x[:steps], y[:steps], yaw[:steps], fraction, reason, state)

    if not config.enabled:
        paths, state = drives(1.0)
        return taken(paths[0], state, 1.0, "")
    checker = _Checker(world, step, checked, config.mode, *plan.pose_at(np.zeros(1)))
    reason = ""
    for fraction in config.fractions:
        paths, state = drives(fraction)
        if fraction == 0.0:
            return taken(paths[0], state, fraction, reason)
        unsafe = [checker.unsafe(*path, config.drivable_tolerance_m) for path in paths]
        if not all(unsafe):  # the stop after the step is clear, or carrying on with the plan is
            return taken(paths[0], state, fraction, reason)
        reason = reason or "+".join(name for name in ("agent", "road") if any(name in why for why in unsafe))
    raise AssertionError("unreachable: the fractions end with a stop")


def _poses(states: list[VehicleState]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.array([s.x for s in states]), np.array([s.y for s in states]), np.array([s.yaw for s in states])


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
    """The expected boxes of the steps ahead in one STRtree; the tracks the ego overlaps now; how
    far out the ego's corners are now."""

    def __init__(self, world: ScenarioWorld, step: int, steps: int, mode: str, x0: np.ndarray, y0: np.ndarray,
                 yaw0: np.ndarray) -> None:
        self.step, self.track, self.x, self.y, yaw, length, width = expected_boxes(world, step, steps, mode)
        self.tree = shapely.STRtree(polygons(box_corners(self.x, self.y, yaw, length, width)))
        self.drivable = world.drivable
        corners = ego_corners_at(x0, y0, yaw0)[0]
        self.outside_now_m = float(self.drivable.distance_outside_m(corners[:, 0], corners[:, 1]).max())
        box = self.tree.query(polygons(corners[None])[0], predicate="intersects")
        self.touching_now = self.track[box[self.step[box] == 0]]  # moving off one is fine

    def unsafe(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, tolerance_m: float) -> str:
        """Why these poses (steps 1, 2, ... ahead) are unsafe: "agent", "road", both, or ""."""
        corners = ego_corners_at(x, y, yaw)
        outside = float(self.drivable.distance_outside_m(corners[..., 0].ravel(), corners[..., 1].ravel()).max())
        road = outside >= tolerance_m and outside > self.outside_now_m  # ">=": the compliance metric's own test
        ego_i, box = self.tree.query(polygons(corners), predicate="intersects")
        at = self.step[box] == ego_i + 1
        ego_i, box = ego_i[at], box[at]
        behind = relative_angle_rad(x[ego_i], y[ego_i], yaw[ego_i], self.x[box], self.y[box]) > BEHIND_RAD
        agent = bool(np.any(~behind & ~np.isin(self.track[box], self.touching_now)))
        return "+".join(name for name, bad in (("agent", agent), ("road", road)) if bad)
