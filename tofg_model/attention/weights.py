"""The ego's attention in a prediction (the paper's Fig. 5), read from a model and a batch, without
changing either; definitions in ``tofg_model/models/README.md``, "Attention maps".

- TOFG-GAT: the weights of its ego cross-attention (eq. 2), one column per head, over every node of
  every frame of the sample (each column sums to 1 over all T frames' nodes); ``Attention.last_frame``
  keeps the current frame's nodes and ``Attention.mass`` says what share of the weight they hold.
- LaneGCN (both fusion orders): its ``DistanceAttention`` has no softmax, so the ego's attention to a
  context row is defined as the L2 norm of the message of that (target, context) pair in the last
  layer of a stage, divided by the sum of those norms over all the ego's pairs of the stage (so it
  sums to 1 over them): ``l2a`` lane nodes -> ego and ``a2a`` agents -> ego (the ego the target),
  and ``a2l`` ego -> lane nodes (in A2L the lanes are the targets and the ego is a context row: the
  share of the ego's outgoing message that each lane receives).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from tofg_data.tofg.sample import FEATURE, LANE_FEATURES
from tofg_model.data.batch import TofgBatch, first_rows

# registry names of the models that have an attention to show
SUPPORTED = ("tofg-gat", "lanegcn", "lanegcn-a2a-first")
CROSS = "cross-attention"
# LaneGCN stage -> what its rows are (the ego's pairs of the stage run to these)
STAGE_ROWS = {"a2l": "lane", "l2a": "lane", "a2a": "agent"}

# what each stage's weight is: the picture's caption (the README and the command's help say the same)
DEFINITIONS = {
    CROSS: "TOFG-GAT: the softmax weights of the ego's cross-attention query (eq. 2) per head, over all T "
           "frames' nodes of the sample (summing to 1 per head); drawn: the current frame's nodes, whose share "
           "of the weight each title gives; the mean panel averages the heads.",
    "a2l": "A2L: the L2 norm of the message the ego sends to each lane node within the A2L radius in the "
           "stage's last layer, over the sum of the norms of all the ego's A2L messages (sums to 1).",
    "l2a": "L2A: the L2 norm of the message each lane node within the L2A radius sends to the ego in the "
           "stage's last layer, over their sum (sums to 1).",
    "a2a": "A2A: the L2 norm of the message each agent within the A2A radius (the ego itself included) sends to "
           "the ego in the stage's last layer, over their sum (sums to 1). LaneGCN's attention has no softmax: a "
           "message is the term its pair adds to the receiver's sum, before the layer's GroupNorm.",
}


class NoAttention(ValueError):
    """A model without an attention this module can read."""


@dataclass(frozen=True)
class Attention:
    """The ego's attention in one sample over the rows of one kind: TOFG nodes (``kind`` "node"),
    coarse lane graph nodes ("lane") or agents ("agent"), as ``stage`` defines it."""

    stage: str  # CROSS, or a LaneGCN stage: "a2l", "l2a", "a2a"
    kind: str  # "node", "lane" or "agent"
    rows: np.ndarray  # (R,) int64: the row of the sample (node, lane node or agent index) of each weight
    frame: np.ndarray  # (R,) int64: the history frame of each row (lane nodes and agents: the last, t0)
    weights: np.ndarray  # (R, H) float64: per head (H = 1 for LaneGCN)

    @property
    def mass(self) -> np.ndarray:
        """(H,) the weight these rows hold: 1 over all of a stage's rows, less on a subset."""
        return self.weights.sum(0)

    @property
    def mean(self) -> np.ndarray:
        """(R,) the weight averaged over heads."""
        return self.weights.mean(1)

    def last_frame(self) -> Attention:
        """The rows of the last (current) history frame only; their weights are not renormalised."""
        keep = self.frame == (self.frame.max() if len(self.frame) else 0)
        return Attention(self.stage, self.kind, self.rows[keep], self.frame[keep], self.weights[keep])


@dataclass(frozen=True)
class AttendedRow:
    """One line of the ``--top`` listing."""

    rank: int
    kind: str
    index: int  # row of the sample: TOFG node k * n + i, lane node or agent
    frame: int
    x: float  # ego frame at t0, m: node / lane segment midpoint, agent position at its last observed step
    y: float
    lane: int | None  # map lane / connector id, where the sample holds it (lane nodes only)
    on_route: bool | None  # None for agents
    occupant: str  # "none", "ego" or "agent" (lane nodes: "-"; agents: themselves)
    weight: float  # averaged over heads
    head_weights: tuple[float, ...]


def _per_sample(values: Tensor, owner: Tensor, samples: int) -> list[Tensor]:
    return list(torch.split(values, torch.bincount(owner, minlength=samples).tolist()))


def tofg_gat_attention(model: nn.Module, batch: TofgBatch) -> list[Attention]:
    """Per sample of ``batch``, TOFG-GAT's ego cross-attention weights over all the sample's nodes
    (T frames of n nodes; node k * n + i is segment i at frame k), one column per head."""
    frames = int(batch.agent_valid.shape[1])
    with torch.no_grad():
        _, weights = model.attend(batch)
    out = []
    for w in _per_sample(weights.double().cpu(), batch.batch.cpu(), batch.num_samples):
        rows = np.arange(len(w), dtype=np.int64)
        out.append(Attention(CROSS, "node", rows, rows // max(len(w) // frames, 1), w.numpy()))
    return out


class _LastLayerMessages:
    """Forward hooks on the last ``DistanceAttention`` of each attention stage: its (target,
    context) pairs and the message of each pair, captured as the model computes them."""

    def __init__(self, model: nn.Module) -> None:
        self.pairs: dict[str, Tensor] = {}
        self.norms: dict[str, Tensor] = {}
        self._hooks = []
        for stage, module in zip(model.config.fusion_order, model.fusion):
            if stage not in STAGE_ROWS:  # l2l: a lane convolution, no attention
                continue
            last = module.layers[-1]
            # a stage named twice in the order: its last run is kept
            self._hooks.append(last.register_forward_hook(
                lambda _m, args, _out, stage=stage: self.pairs.__setitem__(stage, args[3])))
            self._hooks.append(last.message.register_forward_hook(
                lambda _m, _args, out, stage=stage: self.norms.__setitem__(stage, torch.linalg.vector_norm(out, dim=1))))

    def remove(self) -> None:
        for hook in self._hooks:
            hook.remove()


def lanegcn_attention(model: nn.Module, batch: TofgBatch) -> list[dict[str, Attention]]:
    """Per sample of ``batch``, LaneGCN's ego attention of each attention stage in its fusion order
    (``a2l``, ``l2a``, ``a2a``): message L2 norms of the stage's last layer over the ego's pairs,
    normalised to sum to 1 (module docstring). A stage where the ego has no pair gives no rows."""
    samples = batch.num_samples
    hooks = _LastLayerMessages(model)
    try:
        with torch.no_grad():
            model(batch)
    finally:
        hooks.remove()
    frames = int(batch.agent_valid.shape[1])
    ego = first_rows(batch.agent_batch, samples)
    starts = {"lane": first_rows(batch.lane_batch, samples), "agent": ego}
    out: list[dict[str, Attention]] = [{} for _ in range(samples)]
    for stage, pairs in hooks.pairs.items():
        norms = hooks.norms[stage].double()
        # a2l: targets are lanes, the ego one of the contexts; l2a, a2a: the ego is the target
        ego_side, other = (1, 0) if stage == "a2l" else (0, 1)
        owner = batch.agent_batch[pairs[ego_side]]
        mine = pairs[ego_side] == ego[owner]
        owner, rows, norms = owner[mine], pairs[other][mine], norms[mine]
        total = torch.zeros(samples, dtype=norms.dtype, device=norms.device).index_add(0, owner, norms)
        weights = norms / total[owner].clamp(min=torch.finfo(norms.dtype).tiny)
        rows = (rows - starts[STAGE_ROWS[stage]][owner]).cpu()
        # radius_pairs sorts pairs by sample first, so each sample's pairs are one run
        owner = owner.cpu()
        for s, (r, w) in enumerate(zip(_per_sample(rows, owner, samples), _per_sample(weights.cpu(), owner, samples))):
            out[s][stage] = Attention(stage, STAGE_ROWS[stage], r.numpy(), np.full(len(r), frames - 1, np.int64),
                                      w.numpy()[:, None])
    return out


def check_supported(name: str) -> None:
    """``NoAttention`` naming the supported models unless model ``name`` is one of them."""
    if name not in SUPPORTED:
        raise NoAttention(f"model {name!r} has no attention map here; supported: {', '.join(SUPPORTED)} "
                          "(HiVT, mmTransformer and the reference predictors are not)")


def ego_attention(name: str, model: nn.Module, batch: TofgBatch) -> list[dict[str, Attention]]:
    """Per sample, the ego's attention of model ``name`` (a registry name) by stage (TOFG-GAT: one,
    ``CROSS``); ``NoAttention`` for a model without one."""
    check_supported(name)
    if name == "tofg-gat":
        return [{CROSS: a} for a in tofg_gat_attention(model, batch)]
    return lanegcn_attention(model, batch)


def top_nodes(attention: Attention, sample: dict[str, np.ndarray], k: int) -> list[AttendedRow]:
    """The ``k`` rows of ``attention`` with the most weight (averaged over heads), most first, each
    described from ``sample`` (the materialised tensors of the sample the attention is of)."""
    if k < 1:
        raise ValueError(f"--top must be >= 1, got {k}")
    mean = attention.mean
    pick = np.argsort(-mean, kind="stable")[:k]
    rows, frames = attention.rows[pick], attention.frame[pick]
    lane = on_route = None
    if attention.kind == "node":
        x = sample["node_features"][rows].astype(np.float64)
        xy = x[:, [FEATURE["mid_x"], FEATURE["mid_y"]]]
        on_route = x[:, FEATURE["on_route"]] > 0
        occupant = np.where(x[:, FEATURE["occupied"]] > 0,
                            np.where(x[:, FEATURE["occupant_is_ego"]] > 0, "ego", "agent"), "none")
    elif attention.kind == "lane":
        x = sample["lane_features"][rows].astype(np.float64)
        xy, on_route = x[:, :2], x[:, LANE_FEATURES.index("on_route")] > 0
        lane, occupant = sample["lane_ids"][rows], np.full(len(rows), "-")
    else:
        valid = sample["agent_valid"][rows]
        last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)  # last observed step, as LaneGCN reads it
        xy = sample["agent_history"][rows, last, :2].astype(np.float64)
        frames, occupant = last, np.where(rows == 0, "ego", "agent")
    return [AttendedRow(rank=r + 1, kind=attention.kind, index=int(rows[r]), frame=int(frames[r]),
                        x=float(xy[r, 0]), y=float(xy[r, 1]), lane=None if lane is None else int(lane[r]),
                        on_route=None if on_route is None else bool(on_route[r]), occupant=str(occupant[r]),
                        weight=float(mean[pick[r]]), head_weights=tuple(map(float, attention.weights[pick[r]])))
            for r in range(len(pick))]
