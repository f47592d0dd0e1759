"""`tofg-data`: the data stages. Thin: parse, call the library, print."""

from __future__ import annotations

import json
import time
from collections.abc import Collection, Sequence
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn
from rich.markup import escape
from rich.table import Table

from tofg_cli.common import (CACHE_MAX_GB, CACHE_MAX_GB_RANGE, CACHE_MAX_HELP, SEED_RANGE, WORKERS_MAX, ErrorBoundary,
                        OptionError, cache_max_bytes, png_path)
from tofg_data.dataset import MAX_SHARD_SIZE_MB
from tofg_data.nuplan.locations import LOCATIONS

console = Console()
if not console.is_terminal:  # logs and CI: wide enough that report tables stay readable
    console = Console(width=200)
app = typer.Typer(
    help="TOFG data pipeline: nuPlan logs -> Parquet scenes -> scenarios -> TOFG shards.",
    no_args_is_help=True,
    add_completion=False,
    cls=ErrorBoundary,
)
LOCATION_NAMES = ", ".join(loc.map_name for loc in LOCATIONS)
# the longest log synth writes or plot and mine read times of, in seconds: a day
LOG_MAX_S = 86_400


def _table(title: str, columns: Sequence[str], text: Collection[str] = ()) -> Table:
    """A summary table: the ``text`` columns left-aligned, the numbers right-aligned."""
    table = Table(title=title)
    for col in columns:
        table.add_column(col, justify="left" if col in text else "right")
    return table


class _LogBars:
    """An overall bar of logs plus one bar per log in progress (removed when it finishes)."""

    def __init__(self, verb: str, total: int, description: str = "") -> None:
        self.progress = Progress(TextColumn("{task.fields[what]}"), BarColumn(), TaskProgressColumn(),
                                 TimeElapsedColumn(), TextColumn("{task.description}"), console=console)
        self.overall = self.progress.add_task(description, total=total, what=f"[bold]{verb}[/bold] logs")
        self.per_log: dict[str, int] = {}

    def step(self, log: str, done_steps: int, steps: int, stage: str) -> None:
        if log not in self.per_log:
            self.per_log[log] = self.progress.add_task(log, total=steps, what="  one log  ")
        self.progress.update(self.per_log[log], completed=done_steps, description=f"{log}: {stage}")

    def finish(self, log: str, description: str) -> None:
        if log in self.per_log:
            self.progress.remove_task(self.per_log.pop(log))
        self.progress.update(self.overall, advance=1, description=description)

    def __enter__(self) -> _LogBars:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.progress.__exit__(*exc)


def _print_reports(db_paths: list[Path], maps_root: Path | None) -> None:
    from tofg_data.synth.report import log_reports

    table = _table("per log", ("log", "location", "duration s", "objects/frame (max)", "vehicles/frame", "ego m/s",
                               "vehicles m/s", "ego LC/h", "others LC/h", "ego intersections", "lights g/y/r/u",
                               "DB MB"), text=("log", "location"))

    def opt(v: float | int | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    for r in log_reports(db_paths, maps_root):
        lights = r.light_states
        table.add_row(
            r.log_name, r.location, f"{r.duration_s:.1f}", f"{r.objects_per_frame_mean:.1f} ({r.objects_per_frame_max})",
            f"{r.vehicles_per_frame_mean:.1f}", f"{r.ego_speed_mean_mps:.2f}", f"{r.vehicle_speed_mean_mps:.2f}",
            opt(r.ego_lane_changes_per_hour, ".1f"), opt(r.other_lane_changes_per_hour, ".0f"),
            opt(r.ego_intersections, "d"),
            f"{lights['green']}/{lights['yellow']}/{lights['red']}/{lights['unknown']}", f"{r.db_bytes / 1e6:.1f}",
        )
    console.print(table)


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Output folder: gets maps/ and nuplan-v1.1/splits/mini/ like a nuPlan download."),
    logs: int = typer.Option(2, "--logs", min=1, max=100_000, help="Number of logs to write."),
    duration_s: int = typer.Option(120, "--duration-s", min=30, max=LOG_MAX_S,
                                   help="Length of each log in seconds (a log needs 5 scenes)."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="Seed: the same seed and arguments give identical files."),
    location: list[str] = typer.Option(
        ["us-nv-las-vegas-strip"], "--location",
        help=f"Location of the logs; repeat to round-robin over several. One of: {LOCATION_NAMES}. "
             "Maps for all four are always written (the devkit opens all four)."),
    density: str = typer.Option("default", "--density", help="Traffic density: sparse, default or busy."),
    noise: bool = typer.Option(True, "--noise/--no-noise",
                               help="Perception-like noise on boxes and tracker breaks (off for exact tests)."),
    workers: int = typer.Option(1, "--workers", min=1, max=WORKERS_MAX, help="Logs simulated in parallel processes."),
    report: bool = typer.Option(False, "--report", help="Print per-log statistics at the end."),
    plot: bool = typer.Option(False, "--plot", help="Write OUT/plots/<log>.png: the middle frame of each log on its map."),
) -> None:
    """Write a synthetic nuPlan world: maps and logs in nuPlan's exact format.

    Maps of all four cities, and logs.

    Traffic is simulated (IDM car following, MOBIL lane changes of 3 to 5 s, signalised and
    all-way-stop intersections, cyclists, pedestrians, parked cars, work zones); the ego is one
    of the vehicles. Ground truth (true lanes, lane-change intervals) goes to Parquet sidecars
    next to each DB, never into it.
    """
    from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate

    config = SynthConfig(logs=logs, duration_s=duration_s, seed=seed, locations=tuple(location), density=density,
                         noise=noise)
    t0 = time.perf_counter()
    with _LogBars("synth", logs, "maps of 4 cities") as bars:
        stats = generate(out, config, workers=workers, on_log_done=lambda s: bars.finish(s.log_name, s.log_name),
                         on_progress=bars.step)
    wall = time.perf_counter() - t0
    simulated = sum(s.duration_s for s in stats)
    total_bytes = sum(s.db_bytes for s in stats)
    console.print(
        f"wrote {len(stats)} logs ({simulated:.0f} s of driving, {sum(s.boxes for s in stats):,} boxes, "
        f"{total_bytes / 1e6:.1f} MB) to {out / LOGS_DIR} and maps to {out / MAPS_DIR} in {wall:.1f} s "
        f"({simulated / wall:.1f} s of log per second)"
    )
    if report:
        _print_reports([out / LOGS_DIR / f"{s.log_name}.db" for s in stats], out / MAPS_DIR)
    if plot:
        from tofg_data.plots.log_frame import plot_log_frame

        for s in stats:
            png = plot_log_frame(out / LOGS_DIR / f"{s.log_name}.db", out / MAPS_DIR, out / "plots" / f"{s.log_name}.png")
            console.print(f"picture: {png}")


@app.command("plot")
def plot_cmd(
    db: Path = typer.Argument(..., help="A nuPlan log DB (.db), real or synthetic."),
    maps: Path = typer.Option(..., "--maps", help="Maps root (holds nuplan-maps-v1.0.json)."),
    out: Path = typer.Option(Path("frame.png"), "--out", help="PNG to write."),
    at_s: float | None = typer.Option(None, "--at-s", min=0, max=LOG_MAX_S,
                                      help="Seconds into the log (default: the middle)."),
    radius_m: float = typer.Option(80.0, "--radius-m", min=1, max=10_000,
                                   help="Half width of the view around the ego."),
) -> None:
    """Draw one frame of a log on its map (PNG).

    Lanes, lights, crosswalks, every box, the ego's path."""
    from tofg_data.plots.log_frame import plot_log_frame

    png = plot_log_frame(db, maps, png_path("--out", out), at_s=at_s, radius_m=radius_m)
    console.print(f"picture: {png}")


def _tofg_config(preset_name: str, config_file: Path | None):
    from tofg_data.tofg.config import load_config, preset

    if config_file:
        return load_config(config_file)
    try:
        return preset(preset_name)
    except ValueError as exc:
        raise OptionError("--preset", str(exc)) from None


@app.command()
def render(
    scenes: Path = typer.Option(..., "--scenes", help="Scenes folder written by tofg-data ingest."),
    scenarios: Path = typer.Option(..., "--scenarios", help="Scenario table from tofg-data mine / split."),
    scenario: str = typer.Option("0", "--scenario", help="Row number in the table, or the anchor token (hex)."),
    out: Path = typer.Option(Path("sample.png"), "--out", help="PNG to write."),
    preset_name: str = typer.Option("paper", "--preset", help="TOFG config preset: paper or fast."),
    config_file: Path | None = typer.Option(None, "--config", help="JSON file of TOFG config fields (overrides --preset)."),
    edges: str = typer.Option("succ_1,interact,temporal", "--edges",
                              help="Edge types to draw: comma-separated succ_1..succ_4, pred_1..pred_4, left, right, "
                                   "interact, temporal; or all / none."),
) -> None:
    """Build one scenario's TOFG and draw it (PNG).

    Segments coloured by occupancy and flow, edges by type,
    the ego's nodes in red, older frames fainter, the ego's future dashed."""
    import polars as pl

    from tofg_data.plots.tofg_sample import parse_edge_types, plot_sample
    from tofg_data.tofg.scenario_samples import ScenarioSampler, select_scenario

    png_path("--out", out)
    config = _tofg_config(preset_name, config_file)
    try:
        edge_types = parse_edge_types(edges)
        row = select_scenario(pl.read_parquet(scenarios), scenario)
        sample = ScenarioSampler(scenes, config).build(row)
    except KeyError as exc:  # no such row or token in the table
        raise ValueError(exc.args[0]) from None
    except pl.exceptions.PolarsError as exc:  # not a scenario table
        raise ValueError(f"{scenarios}: {exc}") from None
    png = plot_sample(sample, out, edge_types, radius_m=config.map_radius_m)  # out checked before the build
    frames = sample["agent_history"].shape[1]
    console.print(f"{row['log']} @ {row['anchor_token']} ({row.get('kind', '')}): "
                  f"{len(sample['node_features']) // frames} nodes x {frames} frames, {len(sample['edge_type'])} edges, "
                  f"{int(sample['node_features'][:, 4].sum())} occupied")
    console.print(f"picture: {png}")


@app.command()
def ingest(
    inputs: list[Path] = typer.Argument(..., help="Log DBs (.db) or folders searched recursively for them."),
    maps: Path = typer.Option(..., "--maps", help="Maps root (holds nuplan-maps-v1.0.json)."),
    out: Path = typer.Option(..., "--out", help="Scenes folder: <table>/location=<map>/log=<log>/part-0.parquet."),
    workers: int = typer.Option(1, "--workers", min=1, max=WORKERS_MAX,
                                help="Logs ingested in parallel (local processes or Ray CPUs)."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or ray (one task per log)."),
    address: str | None = typer.Option(None, "--address", help="Ray cluster address (e.g. auto); none starts a local Ray."),
    force: bool = typer.Option(False, "--force", help="Redo logs already ingested from the same content."),
    keep_going: bool = typer.Option(True, "--keep-going/--fail-fast",
                                    help="After a bad log, go on with the others (default) or stop."),
) -> None:
    """Turn nuPlan log DBs into partitioned, zstd Parquet scenes and lane graphs.

    Hive-partitioned (schema: tofg_data/ingest/SCHEMA.md), plus each used map's lane graph once.

    Incremental: logs already ingested from the same content and format version are skipped.
    Each log appears whole or not at all. A bad log is reported with file, table, row and
    reason; the others go on; the exit code is 1 if anything failed.
    """
    from tofg_data.ingest.ingest_log import FAILED
    from tofg_data.ingest.run import IngestConfig, find_logs
    from tofg_data.ingest.run import ingest as run_ingest

    n_logs = len(find_logs(inputs))
    if executor not in ("local", "ray"):
        raise OptionError("--executor", f"must be local or ray, got {executor!r}")
    config = IngestConfig(workers=workers, executor=executor, address=address, force=force, keep_going=keep_going)
    with _LogBars("ingest", n_logs) as bars:

        def done(o) -> None:
            bars.finish(o.log, f"{o.log} {o.status}")
            if o.status == FAILED:
                where = ", ".join(f"{k} {v}" for k, v in (("table", o.table), ("column", o.column), ("row", o.row)) if v)
                console.print(f"[red]failed[/red] {escape(o.db_path)}{escape(': ' + where) if where else ''}: "
                              f"{escape(str(o.reason))}")

        summary = run_ingest(inputs, maps, out, config, on_log_done=done, on_progress=bars.step)
    table = _table(f"ingest into {out}", ("logs ok", "skipped", "failed", *summary.rows().keys(), "seconds",
                                          "peak RSS MB/worker"))
    peak = max((o.peak_rss_mb for o in summary.outcomes), default=0.0)
    table.add_row(str(summary.count("ok")), str(summary.count("skipped")), str(summary.count(FAILED)),
                  *(f"{v:,}" for v in summary.rows().values()), f"{summary.seconds:.1f}", f"{peak:.0f}")
    console.print(table)
    for name, reason in summary.map_failures:
        console.print(f"[red]map failed[/red] {name}: {escape(reason)}")
    if summary.failed:
        raise typer.Exit(1)


@app.command()
def mine(
    scenes: Path = typer.Argument(..., help="Scenes folder written by tofg-data ingest."),
    kind: str = typer.Option("lane-change", "--kind", help="lane-change (mined from geometry), departure (the ego leaving a "
                                                      "stop, mined from its speed), random, or tag:<type>."),
    out: Path = typer.Option(Path("scenarios.parquet"), "--out", help="Scenario table to write (Parquet)."),
    actors: str = typer.Option("ego", "--actors", help="lane-change: ego, or all (every tracked vehicle)."),
    anchor_offset_s: float = typer.Option(-1.0, "--anchor-offset-s", min=-60, max=60,
                                          help="lane-change, departure: the first anchor's time relative to the "
                                               "crossing, or to the departure."),
    anchors_per_change: int = typer.Option(1, "--anchors-per-change", min=1, max=1000,
                                           help="lane-change, departure: anchors per event, going back from the "
                                                "first by --anchor-spacing-s (the paper's data: see the README); "
                                                "of a departure, those while the ego still stands."),
    anchor_spacing_s: float = typer.Option(0.5, "--anchor-spacing-s", min=0.05, max=60,
                                           help="lane-change, departure: time between the anchors of one event."),
    spacing_s: float = typer.Option(1.0, "--spacing-s", min=0.05, max=LOG_MAX_S,
                                    help="random: minimum spacing of anchors in a log."),
    count: int | None = typer.Option(None, "--count", min=1, max=10**9,
                                     help="random: how many anchors in all (default: every one)."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="random: seed."),
) -> None:
    """Find scenario anchors whose history and future lie inside their log.

    Each anchor has the 1.5 s history and 6 s future of docs/TOFG_SPEC.md §1 inside its log.

    Lane changes are mined from geometry (map matching with hysteresis; moves between
    neighbouring lanes), not read from tags: real nuPlan tags only 22 frames of mini as
    changing_lane. Prints counts per location and kind and, where changing_lane tags exist, how
    mined changes and tags agree.

    Departures are the ego's stops (slower than 0.5 m/s for at least 1 s) and the frame it
    drives off, from its logged speed: the moment a planner must learn to start again.
    """
    from tofg_data.mining.mine import MineConfig, write_scenarios
    from tofg_data.mining.mine import mine as run_mine

    config = MineConfig(kind=kind, actors=actors, anchor_offset_s=anchor_offset_s,
                        anchors_per_change=anchors_per_change, anchor_spacing_s=anchor_spacing_s,
                        spacing_s=spacing_s, count=count, seed=seed)
    result = run_mine(scenes, config)
    write_scenarios(result.scenarios, out)
    table = _table(f"{result.scenarios.height} scenarios -> {out}", ("location", "kind", "scenarios"),
                   text=("location", "kind"))
    for row in result.scenarios.group_by(["location", "kind"]).len().sort(["location", "kind"]).iter_rows():
        table.add_row(*map(str, row))
    console.print(table)
    console.print(f"dropped {result.dropped} anchors without full history and future")
    if result.tag_agreement:
        a = result.tag_agreement
        console.print(f"agreement with changing_lane tags: {a['mined_with_tag']:.1%} of mined ego changes hold a tag, "
                      f"{a['tag_runs_mined']:.1%} of tagged runs are mined")


@app.command()
def split(
    scenarios: Path = typer.Argument(..., help="Scenario table from tofg-data mine (Parquet)."),
    ratios: str = typer.Option("0.7,0.15,0.15", "--ratios", help="train,val,test shares, summing to 1."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="Seed of the hash-based assignment."),
    group_by: str = typer.Option("log", "--group-by",
                                 help="log (leak-free, default) or scenario (the paper's random split)."),
    previous: Path | None = typer.Option(None, "--previous",
                                         help="An earlier split file: its groups keep their split (stability)."),
    out: Path | None = typer.Option(None, "--out", help="Where to write (default: over SCENARIOS)."),
) -> None:
    """Add a train/val/test column to a scenario table, by whole logs.

    Whole logs per split by default, stratified by location and
    kind, deterministic for a seed; with --previous, groups already assigned never move."""
    from tofg_data.split import SPLITS, SplitConfig, split_file

    try:
        shares = tuple(float(r) for r in ratios.split(","))
        config = SplitConfig(ratios=shares, seed=seed, group_by=group_by)
    except ValueError as exc:  # not numbers, or not three shares of 1
        raise OptionError("--ratios", f"{ratios!r}: {exc}") from None
    report = split_file(scenarios, out or scenarios, config, previous)
    unit = "logs" if group_by == "log" else "scenarios"
    table = _table(f"{report.scenarios} scenarios in {report.groups} {unit} -> {out or scenarios}",
                   ("split", "target", unit, "scenarios", f"share of {unit}", "share of scenarios"), text=("split",))
    for sh in report.splits:
        table.add_row(sh.split, f"{sh.target:.2f}", str(sh.groups), str(sh.scenarios), f"{sh.group_ratio:.3f}",
                      f"{sh.scenario_ratio:.3f}")
    console.print(table)
    strata = _table("per stratum", ("location", "kind", *(f"{s} {unit}" for s in SPLITS), "deviation"),
                    text=("location", "kind"))
    for st in report.strata:
        strata.add_row(st.location, st.kind, *map(str, st.groups), f"{st.deviation:.2f}")
    console.print(strata)
    if group_by == "scenario":
        console.print(f"{report.test_overlapping_train} test scenarios overlap in time a train scenario of the same log")


@app.command()
def perturb(
    scenarios: list[Path] = typer.Argument(..., help="Split scenario tables (tofg-data split), e.g. lane changes "
                                            "and random anchors split with --previous; their rows are joined."),
    out: Path = typer.Option(..., "--out", help="The joined table with the perturbed copies (Parquet)."),
    copies: int = typer.Option(1, "--copies", min=1, max=16, help="Perturbed copies of each chosen row."),
    min_lateral_m: float = typer.Option(0.5, "--min-lateral-m", min=0.0, max=5.0,
                                        help="Smallest sideways displacement of the ego at the anchor."),
    max_lateral_m: float = typer.Option(1.5, "--max-lateral-m", min=0.0, max=5.0,
                                        help="Largest sideways displacement of the ego at the anchor."),
    splits: str = typer.Option("train", "--splits", help="Splits whose rows get copies, comma-separated "
                               "(train only by default: validation and test measure on logged drives)."),
    seed: int = typer.Option(0, "--seed", **SEED_RANGE, help="Seed of the displacements (hashed per row)."),
) -> None:
    """Join split scenario tables and add perturbed copies of their training rows.

    ChauffeurNet's synthesised perturbations: a copy's ego is displaced sideways at the anchor
    (a size uniform in [--min-lateral-m, --max-lateral-m], a random side), building up smoothly
    over the history and gone 3 s into the future, so a planner trained on it learns to steer back
    onto its line, which open-loop data never shows. build reads the perturb_lateral_m column."""
    from tofg_data.augment import PerturbConfig, perturb_tables

    try:
        config = PerturbConfig(copies=copies, min_lateral_m=min_lateral_m, max_lateral_m=max_lateral_m,
                               splits=tuple(s.strip() for s in splits.split(",") if s.strip()), seed=seed)
    except ValueError as exc:  # each message starts with the flag it is about
        flag, _, reason = str(exc).partition(" ")
        raise OptionError(flag, reason) from None
    report = perturb_tables(scenarios, out, config)
    table = _table(f"{report.rows_in} scenarios ({report.duplicates} duplicates dropped) + {report.perturbed} "
                   f"perturbed copies (mean |displacement| {report.mean_abs_lateral_m:.2f} m) -> {out}",
                   ("split", "scenarios", "perturbed copies"), text=("split",))
    for split_name, (rows, added) in report.per_split.items():
        table.add_row(split_name, str(rows), str(added))
    console.print(table)


@app.command()
def stats(
    dbs: list[Path] = typer.Argument(..., help="Log DB files (.db) or folders of them."),
    maps: Path | None = typer.Option(None, "--maps", help="Maps root, to count intersections traversed."),
) -> None:
    """Per-log statistics of nuPlan log DBs, real or synthetic.

    Objects per frame, speeds,
    lane changes per hour (synthetic ground truth), intersections, traffic-light states."""
    paths = []
    for p in dbs:
        paths += sorted(p.glob("*.db")) if p.is_dir() else [p]
    if not paths:
        raise OptionError("DBS", f"no .db files in {', '.join(map(str, dbs))}")
    _print_reports(paths, maps)


@app.command()
def build(
    scenes: Path = typer.Argument(..., help="Scenes folder written by tofg-data ingest."),
    scenarios: Path = typer.Argument(..., help="Scenario table with a split column (tofg-data mine, then split)."),
    out: Path = typer.Option(..., "--out", help="Shard set folder: <split>/shard-*.tofg and manifest.json."),
    preset_name: str = typer.Option("paper", "--preset", help="TOFG config preset: paper or fast."),
    config_file: Path | None = typer.Option(None, "--config", help="JSON file of TOFG config fields (overrides --preset)."),
    splits: str = typer.Option("train,val,test", "--splits", help="Splits to build, comma-separated."),
    shard_size_mb: float = typer.Option(64.0, "--shard-size-mb", min=0.001, max=MAX_SHARD_SIZE_MB,
                                        help="Target size of one shard."),
    storage: str = typer.Option("factorised", "--storage",
                                help="factorised (static map part once, sparse occupancy; smaller) or materialised; "
                                     "readers yield the same tensors."),
    workers: int = typer.Option(1, "--workers", min=1, max=WORKERS_MAX,
                                help="Worker processes (or Ray tasks at once)."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
    address: str | None = typer.Option(None, "--address", help="Ray cluster address (default: a local Ray)."),
) -> None:
    """Build TOFG shards for the scenarios of the chosen splits.

    Deterministic (the same bytes for any --workers or executor) and resumable: a killed build
    run again skips the shards it finished. Samples that cannot be built are listed in the
    manifest with their reason, never dropped silently; the exit code is 1 if there are any.
    """
    from tofg_data.dataset.run import BuildConfig, build_shards

    config = _tofg_config(preset_name, config_file)
    build_config = BuildConfig(tofg=config, splits=tuple(s.strip() for s in splits.split(",") if s.strip()),
                               shard_size_mb=shard_size_mb, storage=storage, workers=workers, executor=executor,
                               address=address)
    progress = Progress(TextColumn("[bold]build[/bold]"), BarColumn(), TaskProgressColumn(), TimeElapsedColumn(),
                        TextColumn("{task.description}"), console=console)
    with progress:
        task = progress.add_task("planning", total=None)

        def shard_done(result) -> None:
            progress.update(task, advance=1, description=f"{result.file} {'skipped' if result.skipped else 'built'}")

        def step(unit: str, done: int, total: int, stage: str) -> None:
            progress.update(task, description=f"{unit}: {done}/{total} samples")

        summary = build_shards(scenes, scenarios, out, build_config, on_shard_done=shard_done, on_progress=step,
                               on_plan=lambda shards: progress.update(task, total=shards, description="shards"))
    table = _table(f"shards -> {out} ({summary.samples_per_shard} samples per shard, {summary.seconds:.1f} s)",
                   ("split", "shards", "built", "skipped", "samples", "failed", "MB", "KB/sample"), text=("split",))
    for split in build_config.splits:
        rows = [r for r in summary.shards if r.split == split]
        if not rows:
            continue
        samples, size = sum(r.samples for r in rows), sum(r.bytes for r in rows)
        table.add_row(split, str(len(rows)), str(sum(not r.skipped for r in rows)), str(sum(r.skipped for r in rows)),
                      f"{samples:,}", str(sum(len(r.failures) for r in rows)), f"{size / 1e6:.1f}",
                      f"{size / max(samples, 1) / 1e3:.1f}")
    console.print(table)
    for r in summary.shards:
        for f in r.failures:
            console.print(f"[yellow]not built[/yellow] {escape(f['log'])} @ {f['anchor_token']}: {escape(f['reason'])}")
    console.print(f"manifest: {summary.manifest}")
    if summary.failures:
        raise typer.Exit(1)


@app.command()
def verify(
    shards: str = typer.Argument(..., help="Shard set: a folder or an fsspec URL (http://..., s3://...)."),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE,
                                       help="Largest shard downloaded (one at a time, to a temporary folder), in GB."),
) -> None:
    """Check a shard set: manifest, checksums, and every sample as training reads it.

    The manifest, every shard's size, sha256 and structure, and that every
    sample decodes and holds a TOFG sample that training can use as it is (shapes, index ranges,
    finite values, size once materialised: at most $TOFG_MAX_SAMPLE_MB MiB, default 256), and that
    its config and splits are what training reads (a valid TOFG config; train and val samples). Names
    each shard (and sample) that is wrong; exit code 1 if any. A set that verify passes can be
    trained on."""
    from tofg_data.shards.verify import verify_shards
    from tofg_data.tofg.factorised import materialiser, training_problems

    report = verify_shards(shards, sample_check=materialiser, set_check=training_problems,
                           max_download_bytes=cache_max_bytes(cache_max_gb))
    console.print(escape(str(report)))
    if not report.ok:
        raise typer.Exit(1)


@app.command("inspect")
def inspect_cmd(
    shards: str = typer.Argument(..., help="Shard set: a folder or an fsspec URL."),
    max_samples: int = typer.Option(2000, "--max-samples", min=1, max=10**9,
                                    help="Samples decoded per split for the statistics."),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """What a shard set holds: samples, nodes, edges, bytes, config and sources.

    Samples per split and kind, nodes and edges per sample, bytes per
    sample, the config and the sources it was built from. A local folder is read in place
    (nothing is written); a remote set is cached under ~/.cache/tofg/shards."""
    from tofg_data.dataset.inspection import inspect_shards

    report = inspect_shards(shards, max_samples=max_samples, cache_max_bytes=cache_max_bytes(cache_max_gb))
    m = report.manifest
    table = _table(report.location, ("split", "shards", "samples", "failed", "KB/sample", "kinds (scanned)",
                                     "nodes/frame mean|med|max", "edges mean|med|max"),
                   text=("split", "kinds (scanned)"))
    for s in report.splits:
        table.add_row(s.split, str(s.shards), f"{s.samples:,}", str(s.failures), f"{s.bytes / max(s.samples, 1) / 1e3:.1f}",
                      ", ".join(f"{k} {v}" for k, v in s.kinds.items()) + f" ({s.scanned})",
                      "{:.0f} | {:.0f} | {}".format(*s.nodes_per_frame), "{:.0f} | {:.0f} | {}".format(*s.edges))
    console.print(table)
    for s in report.splits:
        console.print(f"{s.split} edges per sample: " + ", ".join(f"{k} {v:.0f}" for k, v in s.edge_types.items()))
    console.print(f"config {m.config_hash[:16]}: {escape(json.dumps(m.config, sort_keys=True))}")
    console.print(f"code version {m.code_version}, format version {m.format_version}; "
                  f"{len(m.sources.get('logs', {}))} source logs, scenarios {', '.join(m.sources.get('scenarios', {}))}")


@app.command()
def card(
    shards: str = typer.Argument(..., help="Shard set: a folder or an fsspec URL."),
    out: Path = typer.Option(None, "--out", help="Where to write the card (default: SHARDS/README.md, which makes "
                             "the folder a dataset repository; required for a URL or a set not built here)."),
    scenes: Path = typer.Option(None, "--scenes", help="The scenes folder the shards were built from: adds hours "
                                "of driving, locations and, for a synthetic world, its generator, version and seed."),
    name: str = typer.Option(None, "--name", help="The card's title (default: from the folder's name)."),
    max_samples: int = typer.Option(2000, "--max-samples", min=1, max=10**9,
                                    help="Samples decoded per split for the statistics."),
    cache_max_gb: float = typer.Option(CACHE_MAX_GB, "--cache-max-gb", **CACHE_MAX_GB_RANGE, help=CACHE_MAX_HELP),
) -> None:
    """Write a shard set's dataset card (Hugging Face layout).

    From its manifest and samples: provenance, TOFG config and hash, counts per split and kind,
    node and edge statistics, bytes and checksums, versions, how to load it, licence, intended use
    and limitations. Publishing a folder with its card: tofg_data/shards/README.md, section 5a."""
    from tofg_data.dataset.card import dataset_card, write_card

    if out is None and "://" in shards:
        raise OptionError("--out", "required for a shard set at a URL")
    text = dataset_card(shards, scenes, name=name, max_samples=max_samples,
                        cache_max_bytes=cache_max_bytes(cache_max_gb))
    console.print(f"written: {write_card(Path(shards), text, out)}")


if __name__ == "__main__":  # last: every command above is registered before the app runs
    app()
