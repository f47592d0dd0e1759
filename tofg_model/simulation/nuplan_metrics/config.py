"""The thresholds of every metric and the score's weights, defaulting to the nuPlan devkit's
closed-loop configuration at release nuplan-devkit-v1.2 (the metric code is unchanged up to master
e924167): nuplan/planning/script/config/common/simulation_metric/**.yaml,
nuplan/planning/script/config/simulation/metric_aggregator/closed_loop_nonreactive_agents_weighted_average.yaml,
and the defaults of the functions the metrics call where no yaml sets a value. Each field names
its source file and line in that release."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class NuplanMetricsConfig:
    # high_level/no_ego_at_fault_collisions_statistics.yaml:8-10
    max_at_fault_vru: int = 0
    max_at_fault_vehicle: int = 0
    max_at_fault_object: int = 1
    # no_ego_at_fault_collisions.py:48 (_get_collision_type): ego speed <= this is stopped
    ego_stopped_speed_mps: float = 5e-2
    # simulation/observation/idm/utils.py:191 (is_track_stopped, called without a threshold from
    # no_ego_at_fault_collisions.py:64): a track's speed <= this is stopped
    track_stopped_speed_mps: float = 5e-2
    behind_angle_deg: float = 150.0  # idm/utils.py:44 (is_agent_behind): angle from the ego heading above this
    # idm/utils.py:33 (is_agent_ahead, called with its default from time_to_collision_within_bound.py:90)
    ahead_angle_deg: float = 30.0
    ego_mass_kg: float = 2000.0  # utils/collision_utils.py:35 (ego_delta_v_collision's defaults)
    agent_mass_kg: float = 2000.0
    # high_level/drivable_area_compliance_statistics.yaml:8
    drivable_area_max_violation_m: float = 0.3
    # high_level/driving_direction_compliance_statistics.yaml:8-10 (docs and code agree)
    driving_direction_compliance_m: float = 2.0
    driving_direction_violation_m: float = 6.0
    driving_direction_horizon_s: float = 1.0
    # ego_progress_along_expert_route: low_level/ego_progress_along_expert_route_statistics.yaml:6
    # and ego_progress_along_expert_route.py:166 both say 2 m (docs/metrics_description.md still
    # says 0.1 m, an older release's value)
    score_progress_threshold_m: float = 2.0
    min_progress_ratio: float = 0.2  # high_level/ego_is_making_progress_statistics.yaml:7
    # high_level/time_to_collision_within_bound_statistics.yaml:8-10 (the docs agree: 3 s)
    ttc_time_step_s: float = 0.1
    ttc_horizon_s: float = 3.0
    least_min_ttc_s: float = 0.95
    ttc_ego_stopped_speed_mps: float = 5e-3  # time_to_collision_within_bound.py:320 (stopped_speed_threshold)
    # high_level/speed_limit_compliance_statistics.yaml:8
    max_overspeed_mps: float = 2.23
    # ego_is_comfortable: low_level/ego_{lon_acceleration,lat_acceleration,yaw_acceleration,yaw_rate,lon_jerk,jerk}
    # _statistics.yaml, line 7 (and 8 for the max lon accel)
    min_lon_accel_mps2: float = -4.05
    max_lon_accel_mps2: float = 2.40
    max_abs_lat_accel_mps2: float = 4.89
    max_abs_yaw_accel_radps2: float = 1.93
    max_abs_yaw_rate_radps: float = 0.95
    max_abs_lon_jerk_mps3: float = 4.13
    max_abs_jerk_mps3: float = 8.37
    # the weighted average's weights: simulation/metric_aggregator/closed_loop_nonreactive_agents_weighted_average.yaml
    weight_ttc: float = 5.0
    weight_progress: float = 5.0
    weight_speed_limit: float = 4.0
    weight_comfort: float = 2.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


DEFAULT_CONFIG = NuplanMetricsConfig()
