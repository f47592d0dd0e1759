"""ego_progress_along_expert_route and ego_is_making_progress: the devkit's
ego_progress_along_expert_route.py (PerFrameProgressAlongRouteComputer) and
ego_is_making_progress.py, over arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from tofg_data.scenes.scene_map import SceneMap
from tofg_model.simulation.nuplan_metrics.config import DEFAULT_CONFIG, NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.lanes import route_rows
from tofg_model.simulation.nuplan_metrics.trace import EgoTrace


def expert_route(lanes: SceneMap, expert: EgoTrace) -> tuple[np.ndarray, np.ndarray]:
    """(rows, roadblock polygons) of the expert's route: each expert centre assigned to its lane /
    connector (lanes.route_rows), poses off the lanes dropped, consecutive repeats removed
    (get_route_simplified), then one entry per change of roadblock. Roadblocks are keyed by
    (roadblock_id, is_connector) as lane groups and lane group connectors number separately."""
    rows = route_rows(lanes, expert.center_xy(), expert.yaw)
    rows = rows[rows >= 0]
    key = lanes.roadblock_id[rows] * 2 + lanes.is_connector[rows]
    first = np.r_[True, key[1:] != key[:-1]] if len(rows) else np.zeros(0, dtype=bool)
    rows, key = rows[first], key[first]
    lane_key = lanes.roadblock_id * 2 + lanes.is_connector
    blocks = np.array([shapely.union_all(lanes.polygon[lane_key == k]) for k in key], dtype=object)
    return rows, blocks


def progress_along_route(lanes: SceneMap, rows: np.ndarray, blocks: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(S,) per-step progress (m) of the centres ``xy`` along the route's baselines.

    The devkit's rule: inside the current roadblock, the change of the distance along its baseline;
    on leaving it, the first later route roadblock containing the pose becomes current and the step
    gains the rest of the old baseline, the distance into the new one (from where the old baseline
    ends) and each skipped roadblock's stretch between its neighbours' baselines; a pose in no later
    route roadblock gains 0 and keeps the current one. So a detour through roadblocks off the route
    (another connector of the intersection) counts 0 while on it and is credited on rejoining."""
    steps, k = len(xy), len(rows)
    progress = np.zeros(steps)
    if steps == 0 or k == 0:
        return progress
    baseline = lanes.centerline[rows]
    length = shapely.length(baseline)
    points = shapely.points(xy)
    inside = shapely.intersects(blocks[None, :], points[:, None])  # (S, K)
    along = shapely.line_locate_point(baseline[None, :], points[:, None])  # (S, K)
    start = shapely.get_point(baseline, 0)
    end = shapely.get_point(baseline, -1)
    end_on = shapely.line_locate_point(baseline[None, :], end[:, None])  # (K from, K onto)
    skipped = np.zeros(k)  # a skipped roadblock's stretch from its predecessor's end to its successor's start
    if k > 2:
        middle = np.arange(1, k - 1)
        skipped[middle] = (shapely.line_locate_point(baseline[middle], start[middle + 1])
                           - shapely.line_locate_point(baseline[middle], end[middle - 1]))
    # the current roadblock is state carried from step to step, so this pass is sequential; every
    # geometric quantity it reads was computed above in bulk
    current, previous = 0, along[0, 0]
    for s in range(1, steps):
        if inside[s, current]:
            progress[s] = along[s, current] - previous
            previous = along[s, current]
            continue
        later = np.flatnonzero(inside[s, current + 1:])
        if len(later) == 0:
            continue
        entered = current + 1 + later[0]
        progress[s] = (length[current] - previous + along[s, entered] - end_on[current, entered]
                       + skipped[current + 1:entered].sum())
        current, previous = entered, along[s, entered]
    return progress


@dataclass(frozen=True, eq=False)
class ProgressAlongExpertRoute:
    score: float  # the ratio, the weighted-average term
    ego_progress_m: float  # overall ego progress along the expert route
    expert_progress_m: float
    expert_has_route: bool
    ego_progress_per_step_m: np.ndarray

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "ego_progress_m": self.ego_progress_m,
                "expert_progress_m": self.expert_progress_m, "expert_has_route": self.expert_has_route}


def ego_progress_along_expert_route(ego: EgoTrace, expert: EgoTrace, lanes: SceneMap,
                                    config: NuplanMetricsConfig = DEFAULT_CONFIG) -> ProgressAlongExpertRoute:
    """Ratio min(1, max(ego, t) / max(expert, t)) of the overall progress along the expert's route,
    t = score_progress_threshold_m; 0 if the ego's overall progress is below -t; 1 (with both
    progresses 0) where no lane or connector could be assigned to the expert (car parks)."""
    rows, blocks = expert_route(lanes, expert)
    if len(rows) == 0:
        return ProgressAlongExpertRoute(score=1.0, ego_progress_m=0.0, expert_progress_m=0.0, expert_has_route=False,
                                        ego_progress_per_step_m=np.zeros(ego.steps))
    ego_steps = progress_along_route(lanes, rows, blocks, ego.center_xy())
    ego_total = float(ego_steps.sum())
    expert_total = float(progress_along_route(lanes, rows, blocks, expert.center_xy()).sum())
    threshold = config.score_progress_threshold_m
    if ego_total < -threshold:
        ratio = 0.0
    else:
        ratio = min(1.0, max(ego_total, threshold) / max(expert_total, threshold))
    return ProgressAlongExpertRoute(score=ratio, ego_progress_m=ego_total, expert_progress_m=expert_total,
                                    expert_has_route=True, ego_progress_per_step_m=ego_steps)


@dataclass(frozen=True)
class MakingProgress:
    score: float
    ratio: float

    def to_dict(self) -> dict[str, object]:
        return {"score": self.score, "ratio": self.ratio}


def ego_is_making_progress(progress: ProgressAlongExpertRoute,
                           config: NuplanMetricsConfig = DEFAULT_CONFIG) -> MakingProgress:
    """1 if the progress ratio is at least min_progress_ratio (the devkit's >=; the docs say
    'more than'), else 0."""
    return MakingProgress(score=float(progress.score >= config.min_progress_ratio), ratio=progress.score)
