"""The nuPlan closed-loop scenario score (docs/nuplan_metrics_aggeregation.md and the
closed_loop_nonreactive_agents_weighted_average aggregator), and every metric of it in one call."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.boxes import ego_corners
from tofg_model.simulation.nuplan_metrics.collisions import Collisions, no_ego_at_fault_collisions
from tofg_model.simulation.nuplan_metrics.comfort import Comfort, ego_is_comfortable
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.drivable_area import DrivableAreaCompliance, drivable_area_compliance
from tofg_model.simulation.nuplan_metrics.driving_direction import (
    DrivingDirectionCompliance,
    driving_direction_compliance,
)
from tofg_model.simulation.nuplan_metrics.lanes import containing_rows, in_one_lane, route_rows
from tofg_model.simulation.nuplan_metrics.progress import (
    MakingProgress,
    ProgressAlongExpertRoute,
    ego_is_making_progress,
    ego_progress_along_expert_route,
)
from tofg_model.simulation.nuplan_metrics.speed_limit import SpeedLimitCompliance, speed_limit_compliance
from tofg_model.simulation.nuplan_metrics.time_to_collision import TimeToCollision, time_to_collision_within_bound
from tofg_model.simulation.nuplan_metrics.trace import AgentTrace, EgoTrace


def scenario_score(no_at_fault_collisions: float, drivable_area: float, driving_direction: float,
                   making_progress: float, time_to_collision: float, progress_ratio: float, speed_limit: float,
                   comfort: float, config: NuplanMetricsConfig = DEFAULT_CONFIG) -> float:
    """The product of the four multipliers times the weighted average (TTC 5, progress 5, speed
    limit 4, comfort 2) of the other metric scores."""
    weights = np.array([config.weight_ttc, config.weight_progress, config.weight_speed_limit, config.weight_comfort])
    scores = np.array([time_to_collision, progress_ratio, speed_limit, comfort])
    average = float(weights @ scores / weights.sum()) if weights.sum() else 0.0
    return no_at_fault_collisions * drivable_area * driving_direction * making_progress * average


@dataclass(frozen=True, eq=False)
class NuplanMetrics:
    score: float
    no_ego_at_fault_collisions: Collisions
    drivable_area_compliance: DrivableAreaCompliance
    driving_direction_compliance: DrivingDirectionCompliance
    ego_is_making_progress: MakingProgress
    time_to_collision_within_bound: TimeToCollision
    ego_progress_along_expert_route: ProgressAlongExpertRoute
    speed_limit_compliance: SpeedLimitCompliance
    ego_is_comfortable: Comfort

    def to_dict(self) -> dict[str, object]:
        """JSON-ready: the score, and each metric's score and values."""
        names = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                 "ego_is_making_progress", "time_to_collision_within_bound", "ego_progress_along_expert_route",
                 "speed_limit_compliance", "ego_is_comfortable")
        return {"score": self.score, **{name: getattr(self, name).to_dict() for name in names}}


def ego_in_intersection(lanes: SceneMap, ego: EgoTrace) -> np.ndarray:
    """(S,) the rear axle inside a lane connector. SceneMap has no intersection layer; connectors
    are what nuPlan's intersections hold, so they stand in for the devkit's INTERSECTION check."""
    point, row = containing_rows(lanes, np.column_stack([ego.x, ego.y]))
    inside = np.zeros(ego.steps, dtype=bool)
    inside[point[lanes.is_connector[row]]] = True
    return inside


def nuplan_metrics(ego: EgoTrace, agents: AgentTrace, expert: EgoTrace, lanes: SceneMap,
                   drivable_area: shapely.Geometry, config: NuplanMetricsConfig = DEFAULT_CONFIG) -> NuplanMetrics:
    """Every closed-loop metric of the ego's drive and the scenario score. ``expert``: the logged
    ego over the same time points (its route defines progress); ``drivable_area``: the map's
    drivable area around the scenario (a union of polygons)."""
    center = ego.center_xy()
    one_lane = in_one_lane(lanes, ego_corners(center, ego.yaw))
    rows = route_rows(lanes, center, ego.yaw)
    collisions = no_ego_at_fault_collisions(ego, agents, one_lane, config)
    drivable = drivable_area_compliance(ego, lanes, rows, drivable_area, config)
    direction = driving_direction_compliance(ego, lanes, rows, config)
    progress = ego_progress_along_expert_route(ego, expert, lanes, config)
    making = ego_is_making_progress(progress, config)
    ttc = time_to_collision_within_bound(ego, agents, collisions, one_lane, ego_in_intersection(lanes, ego), config)
    speed = speed_limit_compliance(ego, lanes, rows, config)
    comfort = ego_is_comfortable(ego, config)
    score = scenario_score(collisions.score, drivable.score, direction.score, making.score, ttc.score,
                           progress.score, speed.score, comfort.score, config)
    return NuplanMetrics(score=score, no_ego_at_fault_collisions=collisions, drivable_area_compliance=drivable,
                         driving_direction_compliance=direction, ego_is_making_progress=making,
                         time_to_collision_within_bound=ttc, ego_progress_along_expert_route=progress,
                         speed_limit_compliance=speed, ego_is_comfortable=comfort)
