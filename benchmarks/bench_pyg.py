"""Our graph primitives against PyTorch Geometric's, side by side on real TOFG batches: the
cross-attention's segment softmax, the sum of edge rows into their receivers (atomic-free
``scatter_add_``, and PyG's CSR ``segment`` where edges are grouped), and batching samples into one
disjoint graph (our ``collate`` of numpy samples against ``Batch.from_data_list`` of PyG ``Data``).
Softmax and sums are timed forward + backward. PyG is not a dependency: install it to run this
(``.venv/bin/pip install torch-geometric``).

    .venv/bin/python benchmarks/bench_pyg.py [--batch 3] [--repeats 5] [--threads N]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch
from bench_model import best_seconds
from bench_world import random_anchor_world

from tofg_data.tofg.config import PRESETS
from tofg_data.tofg.scenario_samples import ScenarioSampler
from tofg_model.data.batch import collate
from tofg_model.models.edge_kernel import group_edges
from tofg_model.models.ops import segment_softmax, sum_rows

try:
    import torch_geometric
    from torch_geometric.data import Batch, Data
    from torch_geometric.utils import scatter, segment, softmax
except ImportError as exc:
    raise SystemExit(f"bench_pyg needs torch-geometric ({exc}); .venv/bin/pip install torch-geometric") from exc

HIDDEN, HEADS = 128, 4


def backward_of(fn):
    """A call that runs ``fn()`` and backpropagates a sum through it."""
    return lambda: fn().sum().backward()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    print(f"torch {torch.__version__}, torch_geometric {torch_geometric.__version__}, {args.threads} threads; "
          f"fastest of {args.repeats}\n")
    print("| preset | operation | ours ms | PyG ms | PyG / ours |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        scenes, scenarios = random_anchor_world(Path(tmp), 1, 40, seed=11)
        rows = scenarios.sample(n=args.batch, seed=0).to_dicts()
        for preset in ("fast", "paper"):
            sampler = ScenarioSampler(scenes, PRESETS[preset])
            samples = [sampler.build(row) for row in rows]
            batch = collate(samples)
            n, (src, dst) = len(batch.x), batch.edge_index
            g = torch.Generator().manual_seed(0)
            logits = torch.randn(n, HEADS, generator=g, requires_grad=True)
            rows_e = torch.randn(len(src), HIDDEN, generator=g, requires_grad=True)
            groups = group_edges(batch.edge_index, batch.edge_type, n)
            order = torch.sort(dst, stable=True).indices
            grouped_rows = rows_e.detach()[order].requires_grad_()
            datas = [Data(x=torch.from_numpy(s["node_features"]), edge_index=torch.from_numpy(s["edge_index"]).long(),
                          edge_type=torch.from_numpy(s["edge_type"]).long()) for s in samples]
            pairs = {
                "segment softmax (N x 4 heads), fwd + bwd": (
                    backward_of(lambda: segment_softmax(logits, batch.batch, batch.num_samples)),
                    backward_of(lambda: softmax(logits, batch.batch, num_nodes=batch.num_samples))),
                "sum of E rows into receivers, fwd + bwd": (
                    backward_of(lambda: sum_rows(torch.zeros(n, HIDDEN), dst, rows_e)),
                    backward_of(lambda: scatter(rows_e, dst, dim=0, dim_size=n, reduce="sum"))),
                "same, edges grouped by receiver (CSR segment)": (
                    backward_of(lambda: sum_rows(torch.zeros(n, HIDDEN), dst[order], grouped_rows)),
                    backward_of(lambda: segment(grouped_rows, groups.by_dst_ptr, reduce="sum"))),
                "batching the samples into one graph": (
                    lambda: collate(samples), lambda: Batch.from_data_list(datas)),
            }
            calls = {}
            for name, (ours, theirs) in pairs.items():
                calls[name, "ours"], calls[name, "pyg"] = ours, theirs
            seconds = best_seconds(calls, args.repeats, device)
            for name in pairs:
                ours, theirs = seconds[name, "ours"], seconds[name, "pyg"]
                print(f"| {preset} (N {n:,}, E {len(src):,}) | {name} | {ours * 1e3:.2f} | {theirs * 1e3:.2f} | "
                      f"{theirs / ours:.2f} |", flush=True)


if __name__ == "__main__":
    main()
