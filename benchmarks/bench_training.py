"""Data loading as a fraction of a training step: TOFG-GAT (default config) trained at the paper's
batch 3 on shards streamed by ``ShardBatches`` (two-level shuffle, materialise, collate), at the
`fast` and `paper` presets, with 0 DataLoader workers (loading in the training process) and 2.

Per step, *data* is the wait for the next batch plus its copy to the device; *compute* is forward,
loss, backward and the Adam step (synchronised on CUDA). The first ``--warmup`` steps of each run
are left out (worker start-up, allocator warm-up). Shards are built from a synthetic world
(random anchors 1 s apart, all in the train split) with small shards, so that 2 workers get
several each.

    .venv/bin/python benchmarks/bench_training.py [--logs 4] [--steps 10] [--device auto] [--model-config JSON]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import polars as pl
import torch
from bench_world import random_anchor_world

from tofg_data.dataset.run import BuildConfig, build_shards
from tofg_data.mining.mine import write_scenarios
from tofg_data.shards.shard_set import ShardSet
from tofg_data.tofg.config import preset
from tofg_model.data import ShardBatches, make_loader
from tofg_model.distributed import resolve_device
from tofg_model.loss import imitation_loss
from tofg_model.models import build_model

BATCH = 3


def timed_steps(shard_set: ShardSet, workers: int, device: torch.device, model_config: dict, steps: int,
                warmup: int) -> tuple[list[float], list[float], int]:
    """(data seconds per step, compute seconds per step, nodes per sample) over ``steps`` timed steps."""
    torch.manual_seed(0)
    model = build_model("tofg-gat", model_config).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-5)
    dataset = ShardBatches(shard_set, "train", batch_size=BATCH, shuffle=True, num_workers=workers)
    data_s, compute_s, nodes, samples = [], [], 0, 0
    epoch = 0
    while len(data_s) < warmup + steps:
        dataset.set_epoch(epoch)
        loader = iter(make_loader(dataset, pin_memory=device.type == "cuda"))
        while len(data_s) < warmup + steps:
            t0 = time.perf_counter()
            batch = next(loader, None)
            if batch is None:
                break
            batch = batch.to(device)
            sync(device)
            t1 = time.perf_counter()
            loss = imitation_loss(model(batch), batch.target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            sync(device)
            t2 = time.perf_counter()
            data_s.append(t1 - t0)
            compute_s.append(t2 - t1)
            nodes += len(batch.x)
            samples += batch.num_samples
        del loader  # shuts its workers down before the next epoch's start
        epoch += 1
    return data_s[warmup:], compute_s[warmup:], nodes // samples


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--duration-s", type=int, default=60)
    parser.add_argument("--steps", type=int, default=10, help="timed steps per run")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--shard-size-mb", type=float, default=0.5)
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--presets", default="fast,paper")
    parser.add_argument("--model-config", type=json.loads, default={},
                        help='TOFG-GAT settings over its defaults, e.g. \'{"hidden": 32}\'')
    args = parser.parse_args()
    device = resolve_device(args.device)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scenes, table = random_anchor_world(root, args.logs, args.duration_s, seed=5)
        write_scenarios(table.with_columns(pl.lit("train").alias("split")), root / "scenarios.parquet")
        print(f"torch {torch.__version__} on {where}; {len(table)} scenarios from {args.logs} x "
              f"{args.duration_s} s logs; TOFG-GAT {args.model_config or 'default'}, batch {BATCH}; median "
              f"and mean of {args.steps} steps after {args.warmup} warm-up\n")
        print("| preset | nodes / sample | shards | workers | data ms / step (median) | compute ms / step (median) "
              "| data / step (mean) | samples/s |")
        print("|---|---|---|---|---|---|---|---|")
        for name in args.presets.split(","):
            out = root / f"shards-{name}"
            build_shards(scenes, root / "scenarios.parquet", out,
                         BuildConfig(tofg=preset(name), workers=2, shard_size_mb=args.shard_size_mb))
            with ShardSet.open(out, cache_dir=root / "cache") as shard_set:
                list(shard_set.samples("train"))  # sha256 verification and page cache outside the timing
                shards = len(shard_set.shards("train"))
                for workers in (0, 2):
                    data_s, compute_s, nodes = timed_steps(shard_set, workers, device, args.model_config,
                                                           args.steps, args.warmup)
                    total = sum(data_s) + sum(compute_s)
                    print(f"| {name} | {nodes:,} | {shards} | {workers} | {statistics.median(data_s) * 1e3:.1f} | "
                          f"{statistics.median(compute_s) * 1e3:.1f} | {sum(data_s) / total:.3f} | "
                          f"{BATCH * len(data_s) / total:.1f} |")


if __name__ == "__main__":
    main()
