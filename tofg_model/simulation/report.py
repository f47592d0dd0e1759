"""What ``tofg-model simulate`` writes: ``simulate.json`` (the whole record: config, per scenario and
planner the metrics, the replans and the driven states), ``simulate.md`` (the paper's Table IV and
the nuPlan closed-loop metrics, one column per planner, means over the scenarios with their
standard deviation) and ``simulate.png`` (one scenario on its map)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.picture import draw_scenario

# (section, row label, key in a run's "table_iv")
TABLE_IV = (
    ("M_L2 (lower is better)", "max", "l2_max_m"), ("", "mean", "l2_mean_m"),
    ("", "max (yaw)", "l2_yaw_max"), ("", "mean (yaw)", "l2_yaw_mean"), ("", "sum (yaw): the paper's formula", "l2_yaw_sum"),
    ("M_dist2goal, m (lower)", "max", "goal_max_m"), ("", "min", "goal_min_m"), ("", "mean", "goal_mean_m"),
    ("M_prog2goal (higher)", "absolute, m", "progress_to_goal_m"), ("", "relative (where the expert gets 5 m nearer)", "progress_to_goal_ratio"),
)
# (row label, path into a run's "nuplan" record: NuplanMetrics.to_dict())
NUPLAN = (
    ("scenario score (higher)", ("score",)),
    ("no at-fault collisions", ("no_ego_at_fault_collisions", "score")),
    ("at-fault collisions with vehicles", ("no_ego_at_fault_collisions", "at_fault", "vehicle")),
    ("drivable-area compliance", ("drivable_area_compliance", "score")),
    ("driving-direction compliance", ("driving_direction_compliance", "score")),
    ("making progress", ("ego_is_making_progress", "score")),
    ("time to collision within bound", ("time_to_collision_within_bound", "score")),
    ("progress along the expert route, ratio", ("ego_progress_along_expert_route", "score")),
    ("speed-limit compliance", ("speed_limit_compliance", "score")),
    ("comfort", ("ego_is_comfortable", "score")),
)
PICTURE_TRAVEL_M = 20.0
ROUTE = (("M_prog2exp (higher)", "total, m", ("ego_progress_along_expert_route", "ego_progress_m")),
         ("", "ratio", ("ego_progress_along_expert_route", "score")))


@dataclass(frozen=True)
class SimulationOutputs:
    json: Path
    markdown: Path
    picture: Path | None  # None without matplotlib


def _finite(values: list[float | None]) -> list[float]:
    """The values that were measured (None is what JSON keeps of NaN)."""
    return [v for v in values if v is not None and math.isfinite(v)]


def _cell(values: list[float | None], digits: int = 3) -> str:
    finite = _finite(values)
    if not finite:
        return "n/a"
    text = f"{np.mean(finite):.{digits}f}"
    return text + (f" ± {np.std(finite):.{digits}f}" if len(finite) > 1 else "")


def _leaf(record: dict, path: tuple[str, ...]) -> float | None:
    for key in path:
        if not isinstance(record, dict) or key not in record:
            return None
        record = record[key]
    return float(record) if isinstance(record, (int, float, bool)) else None


def summary(record: dict) -> dict[str, dict]:
    """Per planner label: scenarios run, means of every metric, replan latency, corrections and
    simulated seconds per wall second."""
    out = {}
    for planner in record["planners"]:
        runs = [run for r in record["results"] if "runs" in r for run in r["runs"] if run["planner"] == planner["spec"]]
        build = np.concatenate([run["replans"]["build_s"] for run in runs]) if runs else np.zeros(0)
        infer = np.concatenate([run["replans"]["inference_s"] for run in runs]) if runs else np.zeros(0)
        out[planner["label"]] = {
            "scenarios": len(runs),
            "table_iv": {key: _mean([run["table_iv"][key] for run in runs]) for _, _, key in TABLE_IV},
            "nuplan": {label: _mean([_leaf(run["nuplan"], path) for run in runs]) for label, path in NUPLAN},
            "route_progress_m": _mean([_leaf(run["nuplan"], ROUTE[0][2]) for run in runs]),
            "replan_latency_s": {"build": _stats(build), "inference": _stats(infer), "total": _stats(build + infer)},
            "corrections_per_scenario": _mean([run["corrections"] for run in runs]),
            "stops_per_scenario": _mean([run["stops"] for run in runs]),
            "simulated_s_per_wall_s": (sum(run["simulated_s"] for run in runs) / sum(run["wall_s"] for run in runs)
                                       if runs else None),
        }
    return out


def _mean(values: list[float | None]) -> float | None:
    finite = _finite(values)
    return float(np.mean(finite)) if finite else None


def _stats(seconds: np.ndarray) -> dict[str, float | None]:
    if len(seconds) == 0:
        return {"mean": None, "p50": None, "p95": None}
    return {"mean": float(np.mean(seconds)), "p50": float(np.median(seconds)), "p95": float(np.percentile(seconds, 95))}


def markdown(record: dict) -> str:
    """``simulate.md``: Table IV and the nuPlan metrics, a column per planner."""
    planners = record["planners"]
    ok = [r for r in record["results"] if "runs" in r]
    failed = [r for r in record["results"] if "failed" in r]
    c = record["config"]

    def runs_of(spec: str) -> list[dict]:
        return [run for r in ok for run in r["runs"] if run["planner"] == spec]

    header = "| metric | | " + " | ".join(p["label"] for p in planners) + " |"
    rule = "|---|---|" + "---:|" * len(planners)
    lines = [
        "# Closed-loop planning (the paper's Table IV)", "",
        f"{len(ok)} scenarios of the {record['split']} split of `{record['scenarios']}`"
        + (f" ({c['num']} asked for: only {len(record['results'])} non-overlapping drives fit in its logs)"
           if len(record["results"]) < c["num"] else "") + f", {c['duration_s']:g} s each, "
        f"the ego state every {c['step_s']:g} s, a replan every {c['replan_s']:g} s, perfect tracking, agents "
        f"replayed from the log (non-reactive); auto-correction {'on' if c['correction']['enabled'] else 'off'}. "
        "Means over the scenarios ± their standard deviation.", ""]
    if failed:
        lines += [f"{len(failed)} drawn scenarios could not run: " +
                  "; ".join(f"`{r['scenario']}` ({r['failed']})" for r in failed), ""]
    lines += ["## Table IV", "", header, rule]
    for section, label, key in TABLE_IV:
        lines.append(f"| {section} | {label} | " +
                     " | ".join(_cell([run["table_iv"][key] for run in runs_of(p["spec"])]) for p in planners) + " |")
    for section, label, path in ROUTE:
        lines.append(f"| {section} | {label} | " +
                     " | ".join(_cell([_leaf(run["nuplan"], path) for run in runs_of(p["spec"])]) for p in planners)
                     + " |")
    lines.append("| inference time per replan, s | build + model, mean | " + " | ".join(
        _cell([np.mean(np.add(run["replans"]["build_s"], run["replans"]["inference_s"])) for run in runs_of(p["spec"])],
              4) for p in planners) + " |")
    lines.append("| auto-corrections per scenario | fired (stops) | " + " | ".join(
        f"{_cell([run['corrections'] for run in runs_of(p['spec'])], 2)} "
        f"({_cell([run['stops'] for run in runs_of(p['spec'])], 2)})" for p in planners) + " |")
    lines.append("| | for an agent / for the road | " + " | ".join(
        " / ".join(_cell([sum(part in r for r in run["replans"]["reason"]) for run in runs_of(p["spec"])], 2)
                   for part in ("agent", "road")) for p in planners) + " |")
    lines += ["", "## nuPlan closed-loop metrics (the devkit's definitions and thresholds)", "",
              "Each scenario's score is the product of the multipliers (collisions, drivable area, direction, "
              "progress) times the weighted average (TTC 5, progress 5, speed limit 4, comfort 2).", "",
              "| metric | " + " | ".join(p["label"] for p in planners) + " |", "|---|" + "---:|" * len(planners)]
    for label, path in NUPLAN:
        lines.append(f"| {label} | " + " | ".join(_cell([_leaf(run["nuplan"], path) for run in runs_of(p["spec"])])
                                                  for p in planners) + " |")
    lines += ["", "## Speed", "", "| planner | TOFG / inputs rebuild, s (p50) | inference, s (p50) | "
              "replan, s (mean / p95) | simulated s per wall s |", "|---|---:|---:|---:|---:|"]
    for label, s in summary(record).items():
        lat = s["replan_latency_s"]
        lines.append(f"| {label} | {_num(lat['build']['p50'], 4)} | {_num(lat['inference']['p50'], 4)} | "
                     f"{_num(lat['total']['mean'], 4)} / {_num(lat['total']['p95'], 4)} | "
                     f"{_num(s['simulated_s_per_wall_s'], 1)} |")
    lines += ["", f"Each scenario ran with {c['threads']} torch thread(s), whatever the number of workers.", ""]
    return "\n".join(lines)


def _travel_m(expert: dict) -> float:
    return float(np.hypot(expert["x"][-1] - expert["x"][0], expert["y"][-1] - expert["y"][0]))


def _num(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def write_outputs(record: dict, out: Path, maps: MapStore) -> SimulationOutputs:
    """Write simulate.json, simulate.md and simulate.png (the first scenario that ran in which the
    expert drives at least ``PICTURE_TRAVEL_M``) to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = {**record, "summary": summary(record)}
    json_path, md_path = out / "simulate.json", out / "simulate.md"
    write_text_atomic(json_path, json_text(data, indent=1) + "\n")
    write_text_atomic(md_path, markdown(record))
    picture = None
    ran = [r for r in record["results"] if "runs" in r]
    # the first drive in which the expert goes somewhere (one that waits at a light shows little)
    first = next((r for r in ran if _travel_m(r["expert"]) >= PICTURE_TRAVEL_M), ran[0] if ran else None)
    if first is not None:
        labels = {p["spec"]: p["label"] for p in record["planners"]}
        path = out / "simulate.png"
        if draw_scenario(first, labels, maps.lanes(first["location"]), maps.drivable(first["location"]), path):
            picture = path
    return SimulationOutputs(json_path, md_path, picture)


def summaries_by_model(records: list[dict]) -> dict[str, list[dict]]:
    """Per planner name (a checkpoint's model, without its run folder), its ``summary`` in each of
    ``records``: runs that differ only in the training seed of their checkpoints."""
    by_name: dict[str, list[dict]] = {}
    for record in records:
        for label, s in summary(record).items():
            by_name.setdefault(label.split(" (")[0], []).append(s)
    return by_name


def across_seeds(records: list[dict]) -> str:
    """Table IV over several runs that differ only in the training seed of their checkpoints: per
    planner (a checkpoint's model name), the mean over the runs of each run's mean over scenarios,
    ± the standard deviation over the runs (the reference planners are the same in every run)."""
    by_name = summaries_by_model(records)
    names = list(by_name)
    rows: list[tuple[str, str, Callable[[dict], float | None]]] = [
        (section, label, lambda s, key=key: s["table_iv"][key]) for section, label, key in TABLE_IV]
    rows += [("M_prog2exp (higher)", "total, m", lambda s: s["route_progress_m"]),
             ("", "ratio", lambda s: s["nuplan"]["progress along the expert route, ratio"]),
             ("inference time per replan, s", "rebuild + model, mean", lambda s: s["replan_latency_s"]["total"]["mean"]),
             ("auto-corrections per scenario", "fired", lambda s: s["corrections_per_scenario"]),
             ("nuPlan scenario score (higher)", "mean", lambda s: s["nuplan"]["scenario score (higher)"])]
    lines = [f"| metric | | {' | '.join(names)} |", "|---|---|" + "---:|" * len(names)]
    for section, label, value in rows:
        cells = [_cell([value(s) for s in by_name[name]], 4 if "time" in section else 3) for name in names]
        lines.append(f"| {section} | {label} | {' | '.join(cells)} |")
    return "\n".join(lines)
