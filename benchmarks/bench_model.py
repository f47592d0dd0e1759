"""Every model against its roofline: per preset, the bound of one sample from its own size and the
rates of this machine measured in the same run, the measured training and inference times, their
ratio, and the peak memory of a training step; TOFG-GAT's fused edge kernel side by side with the
torch form it replaces (the speed-up as a ratio).

The bound (per sample, seconds):
- GEMM: the matrix-product FLOPs of the model on this very batch (counted by torch's
  ``FlopCounterMode``: forward for inference, forward + backward for training) at the sgemm rate
  measured here on an (N, D) x (D, 2D) product of the batch's own N.
- Edge rows (TOFG-GAT only): per graph layer and edge, the rows the formula touches: 2 gathered and
  1 scattered row forward; training adds 3 gathered (the two halves again and dL/ds) and 2 scattered
  (dL/da, dL/dc), at the gather (``index_select``) and scatter (``scatter_add_``) row rates measured
  here on the batch's own N and E.
GEMM alone is a strict floor (no form of the model does fewer products); GEMM + edge rows is the
roofline of the issue's model. The fused kernel never writes those rows and reads them from cache, so it can
beat the edge-row part; both ratios are printed.

Timing: the variants take turns within each round, and the fastest of ``--repeats`` rounds after a
warm-up is kept (other load only ever adds time). Training = forward + loss + backward + Adam on a
batch of ``--batch`` samples, per sample; inference = batch 1 without gradients, mean over
``--inference-samples``. Peak memory: the rise of the process's peak RSS (VmHWM, reset before the
step) over its RSS before one training step, on CPU; ``max_memory_allocated`` on CUDA; per
sample and per node of the batch (a constant per node across presets is node-sized memory).

    .venv/bin/python benchmarks/bench_model.py [--logs 1] [--duration-s 40] [--repeats 3] [--threads N]
        [--device cpu|cuda] [--presets fast,paper]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from bench_world import random_anchor_world
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from tofg_data.tofg.config import PRESETS
from tofg_data.tofg.scenario_samples import ScenarioSampler
from tofg_model.data.batch import TofgBatch, collate
from tofg_model.models import MODELS, build_model
from tofg_model.models.edge_kernel import available, unavailable_reason
from tofg_model.models.ops import sum_rows
from tofg_model.training.objective import TrainingObjective

# TOFG-GAT twice: the fused kernel where it applies (the default) and the torch form it replaces
VARIANTS: dict[str, tuple[str, dict]] = {
    "tofg-gat (fused)": ("tofg-gat", {"edge_kernel": "auto"}),
    "tofg-gat (torch, previous)": ("tofg-gat", {"edge_kernel": "torch"}),
    **{name: (name, {}) for name in MODELS if name != "tofg-gat"},
}


def synchronise(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def best_seconds(calls: dict[str, Callable[[], object]], repeats: int, device: torch.device) -> dict[str, float]:
    """Fastest of ``repeats`` rounds per call after a warm-up round; the calls take turns in each round."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for round_ in range(repeats + 1):
        for name, fn in calls.items():
            synchronise(device)
            start = time.perf_counter()
            fn()
            synchronise(device)
            if round_:
                times[name].append(time.perf_counter() - start)
    return {name: min(ts) for name, ts in times.items()}


@dataclass(frozen=True)
class Rates:
    gemm_flops_per_s: float
    gather_rows_per_s: float
    scatter_rows_per_s: float


def measure_rates(nodes: int, edges: int, hidden: int, device: torch.device, repeats: int) -> Rates:
    """sgemm FLOP/s on (nodes, D) x (D, 2D); gather and scatter rows/s of D floats for ``edges``
    random edges over ``nodes`` nodes (``index_select``; ``scatter_add_`` as the layer sums)."""
    g = torch.Generator().manual_seed(0)
    h = torch.randn(nodes, hidden, generator=g).to(device)
    w = torch.randn(2 * hidden, hidden, generator=g).to(device)
    index = torch.randint(0, nodes, (max(edges, 1),), generator=g).to(device)
    rows = torch.randn(len(index), hidden, generator=g).to(device)
    out = torch.zeros(nodes, hidden, device=device)
    product = torch.empty(nodes, 2 * hidden, device=device)
    gathered = torch.empty_like(rows)  # into memory written before: the rate of the gather, not of first touch
    seconds = best_seconds({
        "gemm": lambda: torch.mm(h, w.t(), out=product),
        "gather": lambda: torch.index_select(h, 0, index, out=gathered),
        "scatter": lambda: sum_rows(out, index, rows),
    }, repeats, device)
    return Rates(4 * nodes * hidden * hidden / seconds["gemm"], len(index) / seconds["gather"],
                 len(index) / seconds["scatter"])


def model_of(label: str, device: torch.device) -> torch.nn.Module:
    name, overrides = VARIANTS[label]
    torch.manual_seed(0)
    return build_model(name, overrides or None).to(device)


def train_step(model: torch.nn.Module, batch: TofgBatch) -> Callable[[], None]:
    objective = TrainingObjective(model, 1.0)
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-5, fused=True)  # as tofg_model/training/train.py

    def step() -> None:
        loss = objective(batch)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()

    return step


def inference(model: torch.nn.Module, singles: list[TofgBatch]) -> Callable[[], None]:
    model = model.eval()

    def run() -> None:
        with torch.no_grad():
            for single in singles:
                model(single)

    return run


class GemmFlops(TorchDispatchMode):
    """Counts the FLOPs of every op torch has a FLOP formula for (matrix products, convolutions,
    attention), by torch's own formulas (``FlopCounterMode``'s, without its module hooks, which
    refuse some models under ``no_grad``)."""

    def __init__(self) -> None:
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        formula = flop_registry.get(func._overloadpacket)
        if formula is not None:
            self.total += formula(*args, **kwargs, out_val=out)
        return out


def gemm_flops(fn: Callable[[], object]) -> int:
    with GemmFlops() as counter:
        fn()
    return counter.total


def rss_bytes(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no {field} in /proc/self/status")


def peak_step_bytes(step: Callable[[], None], device: torch.device) -> int:
    """Memory one training step adds at its peak (after a warm-up step)."""
    step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        before = torch.cuda.memory_allocated(device)
        step()
        torch.cuda.synchronize(device)
        return torch.cuda.max_memory_allocated(device) - before
    ctypes.CDLL("libc.so.6").malloc_trim(0)  # hand freed heap back, so that the step's own peak shows
    before = rss_bytes("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    step()
    return rss_bytes("VmHWM") - before


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=1)
    parser.add_argument("--duration-s", type=int, default=40)
    parser.add_argument("--batch", type=int, default=3, help="training samples per step (the paper's 3)")
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds per measurement (fastest kept)")
    parser.add_argument("--inference-samples", type=int, default=4)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--presets", default="fast,paper")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    kernel = "fused edge kernel built" if available() else f"fused edge kernel unavailable: {unavailable_reason()}"
    print(f"torch {torch.__version__}, {card}; {kernel}; batch {args.batch}; fastest of {args.repeats} rounds; "
          f"load average {os.getloadavg()[0]:.2f}\n")

    with tempfile.TemporaryDirectory() as tmp:
        scenes, scenarios = random_anchor_world(Path(tmp), args.logs, args.duration_s, seed=11)
        rows = scenarios.sample(n=args.batch + args.inference_samples, seed=0).sort(
            ["log", "anchor_timestamp_us"]).to_dicts()
        print("| preset | N / sample | E / sample | model | train ms / sample | bound ms | x bound | x GEMM floor "
              "| infer ms / sample | bound ms | x bound | x GEMM floor | peak MB / train sample | peak KB / node |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for preset in args.presets.split(","):
            sampler = ScenarioSampler(scenes, PRESETS[preset])
            samples = [sampler.build(row) for row in rows]
            batch = collate(samples[: args.batch]).to(device)
            singles = [collate([s]).to(device) for s in samples[args.batch:]]
            n_train, e_train = len(batch.x), batch.edge_index.shape[1]
            n_one = statistics.mean(len(s.x) for s in singles)
            e_one = statistics.mean(s.edge_index.shape[1] for s in singles)
            models = {label: model_of(label, device) for label in VARIANTS}
            steps = {label: train_step(m, batch) for label, m in models.items()}
            runs = {label: inference(m, singles) for label, m in models.items()}
            train_s = best_seconds(steps, args.repeats, device)
            infer_s = best_seconds(runs, args.repeats, device)
            hidden = models["tofg-gat (fused)"].config.hidden
            layers = models["tofg-gat (fused)"].config.graph_layers
            rates_train = measure_rates(n_train, e_train, hidden, device, args.repeats)
            rates_one = measure_rates(int(n_one), int(e_one), hidden, device, args.repeats)
            for label, model in models.items():
                flops_train = gemm_flops(steps[label]) / args.batch
                flops_one = gemm_flops(runs[label]) / len(singles)
                floor_train = flops_train / rates_train.gemm_flops_per_s
                floor_one = flops_one / rates_one.gemm_flops_per_s
                bound_train, bound_one = floor_train, floor_one
                if VARIANTS[label][0] == "tofg-gat":
                    bound_train += layers * e_train / args.batch * (5 / rates_train.gather_rows_per_s
                                                                     + 3 / rates_train.scatter_rows_per_s)
                    bound_one += layers * e_one * (2 / rates_one.gather_rows_per_s + 1 / rates_one.scatter_rows_per_s)
                t_train, t_one = train_s[label] / args.batch, infer_s[label] / len(singles)
                peak = peak_step_bytes(steps[label], device)
                print(f"| {preset} | {n_one:,.0f} | {e_one:,.0f} | {label} | {t_train * 1e3:.1f} | "
                      f"{bound_train * 1e3:.1f} | {t_train / bound_train:.2f} | {t_train / floor_train:.2f} | "
                      f"{t_one * 1e3:.2f} | {bound_one * 1e3:.2f} | {t_one / bound_one:.2f} | {t_one / floor_one:.2f} | "
                      f"{peak / args.batch / 2**20:.0f} | {peak / n_train / 2**10:.0f} |", flush=True)
            fused, torch_form = "tofg-gat (fused)", "tofg-gat (torch, previous)"
            print(f"| {preset} | | | fused speed-up over the torch form | "
                  f"{train_s[torch_form] / train_s[fused]:.2f}x | | | | {infer_s[torch_form] / infer_s[fused]:.2f}x "
                  f"| | | | |")
            print(f"| {preset} | | | rates: sgemm {rates_train.gemm_flops_per_s / 1e9:.0f} GFLOP/s, gather "
                  f"{rates_train.gather_rows_per_s / 1e6:.1f} M rows/s, scatter "
                  f"{rates_train.scatter_rows_per_s / 1e6:.1f} M rows/s (batch); {rates_one.gemm_flops_per_s / 1e9:.0f}, "
                  f"{rates_one.gather_rows_per_s / 1e6:.1f}, {rates_one.scatter_rows_per_s / 1e6:.1f} (one sample) "
                  f"| | | | | | | | | | |", flush=True)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
