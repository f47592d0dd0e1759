"""Training samples per second of every learned model at the ``fast`` and
``paper`` TOFG presets, side by side in one run: each timed step is forward, the training loss,
backward, gradient clipping and the Adam step on a batch of real samples (materialised and
collated beforehand, so data loading is left out: ``bench_training.py`` measures it). The models
take turns round after round and each keeps its best round, so load from elsewhere falls on all
alike; the ratios to TOFG-GAT are the figures to compare across machines.

    .venv/bin/python benchmarks/bench_train_rate.py [--batch-size 16] [--steps 3] [--rounds 2] [--threads N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from bench_world import random_anchor_world

from tofg_data.tofg.config import PRESETS
from tofg_data.tofg.scenario_samples import ScenarioSampler
from tofg_model.data.batch import collate
from tofg_model.models import MODELS, build_model
from tofg_model.training.objective import TrainingObjective


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-size", type=int, default=16, help="samples per step (the cpu budget's 16)")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per model and round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        scenes, scenarios = random_anchor_world(Path(tmp), logs=1, duration_s=60, seed=3)
        rows = scenarios.sort("anchor_timestamp_us").to_dicts()
        need = args.batch_size * (args.steps + 1)
        picked = [rows[i % len(rows)] for i in range(need)]
        results: dict[str, dict[str, float]] = {}
        for preset_name in ("fast", "paper"):
            sampler = ScenarioSampler(scenes, PRESETS[preset_name])
            samples = [sampler.build(r) for r in picked]
            batches = [collate(samples[i:i + args.batch_size]) for i in range(0, need, args.batch_size)]
            nodes = sum(len(s["node_features"]) for s in samples) / len(samples)
            edges = sum(s["edge_index"].shape[1] for s in samples) / len(samples)
            print(f"{preset_name}: {nodes:,.0f} nodes and {edges:,.0f} edges a sample, batch {args.batch_size}",
                  flush=True)
            runs = {}
            for name in MODELS:
                torch.manual_seed(0)
                model = build_model(name)
                runs[name] = (model, TrainingObjective(model, 1.0), torch.optim.Adam(model.parameters(), lr=1e-4))
            best = {name: float("inf") for name in MODELS}
            for round_ in range(args.rounds + 1):  # round 0 warms up (first calls allocate)
                for name, (model, objective, optimiser) in runs.items():
                    start = time.perf_counter()
                    for batch in batches[1:] if round_ else batches[:1]:
                        loss = objective(batch)
                        optimiser.zero_grad(set_to_none=True)
                        loss.backward()
                        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
                        optimiser.step()
                    if round_:
                        best[name] = min(best[name], (time.perf_counter() - start) / (args.steps * args.batch_size))
            results[preset_name] = best
        print("\n| model | fast: samples/s | fast: ms/sample | fast: x TOFG-GAT time | paper: samples/s | "
              "paper: ms/sample | paper: x TOFG-GAT time |\n|---|---|---|---|---|---|---|")
        for name in MODELS:
            cells = []
            for preset_name in ("fast", "paper"):
                s = results[preset_name][name]
                cells += [f"{1 / s:.1f}", f"{s * 1e3:.1f}", f"{s / results[preset_name]['tofg-gat']:.3f}"]
            print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
