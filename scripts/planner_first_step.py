"""What planner checkpoints predict for the step the closed loop takes (the first 0.5 s), on a split
of a shard set, beside the expert's target: the creep of egos standing at t0, the lateral and
heading bias of moving ones (the mean first step minus the target's), and, on moving egos that
keep their lane, a least-squares fit of the lateral displacement at 0.5 s and 1.5 s on the ego's
offset from its lane segment's centre line and its heading to it (read from the ego's current TOFG
node: the nearest of its segments). A small closed-loop bias adds up over a drive's 40 replans;
results/cpu/DISCUSSION.md (Table IV) quotes this script's output.

    .venv/bin/python scripts/planner_first_step.py SHARDS --split test CHECKPOINT [CHECKPOINT ...]
"""

from __future__ import annotations

import argparse
from itertools import islice
from pathlib import Path

import numpy as np
import torch

from tofg_data.shards.shard_set import ShardSet
from tofg_data.tofg.factorised import materialiser
from tofg_data.tofg.sample import FEATURE
from tofg_model.checkpoint import model_from_checkpoint, read_checkpoint
from tofg_model.data.batch import collate
from tofg_model.models.kinematic import ego_state

STANDING_MPS = 0.5  # below: standing at t0
MOVING_MPS = 2.0  # above: moving, for the lane-offset fit


def lane_offsets(batch) -> tuple[np.ndarray, np.ndarray]:
    """(B,) the ego's signed offset from its nearest current segment's centre line (left > 0, m) and
    that segment's heading in the ego frame (rad); NaN for an ego on no segment."""
    x = batch.x[batch.ego_nodes].numpy().astype(np.float64)
    owner = batch.ego_batch.numpy()
    mid = x[:, [FEATURE["mid_x"], FEATURE["mid_y"]]]
    unit = x[:, [FEATURE["vec_x"], FEATURE["vec_y"]]]
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    offset = unit[:, 1] * mid[:, 0] - unit[:, 0] * mid[:, 1]  # the origin (the ego) relative to the line
    order = np.lexsort((np.hypot(mid[:, 0], mid[:, 1]), owner))  # per sample, the nearest segment first
    first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
    out_offset, out_heading = np.full(batch.num_samples, np.nan), np.full(batch.num_samples, np.nan)
    out_offset[owner[first]] = offset[first]
    out_heading[owner[first]] = np.arctan2(unit[first, 1], unit[first, 0])
    return out_offset, out_heading


def fit(offset: np.ndarray, heading: np.ndarray, lateral: np.ndarray) -> tuple[float, float, float]:
    """(intercept m, slope on the offset, slope on the heading) of the lateral displacement."""
    design = np.column_stack([np.ones_like(offset), offset, heading])
    coef, *_ = np.linalg.lstsq(design, lateral, rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shards", type=Path)
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--split", default="test")
    parser.add_argument("--samples", type=int, default=100_000, help="The split's first this many samples.")
    parser.add_argument("--keep-lane-m", type=float, default=1.0,
                        help="The lane-offset fit takes egos less than this far sideways at 6 s.")
    args = parser.parse_args()
    torch.set_num_threads(1)
    models = {path: model_from_checkpoint(read_checkpoint(path)).eval() for path in args.checkpoints}
    target, speed, offset, heading, predicted = [], [], [], [], {path: [] for path in models}
    with ShardSet.open(args.shards) as shard_set:
        samples = islice(iter(shard_set.samples(args.split, transform=materialiser(shard_set.manifest.config))),
                         args.samples)
        with torch.inference_mode():
            while chunk := list(islice(samples, 16)):
                batch = collate(chunk)
                target.append(batch.target.numpy())
                speed.append(torch.linalg.norm(ego_state(batch)[2], dim=-1).numpy())
                o, h = lane_offsets(batch)
                offset.append(o)
                heading.append(h)
                for path, model in models.items():
                    predicted[path].append(model(batch).numpy())
    target, speed = np.concatenate(target), np.concatenate(speed)
    offset, heading = np.concatenate(offset), np.concatenate(heading)
    plans = {"expert's target": target, **{str(p): np.concatenate(v) for p, v in predicted.items()}}
    standing = speed < STANDING_MPS
    keep = (speed > MOVING_MPS) & np.isfinite(offset) & (np.abs(target[:, -1, 1]) < args.keep_lane_m)
    print(f"{len(target)} samples of {args.split}: {standing.sum()} standing at t0, {(~standing).sum()} moving; "
          f"{keep.sum()} moving above {MOVING_MPS:g} m/s that keep their lane (< {args.keep_lane_m:g} m at 6 s)")
    print("| plan | standing: mean forward first step (m) | moving: lateral bias (m) | moving: heading bias (rad) | "
          "keep-lane fit at 0.5 s: intercept (m), offset slope | at 1.5 s |")
    print("|---|---|---|---|---|---|")
    for name, plan in plans.items():
        creep = plan[standing, 0, 0].mean()  # forward
        bias_y = (plan[~standing, 0, 1] - target[~standing, 0, 1]).mean()
        bias_yaw = (plan[~standing, 0, 2] - target[~standing, 0, 2]).mean()
        at_05 = fit(offset[keep], heading[keep], plan[keep, 0, 1])
        at_15 = fit(offset[keep], heading[keep], plan[keep, 2, 1])
        print(f"| {name} | {creep:.3f} | {bias_y:+.4f} | {bias_yaw:+.5f} | {at_05[0]:+.4f}, {at_05[1]:+.3f} | "
              f"{at_15[0]:+.4f}, {at_15[1]:+.3f} |")


if __name__ == "__main__":
    main()
