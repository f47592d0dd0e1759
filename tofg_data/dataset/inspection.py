"""`tofg-data inspect`: what a shard set holds, from its manifest and (a bounded number of) its
samples: counts per split and scenario kind (perturbed copies apart), nodes and edges per sample, bytes per sample, the
config and where the data came from."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tofg_data.augment.perturbed_copies import PERTURBATION_COLUMN
from tofg_data.shards.manifest import Manifest
from tofg_data.shards.shard_set import DEFAULT_CACHE_MAX_BYTES, ShardSet
from tofg_data.tofg.factorised import materialiser
from tofg_data.tofg.sample import EdgeType, decode_provenance


@dataclass(frozen=True)
class SplitStats:
    split: str
    shards: int
    samples: int
    bytes: int
    failures: int
    scanned: int  # samples decoded for the statistics below
    kinds: dict[str, int]  # among the scanned samples
    nodes_per_frame: tuple[float, float, int]  # mean, median, max
    edges: tuple[float, float, int]
    edge_types: dict[str, float]  # mean count per sample
    node_counts: np.ndarray  # per scanned sample: nodes of all frames
    edge_counts: np.ndarray  # per scanned sample
    locations: dict[str, int]  # scanned samples per location


@dataclass(frozen=True)
class InspectReport:
    location: str
    manifest: Manifest
    splits: tuple[SplitStats, ...]


def inspect_shards(location: str | Path, max_samples: int = 2000, cache_dir: Path | None = None,
                   cache_max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> InspectReport:
    """Statistics of the set at ``location`` (folder or URL); at most ``max_samples`` per split are
    decoded (spread over its shards) for the per-sample figures, each checked as training would
    (``materialiser``). ``cache_dir``, ``cache_max_bytes``: as in ``ShardSet.open``."""
    shard_set = ShardSet.open(location, cache_dir=cache_dir, cache_max_bytes=cache_max_bytes)
    manifest = shard_set.manifest
    stats = []
    transform = materialiser(manifest.config)
    for split in shard_set.splits:
        shards = shard_set.shards(split)
        total = sum(s.samples for s in shards)
        step = max(1, -(-total // max_samples))
        kinds: Counter[str] = Counter()
        locations: Counter[str] = Counter()
        nodes, all_nodes, edges, types = [], [], [], Counter()
        for index in range(0, total, step):
            sample = shard_set.get(split, index, transform=transform)
            frames = sample["agent_valid"].shape[1]
            provenance = decode_provenance(sample["provenance"])
            kind = provenance.get("kind", "")
            kinds[f"{kind} perturbed" if provenance.get(PERTURBATION_COLUMN) else kind] += 1
            locations[str(provenance.get("location", ""))] += 1
            nodes.append(len(sample["node_features"]) // frames)
            all_nodes.append(len(sample["node_features"]))
            edges.append(len(sample["edge_type"]))
            types.update(dict(zip(*np.unique(sample["edge_type"], return_counts=True))))
        scanned = len(nodes)
        stats.append(SplitStats(
            split=split, shards=len(shards), samples=total, bytes=sum(s.bytes for s in shards),
            failures=sum(f.split == split for f in manifest.failures), scanned=scanned, kinds=dict(sorted(kinds.items())),
            nodes_per_frame=_summary(nodes), edges=_summary(edges),
            edge_types={EdgeType(int(t)).name.lower(): types[t] / scanned for t in sorted(types)} if scanned else {},
            node_counts=np.array(all_nodes, dtype=np.int64),
            edge_counts=np.array(edges, dtype=np.int64), locations=dict(sorted(locations.items())),
        ))
    shard_set.close()
    return InspectReport(shard_set.location, manifest, tuple(stats))


def _summary(values: list[int]) -> tuple[float, float, int]:
    if not values:
        return 0.0, 0.0, 0
    return float(np.mean(values)), float(np.median(values)), int(np.max(values))
