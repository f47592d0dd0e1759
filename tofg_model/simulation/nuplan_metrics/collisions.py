"""no_ego_at_fault_collisions: the devkit's no_ego_at_fault_collisions.py, over arrays."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import shapely

from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_WIDTH_M
from tofg_model.simulation.nuplan_metrics.boxes import box_corners, ego_corners, polygons
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.kinematics import ego_speed_mps
from tofg_model.simulation.nuplan_metrics.trace import VRU_CATEGORIES, AgentTrace, EgoTrace


class CollisionType(IntEnum):
    """collision_utils.CollisionType."""

    STOPPED_EGO = 0
    STOPPED_TRACK = 1
    ACTIVE_FRONT = 2
    ACTIVE_REAR = 3
    ACTIVE_LATERAL = 4


def collision_group(category: np.ndarray) -> np.ndarray:
    """'vru' (pedestrian, bicycle), 'vehicle', or 'object' (every other category)."""
    return np.where(np.isin(category, VRU_CATEGORIES), "vru", np.where(category == "vehicle", "vehicle", "object"))


@dataclass(frozen=True, eq=False)
class Collisions:
    """One row per collided track, at the first step its box intersects the ego's."""

    score: float
    step: np.ndarray  # (C,) int64
    track: np.ndarray  # (C,) int64
    category: np.ndarray  # (C,) str
    kind: np.ndarray  # (C,) CollisionType values
    at_fault: np.ndarray  # (C,) bool
    energy_mps: np.ndarray  # (C,) ego delta-v

    def at_fault_count(self, group: str) -> int:
        return int(np.sum(self.at_fault & (collision_group(self.category) == group)))

    def to_dict(self) -> dict[str, object]:
        return {
            "score": self.score,
            "at_fault": {g: self.at_fault_count(g) for g in ("vru", "vehicle", "object")},
            "collisions": [
                {"step": int(s), "track": int(t), "category": str(c), "type": CollisionType(int(k)).name,
                 "at_fault": bool(f), "energy_mps": float(e)}
                for s, t, c, k, f, e in zip(self.step, self.track, self.category, self.kind, self.at_fault,
                                            self.energy_mps)
            ],
        }


def relative_angle_rad(ego: EgoTrace, steps: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Angle between the ego's heading and the direction from its rear axle to (x, y) at ``steps``
    (idm/utils.get_agent_relative_angle)."""
    dx, dy = x - ego.x[steps], y - ego.y[steps]
    cos = (np.cos(ego.yaw[steps]) * dx + np.sin(ego.yaw[steps]) * dy) / np.maximum(np.hypot(dx, dy), 1e-12)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def find_collisions(ego: EgoTrace, agents: AgentTrace) -> np.ndarray:
    """Box rows of each track's first intersection with the ego box, ordered by step."""
    steps = agents.step()
    center = ego.center_xy()
    # candidates: centres closer than the two half-diagonals; the rest cannot touch
    reach = np.hypot(EGO_LENGTH_M, EGO_WIDTH_M) / 2 + np.hypot(agents.length, agents.width) / 2
    near = np.flatnonzero(np.hypot(agents.x - center[steps, 0], agents.y - center[steps, 1]) <= reach)
    ego_polygons = polygons(ego_corners(center, ego.yaw))
    agent_polygons = polygons(box_corners(agents.x[near], agents.y[near], agents.yaw[near],
                                          agents.length[near], agents.width[near]))
    hits = near[shapely.intersects(ego_polygons[steps[near]], agent_polygons)]
    # a track counts once, at its first step: collided tracks are dropped from later steps
    order = hits[np.lexsort((steps[hits], agents.track[hits]))]
    first = order[np.unique(agents.track[order], return_index=True)[1]]
    return first[np.argsort(steps[first], kind="stable")]


def no_ego_at_fault_collisions(ego: EgoTrace, agents: AgentTrace, ego_in_one_lane: np.ndarray,
                               config: NuplanMetricsConfig = DEFAULT_CONFIG) -> Collisions:
    """Collisions, their type, fault and energy, and the multiplier: the product over the VRU,
    vehicle and object groups of max(0, 1 - at_fault / (allowed + 1)), i.e. 0 for any at-fault
    collision with a VRU or vehicle or two with objects, 0.5 for exactly one with an object.

    ``ego_in_one_lane``: (S,) lanes.in_one_lane of the ego's corners."""
    rows = find_collisions(ego, agents)
    steps = agents.step()[rows]
    ego_speed = ego_speed_mps(ego)[steps]
    track_speed = agents.speed_mps()[rows]
    corners = ego_corners(ego.center_xy()[steps], ego.yaw[steps])
    track_polygons = polygons(box_corners(agents.x[rows], agents.y[rows], agents.yaw[rows], agents.length[rows],
                                          agents.width[rows]))
    front_bumper = shapely.linestrings(corners[:, [0, 3]])
    behind = relative_angle_rad(ego, steps, agents.x[rows], agents.y[rows]) > np.deg2rad(config.behind_angle_deg)
    # the devkit's precedence: stopped ego, stopped track, rear, front bumper, else lateral
    kind = np.select(
        [ego_speed <= config.ego_stopped_speed_mps,
         track_speed <= config.track_stopped_speed_mps,  # static objects have speed 0: always stopped
         behind,
         shapely.intersects(front_bumper, track_polygons)],
        [CollisionType.STOPPED_EGO, CollisionType.STOPPED_TRACK, CollisionType.ACTIVE_REAR,
         CollisionType.ACTIVE_FRONT],
        CollisionType.ACTIVE_LATERAL).astype(np.int64)
    at_fault = np.isin(kind, [CollisionType.STOPPED_TRACK, CollisionType.ACTIVE_FRONT]) | (
        (kind == CollisionType.ACTIVE_LATERAL) & ~ego_in_one_lane[steps])
    # ego delta-v (collision_utils.ego_delta_v_collision): the mass ratio times the magnitude of the
    # velocity difference, by the law of cosines over the ego's rear-axle and the track's box heading
    closing = np.sqrt(np.maximum(ego_speed**2 + track_speed**2
                                 - 2 * ego_speed * track_speed * np.cos(ego.yaw[steps] - agents.yaw[rows]), 0.0))
    energy = config.agent_mass_kg / (config.agent_mass_kg + config.ego_mass_kg) * closing
    group = collision_group(agents.category[rows])
    score = 1.0
    for name, allowed in (("vru", config.max_at_fault_vru), ("vehicle", config.max_at_fault_vehicle),
                          ("object", config.max_at_fault_object)):
        score *= max(0.0, 1.0 - np.sum(at_fault & (group == name)) / (allowed + 1))
    return Collisions(score=float(score), step=steps, track=agents.track[rows], category=agents.category[rows],
                      kind=kind, at_fault=at_fault, energy_mps=energy)
