"""nuPlan's closed-loop metrics and scenario score (devkit docs/metrics_description.md and
docs/nuplan_metrics_aggeregation.md) as pure functions over arrays; see README.md in this folder."""

from tofg_model.simulation.nuplan_metrics.config import NuplanMetricsConfig
from tofg_model.simulation.nuplan_metrics.score import NuplanMetrics, nuplan_metrics, scenario_score
from tofg_model.simulation.nuplan_metrics.trace import AgentTrace, EgoTrace

__all__ = ["AgentTrace", "EgoTrace", "NuplanMetrics", "NuplanMetricsConfig", "nuplan_metrics", "scenario_score"]
