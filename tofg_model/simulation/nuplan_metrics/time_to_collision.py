"""time_to_collision_within_bound: the devkit's time_to_collision_within_bound.py, over arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_WIDTH_M
from tofg_model.simulation.nuplan_metrics.boxes import box_corners, polygons
from tofg_model.simulation.nuplan_metrics.collisions import Collisions, relative_angle_rad
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.kinematics import ego_speed_mps
from tofg_model.simulation.nuplan_metrics.trace import AgentTrace, EgoTrace


@dataclass(frozen=True, eq=False)
class TimeToCollision:
    score: float
    min_ttc_s: float  # inf where no projected collision within the horizon
    ttc_s: np.ndarray  # (S,)

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "min_ttc_s": self.min_ttc_s if np.isfinite(self.min_ttc_s) else None}


def _boxes_meet(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> np.ndarray:
    return shapely.intersects(polygons(box_corners(*a)), polygons(box_corners(*b)))


def time_to_collision_within_bound(ego: EgoTrace, agents: AgentTrace, collisions: Collisions,
                                   ego_in_one_lane: np.ndarray, ego_in_intersection: np.ndarray,
                                   config: NuplanMetricsConfig = DEFAULT_CONFIG) -> TimeToCollision:
    """Per step, ego and tracks move on at their speed along their heading in ttc_time_step_s steps
    for t in arange(step, horizon, step); the TTC is the first t their boxes intersect. Tracks
    counted: not collided at or before the step, and ahead (< ahead_angle_deg, 30 deg, from the
    ego heading, seen from the rear axle), or not behind (<= 150 deg) where the ego is not in one
    lane (``ego_in_one_lane``) or is in an intersection (``ego_in_intersection``). The ego moves at
    its state's speed (kinematics.ego_speed_mps). TTC is 0 at an at-fault collision step and inf
    where the ego is stopped (speed <= 5e-3 m/s). Score 1 if every step's TTC exceeds
    least_min_ttc_s (the devkit's strict >), else 0."""
    steps = agents.step()
    speed = ego_speed_mps(ego)
    ttc = np.full(ego.steps, np.inf)
    # tracks drop out from the step of their collision on
    order = np.argsort(collisions.track)
    position = np.clip(np.searchsorted(collisions.track[order], agents.track), 0, max(len(order) - 1, 0))
    collided = np.zeros(len(steps), dtype=bool)
    if len(order):
        match = collisions.track[order][position] == agents.track
        collided = match & (collisions.step[order][position] <= steps)
    angle = relative_angle_rad(ego, steps, agents.x, agents.y)
    lateral_counts = ~ego_in_one_lane[steps] | ego_in_intersection[steps]
    counted = ~collided & (speed[steps] > config.ttc_ego_stopped_speed_mps) & (
        (angle < np.deg2rad(config.ahead_angle_deg))
        | (lateral_counts & (angle <= np.deg2rad(config.behind_angle_deg))))
    rows = np.flatnonzero(counted)
    step_s = config.ttc_time_step_s
    times = np.arange(step_s, config.ttc_horizon_s, step_s)
    if len(rows) and len(times):
        s = steps[rows]
        center = ego.center_xy()[s]
        ego_yaw, track_yaw = ego.yaw[s], agents.yaw[rows]
        ego_move = speed[s, None] * step_s * np.column_stack([np.cos(ego_yaw), np.sin(ego_yaw)])
        track_speed = agents.speed_mps()[rows]
        track_move = track_speed[:, None] * step_s * np.column_stack([np.cos(track_yaw), np.sin(track_yaw)])
        track_xy = np.column_stack([agents.x[rows], agents.y[rows]])
        # the devkit's prefilter: boxes stretched over the whole horizon must overlap
        reach = config.ttc_horizon_s / step_s
        ego_swept = center + reach / 2 * ego_move
        track_swept = track_xy + reach / 2 * track_move
        relevant = _boxes_meet(
            (ego_swept[:, 0], ego_swept[:, 1], ego_yaw, EGO_LENGTH_M + reach * np.hypot(*ego_move.T), EGO_WIDTH_M),
            (track_swept[:, 0], track_swept[:, 1], track_yaw,
             agents.length[rows] + reach * np.hypot(*track_move.T), agents.width[rows]))
        r = np.flatnonzero(relevant)
        k = np.arange(1, len(times) + 1)[None, :, None]  # (1, K, 1) steps of projection
        ego_at = (center[r, None, :] + k * ego_move[r, None, :]).reshape(-1, 2)
        track_at = (track_xy[r, None, :] + k * track_move[r, None, :]).reshape(-1, 2)
        meet = _boxes_meet(
            (ego_at[:, 0], ego_at[:, 1], np.repeat(ego_yaw[r], len(times)), EGO_LENGTH_M, EGO_WIDTH_M),
            (track_at[:, 0], track_at[:, 1], np.repeat(track_yaw[r], len(times)),
             np.repeat(agents.length[rows][r], len(times)), np.repeat(agents.width[rows][r], len(times)))
        ).reshape(len(r), len(times))
        hit = meet.any(axis=1)
        first_time = times[meet.argmax(axis=1)]
        np.minimum.at(ttc, s[r][hit], first_time[hit])
    ttc[collisions.step[collisions.at_fault]] = 0.0
    return TimeToCollision(score=float(np.all(ttc > config.least_min_ttc_s)),
                           min_ttc_s=float(ttc.min()) if len(ttc) else float("inf"), ttc_s=ttc)
