"""Shard size and speed, side by side in one run: bytes per sample against the same arrays stored
the nuPlan devkit's way (one gzip level-1 pickle per sample), factorised and materialised; decode
rate (samples/s, MB/s) against raw zstd decompression of the same frames; build throughput end to
end on 2 workers with peak RSS.

Generates a synthetic world, ingests it, mines random anchors (1 s apart), and builds shards at
the `fast` and `paper` presets.

    .venv/bin/python benchmarks/bench_shards.py [--logs 4] [--duration-s 60]
"""

from __future__ import annotations

import argparse
import gzip
import pickle
import resource
import tempfile
import time
from pathlib import Path

import polars as pl
import zstandard
from bench_world import random_anchor_world

from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.mining.mine import write_scenarios
from tofg_data.shards.format import HEADER_SIZE, INDEX_ENTRY_SIZE, check_index, parse_header
from tofg_data.shards.shard_set import ShardSet
from tofg_data.tofg.config import preset
from tofg_data.tofg.factorised import materialise


def devkit_bytes(sample: dict) -> int:
    """Size of the sample as the devkit's feature cache keeps it: gzip level 1 of a pickle."""
    return len(gzip.compress(pickle.dumps(sample, protocol=pickle.HIGHEST_PROTOCOL), compresslevel=1))


def decode_rates(root: Path) -> tuple[float, float, float, float, float]:
    """(ours samples/s, ours MB/s, raw zstd MB/s, ours + materialise samples/s, samples) over
    every shard, MB/s of decompressed bytes; each timed best of 3 from the page cache."""
    files = sorted(root.glob("*/shard-*.tofg"))
    blobs = []  # (compressed frame, decompressed size) of every sample
    for path in files:
        data = path.read_bytes()
        header = parse_header(data[:HEADER_SIZE], file_size=len(data), where=str(path))
        index = check_index(header, data[:HEADER_SIZE],
                            data[HEADER_SIZE:HEADER_SIZE + header.samples * INDEX_ENTRY_SIZE],
                            file_size=len(data), where=str(path))
        ends = list(index["offset"][1:]) + [len(data)]
        blobs += [(data[int(o):int(e)], int(n)) for o, e, n in zip(index["offset"], ends, index["size"])]
    raw_bytes = sum(s for _, s in blobs)
    dctx = zstandard.ZstdDecompressor()

    def best(fn) -> float:
        times = []
        for _ in range(3):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return min(times)

    def raw() -> None:
        for blob, size in blobs:
            dctx.decompress(blob, max_output_size=size)

    # the training path: a ShardSet verifies each shard's sha256 once, then reads frames unchecked
    shard_set = ShardSet.open(root, cache_dir=root.parent / f"{root.name}-cache")
    list(shard_set.samples("train"))  # verification outside the timing

    def ours() -> None:
        for _ in shard_set.samples("train"):
            pass

    def ours_materialised() -> None:
        for s in shard_set.samples("train"):
            materialise(s)

    t_raw, t_ours, t_mat = best(raw), best(ours), best(ours_materialised)
    shard_set.close()
    n = len(blobs)
    return n / t_ours, raw_bytes / t_ours / 1e6, raw_bytes / t_raw / 1e6, n / t_mat, n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--duration-s", type=int, default=60)
    parser.add_argument("--shard-size-mb", type=float, default=1.0,
                        help="small, so that a small world still gives the 2 workers several shards each")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scenes, table = random_anchor_world(root, args.logs, args.duration_s, seed=5)
        table = table.with_columns(pl.lit("train").alias("split"))
        write_scenarios(table, root / "scenarios.parquet")
        print(f"{len(table)} scenarios from {args.logs} x {args.duration_s} s logs\n")
        print("| preset | storage | KB/sample | devkit gzip-pickle KB/sample | ratio | build s (2 workers) "
              "| samples/s | peak RSS MB | decode samples/s | decode MB/s | raw zstd MB/s | decode / raw "
              "| + materialise samples/s |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name in ("fast", "paper"):
            for storage in ("factorised", "materialised"):
                out = root / f"shards-{name}-{storage}"
                t = time.perf_counter()
                build_shards(scenes, root / "scenarios.parquet", out,
                             BuildConfig(tofg=preset(name), storage=storage, workers=2,
                                         shard_size_mb=args.shard_size_mb))
                build_s = time.perf_counter() - t
                rss = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                          resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
                with ShardSet.open(out, cache_dir=root / "cache") as shard_set:
                    n = len(shard_set)
                    ours = sum(s.bytes for s in shard_set.manifest.shards) / n
                    devkit = sum(devkit_bytes(materialise(s)) for s in shard_set.samples("train")) / n
                per_s, mb_s, raw_mb_s, mat_s, _ = decode_rates(out)
                print(f"| {name} | {storage} | {ours / 1e3:.1f} | {devkit / 1e3:.1f} | {ours / devkit:.2f} | "
                      f"{build_s:.1f} | {n / build_s:.0f} | {rss:.0f} | {per_s:.0f} | {mb_s:.0f} | {raw_mb_s:.0f} | "
                      f"{mb_s / raw_mb_s:.2f} | {mat_s:.0f} |")


if __name__ == "__main__":
    main()
