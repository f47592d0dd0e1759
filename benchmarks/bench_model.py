"""TOFG-GAT speed: train step (forward + backward + Adam step) at batch 3 and batch 16 and inference
latency per sample (batch 1, no grad), at the `paper` and `fast` TOFG presets, for the optimised
graph layer (as configured by default: edge chunks recomputed in backward; and with autograd
keeping the per-edge activations, ``recompute_edges=False``) against the direct per-edge formula,
side by side in one run (the variants take turns, so other load falls on all alike); nodes and
edges per sample; parameter counts.

Samples are real: a synthetic world is generated in a temp dir, ingested, mined for random
anchors and built with ScenarioSampler; batches are ``tofg_model.data.batch.collate`` of them.
A variant whose estimated training memory exceeds what the machine has free is skipped and says so.

    .venv/bin/python benchmarks/bench_model.py [--repeats 3] [--threads N] [--config default|paper-542k]
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch
from bench_world import random_anchor_world

from tofg_data.tofg.config import PRESETS
from tofg_data.tofg.scenario_samples import ScenarioSampler
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.loss import imitation_loss
from tofg_model.models import count_parameters
from tofg_model.models.tofg_gat import PAPER_542K, TofgGat, TofgGatConfig

CONFIGS = {"default": TofgGatConfig(), "paper-542k": PAPER_542K}
VARIANTS = {  # label -> (graph_impl, recompute_edges)
    "optimised": ("optimised", True),
    "optimised, edges kept": ("optimised", False),
    "direct": ("direct", False),
}
BATCHES = (3, 16)


def free_bytes() -> int:
    """MemAvailable of /proc/meminfo."""
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no MemAvailable in /proc/meminfo")


def train_bytes(config: TofgGatConfig, edges: int) -> int:
    """Rough training memory of the per-edge tensors, float32. Per layer the direct form keeps its
    (E, 2D) input to W1, the pre-activation and the ReLU output (4D per edge), the optimised form
    with edges kept the pre-activation and the ReLU output (2D); about 4D more per edge is live at
    once in backward. Recomputing chunks keeps none: only a chunk's worth is ever live."""
    if config.graph_impl == "optimised" and config.recompute_edges:
        return 0
    kept = 4 if config.graph_impl == "direct" else 2
    return (kept * config.graph_layers + 4) * config.hidden * 4 * edges


def interleaved_ms(calls: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Fastest of ``repeats`` timed calls of each, in milliseconds, after one warm-up call each.
    The calls take turns in every round, so a burst of load from other processes falls on all of
    them alike; the minimum, because on a shared machine other load only ever adds time."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for round_ in range(repeats + 1):
        for name, fn in calls.items():
            t = time.perf_counter()
            fn()
            if round_:
                times[name].append((time.perf_counter() - t) * 1e3)
    return {name: min(ts) for name, ts in times.items()}


def train_step(config: TofgGatConfig, batch: TofgBatch) -> Callable[[], None]:
    """One forward + backward + Adam step of a fresh model (seed 0) on ``batch``, as a call."""
    torch.manual_seed(0)
    model = TofgGat(config)
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-5)

    def step() -> None:
        loss = imitation_loss(model(batch), batch.target)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()

    return step


def inference(config: TofgGatConfig, singles: list[TofgBatch]) -> Callable[[], None]:
    """Batch-1 forward passes of every sample in ``singles`` without grad, as a call."""
    torch.manual_seed(0)
    model = TofgGat(config).eval()

    def run() -> None:
        with torch.no_grad():
            for single in singles:
                model(single)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=2)
    parser.add_argument("--duration-s", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per measurement (fastest kept)")
    parser.add_argument("--inference-samples", type=int, default=4)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--config", choices=sorted(CONFIGS), default="default")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    base = CONFIGS[args.config]

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scenes, scenarios = random_anchor_world(root, args.logs, args.duration_s, seed=11)
        rows = scenarios.sample(n=max(BATCHES), seed=0).sort(["log", "anchor_timestamp_us"]).to_dicts()
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; model config {args.config}: "
              f"{count_parameters(TofgGat(base)):,} parameters (default {count_parameters(TofgGat()):,}, "
              f"paper-542k {count_parameters(TofgGat(PAPER_542K)):,}); {len(rows)} scenarios; "
              f"fastest of {args.repeats} after a warm-up; load average {os.getloadavg()[0]:.2f}\n")
        print("| preset | nodes / sample | edges / sample | graph layer | params | train ms b=3 | train ms b=16 "
              "| infer ms / sample | direct / this: b=3, b=16, infer |")
        print("|---|---|---|---|---|---|---|---|---|")
        for preset_name in ("fast", "paper"):
            sampler = ScenarioSampler(scenes, PRESETS[preset_name])
            samples = [sampler.build(row) for row in rows]
            nodes = statistics.mean(len(s["node_features"]) for s in samples)
            edges = statistics.mean(s["edge_index"].shape[1] for s in samples)
            batches = {b: collate(samples[:b]) for b in BATCHES}
            singles = [collate([s]) for s in samples[: args.inference_samples]]
            configs = {label: replace(base, graph_impl=impl, recompute_edges=recompute)
                       for label, (impl, recompute) in VARIANTS.items()}
            results: dict[str, dict[str, float | str]] = {label: {} for label in VARIANTS}
            for b, batch in batches.items():
                steps = {}
                for label, config in configs.items():
                    need = train_bytes(config, batch.edge_index.shape[1])
                    if need > 0.8 * free_bytes():
                        results[label][f"b{b}"] = f"skipped (needs ~{need / 2**30:.0f} GB)"
                    else:
                        steps[label] = train_step(config, batch)
                for label, ms in interleaved_ms(steps, args.repeats).items():
                    results[label][f"b{b}"] = ms
                del steps
                gc.collect()
            runs = {label: inference(config, singles) for label, config in configs.items()}
            for label, ms in interleaved_ms(runs, args.repeats).items():
                results[label]["infer"] = ms / len(singles)
            direct = results["direct"]
            for label, res in results.items():
                cells = [f"{v:.0f}" if isinstance(v, float) else v for v in res.values()]
                ratios = ["-" if not (isinstance(direct[k], float) and isinstance(res[k], float))
                          else f"{direct[k] / res[k]:.2f}x" for k in res]
                params = count_parameters(TofgGat(configs[label]))
                print(f"| {preset_name} | {nodes:.0f} | {edges:.0f} | {label} | {params:,} | {' | '.join(cells)} | "
                      f"{', '.join(ratios)} |")
        print(f"\nload average at the end {os.getloadavg()[0]:.2f} (2 cores: above ~2 other work shares them)")


if __name__ == "__main__":
    main()
