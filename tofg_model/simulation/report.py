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
from tofg_data.mining.departures import DepartureConfig
from tofg_model.simulation.heading_drift import MOVING_MPS, STRETCHES_S
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.picture import draw_scenario

# (section, row label, key in a run's "table_iv")
TABLE_IV = (
    ("M_L2 (lower is better)", "max", "l2_max_m"), ("", "mean", "l2_mean_m"),
    ("", "max (yaw)", "l2_yaw_max"), ("", "mean (yaw)", "l2_yaw_mean"), ("", "sum (yaw): the paper's formula", "l2_yaw_sum"),
    ("M_dist2goal, m (lower)", "max", "goal_max_m"), ("", "min", "goal_min_m"), ("", "mean", "goal_mean_m"),
    ("M_prog2goal (higher)", "absolute, m", "progress_to_goal_m"),
    ("", "relative: max(0.1, ego) / max(0.1, expert)", "progress_to_goal_ratio"),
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
SLOW_MPS = 0.5  # an ego slower than this at an at-fault collision was creeping, not driving into it
ROUTE = (("M_prog2exp (higher)", "total, m", ("ego_progress_along_expert_route", "ego_progress_m")),
         ("", "ratio", ("ego_progress_along_expert_route", "score")))
STANDING_MPS = DepartureConfig().standing_mps  # an ego slower than this at the start stands, as at a mined stop
DRIVES_OFF_M = 5.0  # from a stop, an expert that ends farther than this from where it stood drove off
START_GROUPS = ("moving", "standing, the expert drives off", "standing, the expert stays")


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
    """Per planner label: scenarios run, means of every metric (``drive_std``: their standard
    deviation over the drives), replan latency, corrections (per reason) and simulated seconds per
    wall second."""
    out = {}
    for planner in record["planners"]:
        runs = [run for r in record["results"] if "runs" in r for run in r["runs"] if run["planner"] == planner["spec"]]
        build = np.concatenate([run["replans"]["build_s"] for run in runs]) if runs else np.zeros(0)
        infer = np.concatenate([run["replans"]["inference_s"] for run in runs]) if runs else np.zeros(0)
        table_iv = {key: [run["table_iv"][key] for run in runs] for _, _, key in TABLE_IV}
        nuplan = {label: [_leaf(run["nuplan"], path) for run in runs] for label, path in NUPLAN}
        route_m = [_leaf(run["nuplan"], ROUTE[0][2]) for run in runs]
        out[planner["label"]] = {
            "scenarios": len(runs),
            "table_iv": {key: _mean(values) for key, values in table_iv.items()},
            "nuplan": {label: _mean(values) for label, values in nuplan.items()},
            "route_progress_m": _mean(route_m),
            "drive_std": {**{key: _std(values) for key, values in table_iv.items()},
                          **{label: _std(values) for label, values in nuplan.items()},
                          "route_progress_m": _std(route_m)},
            "replan_latency_s": {"build": _stats(build), "inference": _stats(infer), "total": _stats(build + infer)},
            "corrections_per_scenario": _mean([run["corrections"] for run in runs]),
            "corrections_per_scenario_by_reason": {
                part: _mean([sum(part in r for r in run["replans"]["reason"]) for run in runs])
                for part in ("agent", "road")},
            "stops_per_scenario": _mean([run["stops"] for run in runs]),
            "simulated_s_per_wall_s": (sum(run["simulated_s"] for run in runs) / sum(run["wall_s"] for run in runs)
                                       if runs else None),
        }
    return out


def _mean(values: list[float | None]) -> float | None:
    finite = _finite(values)
    return float(np.mean(finite)) if finite else None


def _std(values: list[float | None]) -> float | None:
    finite = _finite(values)
    return float(np.std(finite)) if finite else None


def _rolled_out(config: dict) -> bool:
    """Whether a record's learned planners rolled their plans out through the bicycle (a record
    from before the option did not)."""
    return config.get("plan_rollout", "none") == "bicycle"


def controller_text(config: dict) -> str:
    """How the run's ego followed its plans (a record from before the option followed them perfectly),
    and whether the learned planners rolled their plans out through the bicycle first."""
    text = ("perfect tracking" if config.get("controller", "perfect") == "perfect"
            else "the ego driven by nuPlan's LQR tracker and kinematic bicycle (the expert replays the log)")
    if _rolled_out(config):
        text += ", the learned planners handing over their plans as the tracker and bicycle drive them"
    return text


def correction_mode(config: dict) -> str:
    """The auto-correction's mode of a record's config ("causal", "oracle" or "off"); records
    written before the mode existed had only ``enabled``, and their correction was the oracle."""
    correction = config["correction"]
    return correction.get("mode") or ("oracle" if correction.get("enabled") else "off")


def time_row_label(record: dict) -> str:
    """What the inference-time row measures, and on what: per replan, the CPU rebuild of the inputs
    (TOFG, agent histories, lane graph) plus the model's forward pass, and the plan's roll-out
    through the bicycle where the run made one (the planner times it with the model)."""
    rollout = " + bicycle roll-out" if _rolled_out(record.get("config", {})) else ""
    return f"CPU rebuild + model inference{rollout} per replan, s ({record.get('hardware', 'hardware not recorded')})"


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
    goals = [r.get("goal", {}).get("kind", "end-of-drive") for r in ok]
    fallback = sum(kind.startswith("end-of-drive (") for kind in goals)
    goal_text = ("the scene's mission goal" if c.get("goal", "end-of-drive") == "mission"
                 else "the expert's state at the end of the drive") + (
        f" ({fallback} scenes without a mission goal: the end of the drive)" if fallback else "")
    lines = [
        "# Closed-loop planning (the paper's Table IV)", "",
        f"{len(ok)} scenarios of the {record['split']} split of `{record['scenarios']}`"
        + (f" ({c['num']} asked for: only {len(record['results'])} non-overlapping drives fit in its logs)"
           if len(record["results"]) < c["num"] else "") + f", {c['duration_s']:g} s each, "
        f"the ego state every {c['step_s']:g} s, a replan every {c['replan_s']:g} s, {controller_text(c)}, agents "
        f"replayed from the log (non-reactive); auto-correction {correction_mode(c)}; Table IV's goal: {goal_text}; "
        "errors at the box centre. Means over the scenarios ± their standard deviation over the drives (one run: "
        "no seed spread here).", ""]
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
    lines.append(f"| {time_row_label(record)} | mean | " + " | ".join(
        _cell([np.mean(np.add(run["replans"]["build_s"], run["replans"]["inference_s"])) for run in runs_of(p["spec"])],
              4) for p in planners) + " |")
    lines.append("| auto-corrections per scenario | fired (stops) | " + " | ".join(
        f"{_cell([run['corrections'] for run in runs_of(p['spec'])], 2)} "
        f"({_cell([run['stops'] for run in runs_of(p['spec'])], 2)})" for p in planners) + " |")
    lines.append("| | for an agent / for the road | " + " | ".join(
        " / ".join(_cell([sum(part in r for r in run["replans"]["reason"]) for run in runs_of(p["spec"])], 2)
                   for part in ("agent", "road")) for p in planners) + " |")
    lines += ["", "## nuPlan closed-loop metrics (nuplan-devkit v1.2's definitions and thresholds, with the "
              "departures listed in tofg_model/simulation/nuplan_metrics/README.md)", "",
              "Each scenario's score is the product of the multipliers (collisions, drivable area, direction, "
              "progress) times the weighted average (TTC 5, progress 5, speed limit 4, comfort 2).", "",
              "| metric | " + " | ".join(p["label"] for p in planners) + " |", "|---|" + "---:|" * len(planners)]
    for label, path in NUPLAN:
        lines.append(f"| {label} | " + " | ".join(_cell([_leaf(run["nuplan"], path) for run in runs_of(p["spec"])])
                                                  for p in planners) + " |")
    losses = {p["label"]: score_losses(runs_of(p["spec"])) for p in planners}
    lines += ["", "## Where the score is lost", "",
              "Drives in which a multiplier is below 1 (the whole score or, for the direction, half of it); a drive "
              "may count under several.", "",
              "| drives | " + " | ".join(losses) + " |", "|---|" + "---:|" * len(planners)]
    for key in next(iter(losses.values()), {}):
        lines.append(f"| {key} | " + " | ".join(str(counts[key]) for counts in losses.values()) + " |")
    lines += heading_lines(planners, runs_of)
    groups = [start_group(r) for r in ok]
    if all(groups):
        lines += ["", "## By how the drive starts", "",
                  f"The ego at the start moving, or standing (below {STANDING_MPS:g} m/s) and the expert then "
                  f"driving off (more than {DRIVES_OFF_M:g} m) or staying. Per planner: nuPlan score / progress "
                  "along the expert route / auto-corrections, means over the group's drives. A planner that "
                  "cannot leave a stop loses the drives in the middle row.", "",
                  "| start | drives | " + " | ".join(p["label"] for p in planners) + " |",
                  "|---|---:|" + "---:|" * len(planners)]
        for group in START_GROUPS:
            drives = [r for r, g in zip(ok, groups) if g == group]
            cells = []
            for p in planners:
                runs = [run for r in drives for run in r["runs"] if run["planner"] == p["spec"]]
                cells.append(" / ".join((_num(_mean([run["nuplan"]["score"] for run in runs]), 3),
                                         _num(_mean([_leaf(run["nuplan"], ROUTE[1][2]) for run in runs]), 3),
                                         _num(_mean([run["corrections"] for run in runs]), 1))))
            lines.append(f"| {group} | {len(drives)} | " + " | ".join(cells) + " |")
    lines += ["", "## Speed", "", "| planner | TOFG / inputs rebuild, s (p50) | inference, s (p50) | "
              "replan, s (mean / p95) | simulated s per wall s |", "|---|---:|---:|---:|---:|"]
    for label, s in summary(record).items():
        lat = s["replan_latency_s"]
        lines.append(f"| {label} | {_num(lat['build']['p50'], 4)} | {_num(lat['inference']['p50'], 4)} | "
                     f"{_num(lat['total']['mean'], 4)} / {_num(lat['total']['p95'], 4)} | "
                     f"{_num(s['simulated_s_per_wall_s'], 1)} |")
    lines += ["", f"Each scenario ran with {c['threads']} torch thread(s), whatever the number of workers.", ""]
    return "\n".join(lines)


def heading_lines(planners: list[dict], runs_of: Callable[[str], list[dict]]) -> list[str]:
    """simulate.md's heading-drift section (heading_drift.py), or nothing for a record without it."""
    if not any("heading" in run for p in planners for run in runs_of(p["spec"])):
        return []
    bounds = [f"{lo:g}-{hi:g} s" for lo, hi in zip(STRETCHES_S[:-1], STRETCHES_S[1:])] + [f"from {STRETCHES_S[-1]:g} s"]
    rows = [("the direction of motion", lambda h: h["vs_motion_deg"])] + [
        (f"its lane, {bound}", lambda h, i=i: h["vs_lane_deg"][i]) for i, bound in enumerate(bounds)]
    lines = ["", "## Heading drift", "",
             f"Per drive, over its states moving faster than {MOVING_MPS:g} m/s: the median angle (degrees) between "
             "the heading and the direction the rear axle moved (about 0 for a vehicle; a plan placed exactly need "
             "not keep to it), and between the heading and its lane's direction over each stretch of the drive (one "
             "that grows is a drive turning off its lanes). Means over the drives ± their standard deviation.", "",
             "| heading off | " + " | ".join(p["label"] for p in planners) + " |", "|---|" + "---:|" * len(planners)]
    for label, value in rows:
        lines.append(f"| {label} | " + " | ".join(
            _cell([value(run["heading"]) for run in runs_of(p["spec"]) if "heading" in run], 2) for p in planners)
            + " |")
    return lines


def score_losses(runs: list[dict]) -> dict[str, int]:
    """How many of a planner's ``runs`` lost their score to each multiplier, and to what behind it:
    an at-fault collision (and of those, how many with the ego below ``SLOW_MPS`` at the first
    one), the drivable area, the driving direction (a half or the whole score), no progress; and
    how many drives the auto-correction stopped at least once."""
    def below(run: dict, metric: str) -> bool:
        score = _leaf(run["nuplan"], (metric, "score"))
        return score is not None and score < 1.0

    def slow_collision(run: dict) -> bool:
        at_fault = [c for c in run["nuplan"].get("no_ego_at_fault_collisions", {}).get("collisions", [])
                    if c["at_fault"]]
        return bool(at_fault) and run["ego"]["speed_mps"][at_fault[0]["step"]] < SLOW_MPS

    return {"drives run": len(runs), "score below 1 (any metric)": sum(run["nuplan"]["score"] < 1.0 for run in runs),
            "at-fault collision": sum(below(run, "no_ego_at_fault_collisions") for run in runs),
            f"of which the ego below {SLOW_MPS:g} m/s": sum(slow_collision(run) for run in runs),
            "off the drivable area": sum(below(run, "drivable_area_compliance") for run in runs),
            "against the driving direction": sum(below(run, "driving_direction_compliance") for run in runs),
            "not making progress": sum(below(run, "ego_is_making_progress") for run in runs),
            "stopped by the auto-correction": sum(run["stops"] > 0 for run in runs)}


def start_group(scenario: dict) -> str | None:
    """Which of ``START_GROUPS`` a scenario's drive is in: the logged ego's speed at the start
    (every run starts from it) and how far the expert ends from where it started; None for a
    record without the driven states."""
    runs, expert = scenario.get("runs") or [{}], scenario.get("expert")
    speeds = runs[0].get("ego", {}).get("speed_mps")
    if not speeds or not expert:
        return None
    if speeds[0] >= STANDING_MPS:
        return START_GROUPS[0]
    return START_GROUPS[1] if _travel_m(expert) > DRIVES_OFF_M else START_GROUPS[2]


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
    ± the standard deviation over the runs (the seed spread: 0 for the reference planners, the
    same in every run), and in brackets the standard deviation over the drives (each run's,
    averaged over the runs): how much one drive's number varies around the mean."""
    by_name = summaries_by_model(records)
    names = list(by_name)
    Row = tuple[str, str, Callable[[dict], float | None], Callable[[dict], float | None] | None]
    rows: list[Row] = [(section, label, lambda s, key=key: s["table_iv"][key],
                        lambda s, key=key: s.get("drive_std", {}).get(key)) for section, label, key in TABLE_IV]
    route = "progress along the expert route, ratio"
    score = "scenario score (higher)"
    rows += [("M_prog2exp (higher)", "total, m", lambda s: s["route_progress_m"],
              lambda s: s.get("drive_std", {}).get("route_progress_m")),
             ("", "ratio", lambda s: s["nuplan"][route], lambda s: s.get("drive_std", {}).get(route)),
             (time_row_label(records[0]), "mean", lambda s: s["replan_latency_s"]["total"]["mean"], None),
             ("auto-corrections per scenario", "fired", lambda s: s["corrections_per_scenario"], None),
             ("", "for an agent / for the road", None, None),
             ("nuPlan scenario score (higher)", "mean", lambda s: s["nuplan"][score],
              lambda s: s.get("drive_std", {}).get(score))]
    lines = [f"| metric | | {' | '.join(names)} |", "|---|---|" + "---:|" * len(names)]
    for section, label, value, spread in rows:
        if value is None:  # the corrections per reason, two numbers to a cell
            cells = [" / ".join(_cell([s.get("corrections_per_scenario_by_reason", {}).get(part)
                                       for s in by_name[name]], 2) for part in ("agent", "road")) for name in names]
        else:
            digits = 4 if "per replan" in section else 3
            cells = [_cell([value(s) for s in by_name[name]], digits)
                     + (f" [drives ± {_num(_mean([spread(s) for s in by_name[name]]), digits)}]" if spread else "")
                     for name in names]
        lines.append(f"| {section} | {label} | {' | '.join(cells)} |")
    return "\n".join(lines)
