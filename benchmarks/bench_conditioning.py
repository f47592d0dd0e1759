"""TOFG-GAT's conditioning variants side by side (tofg_model/models/README.md, Conditioning): at
initialisation, each graph layer's norm growth and the ego attention's entropy per head over
ln(N), on samples spread over the validation split; then, with ``--fit-steps``, how fast each
variant fits one fixed training batch (Adam at the ``cpu`` budget's rate, batch ADE every
``--every`` steps, beside constant velocity's on that batch).

    .venv/bin/python benchmarks/bench_conditioning.py --shards SHARDS [--samples 32] [--seed 0]
        [--fit-steps 0 --fit-batch 16 --every 25] [--threads 1]
"""

from __future__ import annotations

import argparse

import torch

from tofg_data.shards.shard_set import ShardSet
from tofg_model.diagnostics.diagnose import diagnose
from tofg_model.diagnostics.run import spread_batches
from tofg_model.loss import imitation_loss
from tofg_model.metrics import trajectory_errors
from tofg_model.models import build_model
from tofg_model.models.prior import history_prior
from tofg_model.models.tofg_gat import LITERAL_TOFG_GAT, TofgGatConfig

VARIANTS = {
    "literal (eq. 1 and 2 as written)": LITERAL_TOFG_GAT,
    "W2 zero at initialisation": {**LITERAL_TOFG_GAT, "message_init": "zero"},
    "mean over in-edges": {**LITERAL_TOFG_GAT, "aggregation": "mean"},
    "LayerNorm around the attention": {**LITERAL_TOFG_GAT, "attention_norm": True},
    "decoder reads y_att + h_ego": {**LITERAL_TOFG_GAT, "decoder_input": "attention+ego"},
    "h_ego from every frame": {**LITERAL_TOFG_GAT, "ego_history": True},
    "default (all of the above)": TofgGatConfig().to_dict(),
}


def fit_curve(config: dict, batch, steps: int, every: int, seed: int) -> list[float]:
    """Batch ADE (m) of the variant after every ``every`` steps of Adam at 1e-3 on ``batch``."""
    torch.manual_seed(seed)
    model = build_model("tofg-gat", config)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    curve = []
    for step in range(1, steps + 1):
        model.train()
        loss = imitation_loss(model(batch), batch.target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        optimizer.step()
        if step % every == 0:
            model.eval()
            with torch.no_grad():
                curve.append(float(trajectory_errors(model(batch), batch.target)["ade"].mean()))
    return curve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shards", required=True)
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fit-steps", type=int, default=0)
    parser.add_argument("--fit-batch", type=int, default=16)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with ShardSet.open(args.shards) as shard_set:
        batches = spread_batches(shard_set, "val", args.samples, 16)
        fit_batch = spread_batches(shard_set, "train", args.fit_batch, args.fit_batch)[0] if args.fit_steps else None
    print(f"# TOFG-GAT conditioning at initialisation (seed {args.seed}, {args.samples} validation samples)\n")
    print("| variant | node norm per stage | largest layer growth | entropy / ln N per head |")
    print("|---|---|---|---|")
    for name, config in VARIANTS.items():
        torch.manual_seed(args.seed)
        d = diagnose("tofg-gat", build_model("tofg-gat", config), batches)
        stages = [f"{d.part_norms[p]:.2f}" for p in d.part_norms if p == "embed" or p.startswith("graph.")]
        print(f"| {name} | {' -> '.join(stages)} | {max(d.growth.values()):.1f}x | "
              f"{', '.join(f'{h.entropy_mean:.2f}' for h in d.attention)} |")
    if fit_batch is not None:
        floor = float(trajectory_errors(history_prior(fit_batch, 12), fit_batch.target)["ade"].mean())
        steps = range(args.every, args.fit_steps + 1, args.every)
        print(f"\n# Fit of one fixed batch of {args.fit_batch} training samples (constant velocity: {floor:.2f} m)\n")
        print("| variant | " + " | ".join(f"ADE after {s}" for s in steps) + " |")
        print("|---" * (len(steps) + 1) + "|")
        for name, config in VARIANTS.items():
            curve = fit_curve(config, fit_batch, args.fit_steps, args.every, args.seed)
            print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in curve) + " |", flush=True)


if __name__ == "__main__":
    main()
