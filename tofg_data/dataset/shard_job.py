"""One unit of build work: the samples of one shard, built and written by one worker.

A finished shard leaves two files: the shard, then its record ``_build/<shard>.done.json``
(samples, bytes, sha256, failures, and the plan key it was built for). A rerun skips a shard whose
record matches its plan key and whose file is still the size recorded; anything else is built
again, to the same bytes."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.shards.writer import ShardWriter
from tofg_data.tofg.config import TofgConfig
from tofg_data.tofg.errors import SampleError
from tofg_data.tofg.factorised import check_materialised, factorise, max_sample_bytes
from tofg_data.tofg.scenario_samples import ScenarioSampler

STORAGE = ("factorised", "materialised")


@dataclass(frozen=True)
class ShardJob:
    scenes: Path
    out: Path
    file: str  # relative to out
    split: str
    rows: tuple[dict, ...]
    key: str
    tofg: TofgConfig
    storage: str
    zstd_level: int
    cache_dir: Path
    progress: object | None = None  # queue of (unit, done, total, stage)


@dataclass(frozen=True)
class ShardResult:
    file: str
    split: str
    samples: int
    bytes: int
    sha256: str
    failures: tuple[dict, ...]  # log, anchor_token, split, reason
    skipped: bool  # already built by an earlier run


BUILD_STATE = "_build"  # records and caches of the build, not part of the shard set


def record_path(out: Path, file: str) -> Path:
    return out / BUILD_STATE / f"{file}.done.json"


def finished(job: ShardJob) -> ShardResult | None:
    """The earlier run's result if this shard is already built for this plan key."""
    shard = job.out / job.file
    try:
        record = json.loads(record_path(job.out, job.file).read_text(encoding="utf-8"))
        if record["key"] != job.key or shard.stat().st_size != record["bytes"]:
            return None
        return ShardResult(job.file, job.split, record["samples"], record["bytes"], record["sha256"],
                           tuple(record["failures"]), skipped=True)
    except (OSError, ValueError, KeyError, TypeError):
        return None


# what building one sample may raise for that sample alone (bad scene data, NaN in a log, a sample
# over the size limit): the sample is listed in the manifest with its reason, and the build goes on
SAMPLE_ERRORS = (SampleError, ValueError, KeyError, OSError)


def stored_sample(sampler: ScenarioSampler, row: dict, storage: str, max_bytes: int) -> dict:
    """The sample of scenario ``row`` in the form ``storage`` stores, checked as training will read
    it (finite values, index ranges, at most ``max_bytes`` materialised), so that a build never
    writes a sample that verify or train would refuse; one of ``SAMPLE_ERRORS`` otherwise."""
    return stored_form(sampler.build(row), storage, max_bytes)


def stored_form(sample: dict, storage: str, max_bytes: int) -> dict:
    """A built sample in the form ``storage`` stores, checked as training will read it (ValueError
    otherwise)."""
    if storage == "factorised":
        return factorise(sample, max_bytes)
    check_materialised(sample, max_bytes)
    return sample


def run_shard_job(job: ShardJob) -> ShardResult:
    """Build the shard's samples in order; a sample that cannot be built is listed, not dropped."""
    done = finished(job)
    if done is not None:
        return done
    sampler = ScenarioSampler(job.scenes, job.tofg, cache_dir=job.cache_dir)
    limit = max_sample_bytes()
    failures = []
    path = job.out / job.file
    with ShardWriter(path, zstd_level=job.zstd_level) as writer:
        for i, row in enumerate(job.rows):
            try:
                stored = stored_sample(sampler, row, job.storage, limit)
            except SAMPLE_ERRORS as exc:
                failures.append({"log": row["log"], "anchor_token": row["anchor_token"], "split": job.split,
                                 "reason": f"{type(exc).__name__}: {exc}"})
            else:
                writer.add(stored)
            if job.progress is not None and (i % 8 == 7 or i == len(job.rows) - 1):
                job.progress.put((job.file, i + 1, len(job.rows), "building"))
    info = writer.close()
    result = ShardResult(job.file, job.split, info.samples, info.bytes, info.sha256, tuple(failures), skipped=False)
    record = record_path(job.out, job.file)
    record.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(record, json_text({
        "key": job.key, "samples": info.samples, "bytes": info.bytes, "sha256": info.sha256,
        "failures": list(failures)}, sort_keys=True, indent=1) + "\n")
    return result
