"""``tofg-model simulate``: closed-loop runs of checkpoints and reference planners over the same
scenarios, one unit of work per scenario (every planner drives it in turn), on a local process
pool or Ray. Each unit fixes torch's threads and reads only its own inputs, so the numbers are the
same for any number of workers; results are gathered in the scenarios' drawn order."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from tofg_data.atomic_files import finite_json
from tofg_data.executors import make_executor
from tofg_data.output_folders import claim_folder
from tofg_data.executors.progress import progress_queue
from tofg_data.tofg.config import TofgConfig
from tofg_model.checkpoint import Checkpoint, checkpoint_labels, read_checkpoint
from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.heading_drift import heading_drift
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.nuplan_metrics import nuplan_metrics
from tofg_model.simulation.planners.base import Planner
from tofg_model.simulation.planners.constant_velocity import ConstantVelocityPlanner
from tofg_model.simulation.planners.expert import ExpertPlanner
from tofg_model.simulation.planners.idm import IdmPlanner
from tofg_model.simulation.planners.model_planner import ModelPlanner
from tofg_model.simulation.planning_metrics import table_iv_metrics
from tofg_model.simulation.rollout import roll_out
from tofg_model.simulation.scenarios import draw_scenarios
from tofg_model.simulation.world import WORLD_ERRORS, read_world, scenario_name

REFERENCE_PLANNERS: dict[str, Callable[[], Planner | ExpertPlanner]] = {
    "expert": ExpertPlanner, "constant-velocity": ConstantVelocityPlanner, "idm": IdmPlanner}


@dataclass(frozen=True)
class ScenarioJob:
    scenes: Path
    cache_dir: Path
    row: dict
    planners: tuple[str, ...]  # reference planner names or checkpoint paths
    config: SimulationConfig
    tofg: TofgConfig  # the history the scenarios must hold (every planner's is the same length)
    progress: object | None = None  # queue of (unit, done, total, stage)


def make_planner(spec: str, maps: MapStore, config: SimulationConfig) -> Planner | ExpertPlanner:
    """A reference planner by name, or a checkpoint by path (handing over its plans as
    ``config.plan_rollout`` says)."""
    if spec in REFERENCE_PLANNERS:
        return REFERENCE_PLANNERS[spec]()
    return ModelPlanner.driven_as(Path(spec), maps, config)


def planner_labels(checkpoints: dict[str, Checkpoint], specs: tuple[str, ...]) -> dict[str, str]:
    """How tables name each planner: its name, or ``checkpoint_labels``' for a checkpoint."""
    runs = [spec for spec in specs if spec in checkpoints]
    labels = dict(zip(runs, checkpoint_labels([(spec, checkpoints[spec].model_name) for spec in runs])))
    return {spec: labels.get(spec, spec) for spec in specs}


def run_scenario(job: ScenarioJob) -> dict:
    """Every planner on one scenario: a JSON-able record (``failed`` with the reason if the scenario
    cannot run: it is reported, never dropped)."""
    torch.set_num_threads(job.config.threads)
    row = job.row
    name = scenario_name(row)
    maps = MapStore(job.scenes, job.cache_dir)
    try:
        world = read_world(job.scenes, row, maps, job.tofg, job.config)
    except WORLD_ERRORS as exc:
        return {"scenario": name, "failed": f"{type(exc).__name__}: {exc}"}
    expert, agents = world.expert, world.agents
    goal, goal_kind = world.goal(job.config.goal)
    runs = []
    for i, spec in enumerate(job.planners):
        planner = make_planner(spec, maps, job.config)
        planner.prepare(row["location"])
        start = time.perf_counter()
        rollout = roll_out(world, planner, job.config,
                           _reporter(job.progress, name, i, len(job.planners), planner.name))
        wall_s = time.perf_counter() - start
        scores = nuplan_metrics(rollout.ego, agents, expert, world.lanes, world.drivable.union)
        runs.append({
            "planner": spec, "table_iv": table_iv_metrics(rollout.ego, expert, goal[:2]).to_dict(),
            "nuplan": scores.to_dict(), "heading": heading_drift(rollout.ego, world.lanes),
            "corrections": rollout.corrections, "stops": rollout.stops,
            "wall_s": wall_s, "simulated_s": float(world.time_s[-1]),
            "replans": {"step": rollout.replan_step.tolist(), "fraction": rollout.fraction.tolist(),
                        "reason": list(rollout.reason),
                        "build_s": rollout.build_s.tolist(), "inference_s": rollout.inference_s.tolist()},
            "ego": {"time_s": rollout.ego.time_s.tolist(), "x": rollout.ego.x.tolist(), "y": rollout.ego.y.tolist(),
                    "yaw": rollout.ego.yaw.tolist(), "speed_mps": rollout.ego.speed_mps.tolist()},
        })
    return finite_json({"scenario": name, "location": row["location"], "log": row["log"],
                       "anchor_token": row["anchor_token"], "runs": runs,
                       "goal": {"kind": goal_kind, "x": float(goal[0]), "y": float(goal[1]), "yaw": float(goal[2])},
                       "expert": {"x": expert.x.tolist(), "y": expert.y.tolist(), "yaw": expert.yaw.tolist()}})


def hardware(threads: int) -> str:
    """What the replan times are measured on: the CPU model, its logical cores, and the torch
    threads each scenario used (every planner runs on the CPU here)."""
    model = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
                 if line.startswith("model name")]
        model = names[0] if names else model
    return f"CPU {model}, {os.cpu_count()} logical cores, {threads} torch thread(s) per scenario"
def _reporter(progress: object | None, scenario: str, planner_index: int, planners: int,
              planner: str) -> Callable[[int, int], None] | None:
    """Replans done in the scenario, over all its planners, onto the progress queue."""
    if progress is None:
        return None

    def report(done: int, total: int) -> None:
        progress.put((scenario, planner_index * total + done, planners * total, planner))

    return report


def simulate(scenes: Path, scenarios: Path, planners: tuple[str, ...], out: Path, *, split: str = "test",
             config: SimulationConfig = SimulationConfig(), workers: int = 1, executor: str = "local",
             address: str | None = None, cache_dir: Path | None = None,
             on_progress: Callable[[str, int, int, str], None] | None = None) -> dict:
    """Drive ``config.num`` scenarios of ``split`` with every planner; return the run's record
    (``report.write_outputs`` writes simulate.md / .json / .png from it)."""
    scenes, out = Path(scenes), Path(out)
    cache_dir = Path(cache_dir) if cache_dir else out / "_static"
    if not planners:
        raise ValueError("no planners: name reference planners and / or checkpoints")
    checkpoints = {spec: read_checkpoint(Path(spec)) for spec in planners if spec not in REFERENCE_PLANNERS}
    labels = planner_labels(checkpoints, tuple(planners))
    claim_folder(out, "tofg-model simulate")  # simulate.*, _static/: only into a folder of ours
    tofgs = [saved.tofg_config for saved in checkpoints.values()]
    history = max(tofgs, key=lambda c: c.history_s, default=TofgConfig())  # the longest any planner reads
    rows = draw_scenarios(scenes, scenarios, split, config, history)
    maps = MapStore(scenes, cache_dir)
    for location in sorted({r["location"] for r in rows}):  # built once here, not by racing workers
        maps.lanes(location), maps.drivable(location)
        for tofg in tofgs:
            maps.static(location, tofg)
    pool = make_executor(executor, workers, address)
    with progress_queue(executor == "local", workers, on_progress) as queue:
        jobs = [ScenarioJob(scenes, cache_dir, row, tuple(planners), config, history, queue) for row in rows]
        by_name = {r["scenario"]: r for r in pool.map_unordered(run_scenario, jobs)}
    ordered = [by_name[scenario_name(r)] for r in rows]
    return {"config": config.to_dict(), "hardware": hardware(config.threads), "split": split, "scenes": str(scenes),
            "scenarios": str(scenarios),
            "planners": [{"spec": spec, "label": labels[spec]} for spec in planners], "results": ordered}

