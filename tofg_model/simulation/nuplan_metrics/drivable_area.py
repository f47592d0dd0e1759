"""drivable_area_compliance: the devkit's drivable_area_compliance.py (nuplan-devkit-v1.2), over
arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.geometry import expand_ranges
from tofg_model.simulation.nuplan_metrics.boxes import ego_corners
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.lanes import containing_rows
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


@dataclass(frozen=True, eq=False)
class DrivableAreaCompliance:
    score: float
    max_distance_m: float  # the farthest any ego box corner got from the drivable area (informative)
    violating_steps: np.ndarray  # (V,) steps with a corner far from the drivable area, as defined below

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "max_distance_m": self.max_distance_m,
                "violating_steps": self.violating_steps.tolist()}


def centre_objects(lanes: SceneMap, center: np.ndarray, center_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(step, row) pairs of the lanes / connectors the box centre is assigned to: its lane
    (``center_rows``, lanes.route_rows) where a lane holds it, else every connector holding it, as
    the devkit's route_extractor.get_current_route_objects (route_extractor.py:49) returns them."""
    point, row = containing_rows(lanes, center)
    has_lane = np.zeros(len(center), dtype=bool)
    has_lane[point[~lanes.is_connector[row]]] = True
    keep = np.where(has_lane[point], row == center_rows[point], lanes.is_connector[row])
    return point[keep], row[keep]


def drivable_area_compliance(ego: EgoTrace, lanes: SceneMap, center_rows: np.ndarray, drivable_area: shapely.Geometry,
                             config: NuplanMetricsConfig = DEFAULT_CONFIG) -> DrivableAreaCompliance:
    """1 unless at some step a corner of the ego box is far from the drivable area, the devkit's
    rule (drivable_area_compliance.py:46-89): a corner inside any lane or lane connector, or inside
    ``drivable_area``, is in; a corner that is out is forgiven if it lies within the threshold
    (0.3 m, strictly less) of a lane / connector the box centre is in (``centre_objects``), and is
    otherwise far if it lies the threshold or more (``>=``) from the drivable area.
    ``center_rows``: (S,) lanes.route_rows of the box centres."""
    center = ego.center_xy()
    corners = ego_corners(center, ego.yaw).reshape(-1, 2)  # (4 S, 2): corner i of step i // 4
    points = shapely.points(corners)
    distance = shapely.distance(drivable_area, points)
    in_lane = np.zeros(len(corners), dtype=bool)
    in_lane[containing_rows(lanes, corners)[0]] = True
    out = np.flatnonzero(~in_lane & (distance > 0))
    # each out corner against every centre object of its step, all pairs at once
    step, row = centre_objects(lanes, center, center_rows)
    order = np.argsort(step, kind="stable")
    step, row = step[order], row[order]
    starts = np.searchsorted(step, np.arange(ego.steps))
    counts = np.bincount(step, minlength=ego.steps)
    n = counts[out // 4]
    pair = expand_ranges(starts[out // 4], n)
    corner = np.repeat(out, n)
    near_centre = np.zeros(len(corners), dtype=bool)
    close = shapely.distance(lanes.polygon[row[pair]], points[corner]) < config.drivable_area_max_violation_m
    near_centre[corner[close]] = True
    far = np.zeros(len(corners), dtype=bool)
    far[out] = ~near_centre[out] & (distance[out] >= config.drivable_area_max_violation_m)
    violating = np.flatnonzero(far.reshape(-1, 4).any(axis=1))
    return DrivableAreaCompliance(score=float(len(violating) == 0),
                                  max_distance_m=float(distance.max()) if len(distance) else 0.0,
                                  violating_steps=violating)
