"""`tofg-data build`: scenarios of an ingested scenes folder into TOFG shards with a manifest.

1. Plan: the scenarios of the chosen splits in a fixed order, cut into shards of a fixed number
   of samples (from ``--shard-size-mb`` and the encoded size of the first scenarios).
2. Static maps: each location's segments and edges built once into ``_build/static/``.
3. Shards: one job per shard on the executor; finished shards (see shard_job.py) are skipped.
4. Manifest: written last, atomically; it lists every shard and every sample that failed.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tofg_data.configs import config_hash
from tofg_data.dataset import MAX_SHARD_SIZE_MB
from tofg_data.dataset.plan import ShardPlan, plan_shards, read_scenarios
from tofg_data.dataset.shard_job import (BUILD_STATE, SAMPLE_ERRORS, STORAGE, ShardJob, ShardResult, run_shard_job,
                                      stored_sample)
from tofg_data.executors import make_executor
from tofg_data.executors.progress import ProgressCallback, progress_queue
from tofg_data.ingest.layout import read_marker, require_scenes
from tofg_data.output_folders import claim_folder
from tofg_data.shards.format import ZSTD_DEFAULT_LEVEL, compressor, encode_sample
from tofg_data.shards.manifest import Failure, Manifest, ShardEntry, write_manifest
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.factorised import max_sample_bytes
from tofg_data.tofg.scenario_samples import ScenarioSampler
from tofg_data.tofg.static_cache import cached_static_map
from tofg_data.version import code_version

SIZE_PROBE = 8  # scenarios whose encoded size sets the samples per shard


@dataclass(frozen=True)
class BuildConfig:
    tofg: TofgConfig = field(default_factory=TofgConfig)
    splits: tuple[str, ...] = ("train", "val", "test")
    shard_size_mb: float = 64.0
    storage: str = "factorised"  # or "materialised": the reader yields the same tensors
    zstd_level: int = ZSTD_DEFAULT_LEVEL
    workers: int = 1
    executor: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.storage not in STORAGE:
            raise ValueError(f"storage must be one of {', '.join(STORAGE)}, got {self.storage!r}")
        if not 0 < self.shard_size_mb <= MAX_SHARD_SIZE_MB or not self.splits:
            raise ValueError(f"shard_size_mb must be in (0, {MAX_SHARD_SIZE_MB}] (got {self.shard_size_mb!r}) and at "
                             "least one split given")


@dataclass(frozen=True)
class BuildSummary:
    manifest: Path
    shards: tuple[ShardResult, ...]
    samples_per_shard: int
    seconds: float

    @property
    def failures(self) -> int:
        return sum(len(s.failures) for s in self.shards)


def build_shards(scenes: Path, scenarios: Path, out: Path, config: BuildConfig = BuildConfig(),
                 on_shard_done: Callable[[ShardResult], None] | None = None,
                 on_progress: ProgressCallback | None = None,
                 on_plan: Callable[[int], None] | None = None) -> BuildSummary:
    """Build (or finish building) the shard set ``out``; see the module docstring."""
    t0 = time.perf_counter()
    scenes, out = Path(scenes), Path(out)
    require_scenes(scenes)
    max_sample_bytes()  # a bad $TOFG_MAX_SAMPLE_MB is refused here, once, not as every sample's failure
    table = read_scenarios(Path(scenarios), config.splits)
    claim_folder(out, "tofg-data build")  # shards, _build/ and manifest.json go only into a folder of ours
    cache_dir = out / BUILD_STATE / "static"
    executor = make_executor(config.executor, config.workers, config.address)
    locations = sorted(set(table["location"].to_list()))
    list(executor.map_unordered(_static_map_job, [(scenes, loc, config.tofg, cache_dir) for loc in locations]))

    per_shard = samples_per_shard(scenes, table.head(SIZE_PROBE).to_dicts(), config, cache_dir)
    manifest_config = {"tofg": config.tofg.to_dict(), "storage": config.storage, "samples_per_shard": per_shard,
                       "zstd_level": config.zstd_level, "splits": list(config.splits)}
    key = config_hash(manifest_config)
    plans = plan_shards(table, per_shard)
    if on_plan:
        on_plan(len(plans))
    results: dict[str, ShardResult] = {}
    with progress_queue(config.executor == "local", config.workers, on_progress) as progress:
        jobs = [_job(scenes, out, plan, key, config, cache_dir, progress) for plan in plans]
        for result in executor.map_unordered(run_shard_job, jobs):
            results[result.file] = result
            if on_shard_done:
                on_shard_done(result)
    ordered = tuple(results[p.file] for p in plans)
    manifest = Manifest.create(
        config=manifest_config, code_version=code_version(),
        shards=[ShardEntry(r.file, r.split, r.samples, r.bytes, r.sha256) for r in ordered],
        sources={"logs": _log_sources(scenes, sorted(set(table["log"].to_list()))),
                 "scenarios": {Path(scenarios).name: _sha256(Path(scenarios))}},
        failures=[Failure(**f) for r in ordered for f in r.failures])
    path = write_manifest(out, manifest)
    return BuildSummary(path, ordered, per_shard, time.perf_counter() - t0)


def samples_per_shard(scenes: Path, rows: list[dict], config: BuildConfig, cache_dir: Path) -> int:
    """Samples that fill ``shard_size_mb``, from the median compressed size of the first scenarios
    of the plan (the same inputs give the same number, whatever the workers)."""
    sampler = ScenarioSampler(scenes, config.tofg, cache_dir=cache_dir)
    cctx = compressor(config.zstd_level)
    limit = max_sample_bytes()
    sizes = []
    for row in rows:
        try:
            stored = stored_sample(sampler, row, config.storage, limit)
        except SAMPLE_ERRORS:
            continue  # listed as a failure when its shard is built
        sizes.append(len(cctx.compress(encode_sample(stored))))
    if not sizes:
        return 64
    return max(1, int(config.shard_size_mb * 1e6 // float(np.median(sizes))))


def _job(scenes: Path, out: Path, plan: ShardPlan, key: str, config: BuildConfig, cache_dir: Path,
         progress: object | None) -> ShardJob:
    return ShardJob(scenes=scenes, out=out, file=plan.file, split=plan.split, rows=plan.rows, key=plan.key(key),
                    tofg=config.tofg, storage=config.storage, zstd_level=config.zstd_level, cache_dir=cache_dir,
                    progress=progress)


def _static_map_job(args: tuple[Path, str, TofgConfig, Path]) -> str:
    scenes, location, tofg, cache_dir = args
    cached_static_map(scenes, location, tofg, cache_dir)
    return location


def _log_sources(scenes: Path, logs: list[str]) -> dict[str, str]:
    """log name -> sha256 of its source DB, from ingest's markers (a log without one is not
    ingested: its scenarios are listed as failures)."""
    out = {}
    for log in logs:
        sha = ((read_marker(scenes, log) or {}).get("fingerprint") or {}).get("sha256")
        if sha:
            out[log] = sha
    return out


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()

