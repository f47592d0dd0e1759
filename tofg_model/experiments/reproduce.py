"""`tofg-model reproduce`: the paper's Tables I, III and IV end to end on a synthetic nuPlan world,
one command: synth -> ingest -> mine lane changes -> split 70/15/15 by log -> build shards ->
compare every model and the reference predictors over several seeds -> closed loop (Table IV):
random 20 s drives of the test logs (``mine`` random anchors 20 s apart, ``split`` keeping each
log's split), every seed's checkpoints and the reference planners -> the planners trained for the
closed loop (lane changes, random anchors 6 s apart, the anchors before each departure from a stop
(``mine --kind departure``) and a perturbed copy of every training row: ``tofg-data perturb``; the
same logs in the same splits), compared and driven on the same drives ->
DAgger iterations of each planner (``tofg-model dagger``: its own drives of the training logs,
relabelled by the expert, beside the set it was trained on; trained again and driven on the same
drives; the second iteration drives the first one's planner) -> the last iteration's planners on
the same drives, driven by nuPlan's controller (``--controller lqr``) instead of perfect tracking
-> Table III again where the models have converged (``--budget converge``: the last stage, hours a
seed on a CPU) -> ``RESULTS.md``, whose Table IV is the planners', beside the DAgger planners and
the Table III checkpoints on the same drives.

Each stage runs as the command a user would type (they are listed in RESULTS.md exactly as run) and
leaves ``OUT/_stages/<stage>.json`` when it finishes: a rerun skips finished stages and resumes the
unfinished one (ingest and build are incremental, compare resumes its runs), so a run cut short
continues where it stopped.

What each budget reproduces (``REPRODUCTIONS``):

- ``paper``: about 7 hours of driving, the size of nuPlan mini, mined into ~5,000 lane-change
  scenarios as the paper has (12 anchors per change, every 0.5 s from the crossing back to 5.5 s
  before it: every frame whose 6 s future holds the crossing, at the prediction step), the
  ``paper`` TOFG preset and training budget. Days on a CPU; meant for a GPU.
- ``cpu``: 3 hours of driving, 13 anchors per change 0.45 s apart (the crossing back to 5.4 s
  before it; ~2,500 scenarios, ~1,600 for training) at the ``fast`` preset and the ``cpu``
  training budget, three seeds: finishes on a 2-core machine in the time RESULTS.md reports.
- ``smoke``: 12 minutes of driving, one short epoch, two 10 s closed-loop drives and one DAgger
  iteration: checks that the pipeline runs and writes every table (minutes).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.output_folders import claim_folder, remove_owned_folder
from tofg_data.shards.shard_set import ShardSet
from tofg_model.simulation.config import CorrectionConfig
from tofg_model.training.budget import BUDGETS

# how long a stage told to stop (SIGTERM) may take to stop its workers before it is killed
STAGE_GRACE_S = 30.0
# the checkpoints driven in closed loop, in Table IV's order
SIMULATED_MODELS = ("tofg-gat", "lanegcn", "lanegcn-a2a-first", "hivt", "mmtransformer")
# the paper's Table IV: M_L2 max and mean (with yaw), mean distance to goal (m), relative progress
# to goal, progress ratio along the expert route, inference time per replan (s)
PAPER_TABLE_IV = {"tofg-gat": (52.1662, 24.7023, 166.5199, 0.8671, 0.7844, 0.0122),
                  "lanegcn": (55.6454, 28.7969, 179.3244, 0.8312, 0.6887, 0.0250),
                  "mmtransformer": (62.9381, 30.3691, 202.9253, 0.5415, 0.3508, 0.0125),
                  "hivt": (51.6376, 24.1930, 184.6144, 0.7435, 0.6121, 0.0164)}
# the paper's Table III and Table I: ADE (m), AHE (rad), FDE (m), FHE (rad)
PAPER_TABLE_III = {"tofg-gat": (1.818, 0.0463, 4.538, 0.0818), "lanegcn": (2.258, 0.0721, 5.063, 0.1094),
                   "mmtransformer": (1.836, 0.1133, 4.210, 0.1421), "hivt": (3.5571, 0.1014, 8.4658, 0.1340)}
PAPER_TABLE_I = {"lanegcn": (2.348, 0.0851, 5.650, 0.1353), "lanegcn-a2a-first": (2.235, 0.0889, 5.231, 0.1324)}


@dataclass(frozen=True)
class Reproduction:
    """The world, scenarios, TOFG preset and seeds one budget reproduces the tables on."""

    logs: int
    duration_s: int
    preset: str
    seeds: tuple[int, ...]
    world_seed: int = 0
    anchors_per_change: int = 12
    anchor_spacing_s: float = 0.5
    anchor_offset_s: float = 0.0  # the first anchor at the crossing, the others before it
    # the planners of Table IV (trained for the closed loop) and their epochs (None: the budget's)
    planning_models: tuple[str, ...] = SIMULATED_MODELS
    planning_epochs: int | None = None
    planning_spacing_s: float = 6.0  # random anchors of the planning table
    # departures from a stop in the planning table (``mine --kind departure``): anchors per departure,
    # one spacing apart from one spacing before it back, while the ego stands (0: none; random anchors
    # hold few). Close to the departure the light has turned: anchors 0.5-3 s before it mostly showed
    # red and taught "go at red" (results/cpu/DISCUSSION.md, Planners that do not leave a stop)
    planning_departure_anchors: int = 3
    planning_departure_spacing_s: float = 0.1
    simulate_drives: int = 50  # Table IV's test drives (the paper's 50) and their length
    simulate_duration_s: float = 20.0
    dagger_drives: int = 150  # training drives of each planner relabelled for each DAgger iteration
    dagger_iterations: int = 2  # each on the set of the one before, driven by its planner
    # Table III again with the `converge` budget (until validation stops improving), the last stage:
    # hours a seed on a CPU, so it runs after everything else is there (0 epochs: no such stage)
    converge_epochs: int = 0

    @property
    def hours(self) -> float:
        return self.logs * self.duration_s / 3600


REPRODUCTIONS: dict[str, Reproduction] = {
    "paper": Reproduction(logs=42, duration_s=600, preset="paper", seeds=(0, 1, 2)),
    # the planners: the two models Table IV's claim rests on here (TOFG-GAT and the best Table III
    # baseline), one epoch of a planning table three times the lane changes' size: the steps of
    # Table III's three epochs, so each planner costs what its Table III run did
    "cpu": Reproduction(logs=18, duration_s=600, preset="fast", seeds=(0, 1, 2), anchors_per_change=13,
                        anchor_spacing_s=0.45, planning_models=("tofg-gat", "lanegcn"), planning_epochs=1,
                        converge_epochs=BUDGETS["converge"].epochs),
    # six logs: a split by log needs a few per split, and a few minutes of driving hold few lane changes
    "smoke": Reproduction(logs=6, duration_s=120, preset="fast", seeds=(0,), anchors_per_change=6,
                          planning_models=("tofg-gat",), planning_spacing_s=30.0, dagger_drives=2, converge_epochs=1,
                          # two minutes a log may hold no stop to leave; two short drives and one DAgger
                          # iteration show that each table is made (the second's wiring: test_reproduce.py)
                          planning_departure_anchors=0, simulate_drives=2, simulate_duration_s=10.0,
                          dagger_iterations=1),
}


def commands(out: Path, budget: str, workers: int) -> dict[str, list[str]]:
    """The command of every stage, as argument lists (program first)."""
    r = REPRODUCTIONS[budget]
    nuplan, scenes, scenarios = out / "nuplan", out / "scenes", out / "lane_changes.parquet"
    shards, report = out / "shards", out / "report"
    planning_random, planning = out / "planning_random.parquet", out / "planning.parquet"
    departures = out / "departures.parquet"
    planning_tables = [str(scenarios), str(planning_random)] + ([str(departures)] if r.planning_departure_anchors else [])
    seeds = ",".join(map(str, r.seeds))
    w = str(workers)

    def simulate(seed: int, runs: Callable[[str], Path], folder: str, models: tuple[str, ...],
                 controller: str = "perfect") -> list[str]:
        """``runs(model)``: the folder of the model's ``seed-<k>`` runs."""
        return ["tofg-model", "simulate", "--scenes", str(scenes), "--scenarios", str(out / "random.parquet"),
                "--split", "test", "--num", str(r.simulate_drives),
                "--duration-s", f"{r.simulate_duration_s:g}", "--workers", w, "--planners", "expert,constant-velocity,idm",
                "--out", str(out / folder / f"seed-{seed}"), "--cache-dir", str(out / "simulate" / "_static"),
                *[arg for m in models for arg in ("--checkpoint", str(runs(m) / f"seed-{seed}" / "best.pt"))],
                *(["--controller", controller] if controller != "perfect" else [])]

    epochs = [] if r.planning_epochs is None else ["--epochs", str(r.planning_epochs)]
    planners = out / "planning_report" / "runs"

    # DAgger iterations per planner: its own drives of the training logs, relabelled by the expert,
    # beside the set it was trained on (a shard set per model and seed), then the model trained again
    # from its seed on them; seed by seed, so that a run cut short has whole seeds to show
    dagger: dict[str, list[str]] = {}
    for seed in r.seeds:
        trained_on = {m: out / "planning_shards" for m in r.planning_models}  # each planner's shard set
        runs = {m: planners / m for m in r.planning_models}  # the folder of its seed-<k> runs
        for i in range(1, r.dagger_iterations + 1):
            n = dagger_suffix(i)
            for m in r.planning_models:
                relabelled = out / f"dagger{n}" / m / f"seed-{seed}"
                retrained = out / f"dagger{n}_report" / m / f"seed-{seed}"
                dagger[f"dagger{n}-{m}-{seed}"] = [
                    "tofg-model", "dagger", "--checkpoint", str(runs[m] / f"seed-{seed}" / "best.pt"), "--scenes",
                    str(scenes), "--scenarios", str(planning), "--shards", str(trained_on[m]), "--out", str(relabelled),
                    "--num", str(r.dagger_drives), "--workers", w]
                dagger[f"compare-dagger{n}-{m}-{seed}"] = [
                    "tofg-model", "compare", "--shards", str(relabelled), "--out", str(retrained), "--models", m,
                    "--budget", budget, *epochs, "--seeds", str(seed)]
                trained_on[m], runs[m] = relabelled, retrained / "runs" / m
            dagger[f"simulate-dagger{n}-{seed}"] = simulate(seed, lambda m, trained=dict(runs): trained[m],
                                                            f"simulate_dagger{n}", r.planning_models)
        # the last iteration's planners driven by nuPlan's controller instead of perfect tracking
        dagger[f"simulate-lqr-{seed}"] = simulate(seed, lambda m, trained=dict(runs): trained[m], "simulate_lqr",
                                                  r.planning_models, controller="lqr")

    converge = {} if not r.converge_epochs else {"compare-converge": [
        "tofg-model", "compare", "--shards", str(shards), "--out", str(out / "converge_report"), "--models", "all",
        "--budget", "converge", "--epochs", str(r.converge_epochs), "--seeds", seeds]}

    return {
        "synth": ["tofg-data", "synth", str(nuplan), "--logs", str(r.logs), "--duration-s", str(r.duration_s),
                  "--seed", str(r.world_seed), "--workers", w],
        "ingest": ["tofg-data", "ingest", str(nuplan / "nuplan-v1.1" / "splits" / "mini"), "--maps",
                   str(nuplan / "maps"), "--out", str(scenes), "--workers", w],
        "mine": ["tofg-data", "mine", str(scenes), "--kind", "lane-change", "--anchor-offset-s", f"{r.anchor_offset_s:g}",
                 "--anchors-per-change", str(r.anchors_per_change), "--anchor-spacing-s", f"{r.anchor_spacing_s:g}",
                 "--out", str(scenarios)],
        "split": ["tofg-data", "split", str(scenarios), "--ratios", "0.7,0.15,0.15", "--seed", "0"],
        "build": ["tofg-data", "build", str(scenes), str(scenarios), "--out", str(shards), "--preset", r.preset,
                  "--workers", w],
        "compare": ["tofg-model", "compare", "--shards", str(shards), "--out", str(report), "--models", "all",
                    "--budget", budget, "--seeds", seeds],
        "mine-random": ["tofg-data", "mine", str(scenes), "--kind", "random", "--spacing-s", "20", "--out",
                        str(out / "random.parquet")],
        "split-random": ["tofg-data", "split", str(out / "random.parquet"), "--previous", str(scenarios), "--seed", "0"],
        **{f"simulate-{seed}": simulate(seed, lambda m: report / "runs" / m, "simulate", SIMULATED_MODELS)
           for seed in r.seeds},
        # the planners of Table IV: lane changes, random anchors (stops, lights, following) and a perturbed
        # copy of each training row (ChauffeurNet), every log in its Table III split
        "mine-planning": ["tofg-data", "mine", str(scenes), "--kind", "random", "--spacing-s",
                          f"{r.planning_spacing_s:g}", "--seed", "1", "--out", str(planning_random)],
        "split-planning": ["tofg-data", "split", str(planning_random), "--previous", str(scenarios), "--seed", "0"],
        **({"mine-departures": ["tofg-data", "mine", str(scenes), "--kind", "departure", "--anchor-offset-s",
                                f"{-r.planning_departure_spacing_s:g}", "--anchors-per-change",
                                str(r.planning_departure_anchors), "--anchor-spacing-s",
                                f"{r.planning_departure_spacing_s:g}",
                                "--out", str(departures)],
            "split-departures": ["tofg-data", "split", str(departures), "--previous", str(scenarios), "--seed", "0"]}
           if r.planning_departure_anchors else {}),
        "perturb": ["tofg-data", "perturb", *planning_tables, "--out", str(planning), "--seed", "0"],
        "build-planning": ["tofg-data", "build", str(scenes), str(planning), "--out", str(out / "planning_shards"),
                           "--preset", r.preset, "--workers", w],
        "compare-planning": ["tofg-model", "compare", "--shards", str(out / "planning_shards"), "--out",
                             str(out / "planning_report"), "--models", ",".join(r.planning_models), "--budget", budget,
                             *epochs, "--seeds", seeds],
        **{f"simulate-planning-{seed}": simulate(seed, lambda m: planners / m, "simulate_planning", r.planning_models)
           for seed in r.seeds},
        **dagger,
        **converge,
    }


def dagger_suffix(iteration: int) -> str:
    """What DAgger iteration ``iteration``'s stages and folders carry after ``dagger``: nothing for
    the first (as a reproduction run before there was a second named them), then its number."""
    return "" if iteration == 1 else str(iteration)


def reproduce(out: Path, budget: str = "cpu", results: Path | None = None, workers: int = 2,
              echo=print) -> Path:
    """Run every unfinished stage into ``out`` and write ``RESULTS.md`` (and its pictures) into
    ``results`` (default ``out``). Returns the path of RESULTS.md. A failing stage raises
    ``subprocess.CalledProcessError`` after its output went to the terminal."""
    if budget not in REPRODUCTIONS:
        raise ValueError(f"unknown budget {budget!r}; choose one of {', '.join(REPRODUCTIONS)}")
    out, results = Path(out), Path(results or out)
    claim_folder(out, "tofg-model reproduce")  # before anything is written or removed in it
    done = out / "_stages"
    done.mkdir(parents=True, exist_ok=True)
    bin_dir = Path(sys.executable).parent
    for stage, argv in commands(out, budget, workers).items():
        marker = done / f"{stage}.json"
        if marker.exists():
            echo(f"== {stage}: done before ({marker})")
            continue
        if stage == "synth":  # synth writes whole logs only from scratch: an unfinished world goes, if ours
            remove_owned_folder(out / "nuplan")
        echo(f"== {stage}: {' '.join(argv)}")
        start = time.perf_counter()
        _run_stage([str(bin_dir / argv[0]), *argv[1:]])
        write_text_atomic(marker, json_text({"command": argv, "seconds": time.perf_counter() - start}) + "\n")
    return write_results(out, budget, results)


def _run_stage(argv: list[str]) -> None:
    """Run one stage's command; ``CalledProcessError`` if it fails. Stopped on the way (SIGTERM made
    a ``SystemExit`` here, or Ctrl-C), the stage gets SIGTERM, so that it stops its own workers, and
    is waited for (killed after ``STAGE_GRACE_S``): nothing goes on writing into --out."""
    process = subprocess.Popen(argv)
    try:
        returncode = process.wait()
    except BaseException:
        process.terminate()
        try:
            process.wait(STAGE_GRACE_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        raise
    if returncode:
        raise subprocess.CalledProcessError(returncode, argv)


def write_results(out: Path, budget: str, results: Path) -> Path:
    """RESULTS.md from the finished stages of ``out``: the tables, the margins over the best
    reference predictor, the learning curves, the data and the exact commands with their wall times."""
    r = REPRODUCTIONS[budget]
    report = out / "report"
    names = stage_names(budget)
    stages = {s: json.loads((out / "_stages" / f"{s}.json").read_text(encoding="utf-8")) for s in names}
    compared = json.loads((report / "compare.json").read_text(encoding="utf-8"))
    results.mkdir(parents=True, exist_ok=True)
    for picture in ("compare.png", "curves.png", "compute.png"):
        if (report / picture).exists():  # compute.png: not in a report made before it existed
            shutil.copyfile(report / picture, results / picture)
    with ShardSet.open(out / "shards") as shard_set:
        per_split = {split: shard_set.__len__(split) for split in ("train", "val", "test") if split in shard_set.splits}
    total_s = sum(s["seconds"] for s in stages.values())
    lines = [
        f"# Reproduction of the paper's Tables I, III and IV (`make reproduce BUDGET={budget}`)", "",
        f"A synthetic nuPlan world of {r.logs} logs x {r.duration_s} s ({r.hours:.1f} hours of driving, seed "
        f"{r.world_seed}); lane changes mined from geometry, {r.anchors_per_change} anchors per change every "
        f"{r.anchor_spacing_s:g} s from the crossing back; split 70/15/15 by log; the `{r.preset}` TOFG preset. "
        f"Samples: " + ", ".join(f"{k} {v:,}" for k, v in per_split.items()) + f". Training budget `{budget}` "
        f"(`tofg_model/training/budget.py`). Wall time of the whole reproduction on this machine: {total_s / 60:.1f} minutes "
        f"(compare {stages['compare']['seconds'] / 60:.1f}).", "",
    ]
    # compare.md's headings one level down, under this file's title
    lines += [f"#{line}" if line.startswith("#") else line
              for line in (report / "compare.md").read_text(encoding="utf-8").splitlines()]
    lines += ["", "![validation ADE per epoch](curves.png)", ""]
    if (results / "compute.png").exists():
        lines += ["![validation ADE against training time](compute.png)", ""]
    lines += ["![errors](compare.png)", ""]
    lines += _converged(out, r, results)
    lines += _against_the_paper({row["model"]: row for row in compared["rows"]}, compared["table_i"])
    lines += _table_iv(out, r, "simulate_planning", "## Table IV: closed-loop planning (`tofg-model simulate`)",
                       f"the planners trained for the closed loop ({', '.join(r.planning_models)}; `planning_report`: "
                       f"lane changes, random anchors every {r.planning_spacing_s:g} s" + (
                           f", {r.planning_departure_anchors} anchors {r.planning_departure_spacing_s:g} s apart before each "
                           "departure from a stop"
                           if r.planning_departure_anchors else "") + " and a perturbed copy of every "
                       "training row, `tofg-data perturb`" + (f"; {r.planning_epochs} epoch(s)" if r.planning_epochs
                                                               else "") + ")")
    lines += _table_iv(out, r, "simulate_dagger", "### The same drives, planned after one DAgger iteration",
                       f"the planners trained again on their own drives of {r.dagger_drives} training scenarios, "
                       "relabelled by the expert, beside the planning shards (`tofg-model dagger`; `dagger_report`)")
    for i in range(2, r.dagger_iterations + 1):
        lines += _table_iv(out, r, f"simulate_dagger{i}", f"### The same drives, planned after DAgger iteration {i}",
                           f"the planners trained again on the drives of iteration {i - 1}'s planners, relabelled the "
                           f"same way, beside that iteration's set (`dagger{i}_report`)")
    last = "after one DAgger iteration" if r.dagger_iterations == 1 else f"after DAgger iteration {r.dagger_iterations}"
    lines += _table_iv(out, r, "simulate_lqr", "### The same drives and planners, driven by nuPlan's controller",
                       f"the planners {last}, the ego driven along each plan by nuPlan's closed-loop controller (an "
                       "LQR tracker and a kinematic bicycle, `--controller lqr`) instead of placed on its poses; the "
                       f"correction checks the tracked drive {CorrectionConfig().tracked_lookahead_s:g} s ahead")
    lines += _table_iv(out, r, "simulate", "### The same drives, planned by the Table III checkpoints",
                       "the Table III checkpoints, trained on lane changes alone")
    picture = out / "simulate_planning" / f"seed-{r.seeds[0]}" / "simulate.png"
    if picture.exists():
        shutil.copyfile(picture, results / "simulate.png")
        lines += [f"![one closed-loop drive, seed {r.seeds[0]}'s planners](simulate.png)", ""]
    if (results / "DISCUSSION.md").exists():
        lines += ["", "Why the ordering is what it is, and where it departs from the paper: [DISCUSSION.md](DISCUSSION.md)."]
    lines += ["", "## Commands, as run", "", "| stage | command | wall s |", "|---|---|---|"]
    lines += [f"| {s} | `{' '.join(stages[s]['command'])}` | {stages[s]['seconds']:.0f} |" for s in names]
    lines += [f"\n{s}: {stages[s]['note']}" for s in names if stages[s].get("note")]
    path = results / "RESULTS.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def _converged(out: Path, r: Reproduction, results: Path) -> list[str]:
    """The ``compare-converge`` stage's report (Table III where the models have converged), its
    headings under this section's, and its curves against epochs and against training time."""
    if not r.converge_epochs:
        return []
    report = out / "converge_report"
    title = "## Table III where the models have converged (`--budget converge`)"
    if not (report / "compare.md").exists():
        return [title, "", "Not in this folder: the `compare-converge` stage has not written `converge_report`.", ""]
    lines = [title, "", "The same shards, models and seeds trained at a rate halved at each epoch without a better "
             f"validation loss, until there has been none for {BUDGETS['converge'].patience} epochs (at most "
             f"{r.converge_epochs}); the best-validation checkpoint of each run, on the same test split.", ""]
    lines += [f"##{line}" if line.startswith("#") else line
              for line in (report / "compare.md").read_text(encoding="utf-8").splitlines()[1:]]
    for picture, caption in (("curves.png", "validation ADE per epoch"), ("compute.png", "against training time")):
        if (report / picture).exists():
            shutil.copyfile(report / picture, results / f"converge_{picture}")
            lines += ["", f"![converged: {caption}](converge_{picture})"]
    return lines + [""]


def stage_names(budget: str) -> tuple[str, ...]:
    """Every stage of a budget, in the order they run."""
    return tuple(commands(Path("."), budget, 1))


def _table_iv(out: Path, r: Reproduction, folder: str, title: str, planners: str) -> list[str]:
    """Table IV over the seeds' closed-loop runs in ``out / folder`` (``planners`` says whose
    checkpoints drove), beside the reference planners, and the paper's ordering beside the one found
    here."""
    from tofg_model.simulation.report import across_seeds, controller_text, correction_mode, summaries_by_model

    paths = [out / folder / f"seed-{seed}" / "simulate.json" for seed in r.seeds]
    if not all(path.exists() for path in paths):
        return [title, "", f"Not in this folder: the stages that write `{folder}/seed-*` have not run.", ""]
    records = [json.loads(path.read_text(encoding="utf-8")) for path in paths]
    first = records[0]
    ran = sum("runs" in result for result in first["results"])
    goal = "the scene's mission goal" if first["config"].get("goal") == "mission" else "the end of the drive"
    lines = [title, "", f"Planned by {planners}. "
             f"{ran} drives of {first['config']['duration_s']:g} s from the test logs (random anchors 20 s apart, "
             f"drawn with seed {first['config']['seed']}), a replan every {first['config']['replan_s']:g} s, "
             f"{controller_text(first['config'])}, agents replayed from the log, the auto-correction "
             f"{correction_mode(first['config'])}, Table IV's goal {goal} (tofg_model/simulation/README.md); "
             "each model's checkpoints of every seed, the mean over the seeds of "
             "each seed's mean over the drives ± the spread over the seeds, and in brackets the spread over the drives "
             "(a reference planner's seed spread is 0: the same drives every seed). Per-seed tables, with the nuPlan "
             f"metrics: `reproduce_out/<budget>/{folder}/seed-*/simulate.md`.", "", across_seeds(records), "",
             "Order here (best first, the mean over seeds) and in the paper:", "",
             "| metric | here | paper |", "|---|---|---|"]
    by_name = summaries_by_model(records)
    present = [m for m in PAPER_TABLE_IV if m in by_name]
    metrics = (("M_L2 max (yaw)", lambda s: s["table_iv"]["l2_yaw_max"], False),
               ("M_L2 mean (yaw)", lambda s: s["table_iv"]["l2_yaw_mean"], False),
               ("M_dist2goal mean", lambda s: s["table_iv"]["goal_mean_m"], False),
               ("M_prog2goal relative", lambda s: s["table_iv"]["progress_to_goal_ratio"], True),
               ("M_prog2exp ratio", lambda s: s["nuplan"]["progress along the expert route, ratio"], True),
               # not like for like: here the CPU rebuild plus CPU inference, in the paper a GPU inference time
               ("time per replan (here CPU rebuild + inference; paper GPU inference)",
                lambda s: s["replan_latency_s"]["total"]["mean"], False))
    for i, (metric, value, higher) in enumerate(metrics):
        mean = {m: float(sum(value(s) for s in by_name[m]) / len(by_name[m])) for m in present}
        here = " < ".join(sorted(present, key=lambda m: -mean[m] if higher else mean[m]))
        paper = " < ".join(sorted(present, key=lambda m: -PAPER_TABLE_IV[m][i] if higher else PAPER_TABLE_IV[m][i]))
        lines.append(f"| {metric} | {here} | {paper} |")
    lines += ["", "(`<` reads \"better than\".) The paper's Table IV: " + "; ".join(
        f"{m} {', '.join(f'{v:g}' for v in values)}" for m, values in PAPER_TABLE_IV.items()) + ".", ""]
    return lines


def _against_the_paper(rows: dict[str, dict], table_i: bool) -> list[str]:
    """The paper's Tables III and I beside the orderings found here (absolute errors do not carry
    over: another world, other sizes; the order of the models is what can be compared)."""
    lines = ["## Against the paper", "",
             "The paper's numbers are on nuPlan mini; these are on a synthetic world, so only the order of the "
             "models compares. Order by mean test error here (best first) and in the paper:", "",
             "| table | metric | here | paper |", "|---|---|---|---|"]
    for table, models in (("III", PAPER_TABLE_III), ("I", PAPER_TABLE_I if table_i else {})):
        present = [m for m in models if m in rows]
        if len(present) < 2:
            continue
        for i, metric in enumerate(("ade", "ahe", "fde", "fhe")):
            here = " < ".join(sorted(present, key=lambda m: rows[m][metric]))
            paper = " < ".join(sorted(present, key=lambda m: models[m][i]))
            lines.append(f"| {table} | {metric.upper()} | {here} | {paper} |")
    for table, models in (("III", PAPER_TABLE_III), ("I", PAPER_TABLE_I)):
        lines += ["", f"The paper's Table {table} (ADE m, AHE rad, FDE m, FHE rad): " + "; ".join(
            f"{m} {', '.join(f'{v:g}' for v in values)}" for m, values in models.items()) + "."]
    return lines
