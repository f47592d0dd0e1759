"""drivable_area_compliance: the devkit's drivable_area_compliance.py, over arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_model.simulation.nuplan_metrics.boxes import ego_corners
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


@dataclass(frozen=True, eq=False)
class DrivableAreaCompliance:
    score: float
    max_distance_m: float  # the farthest any ego box corner got from the drivable area
    violating_steps: np.ndarray  # (V,) steps with a corner at least the threshold away

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "max_distance_m": self.max_distance_m,
                "violating_steps": self.violating_steps.tolist()}


def drivable_area_compliance(ego: EgoTrace, drivable_area: shapely.Geometry,
                             config: NuplanMetricsConfig = DEFAULT_CONFIG) -> DrivableAreaCompliance:
    """1 unless at some step a corner of the ego box lies drivable_area_max_violation_m or farther
    from the drivable area (the devkit compares with >=; the docs say 'more than'). The devkit also
    counts a corner inside any lane or connector as inside; ``drivable_area`` covers them."""
    corners = ego_corners(ego.center_xy(), ego.yaw)
    distance = shapely.distance(drivable_area, shapely.points(corners.reshape(-1, 2))).reshape(-1, 4).max(axis=1)
    violating = np.flatnonzero(distance >= config.drivable_area_max_violation_m)
    return DrivableAreaCompliance(score=float(len(violating) == 0),
                                  max_distance_m=float(distance.max()) if len(distance) else 0.0,
                                  violating_steps=violating)
