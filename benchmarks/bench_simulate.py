"""Closed-loop latency: per replan, the online rebuild of the inputs (``build_tofg`` on the log with the
simulated ego spliced in, then ``collate``) and the model's inference, each apart and together, for
TOFG-GAT and every baseline at the ``fast`` and ``paper`` presets; and simulated seconds per wall
second of a whole drive (rebuilds, inference, correction and bookkeeping), the reference planners'
beside the models'. All in one run, on the same scenario, models taking turns.

Weights do not change the time, so each model is its default configuration, untrained, saved as
the checkpoint ``simulate`` loads. Every figure is the median over the drive's replans (the first
replan of each drive is its warm-up and is left out); torch runs ``--threads`` threads, as each
scenario of ``tofg-model simulate`` does (default 1).

    .venv/bin/python benchmarks/bench_simulate.py [--presets fast,paper] [--duration-s 10] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from bench_world import random_anchor_world

from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.config import PRESETS
from tofg_model.checkpoint import save_checkpoint
from tofg_model.models import MODELS, build_model
from tofg_model.simulation.config import SimulationConfig
from tofg_model.simulation.maps import MapStore
from tofg_model.simulation.planners.constant_velocity import ConstantVelocityPlanner
from tofg_model.simulation.planners.idm import IdmPlanner
from tofg_model.simulation.planners.model_planner import ModelPlanner
from tofg_model.simulation.rollout import roll_out
from tofg_model.simulation.world import load_world

# lanegcn-a2a-first has lanegcn's layers in another order: the same cost
TIMED_MODELS = [name for name in MODELS if name != "lanegcn-a2a-first"]


def untrained_checkpoint(path: Path, name: str, preset: str) -> Path:
    model = build_model(name)
    save_checkpoint(path, {
        "model": {"name": name, "config": model.config.to_dict(), "state": model.state_dict()},
        "optimizer": torch.optim.Adam(model.parameters()).state_dict(),
        "train_config": {"batch_size": 3, "heading_weight": 1.0},
        "data": {"location": "bench", "config_hash": "0" * 64, "tofg": PRESETS[preset].to_dict()},
        "progress": {"epoch": 0, "batches_done": 0, "world_size": 1, "train_loss_sum": 0.0, "train_samples": 0,
                     "seconds": 0.0},
        "best": {"val_loss": float("inf"), "epoch": 0}})
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", default="fast,paper")
    parser.add_argument("--duration-s", type=float, default=10.0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = SimulationConfig(num=1, duration_s=args.duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scenes, scenarios = random_anchor_world(root, logs=1, duration_s=max(40, int(args.duration_s) + 10), seed=0)
        row = scenarios.sort("anchor_timestamp_us").row(2, named=True)
        maps = MapStore(scenes, root / "static")
        log = SceneLog.read(scenes, row["location"], row["log"])
        world = load_world(row, log, maps.lanes(row["location"]), maps.drivable(row["location"]), PRESETS["fast"],
                           config)
        print(f"one drive of {args.duration_s:g} s ({world.name}), a replan every {config.replan_s:g} s, "
              f"{args.threads} torch thread(s)\n")
        for planner in (ConstantVelocityPlanner(), IdmPlanner()):
            rollout = roll_out(world, planner, config)
            wall = float(rollout.inference_s[1:].sum())
            print(f"{planner.name:>18}: plan {1e3 * statistics.median(rollout.inference_s[1:]):.2f} ms per replan, "
                  f"{args.duration_s / max(wall, 1e-9):,.0f} simulated s per planning s")
        for preset in args.presets.split(","):
            print(f"\npreset {preset}:")
            print(f"{'model':>18} | {'rebuild ms':>10} | {'inference ms':>12} | {'replan ms':>9} | "
                  f"{'sim s / wall s':>14}")
            rows = {}
            for name in TIMED_MODELS:
                planner = ModelPlanner(untrained_checkpoint(root / f"{name}-{preset}.pt", name, preset), maps)
                planner.prepare(row["location"])
                t0 = time.perf_counter()
                rollout = roll_out(world, planner, config)
                wall = time.perf_counter() - t0
                build = statistics.median(rollout.build_s[1:])
                infer = statistics.median(rollout.inference_s[1:])
                rows[name] = build + infer
                print(f"{name:>18} | {1e3 * build:>10.1f} | {1e3 * infer:>12.1f} | {1e3 * (build + infer):>9.1f} | "
                      f"{args.duration_s / wall:>14.1f}")
            ours = rows["tofg-gat"]
            print("TOFG-GAT's replan time relative to each (below 1 is faster): " +
                  ", ".join(f"{name} {ours / t:.2f}" for name, t in rows.items() if name != "tofg-gat"))


if __name__ == "__main__":
    main()
