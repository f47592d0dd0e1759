"""``tofg-model dagger``: DAgger's dataset aggregation for a learned planner (Ross, Gordon and Bagnell,
2011, "A Reduction of Imitation Learning and Structured Prediction to No-Regret Online Learning").

A planner trained on logged drives only ever saw the expert's states; in the closed loop it makes
small errors, reaches states the logs never held, and its errors compound. DAgger drives the
training scenarios with the planner itself, as ``simulate`` does (same rollout, same causal
auto-correction, same controller and plan roll-out), and at every ``every_s`` of each drive builds
the sample the planner had at that state: the TOFG and inputs rebuilt from its simulated past and
the logged world up to then, with the expert's way on from there as the target (``relabel.py``).
Training the next planner on the base samples and these together is one DAgger iteration.

The output is a new shard set: the base shard set's shards (linked or copied, each checked
against the base manifest's sha256) and one more shard per driven scenario under
``dagger/<checkpoint>/`` (the first 12 hex digits of the driving checkpoint's sha256: a second
iteration's base holds the first one's drives, which stay beside the new ones), in the split its
scenario was drawn from (``train`` by default: drives of another split stay in it, so
no validation or test log reaches training). Scenarios are drawn as ``simulate`` draws them
(``scenarios.py``). A scenario that cannot run is listed in the manifest's failures; a state
too far from the expert's path to relabel is counted, not built. A run is resumable: a scenario
whose shard and record are there with the same inputs is not driven again.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from tofg_data.atomic_files import atomic_output, json_text, write_text_atomic
from tofg_data.configs import canonical_json, config_hash
from tofg_data.dataset.shard_job import SAMPLE_ERRORS, stored_form
from tofg_data.output_folders import claim_folder
from tofg_data.shards.manifest import Failure, Manifest, ShardEntry, read_manifest, write_manifest
from tofg_data.shards.shard_set import sha256_file
from tofg_data.shards.writer import ShardWriter
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.factorised import max_sample_bytes
from tofg_data.tofg.sample import decode_provenance, encode_provenance
from tofg_data.version import code_version
from tofg_data.executors import make_executor
from tofg_model.checkpoint import read_checkpoint
from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.planners.model_planner import ModelPlanner
from tofg_model.simulation.relabel import ExpertPath, RelabelConfig, relabelled_target
from tofg_model.simulation.rollout import observe, roll_out
from tofg_model.simulation.scenarios import draw_scenarios
from tofg_model.simulation.world import WORLD_ERRORS, read_world, scenario_name

DAGGER_FOLDER = "dagger"  # the relabelled shards, inside the output shard set, a folder per driving checkpoint
RECORDS = "_dagger"  # one record per driven scenario: what a resumed run reuses
KIND = "dagger"  # the samples' scenario kind (provenance; inspect counts it)


@dataclass(frozen=True)
class DaggerConfig:
    """What is driven (``simulation``: scenarios, duration, correction; ``num`` defaults to 100 here)
    and how it is sampled and relabelled: a sample every ``every_s`` of each drive (a multiple of
    the replan interval: a state the planner planned from)."""

    simulation: SimulationConfig = field(default_factory=lambda: SimulationConfig(num=100))
    relabel: RelabelConfig = field(default_factory=RelabelConfig)
    every_s: float = 1.0

    def __post_init__(self) -> None:
        ratio = self.every_s / self.simulation.replan_s
        if not 0 < self.every_s <= self.simulation.duration_s or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"DaggerConfig.every_s ({self.every_s!r}) must be a multiple of the replan interval "
                             f"({self.simulation.replan_s:g} s) within the drive ({self.simulation.duration_s:g} s)")

    @property
    def every_steps(self) -> int:
        return int(round(self.every_s / self.simulation.step_s))


@dataclass(frozen=True)
class DaggerJob:
    scenes: Path
    cache_dir: Path
    row: dict
    checkpoint: Path
    config: DaggerConfig
    tofg: TofgConfig
    storage: str
    out: Path
    folder: str  # the shard set's folder of this checkpoint's drives
    index: int
    key: str  # the hash of everything the scenario's shard depends on


@dataclass(frozen=True)
class DaggerSummary:
    """What a run made: the new manifest, drives (failed ones, reused ones) and samples."""

    manifest: Path
    scenarios: int
    failed: int
    samples: int
    skipped: int  # states too far from the expert's path to relabel
    reused: int  # scenarios a resumed run did not drive again
    corrections: int
    stops: int


def dagger_states(config: DaggerConfig, future_steps: int, future_step_s: float) -> list[int]:
    """The simulation steps sampled in each drive: every ``every_steps`` after the start (the start
    is the logged state itself), while the expert's whole future (``future_steps`` of
    ``future_step_s``) is still inside the drive."""
    sim = config.simulation
    last = sim.steps - int(round(future_steps * future_step_s / sim.step_s))
    return list(range(config.every_steps, last + 1, config.every_steps))


def relabel_drive(job: DaggerJob) -> dict:
    """Drive one scenario with the checkpoint and write its relabelled samples as one shard; the
    scenario's record (``failed`` with the reason if it cannot run)."""
    record_path = job.out / RECORDS / f"{job.index:05d}.json"
    shard = f"{job.folder}/{job.index:05d}.tofg"
    if record_path.is_file():
        record = json.loads(record_path.read_text(encoding="utf-8"))
        if record.get("key") == job.key and ("failed" in record or (job.out / shard).is_file()):
            return {**record, "reused": True}
    sim = job.config.simulation
    torch.set_num_threads(sim.threads)
    row, name = job.row, scenario_name(job.row)
    maps = MapStore(job.scenes, job.cache_dir)
    base = {"key": job.key, "index": job.index, "scenario": name, "log": row["log"],
            "anchor_token": row["anchor_token"]}
    try:
        world = read_world(job.scenes, row, maps, job.tofg, sim)
    except WORLD_ERRORS as exc:
        record = {**base, "failed": f"{type(exc).__name__}: {exc}"}
        write_text_atomic(record_path, json_text(record, sort_keys=True) + "\n")
        return record
    planner = ModelPlanner.driven_as(job.checkpoint, maps, sim)
    planner.prepare(row["location"])
    rollout = roll_out(world, planner, sim)
    log = world.log
    t = log.frame_timestamp_us
    path = ExpertPath.of_log(log, int(t[world.frames[0]]), int(t[world.frames[-1]]))
    static = maps.static(row["location"], job.tofg)
    limit = max_sample_bytes()
    skipped, unbuilt = 0, []
    x, y, yaw = rollout.ego.x, rollout.ego.y, rollout.ego.yaw
    with ShardWriter(job.out / shard) as writer:
        for k in dagger_states(job.config, job.tofg.future_steps, job.tofg.future_step_s):
            state = observe(world, k, x, y, yaw)
            ex, ey, eyaw = state.ego_pose
            target = relabelled_target(path, int(state.log.frame_timestamp_us[state.frame]), ex, ey, eyaw,
                                       job.tofg.future_step_s, job.tofg.future_steps, job.config.relabel)
            if target is None:
                skipped += 1
                continue
            try:
                sample = build_tofg(static, state.log, state.frame, job.tofg, kind=KIND, with_future=False)
                sample["target"] = target
                provenance = decode_provenance(sample["provenance"])
                sample["provenance"] = encode_provenance(**provenance, dagger_step=k, planner=planner.model_name)
                stored = stored_form(sample, job.storage, limit)
            except SAMPLE_ERRORS as exc:  # as build does: listed (the manifest's failures), never dropped unsaid
                unbuilt.append(f"step {k}: {type(exc).__name__}: {exc}")
                continue
            writer.add(stored)
    info = writer.close()
    record = {**base, "file": shard, "samples": info.samples, "bytes": info.bytes, "sha256": info.sha256,
              "skipped": skipped, "unbuilt": unbuilt, "corrections": rollout.corrections, "stops": rollout.stops}
    write_text_atomic(record_path, json_text(record, sort_keys=True) + "\n")
    return record


def copy_base_shards(base: Path, manifest: Manifest, out: Path) -> None:
    """Every shard of the base set into ``out`` at the same relative path: a hard link where the
    file system allows, else a copy; each checked against the base manifest's sha256 (ValueError
    naming the file on a mismatch). A shard already there with the right sha256 is kept."""
    for entry in manifest.shards:
        src, dst = base / entry.file, out / entry.file
        if dst.is_file() and sha256_file(dst) == entry.sha256:
            continue
        if sha256_file(src) != entry.sha256:
            raise ValueError(f"{src}: its sha256 is not the one {base / 'manifest.json'} records: the base shard set "
                             "is damaged (run tofg-data verify on it)")
        dst.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(dst) as tmp:
            try:
                os.link(src, tmp)
            except OSError:
                shutil.copyfile(src, tmp)


def dagger(checkpoint: Path, scenes: Path, scenarios: Path, base_shards: Path, out: Path, *, split: str = "train",
           config: DaggerConfig = DaggerConfig(), workers: int = 1, executor: str = "local",
           address: str | None = None, on_scenario: Callable[[int, int], None] | None = None) -> DaggerSummary:
    """One DAgger iteration's data (module docstring): the shard set ``out`` = ``base_shards`` +
    ``checkpoint``'s relabelled drives of ``split``, in that split; ``on_scenario(done, total)`` as drives finish.
    ValueError on inputs that do not fit together."""
    checkpoint, scenes, scenarios, base, out = map(Path, (checkpoint, scenes, scenarios, base_shards, out))
    if out.resolve() == base.resolve() or base.resolve() in out.resolve().parents:
        raise ValueError(f"{out}: the new shard set must be a folder of its own, not {base} or inside it")
    manifest = read_manifest(base)
    saved = read_checkpoint(checkpoint)
    if canonical_json(saved.tofg_config.to_dict()) != canonical_json(manifest.config["tofg"]):
        raise ValueError(f"{checkpoint} was trained on another TOFG configuration than {base}'s: its relabelled "
                         "samples would not be of the same kind as the base set's")
    checkpoint_sha256 = sha256_file(checkpoint)
    folder = f"{DAGGER_FOLDER}/{checkpoint_sha256[:12]}"
    if any(entry.file.startswith(folder + "/") for entry in manifest.shards):
        raise ValueError(f"{base} already holds the drives of {checkpoint} ({folder}/): relabel a newer "
                         "checkpoint's drives, or start from the set before them")
    rows = draw_scenarios(scenes, scenarios, split, config.simulation, saved.tofg_config)
    claim_folder(out, "tofg-model dagger")
    copy_base_shards(base, manifest, out)
    cache_dir = out / "_static"  # ours: nothing is written into the base set (its static maps are the same)
    maps = MapStore(scenes, cache_dir)
    for location in sorted({r["location"] for r in rows}):  # built once here, not by racing workers
        maps.lanes(location), maps.drivable(location), maps.static(location, saved.tofg_config)
    inputs = {"checkpoint_sha256": checkpoint_sha256, "config": asdict(config),
              "storage": manifest.config["storage"]}
    jobs = [DaggerJob(scenes, cache_dir, row, checkpoint, config, saved.tofg_config, manifest.config["storage"], out,
                      folder, i, config_hash({**inputs, "scenario": scenario_name(row)})) for i, row in enumerate(rows)]
    records = []
    for record in make_executor(executor, workers, address).map_unordered(relabel_drive, jobs):
        records.append(record)
        if on_scenario is not None:
            on_scenario(len(records), len(jobs))
    records.sort(key=lambda r: r["index"])  # the drawn order, whatever the workers' schedule
    ran = [r for r in records if "failed" not in r]
    entries = [ShardEntry(r["file"], split, r["samples"], r["bytes"], r["sha256"]) for r in ran if r["samples"]]
    failures = [Failure(r["log"], r["anchor_token"], split, f"dagger: {r['failed']}")
                for r in records if "failed" in r]
    failures += [Failure(r["log"], r["anchor_token"], split, f"dagger {reason}")
                 for r in ran for reason in r["unbuilt"]]
    sources = {"logs": manifest.sources["logs"],
               "scenarios": {**manifest.sources["scenarios"], scenarios.name: sha256_file(scenarios)}}
    new = Manifest.create(config=manifest.config, code_version=code_version(), shards=(*manifest.shards, *entries),
                          sources=sources, failures=(*manifest.failures, *failures))
    path = write_manifest(out, new)
    return DaggerSummary(path, len(records), len(records) - len(ran), sum(r["samples"] for r in ran),
                         sum(r["skipped"] for r in ran), sum(bool(r.get("reused")) for r in records),
                         sum(r["corrections"] for r in ran), sum(r["stops"] for r in ran))
