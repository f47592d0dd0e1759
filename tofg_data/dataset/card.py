"""`tofg-data card`: a dataset card for a shard set, laid out like a Hugging Face dataset card (YAML
front matter, then the sections), made from the manifest and the shards themselves, and from the
scenes folder they were built from when it is given (hours of driving, and whether the logs are
synthetic: ingest keeps each synthetic world's ``synth.json`` with its logs). With the card as its
``README.md`` a shard-set folder is a dataset repository (``tofg_data/shards/README.md``,
"Publishing")."""

from __future__ import annotations

import errno
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tofg_data.atomic_files import json_text, write_text_atomic
from tofg_data.dataset.inspection import InspectReport, SplitStats, inspect_shards
from tofg_data.ingest.layout import partition, read_marker, require_scenes
from tofg_data.output_folders import MARKER, owned
from tofg_data.shards.manifest import FORMAT_NAME, MANIFEST_NAME, Manifest
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES
from tofg_data.version import code_version

CARD_NAME = "README.md"
PERCENTILES = (5, 50, 95)
# Hugging Face's size categories, by sample count
_SIZES = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"))


@dataclass(frozen=True)
class LogSource:
    """What a scenes folder knows of one source log."""

    location: str
    duration_s: float
    synthetic: dict[str, Any] | None  # the world's synth.json, or None for a real log
    recorded: bool  # False: ingested before ingest kept the record, so real or synthetic is unknown


def read_log_sources(scenes: Path, logs: list[str]) -> dict[str, LogSource]:
    """Location, duration and generator record of each of ``logs`` in an ingested ``scenes`` folder
    (a log it does not hold is left out): the location and record from the log's ingest marker, the
    duration from its row of the ``logs`` table."""
    import polars as pl

    require_scenes(scenes)
    out = {}
    for log in logs:
        marker = read_marker(scenes, log)
        if marker is None:
            continue
        row = partition(scenes, "logs", marker["location"], log) / "part-0.parquet"
        duration_s = pl.read_parquet(row, columns=["duration_s"])["duration_s"].sum()
        out[log] = LogSource(str(marker["location"]), float(duration_s), marker.get("synthetic"), "synthetic" in marker)
    return out


def _size_category(samples: int) -> str:
    return next((name for limit, name in _SIZES if samples < limit), "n>1M")


def _spread(values: np.ndarray) -> str:
    if not len(values):
        return "-"
    p = np.percentile(values, PERCENTILES)
    return f"{values.mean():,.0f} | " + " | ".join(f"{v:,.0f}" for v in p) + f" | {values.max():,}"


# The toolkit's licence (LICENSE, pyproject.toml's SPDX `license`), which synthetic shards carry:
# nothing in them comes from anyone else. Hugging Face spells its licence ids in lower case.
LICENSE_SPDX = "Apache-2.0"


def _licence(synthetic: bool) -> tuple[dict[str, str], str]:
    if synthetic:
        return ({"license": LICENSE_SPDX.lower()},
                "Synthetic: made by this project's generator from its own procedural cities, with no nuPlan "
                f"data in it. It carries the toolkit's licence, {LICENSE_SPDX} (the repository's `LICENSE`): "
                "reuse and redistribution are allowed under its terms.")
    return ({"license": "other", "license_name": "nuplan-terms-of-use"},
            "Derived from nuPlan logs and maps: nuPlan's terms of use apply to these shards as to the data they "
            "were built from (https://www.nuplan.org), including their limits on commercial use and "
            "redistribution. Check that your use is allowed before publishing or training on them.")


def dataset_card(location: str | Path, scenes: Path | None = None, *, name: str | None = None,
                 max_samples: int = 2000, cache_dir: Path | None = None,
                 cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> str:
    """The card of the shard set at ``location`` (folder or URL) as Markdown. Per-sample statistics
    come from at most ``max_samples`` samples per split, as ``inspect`` reads them; ``scenes``,
    when given, adds hours of driving and the synthetic generator's record."""
    report = inspect_shards(location, max_samples, cache_dir, cache_max_bytes)
    manifest = report.manifest
    logs = sorted(manifest.sources.get("logs", {}))
    sources = read_log_sources(scenes, logs) if scenes is not None else {}
    worlds = {json_text(s.synthetic, sort_keys=True) for s in sources.values() if s.synthetic is not None}
    synthetic = bool(sources) and all(s.synthetic is not None for s in sources.values())
    samples = sum(s.samples for s in report.splits)
    title = name or f"TOFG shards: {Path(str(report.location)).name}"
    licence_fields, licence_text = _licence(synthetic)
    front = {
        "pretty_name": title, **licence_fields,
        "task_categories": ["graph-ml", "time-series-forecasting", "robotics"],
        "tags": ["autonomous-driving", "nuplan", "trajectory-prediction", "tofg", "synthetic" if synthetic else "real"],
        "size_categories": [_size_category(samples)],
        "configs": [{"config_name": "default", "data_files": [
            {"split": s.split, "path": f"{s.split}/*.tofg"} for s in report.splits]}],
    }
    lines = ["---", *_yaml(front), "---", "", f"# {title}", "",
             f"{samples:,} TOFG graph samples (Temporal Occupancy Flow Graphs of nuPlan scenes) in "
             f"{sum(s.shards for s in report.splits)} zstd shards of the `tofg-shards` format, version "
             f"{manifest.format_version}: the input of TOFG-GAT and its baselines. Made by `tofg-data build`; this "
             "card by `tofg-data card`.", ""]
    sampled_locations = sorted({loc for s in report.splits for loc in s.locations})
    lines += _provenance(manifest, logs, sources, worlds, synthetic, scenes is not None, sampled_locations)
    lines += _config(manifest)
    lines += _contents(report)
    lines += _files(manifest)
    lines += ["## Versions", "", f"- shard format `{FORMAT_NAME}` version {manifest.format_version}",
              f"- built by tofg {manifest.code_version}; card by tofg {code_version()}", ""]
    lines += ["## How to load", "", "```python", "from tofg_data.shards.shard_set import ShardSet",
              f"shards = ShardSet.open(\"{Path(str(report.location)).name}\")  # this folder, or its URL: "
              "https://..., s3://..., hf://datasets/...",
              "sample = shards.get(\"train\", 0)  # numpy tensors; tofg_data/tofg/factorised.py materialise()", "```",
              "", "Training: `tofg-model train --shards <this folder or its URL> --model tofg-gat --out runs/x`. "
              "Every shard is checked against the manifest's sha256 before it is read.", ""]
    lines += ["## Licence", "", licence_text, ""]
    lines += ["## Intended use", "",
              "Training and evaluating ego trajectory prediction and planning models on TOFG graphs, and "
              "comparing them with LaneGCN, HiVT and mmTransformer on the same samples (each sample also holds "
              "their inputs: agent histories and the coarse lane graph).", ""]
    lines += ["## Limitations", ""] + _limitations(synthetic, manifest) + [""]
    return "\n".join(lines)


def _yaml(value: Any, indent: int = 0) -> list[str]:
    """Block YAML of dicts, lists and scalars (JSON-quoted strings are valid YAML)."""
    pad, out = " " * indent, []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, (dict, list)):
                out += [f"{pad}{key}:", *_yaml(item, indent + 2)]
            else:
                out.append(f"{pad}{key}: {json_text(item)}")
    else:
        for item in value:
            if isinstance(item, dict):
                first, *rest = _yaml(item, indent + 2)
                out += [f"{pad}- {first.lstrip()}", *rest]
            else:
                out.append(f"{pad}- {json_text(item)}")
    return out


def _provenance(manifest: Manifest, logs: list[str], sources: dict[str, LogSource], worlds: set[str], synthetic: bool,
                with_scenes: bool, sampled_locations: list[str]) -> list[str]:
    lines = ["## Provenance", ""]
    if not with_scenes:
        lines += ["Built from the source logs below (sha256 of each DB as ingested). No scenes folder was given "
                  "to `tofg-data card`, so hours of driving and whether the logs are real or synthetic are not "
                  "stated here.", "", f"- locations (of the samples read): {', '.join(sampled_locations)}"]
    else:
        hours = sum(s.duration_s for s in sources.values()) / 3600
        locations = sorted({s.location for s in sources.values()})
        if not all(s.recorded for s in sources.values()):
            kind = "not recorded (the scenes were ingested before ingest kept it; ingest them again)"
        elif synthetic:
            kind = "synthetic (`tofg-data synth`)"
        else:
            kind = "mixed real and synthetic" if any(s.synthetic for s in sources.values()) else "real nuPlan logs"
        lines += [f"- data: {kind}", f"- hours of driving: {hours:.2f} in {len(sources)} logs",
                  f"- locations: {', '.join(locations)}"]
        for world in sorted(worlds):
            record = json.loads(world)
            config = record.get("config", {})
            lines.append(f"- generator: {record.get('generator')} {record.get('code_version')}, seed "
                         f"{config.get('seed')}, {config.get('logs')} logs of {config.get('duration_s')} s, density "
                         f"{config.get('density')}, noise {config.get('noise')}")
    lines += ["", "| source log | sha256 |", "|---|---|"]
    lines += [f"| {log} | `{manifest.sources['logs'][log]}` |" for log in logs]
    for table, sha in sorted(manifest.sources.get("scenarios", {}).items()):
        lines.append(f"| scenario table {table} | `{sha}` |")
    return lines + [""]


def _config(manifest: Manifest) -> list[str]:
    return ["## TOFG config", "", f"Hash `{manifest.config_hash}` (sha256 of the canonical JSON below; evaluation "
            "refuses a checkpoint trained on another).", "", "```json",
            json_text(manifest.config, indent=1, sort_keys=True), "```", ""]


def _contents(report: InspectReport) -> list[str]:
    lines = ["## Contents", "", "| split | shards | samples | bytes | failed to build | scenario kinds (scanned) |",
             "|---|---|---|---|---|---|"]
    for s in report.splits:
        kinds = ", ".join(f"{k} {v}" for k, v in s.kinds.items()) or "-"
        lines.append(f"| {s.split} | {s.shards} | {s.samples:,} | {s.bytes:,} | {s.failures} | {kinds} |")
    head = " | ".join(f"p{p}" for p in PERCENTILES)
    lines += ["", f"Per sample (all history frames; from up to the first {max(s.scanned for s in report.splits):,} "
              "samples of each split):", "", f"| split | quantity | mean | {head} | max |",
              "|---|---|---|" + "---|" * len(PERCENTILES) + "---|"]
    for s in report.splits:
        lines += _stat_rows(s)
    return lines + [""]


def _stat_rows(s: SplitStats) -> list[str]:
    return [f"| {s.split} | nodes | {_spread(s.node_counts)} |", f"| {s.split} | edges | {_spread(s.edge_counts)} |"]


def _files(manifest: Manifest) -> list[str]:
    lines = ["## Files", "", f"`{MANIFEST_NAME}` lists every shard with its size and sha256:", "",
             "| file | split | samples | bytes | sha256 |", "|---|---|---|---|---|"]
    lines += [f"| {e.file} | {e.split} | {e.samples:,} | {e.bytes:,} | `{e.sha256}` |" for e in manifest.shards]
    return lines + [""]


def _limitations(synthetic: bool, manifest: Manifest) -> list[str]:
    out = ["- A sample is checked to be well formed, not to be true: labels are what the source logs say.",
           f"- {len(manifest.failures)} scenarios could not be built and are listed in the manifest, not silently "
           "dropped."]
    if synthetic:
        out.append("- Synthetic traffic: procedural cities and rule-based drivers. It lacks real perception noise "
                   "patterns, rare events and real driving styles; results on it do not carry over to nuPlan "
                   "without a check on real logs (data_cards/synth.md).")
    return out


def write_card(location: Path, text: str, out: Path | None = None) -> Path:
    """Write ``text`` to ``out`` (default: the shard set folder's ``README.md``, only in a folder
    that ``build`` made: a received set's own README.md is not ours to replace)."""
    if out is None and not owned(Path(location)):
        raise OSError(errno.EEXIST, f"not a shard set built here (no {MARKER} marker), so its {CARD_NAME} is not "
                                    "written; give --out", str(location))
    path = out if out is not None else Path(location) / CARD_NAME
    write_text_atomic(path, text)
    return path
