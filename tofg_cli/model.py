"""`tofg-model`: training and evaluation on TOFG shards. Thin: parse, call the library, print."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tofg_cli.common import (CACHE_DIR_HELP, CACHE_MAX_GB, CACHE_MAX_GB_RANGE, CACHE_MAX_HELP, SEED_RANGE, WORKERS_MAX,
                        ErrorBoundary, OptionError, cache_max_bytes, int_list, json_object, png_path, print_error)
from tofg_model.setting_ranges import SETTING_RANGES as TRAINING
from tofg_model.training.budget import Budget, budget as named_budget
from tofg_model.simulation.config import MAX_DURATION_S

console = Console()
if not console.is_terminal:  # logs and CI: wide enough that tables and progress lines stay readable
    console = Console(width=160)
app = typer.Typer(
    help="TOFG models: stream TOFG shards to train and evaluate TOFG-GAT and the baselines.",
    no_args_is_help=True,
    add_completion=False,
    cls=ErrorBoundary,
)
BUDGET_HELP = ("Training budget: paper (Adam lr 1e-5, batch 3, 60 epochs), cpu (what a 2-core machine finishes; "
               "tofg_model/training/budget.py), converge (cpu's settings until the validation loss stops improving) or "
               "smoke (tests); explicit flags override its fields.")

CONTROLLER_HELP = ("How the ego follows a plan: perfect (the paper: placed on its poses) or lqr (nuPlan's closed-loop "
                   "controller: an LQR tracker driving a kinematic bicycle; tofg_model/simulation/tracking.py).")


PLAN_ROLLOUT_HELP = ("What a checkpoint hands over: none (its predicted poses, the paper's) or bicycle (those poses "
                     "as nuPlan's tracker drives a kinematic bicycle along them from the ego's state: a plan a car can "
                     "follow).")


def _check_driving(controller: str, plan_rollout: str) -> None:
    from tofg_model.simulation.config import CONTROLLERS, PLAN_ROLLOUTS

    if controller not in CONTROLLERS:
        raise OptionError("--controller", f"{controller!r}; choose from {', '.join(CONTROLLERS)}")
    if plan_rollout not in PLAN_ROLLOUTS:
        raise OptionError("--plan-rollout", f"{plan_rollout!r}; choose from {', '.join(PLAN_ROLLOUTS)}")


def _budget(name: str) -> Budget:
    try:
        return named_budget(name)
    except ValueError as exc:
        raise OptionError("--budget", str(exc)) from None


def _model_settings(option: str, model: str, settings: object) -> object:
    """``settings`` for ``model`` as ``option`` gave them, checked now (on the meta device, nothing
    allocated) so that a bad one names the option before any shard is opened."""
    from tofg_model.checkpoint import check_model
    from tofg_model.models import MODELS

    if model in MODELS:  # an unknown model is named by its own flag's check
        try:
            check_model(model, settings)
        except ValueError as exc:
            raise OptionError(option, str(exc)) from None
    return settings


@app.callback()
def main() -> None:
    """TOFG models: stream TOFG shards to train and evaluate TOFG-GAT and the baselines."""


@app.command()
def device() -> None:
    """Show the torch build, threads, edge kernel and accelerators here."""
    from tofg_model.device import describe_device

    for key, value in describe_device().items():
        console.print(f"{key:>16}: {value}")


@app.command()
def train(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL (http://, s3://, file://)."),
    out: Path = typer.Option(..., "--out", help="Run folder (e.g. runs/NAME): checkpoints, metrics, plot."),
    model: str | None = typer.Option(None, "--model", help="Model name (default tofg-gat)."),
    model_config: str | None = typer.Option(None, "--model-config",
                                            help="""JSON of model settings over its defaults: '{"hidden": 64}'."""),
    budget: str | None = typer.Option(None, "--budget", help=BUDGET_HELP),
    epochs: int | None = typer.Option(None, "--epochs", **TRAINING["epochs"], help="Epochs (default 60, the paper's)."),
    lr: float | None = typer.Option(None, "--lr", **TRAINING["lr"], help="Adam learning rate (default 1e-5)."),
    batch_size: int | None = typer.Option(None, "--batch-size", **TRAINING["batch_size"],
                                          help="Samples per step and rank (default 3)."),
    schedule: str | None = typer.Option(None, "--schedule",
                                        help="Learning rate: constant (default), cosine or plateau (halved at each "
                                             "epoch without a better validation loss)."),
    warmup_steps: int | None = typer.Option(None, "--warmup-steps", **TRAINING["warmup_steps"],
                                            help="Linear warm-up steps (default 0)."),
    grad_clip_norm: float | None = typer.Option(None, "--grad-clip-norm", **TRAINING["grad_clip_norm"],
                                                help="Clip the gradient norm to this (default 0: no clipping)."),
    patience: int | None = typer.Option(None, "--patience", **TRAINING["patience"],
                                        help="Stop when the validation loss has not improved for this many epochs "
                                             "(--epochs is then the cap; default 0: every epoch)."),
    seed: int | None = typer.Option(None, "--seed", **TRAINING["seed"],
                                    help="Initial weights and data order (default 0)."),
    heading_weight: float | None = typer.Option(None, "--heading-weight", **TRAINING["heading_weight"],
                                                help="Weight of the heading term of the loss (default 1)."),
    workers: int | None = typer.Option(None, "--workers", **TRAINING["workers"],
                                       help="DataLoader workers per rank (default 2)."),
    buffer_size: int | None = typer.Option(None, "--buffer-size", **TRAINING["buffer_size"],
                                           help="Shuffle buffer, samples (default 256)."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if available), cpu or cuda."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last.pt."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help=CACHE_DIR_HELP),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """Train a model on TOFG shards (the paper's protocol by default).

    By the paper's protocol unless a --budget or flags say otherwise.

    Writes last.pt (every epoch), best.pt (lowest validation loss), metrics.jsonl and loss.png to
    --out, and evaluates best.pt on the test split at the end. Ctrl-C or SIGTERM: the step in
    progress finishes, last.pt is saved, and --resume continues exactly there. Multi-process:
    torchrun --nproc_per_node N --no-python tofg-model train with these options (gloo on CPU, nccl on CUDA).

    Shards and checkpoints are untrusted input (README.md, Trust): a sample that would take more
    than $TOFG_MAX_SAMPLE_MB MiB (default 256) once materialised, and a model of more than 2^27
    parameters, are refused.
    """
    from tofg_model.training.train import TrainingInterrupted, run_config, train as run_training

    given: dict[str, Any] = {k: v for k, v in {
        "model": model, "epochs": epochs, "lr": lr, "batch_size": batch_size, "schedule": schedule,
        "warmup_steps": warmup_steps, "grad_clip_norm": grad_clip_norm, "patience": patience, "seed": seed,
        "heading_weight": heading_weight, "workers": workers, "buffer_size": buffer_size}.items() if v is not None}
    if budget is not None:
        given = {**_budget(budget).settings(), **given}
    if model_config is not None:
        given["model_config"] = _model_settings("--model-config", model or "tofg-gat",
                                                json_object("--model-config", model_config))
    config = run_config(out, given, resume)
    try:
        run_training(shards, out, config, resume=resume, device=device, cache_dir=cache_dir,
                     cache_max_bytes=cache_max_bytes(cache_max_gb), console=console)
    except TrainingInterrupted as stopped:
        if os.environ.get("RANK", "0") == "0":  # under torchrun every rank stops; one says so
            console.print(f"[yellow]{escape(str(stopped))}[/yellow]")
        raise typer.Exit(stopped.exit_code) from None


@app.command()
def evaluate(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="A checkpoint, e.g. runs/NAME/best.pt."),
    reference: str | None = typer.Option(None, "--model",
                                         help="Instead of a checkpoint, a reference predictor: constant-velocity, "
                                              "constant-turn-rate or stationary."),
    split: str = typer.Option("test", "--split", help="Split to evaluate."),
    out: Path | None = typer.Option(None, "--out", help="JSON file to write a checkpoint's result to (default: "
                                                        "none; nothing is written beside the checkpoint)."),
    batch_size: int | None = typer.Option(None, "--batch-size", **TRAINING["batch_size"],
                                          help="Samples per batch (default: the training one)."),
    workers: int = typer.Option(0, "--workers", **TRAINING["workers"], help="DataLoader workers."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if available), cpu or cuda."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help=CACHE_DIR_HELP),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """Evaluate a checkpoint or a reference predictor on a split.

    A checkpoint, or a reference predictor (--model): ADE, FDE (m), AHE, FHE (rad), and minADE /
    minFDE over the proposals of a multi-mode model.

    A checkpoint's result is written to --out (as JSON) when given, checked to be writable
    before evaluating. Shards built with another TOFG config than the checkpoint's model was
    trained on are refused, naming the differing fields.
    """
    from tofg_model.evaluate import evaluate_checkpoint, evaluate_reference, metrics_table

    if (checkpoint is None) == (reference is None):
        raise OptionError("--checkpoint, --model", "give either --checkpoint or --model (a reference predictor)")
    if out is not None and checkpoint is None:
        raise OptionError("--out", "only a checkpoint's result is written; a reference predictor's is printed")
    cache = {"cache_dir": cache_dir, "cache_max_bytes": cache_max_bytes(cache_max_gb)}
    if checkpoint is not None:
        result = evaluate_checkpoint(checkpoint, shards, split, device=device, batch_size=batch_size, workers=workers,
                                     out=out, **cache)
    else:
        result = evaluate_reference(reference, shards, split, device=device,
                                    batch_size=16 if batch_size is None else batch_size, workers=workers, **cache)
    console.print(metrics_table(result, f"{checkpoint or reference} on {split}"))
    if out is not None:
        console.print(f"written: {out}")


@app.command()
def compare(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    out: Path = typer.Option(Path("report"), "--out", help="Report folder: compare.md, compare.json, compare.png, runs/."),
    models: str = typer.Option("all", "--models",
                               help="all (tofg-gat, lanegcn, hivt, mmtransformer, lanegcn-a2a-first), paper (the "
                                    "first four), or a comma list."),
    budget: str = typer.Option("paper", "--budget", help=BUDGET_HELP),
    epochs: int | None = typer.Option(None, "--epochs", **TRAINING["epochs"],
                                      help="Epochs per model (the same budget for all)."),
    lr: float | None = typer.Option(None, "--lr", **TRAINING["lr"], help="Adam learning rate."),
    batch_size: int | None = typer.Option(None, "--batch-size", **TRAINING["batch_size"], help="Samples per step."),
    schedule: str | None = typer.Option(None, "--schedule", help="Learning rate: constant, cosine or plateau."),
    warmup_steps: int | None = typer.Option(None, "--warmup-steps", **TRAINING["warmup_steps"],
                                            help="Linear warm-up steps."),
    grad_clip_norm: float | None = typer.Option(None, "--grad-clip-norm", **TRAINING["grad_clip_norm"],
                                                help="Gradient norm clip (0: none)."),
    patience: int | None = typer.Option(None, "--patience", **TRAINING["patience"],
                                        help="Early stopping: epochs without a better validation loss (0: none)."),
    seeds: str = typer.Option("0", "--seeds", help="Comma list: every model is trained once per seed; the tables "
                                                    "give the mean and the spread."),
    split: str = typer.Option("test", "--split", help="Split evaluated (val if the shards have no test split)."),
    model_configs: str | None = typer.Option(None, "--model-configs",
                                             help="""JSON of per-model settings: '{"tofg-gat": {"hidden": 64}}'."""),
    workers: int = typer.Option(0, "--workers", **TRAINING["workers"], help="DataLoader workers."),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if available), cpu or cuda."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help=CACHE_DIR_HELP),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """Train and evaluate every model on the same shards, seeds and budget.

    Also evaluates the reference predictors (constant velocity, constant turn rate, stationary) on
    the same split, and writes the paper's tables: Table III (ADE, AHE, FDE, FHE with the spread
    over seeds, parameters, training time per epoch, inference time per sample, measured side by
    side), each model's margin over constant velocity and, on lane-change shards, Table I
    (LaneGCN's two orders); curves.png has every model's validation ADE per epoch."""
    from tofg_model.experiments.compare import CompareConfig, compare as run_compare, parse_models
    from tofg_model.training.train import TrainingInterrupted

    overrides = {k: v for k, v in {"epochs": epochs, "lr": lr, "batch_size": batch_size, "schedule": schedule,
                                   "warmup_steps": warmup_steps, "grad_clip_norm": grad_clip_norm,
                                   "patience": patience}.items()
                 if v is not None}
    try:
        chosen = parse_models(models)
    except ValueError as exc:
        raise OptionError("--models", str(exc)) from None
    per_model = json_object("--model-configs", model_configs) if model_configs else {}
    unknown = sorted(set(per_model) - set(chosen))
    if unknown:  # a typo would otherwise leave the model it meant at its defaults, silently
        raise OptionError("--model-configs", f"names {', '.join(unknown)}, not among the models compared "
                                             f"({', '.join(chosen)})")
    for name, settings in per_model.items():
        _model_settings(f"--model-configs {name}", name, settings)
    seed_list = int_list("--seeds", seeds, low=SEED_RANGE["min"], high=SEED_RANGE["max"])
    config = CompareConfig(models=chosen, seeds=seed_list,
                           **{**_budget(budget).settings(), **overrides}, workers=workers, split=split,
                           model_configs=per_model)
    try:
        report = run_compare(shards, out, config, device=device, cache_dir=cache_dir,
                             cache_max_bytes=cache_max_bytes(cache_max_gb), console=console)
    except TrainingInterrupted as stopped:  # the run in progress saved its last.pt: the same command resumes
        console.print(f"[yellow]{escape(stopped.progress)}[/yellow]; run the same compare again to resume")
        raise typer.Exit(stopped.exit_code) from None
    console.print(report.markdown.read_text(encoding="utf-8"))
    written = [p for p in (report.markdown, report.json, report.picture, report.curves, report.compute)
               if p is not None]
    console.print("written: " + ", ".join(map(str, written)))
    if report.picture is None:
        from tofg_model.pictures import MISSING

        console.print(f"compare.png, curves.png, compute.png: {MISSING}", markup=False)


@app.command()
def attention(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A TOFG-GAT or LaneGCN checkpoint."),
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    sample: str = typer.Option(..., "--sample", help="Index of the sample in the split, or its anchor token (hex)."),
    out: Path = typer.Option(Path("attention.png"), "--out", help="PNG to write."),
    split: str = typer.Option("test", "--split", help="Split the sample is in."),
    top: int = typer.Option(10, "--top", min=1, max=100_000, help="Rows of the listing of the most attended nodes."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help=CACHE_DIR_HELP),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """Draw the ego's attention on a sample (the paper's Fig. 5); list the top nodes.

    TOFG-GAT: the softmax weights of the ego's cross-attention query, one panel per head and one of
    their mean, over the current frame's nodes; the weights sum to 1 over all frames' nodes, and
    each panel says the current frame's share. LaneGCN (both orders) has no softmax: the ego's
    attention to a lane node or agent is the L2 norm of that pair's message in the last layer of
    a stage, over the sum of those norms for all the ego's pairs of the stage (so 1 in all):
    A2L (the ego's message to each lane node), L2A (each lane node's to the ego) and A2A (each
    agent's to the ego, its own included). --top lists the most attended rows over all frames.
    Definitions: tofg_model/models/README.md, "Attention maps". Other models are refused."""
    from tofg_model.attention.weights import CROSS, top_nodes
    from tofg_model.attention.picture import draw_attention
    from tofg_model.attention.sample import sample_attention
    from tofg_model.pictures import MISSING

    png_path("--out", out)
    result = sample_attention(checkpoint, shards, split, sample, cache_dir=cache_dir,
                              cache_max_bytes=cache_max_bytes(cache_max_gb))
    prov = result.provenance
    console.print(f"{result.model} on {split} sample {result.index} ({prov.get('log', '')} @ "
                  f"{prov.get('anchor_token', '')})", markup=False)
    for stage, weights in result.stages.items():
        heads = weights.weights.shape[1]
        rows = top_nodes(weights, result.sample, top)
        table = Table(title=f"{stage}: the {len(rows)} most attended {weights.kind} rows", min_width=60)
        for column in ("rank", "index", "frame", "x (m)", "y (m)", "lane", "on route", "occupant", "weight"):
            table.add_column(column, justify="left" if column in ("lane", "on route", "occupant") else "right")
        for h in range(heads if heads > 1 else 0):
            table.add_column(f"head {h + 1}", justify="right")
        for row in rows:
            table.add_row(str(row.rank), str(row.index), str(row.frame), f"{row.x:.1f}", f"{row.y:.1f}",
                          "-" if row.lane is None else str(row.lane),
                          "-" if row.on_route is None else ("yes" if row.on_route else "no"), row.occupant,
                          f"{row.weight:.4f}", *(f"{w:.4f}" for w in (row.head_weights if heads > 1 else ())))
        console.print(table)
        if stage == CROSS:
            mass = weights.last_frame().mass
            console.print("share of the weight on the current frame's nodes: "
                          + ", ".join(f"head {h + 1} {m:.1%}" for h, m in enumerate(mass))
                          + f"; mean {mass.mean():.1%}. A TOFG node's lane is not in the sample "
                            "(its lane_ids are the coarse lane graph's): its position and route flag are given.")
        elif not len(weights.rows):
            console.print(f"{stage}: the ego has no pair within the stage's radius")
    png = draw_attention(result, out)
    console.print(f"written: {png}" if png is not None else f"{out}: {MISSING}", markup=False)


@app.command()
def reproduce(
    out: Path = typer.Option(Path("reproduce_out"), "--out", help="Working folder: the world, scenes, shards, runs."),
    budget: str = typer.Option("cpu", "--budget", help="paper (the paper's data and protocol; days on a CPU), cpu "
                                                       "(a 2-core machine; see RESULTS.md) or smoke (minutes)."),
    results: Path | None = typer.Option(None, "--results", help="Where RESULTS.md and its pictures go (default --out)."),
    workers: int = typer.Option(2, "--workers", min=1, max=WORKERS_MAX,
                                help="Processes for synth, ingest, build and simulate."),
) -> None:
    """The paper's Tables I, III and IV end to end on a synthetic world.

    Synth, ingest, mine lane changes, split by log, build shards, compare every model and the
    reference predictors over several seeds, drive every seed's checkpoints and the reference
    planners in closed loop on random test drives, and write RESULTS.md (tables, margins over
    constant velocity, learning curves, the exact commands and their wall times). A rerun skips
    the stages that finished and resumes the one that did not."""
    from tofg_model.experiments.reproduce import reproduce as run_reproduce

    path = run_reproduce(out, budget, results, workers, echo=console.print)
    console.print(f"written: {path}")


@app.command()
def simulate(
    scenes: Path = typer.Option(..., "--scenes", exists=True, file_okay=False, help="Scenes folder (tofg-data ingest)."),
    scenarios: Path = typer.Option(..., "--scenarios", exists=True, dir_okay=False,
                                   help="Split scenario table (tofg-data mine, then split)."),
    checkpoints: list[Path] = typer.Option([], "--checkpoint", help="A trained checkpoint to drive (repeatable)."),
    planners: str = typer.Option("expert,constant-velocity,idm", "--planners",
                                 help="Reference planners beside the checkpoints: a comma list of expert, "
                                      "constant-velocity, idm (or none)."),
    out: Path = typer.Option(Path("simulate_out"), "--out", help="Folder: simulate.md, simulate.json, simulate.png."),
    split: str = typer.Option("test", "--split", help="Split the scenarios are drawn from."),
    num: int = typer.Option(50, "--num", min=1, max=100_000, help="Scenarios (the paper's 50), drawn with --seed."),
    duration_s: float = typer.Option(20.0, "--duration-s", min=0.1, max=MAX_DURATION_S,
                                     help="Seconds simulated per scenario (the paper's 20)."),
    replan_s: float = typer.Option(0.5, "--replan-s", min=0.1, max=MAX_DURATION_S,
                                   help="Seconds between replans: 0.5, the plans' own step, by default; 0.1 is "
                                        "nuPlan's 10 Hz."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="Seed of the scenario draw."),
    correction: str = typer.Option("causal", "--correction",
                                   help="The auto-correction (shorten an unsafe step along the plan, else stop): "
                                        "causal (checked against the current boxes moved on at constant velocity), "
                                        "oracle (against the logged future boxes) or off."),
    no_correction: bool = typer.Option(False, "--no-correction", help="The same as --correction off."),
    goal: str = typer.Option("mission", "--goal", help="Table IV's goal: mission (the scene's mission goal) or "
                                                       "end-of-drive (the expert's state at the end)."),
    controller: str = typer.Option("perfect", "--controller", help=CONTROLLER_HELP),
    plan_rollout: str = typer.Option("none", "--plan-rollout", help=PLAN_ROLLOUT_HELP),
    threads: int = typer.Option(1, "--threads", min=1, max=WORKERS_MAX,
                                help="Torch threads per scenario (fixed, so the numbers never depend on --workers)."),
    workers: int = typer.Option(1, "--workers", min=1, max=WORKERS_MAX, help="Scenarios run in parallel."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
    address: str | None = typer.Option(None, "--address", help="Ray cluster address (default: a local instance)."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Static TOFG maps cache (default OUT/_static; "
                                                                  "a build's SHARDS/_build/static is reused as is)."),
) -> None:
    """Drive checkpoints and reference planners in closed loop (Table IV).

    Each of --num scenarios of the split runs --duration-s: the planner replans every --replan-s
    from the TOFG (and each baseline's inputs) rebuilt online from the simulated ego and the
    replayed agents; the ego follows the plan perfectly (the paper) or by nuPlan's controller
    (--controller lqr). Scored by the paper's Table IV metrics and the nuPlan closed-loop metrics
    and score; tofg_model/simulation/README.md defines them all."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from tofg_model.simulation.config import CORRECTION_MODES, GOALS, CorrectionConfig, SimulationConfig
    from tofg_model.simulation.maps import MapStore
    from tofg_model.simulation.report import write_outputs
    from tofg_model.simulation.run import REFERENCE_PLANNERS, simulate as run_simulate

    references = [] if planners.strip() in ("", "none") else [p.strip() for p in planners.split(",")]
    unknown = [p for p in references if p not in REFERENCE_PLANNERS]
    if unknown:
        raise OptionError("--planners", f"unknown {', '.join(unknown)}; choose from {', '.join(REFERENCE_PLANNERS)}")
    mode = "off" if no_correction else correction
    if mode not in CORRECTION_MODES:
        raise OptionError("--correction", f"{correction!r}; choose from {', '.join(CORRECTION_MODES)}")
    if goal not in GOALS:
        raise OptionError("--goal", f"{goal!r}; choose from {', '.join(GOALS)}")
    _check_driving(controller, plan_rollout)
    try:  # every flag is checked above but the roll-out against the replan interval
        config = SimulationConfig(num=num, duration_s=duration_s, replan_s=replan_s, seed=seed, threads=threads,
                                  correction=CorrectionConfig(mode=mode), goal=goal, controller=controller,
                                  plan_rollout=plan_rollout)
    except ValueError as exc:
        raise OptionError("--plan-rollout", str(exc)) from None
    specs = tuple(references) + tuple(str(c) for c in checkpoints)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as bars:
        tasks: dict[str, int] = {}

        def on_progress(scenario: str, done: int, total: int, planner: str) -> None:
            if scenario not in tasks:
                tasks[scenario] = bars.add_task(scenario[-40:], total=total)
            bars.update(tasks[scenario], completed=done, total=total, description=f"{scenario[-32:]} {planner}")

        record = run_simulate(scenes, scenarios, specs, out, split=split, config=config, workers=workers,
                              executor=executor, address=address, cache_dir=cache_dir, on_progress=on_progress)
    written = write_outputs(record, out, MapStore(scenes, cache_dir or out / "_static"))
    failed = [r for r in record["results"] if "failed" in r]
    console.print(written.markdown.read_text(encoding="utf-8"))
    console.print("written: " + ", ".join(str(p) for p in (written.markdown, written.json, written.picture) if p))
    if written.picture is None:
        from tofg_model.pictures import MISSING

        console.print(f"simulate.png: {MISSING}", markup=False)
    if len(failed) == len(record["results"]):  # the report holds no run at all: that is a failure
        print_error(f"{scenarios}: every one of the {len(failed)} scenarios failed, e.g. {failed[0]['scenario']}: "
                    f"{failed[0]['failed']}")
        raise typer.Exit(1)


@app.command()
def dagger(
    checkpoint: Path = typer.Option(..., "--checkpoint", exists=True, dir_okay=False,
                                    help="The planner to drive (a trained checkpoint)."),
    scenes: Path = typer.Option(..., "--scenes", exists=True, file_okay=False, help="Scenes folder (tofg-data ingest)."),
    scenarios: Path = typer.Option(..., "--scenarios", exists=True, dir_okay=False,
                                   help="Split scenario table the drives are drawn from (tofg-data mine, split)."),
    shards: Path = typer.Option(..., "--shards", exists=True, file_okay=False,
                                help="The base shard set (a local folder): its shards go into --out unchanged."),
    out: Path = typer.Option(..., "--out", help="The new shard set: the base's shards and the relabelled drives."),
    split: str = typer.Option("train", "--split", help="Split the drives are drawn from (and the new samples join)."),
    num: int = typer.Option(100, "--num", min=1, max=100_000, help="Drives, drawn with --seed as simulate draws."),
    duration_s: float = typer.Option(20.0, "--duration-s", min=6.5, max=MAX_DURATION_S,
                                     help="Seconds per drive; states are sampled while the expert's 6 s future "
                                          "is inside it."),
    every_s: float = typer.Option(1.0, "--every-s", min=0.5, max=MAX_DURATION_S,
                                  help="A sample every this many seconds of a drive (a multiple of 0.5 s, the "
                                       "replan interval)."),
    max_offset_m: float = typer.Option(3.0, "--max-offset-m", min=0.1, max=20.0,
                                       help="A state farther than this from the expert's path is not relabelled."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="Seed of the drives' draw."),
    controller: str = typer.Option("perfect", "--controller", help=CONTROLLER_HELP),
    plan_rollout: str = typer.Option("none", "--plan-rollout", help=PLAN_ROLLOUT_HELP),
    workers: int = typer.Option(1, "--workers", min=1, max=WORKERS_MAX, help="Drives run in parallel."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
    address: str | None = typer.Option(None, "--address", help="Ray cluster address (default: a local instance)."),
) -> None:
    """Relabel a planner's own closed-loop drives by the expert, as shards (DAgger).

    Each of --num drives is the closed loop of `simulate` (causal auto-correction); every --every-s
    the sample the planner had is built from its simulated past, and its target is the expert's
    path and schedule from where the ego is, the lateral offset recovering over the distance
    driven (tofg_model/simulation/relabel.py). Writes a new shard set to --out: the base set's
    shards (each checked against its sha256) and one more shard per drive, in --split. Train the
    next planner on it with tofg-model train --shards OUT. Rerun to resume: finished drives are
    reused."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from tofg_model.simulation.config import SimulationConfig
    from tofg_model.simulation.dagger import DaggerConfig, dagger as run_dagger
    from tofg_model.simulation.relabel import RelabelConfig

    _check_driving(controller, plan_rollout)
    try:
        config = DaggerConfig(simulation=SimulationConfig(num=num, duration_s=duration_s, seed=seed,
                                                          controller=controller, plan_rollout=plan_rollout),
                              relabel=RelabelConfig(max_offset_m=max_offset_m), every_s=every_s)
    except ValueError as exc:
        raise OptionError("--every-s", str(exc)) from None
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as bars:
        task = bars.add_task("drives", total=None)
        summary = run_dagger(checkpoint, scenes, scenarios, shards, out, split=split, config=config, workers=workers,
                             executor=executor, address=address,
                             on_scenario=lambda done, total: bars.update(task, completed=done, total=total))
    console.print(f"{summary.scenarios} drives ({summary.reused} reused, {summary.failed} could not run): "
                  f"{summary.samples:,} relabelled samples, {summary.skipped:,} states too far from the expert's path; "
                  f"the planner was corrected {summary.corrections:,} times ({summary.stops:,} stops)")
    console.print(f"written: {summary.manifest}")
    if summary.failed == summary.scenarios:
        print_error(f"{scenarios}: none of the {summary.scenarios} drives could run (the manifest lists why)")
        raise typer.Exit(1)


@app.command()
def diagnose(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="A trained checkpoint, e.g. runs/NAME/best.pt."),
    model: str | None = typer.Option(None, "--model", help="Or a model name, diagnosed at its initialisation."),
    model_config: str | None = typer.Option(None, "--model-config", help="JSON object of model settings (with --model)."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="Initial weights of --model."),
    split: str = typer.Option("val", "--split", help="Split the model is diagnosed on."),
    samples: int = typer.Option(200, "--samples", min=1, max=100_000, help="Samples of --split diagnosed."),
    fit_split: str = typer.Option("train", "--fit-split", help="Split the linear probes are fitted on."),
    fit_samples: int = typer.Option(400, "--fit-samples", min=0, max=100_000,
                                    help="Samples the probes are fitted on (0: no probes)."),
    batch_size: int = typer.Option(16, "--batch-size", **TRAINING["batch_size"], help="Samples per forward pass."),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the diagnosis as JSON here."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help=CACHE_DIR_HELP),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """Look inside a model: norms, attention, dead units, gradients, probes, lights.

    Prints the mean output norm of every part (each graph layer's growth over its input), the
    entropy of TOFG-GAT's ego attention per head over ln(N), the share of never-firing units of
    every ReLU, the gradient norm per part on one training batch, linear probes (how much of
    the target's deviation from constant velocity each stage's ego features explain on held-out
    samples, beside the ego's agent_history), and whether the model reads the traffic lights: how
    far its predicted end point moves when every lit light is shown green, or red, over all
    samples and for the egos standing at t0. tofg_model/models/README.md, Conditioning."""
    from tofg_data.atomic_files import json_text, write_text_atomic
    from tofg_model.diagnostics.run import diagnose_shards, tables

    if (checkpoint is None) == (model is None):
        raise OptionError("--checkpoint, --model", "give a checkpoint or a model name, not both or neither")
    config = None
    if model_config:
        config = _model_settings("--model-config", model, json_object("--model-config", model_config))
    result = diagnose_shards(shards, checkpoint=checkpoint, model=model, model_config=config, seed=seed, split=split,
                             fit_split=fit_split, samples=samples, fit_samples=fit_samples, batch_size=batch_size,
                             cache_dir=cache_dir, cache_max_bytes=cache_max_bytes(cache_max_gb))
    for table in tables(result):
        console.print(table)
    if json_out is not None:
        write_text_atomic(json_out, json_text(result.to_dict(), indent=2) + "\n")
        console.print(f"written: {json_out}")


@app.command()
def breakdown(
    shards: str = typer.Option(..., "--shards", help="Shard set: a folder or a URL."),
    checkpoints: list[Path] = typer.Option([], "--checkpoint", help="A trained checkpoint (repeatable)."),
    references: str = typer.Option("constant-velocity,constant-turn-rate", "--references",
                                   help="Reference predictors beside the checkpoints: a comma list (or none)."),
    split: str = typer.Option("test", "--split", help="Split evaluated."),
    out: Path | None = typer.Option(None, "--out", help="Also write the table as Markdown here."),
) -> None:
    """Where each model wins or loses: ADE / FDE per kind of sample.

    Groups every sample of --split by what the ego does (lane change or keeps its lane; standing
    or moving at t0; stops, slows down, steady or speeds up) and prints each model's mean errors
    per group (tofg_model/experiments/breakdown.py defines the groups)."""
    from tofg_data.atomic_files import write_text_atomic
    from tofg_model.experiments.breakdown import breakdown as run_breakdown, markdown
    from tofg_model.checkpoint import check_shards, checkpoint_labels, model_from_checkpoint, read_checkpoint
    from tofg_model.models import REFERENCES, build_model
    from tofg_data.shards.shard_set import ShardSet

    names = [] if references.strip() in ("", "none") else [r.strip() for r in references.split(",")]
    unknown = [r for r in names if r not in REFERENCES]
    if unknown:
        raise OptionError("--references", f"unknown {', '.join(unknown)}; choose from {', '.join(REFERENCES)}")
    if not (names or checkpoints):
        raise OptionError("--checkpoint, --references", "nothing to break down: give a checkpoint or a reference")
    with ShardSet.open(shards) as shard_set:
        saved = [read_checkpoint(path) for path in checkpoints]
        for checkpoint in saved:
            check_shards(checkpoint, shard_set.location, shard_set.manifest)
        labels = checkpoint_labels([(str(path), c.model_name) for path, c in zip(checkpoints, saved)])
        models = {label: model_from_checkpoint(c) for label, c in zip(labels, saved)}
        models.update({name: build_model(name) for name in names})
        lines = markdown(run_breakdown(models, shard_set, split), list(models))
    console.print("\n".join(lines), markup=False)
    if out is not None:
        write_text_atomic(out, "\n".join(lines) + "\n")
        console.print(f"written: {out}")


@app.command()
def report(
    folder: Path = typer.Argument(..., exists=True, file_okay=False, help="A run folder, e.g. demo_out."),
) -> None:
    """Write FOLDER/REPORT.md: its pictures, tables and the commands that made them.

    The commands come from FOLDER/COMMANDS.txt (make demo logs each stage there)."""
    from tofg_model.experiments.report import write_report

    console.print(f"written: {write_report(folder)}")


if __name__ == "__main__":
    app()
