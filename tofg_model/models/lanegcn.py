"""LaneGCN (Liang et al., ECCV 2020) cut down to single-mode ego prediction with heading, on the
baseline inputs of a ``TofgBatch``: ActorNet (residual 1D CNN with a feature pyramid over each
agent's history), MapNet (lane graph convolution with multi-scale pred/succ and left/right terms),
a fusion cycle of distance-thresholded attention stages in a configurable order (``a2l``, ``l2a``,
``a2a``, and optionally LaneGCN's ``l2l``), and a residual head reading the ego's actor feature.
Written from the paper and docs/MODELS.md §2; structure, configuration and parameter counts:
``tofg_model/models/lanegcn.md``.

Two registry names share this module: ``lanegcn`` (A2L -> L2A -> A2A, LaneGCN's order without the
separate lane-to-lane stage) and ``lanegcn-a2a-first`` (A2A -> A2L -> L2A, the TOFG paper's modified
LaneGCN); ``BUILDERS`` maps each name to its builder.

``.venv/bin/python -m tofg_model.models.lanegcn`` prints the parameter count of both, by part."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tofg_data.tofg.sample import LANE_FEATURES, EdgeType
from tofg_model.data.batch import TofgBatch, first_rows
from tofg_model.models.model_config import ModelConfig
from tofg_model.models.prior import check_output, history_prior, trajectory, zero_

NAME = "lanegcn"
A2A_FIRST_NAME = "lanegcn-a2a-first"
STAGES = ("a2l", "l2l", "l2a", "a2a")
# per-step agent input channels: displacement dx, dy; cos, sin of the yaw; vx, vy; length, width; valid
ACTOR_INPUTS = 9
# lane columns that are not geometry (traffic light one-hot, on_route, is_connector): LaneGCN's
# "meta" features, joined to the lane features at the start of every A2L stage
META_COLUMNS = tuple(range(LANE_FEATURES.index("tl_red"), len(LANE_FEATURES)))


@dataclass(frozen=True)
class LaneGcnConfig(ModelConfig):
    """Widths, depths, the fusion order and the radii. The defaults (1,966,692 parameters) are the
    ``lanegcn`` baseline sized to the TOFG paper's 1.9M (lanegcn.md has the arithmetic)."""

    LABEL = "LaneGCN"

    hidden: int = 128  # actor and lane feature width (LaneGCN's n_actor = n_map)
    actor_channels: tuple[int, ...] = (32, 64, 128)  # ActorNet groups, one pyramid level each
    actor_blocks: int = 2  # residual 1D blocks per group
    # dilated pred / succ relations: node pairs exactly this many successor hops apart (2^k hops as
    # LaneGCN; each scale adds two hidden x hidden weights per lane convolution block)
    lane_scales: tuple[int, ...] = (1, 2, 4)
    map_blocks: int = 4  # lane convolution blocks in MapNet, and in an "l2l" stage
    fusion_order: tuple[str, ...] = ("a2l", "l2a", "a2a")
    attention_layers: int = 2  # distance-thresholded attention layers per a2l / l2a / a2a stage
    a2l_radius_m: float = 7.0  # LaneGCN's A2M, M2A and A2A radii
    l2a_radius_m: float = 6.0
    a2a_radius_m: float = 100.0
    future_steps: int = 12
    # fixed input / output scales so that the layers see O(1) numbers: positions, displacements,
    # agent sizes and the predicted x, y in units of position_scale_m, speeds in speed_scale_mps
    position_scale_m: float = 10.0
    speed_scale_mps: float = 10.0
    # "cv-residual": the head predicts a correction to the ego's constant-velocity extrapolation
    # and starts at it; "absolute": the published form, the trajectory itself (prior.py)
    output: str = "cv-residual"

    def __post_init__(self) -> None:
        counts = ("hidden", "actor_blocks", "map_blocks", "attention_layers", "future_steps")
        for name in counts:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"LaneGcnConfig.{name} must be an int >= 1, got {value!r}")
        if not self.actor_channels or any(not isinstance(c, int) or c < 1 for c in self.actor_channels):
            raise ValueError(f"LaneGcnConfig.actor_channels must be ints >= 1, got {self.actor_channels!r}")
        scales = self.lane_scales
        if not scales or any(not isinstance(s, int) or s < 1 for s in scales) or list(scales) != sorted(set(scales)):
            raise ValueError(f"LaneGcnConfig.lane_scales must be increasing ints >= 1, got {scales!r}")
        if not self.fusion_order or any(stage not in STAGES for stage in self.fusion_order):
            raise ValueError(f"LaneGcnConfig.fusion_order must be a non-empty sequence of {STAGES}, "
                             f"got {self.fusion_order!r}")
        positive = ("a2l_radius_m", "l2a_radius_m", "a2a_radius_m", "position_scale_m", "speed_scale_mps")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"LaneGcnConfig.{name} must be > 0, got {getattr(self, name)!r}")
        check_output("LaneGcnConfig", self.output)


# the TOFG paper's modified LaneGCN: the same network with A2A moved before A2L
A2A_FIRST = LaneGcnConfig(fusion_order=("a2a", "a2l", "l2a"))


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with one group, LaneGCN's normalisation everywhere (a per-row LayerNorm over the
    channels, and over time too for 1D features)."""
    return nn.GroupNorm(1, channels)


class LinearNorm(nn.Sequential):
    """Bias-free linear layer, GroupNorm, then ReLU unless ``act`` is False (the norm's shift
    makes a bias redundant)."""

    def __init__(self, n_in: int, n_out: int, act: bool = True) -> None:
        layers: list[nn.Module] = [nn.Linear(n_in, n_out, bias=False), group_norm(n_out)]
        super().__init__(*layers, *([nn.ReLU()] if act else []))


class LinearRes(nn.Module):
    """Residual block of two ``LinearNorm`` (the second without ReLU), ReLU after the sum."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.body = nn.Sequential(LinearNorm(width, width), LinearNorm(width, width, act=False))

    def forward(self, x: Tensor) -> Tensor:
        """(N, width) -> (N, width)."""
        return torch.relu(x + self.body(x))


class Res1d(nn.Module):
    """Residual 1D block: conv (k = 3, same length), GN, ReLU, conv, GN, plus the input (through a
    1x1 conv + GN where the width changes), then ReLU."""

    def __init__(self, n_in: int, n_out: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv1d(n_in, n_out, 3, padding=1, bias=False), group_norm(n_out), nn.ReLU(),
            nn.Conv1d(n_out, n_out, 3, padding=1, bias=False), group_norm(n_out))
        self.skip = (nn.Identity() if n_in == n_out
                     else nn.Sequential(nn.Conv1d(n_in, n_out, 1, bias=False), group_norm(n_out)))

    def forward(self, x: Tensor) -> Tensor:
        """(N, n_in, T) -> (N, n_out, T)."""
        return torch.relu(self.body(x) + self.skip(x))


class ActorNet(nn.Module):
    """Groups of residual 1D blocks over the history; every group's output is projected to
    ``hidden`` (lateral conv + GN) and the projections are summed, as LaneGCN's feature pyramid
    does. All strides are 1: with 5 history frames LaneGCN's stride-2 groups leave lengths 3 and 2
    that its x2 upsampling cannot line up (docs/MODELS.md §2.5), and at stride 1 the top-down
    upsampling is the identity. The actor feature is the pyramid's output at the last frame (t0)."""

    def __init__(self, n_in: int, channels: tuple[int, ...], blocks: int, hidden: int) -> None:
        super().__init__()
        widths = (n_in, *channels)
        self.groups = nn.ModuleList(
            nn.Sequential(*(Res1d(widths[g] if b == 0 else widths[g + 1], widths[g + 1]) for b in range(blocks)))
            for g in range(len(channels)))
        self.lateral = nn.ModuleList(
            nn.Sequential(nn.Conv1d(c, hidden, 3, padding=1, bias=False), group_norm(hidden)) for c in channels)
        self.out = Res1d(hidden, hidden)

    def forward(self, x: Tensor) -> Tensor:
        """Per-step inputs (A, n_in, T) -> actor features (A, hidden)."""
        pyramid = None
        for group, lateral in zip(self.groups, self.lateral):
            x = group(x)
            pyramid = lateral(x) if pyramid is None else pyramid + lateral(x)
        return self.out(pyramid)[:, :, -1]


class LaneConv(nn.Module):
    """One residual lane graph convolution block: ``z_u = W_0 h_u + sum_r sum_{v in N_r(u)} W_r h_v``
    over the relations r (dilated pred / succ, left, right), then GN, ReLU, ``LinearNorm`` without
    ReLU, plus ``h``, ReLU. The self and relation weights are bias-free; they are held as one
    (relations + 1) x hidden projection applied on nodes, gathered per pair (the same products
    as gathering first, with a node-sized matmul)."""

    def __init__(self, hidden: int, relations: int) -> None:
        super().__init__()
        self.hidden, self.relations = hidden, relations
        self.weights = nn.Linear(hidden, (relations + 1) * hidden, bias=False)
        self.norm = group_norm(hidden)
        self.out = LinearNorm(hidden, hidden, act=False)

    def forward(self, h: Tensor, pairs: Tensor) -> Tensor:
        """``h`` (L, hidden); ``pairs`` (3, P): receiver u, sender v, relation r in [0, relations)."""
        projected = self.weights(h).view(h.shape[0], self.relations + 1, self.hidden)
        z = projected[:, 0].index_add(0, pairs[0], projected[pairs[1], pairs[2] + 1])
        return torch.relu(h + self.out(torch.relu(self.norm(z))))


class LaneConvStack(nn.Module):
    """``blocks`` lane convolution blocks in a row: MapNet's body, and the ``l2l`` stage."""

    def __init__(self, hidden: int, relations: int, blocks: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(LaneConv(hidden, relations) for _ in range(blocks))

    def forward(self, h: Tensor, pairs: Tensor) -> Tensor:
        """(L, hidden) -> (L, hidden)."""
        for block in self.blocks:
            h = block(h, pairs)
        return h


class MapNet(nn.Module):
    """Lane node input, ``ReLU(MLP(centre) + MLP(vector))`` with each MLP Linear, ReLU,
    ``LinearNorm`` without ReLU, then ``blocks`` lane convolution blocks."""

    def __init__(self, hidden: int, relations: int, blocks: int) -> None:
        super().__init__()
        self.centre = nn.Sequential(nn.Linear(2, hidden), nn.ReLU(), LinearNorm(hidden, hidden, act=False))
        self.vector = nn.Sequential(nn.Linear(2, hidden), nn.ReLU(), LinearNorm(hidden, hidden, act=False))
        self.convs = LaneConvStack(hidden, relations, blocks)

    def forward(self, centre: Tensor, vector: Tensor, pairs: Tensor) -> Tensor:
        """Scaled lane centres and vectors (L, 2) each -> lane features (L, hidden)."""
        return self.convs(torch.relu(self.centre(centre) + self.vector(vector)), pairs)


class DistanceAttention(nn.Module):
    """LaneGCN's fusion layer from context rows to target rows over the pairs closer than a
    radius. Per pair (i target, j context) the message is
    ``Linear(LinearNorm([MLP(p_i - p_j) || LinearNorm(h_i) || c_j]))``; messages are summed into
    ``W h_i`` (no softmax: LaneGCN's "attention" is a gated edge MLP), then GN, ReLU,
    ``LinearNorm`` without ReLU, plus ``h_i``, ReLU. A target without pairs keeps only ``W h_i``."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.distance = nn.Sequential(nn.Linear(2, hidden), nn.ReLU(), LinearNorm(hidden, hidden))
        self.query = LinearNorm(hidden, hidden)
        self.message = nn.Sequential(LinearNorm(3 * hidden, hidden), nn.Linear(hidden, hidden, bias=False))
        self.target = nn.Linear(hidden, hidden, bias=False)
        self.norm = group_norm(hidden)
        self.out = LinearNorm(hidden, hidden, act=False)

    def forward(self, h: Tensor, context: Tensor, offset: Tensor, pairs: Tensor) -> Tensor:
        """Targets ``h`` (N, hidden), ``context`` (M, hidden), ``offset`` (P, 2) = scaled target minus
        context position per pair, ``pairs`` (2, P) target row, context row -> new ``h``."""
        t, c = pairs[0], pairs[1]
        edge = torch.cat([self.distance(offset), self.query(h).index_select(0, t), context.index_select(0, c)], 1)
        z = self.target(h).index_add(0, t, self.message(edge))
        return torch.relu(h + self.out(torch.relu(self.norm(z))))


class AttentionStage(nn.Module):
    """``layers`` distance attention layers from one set of rows to another (a2l, l2a or a2a). An
    a2l stage first joins the lanes' meta features: ``LinearNorm([h || meta])``."""

    def __init__(self, hidden: int, layers: int, meta: int = 0) -> None:
        super().__init__()
        self.meta = LinearNorm(hidden + meta, hidden) if meta else None
        self.layers = nn.ModuleList(DistanceAttention(hidden) for _ in range(layers))

    def forward(self, h: Tensor, context: Tensor, offset: Tensor, pairs: Tensor,
                meta: Tensor | None = None) -> Tensor:
        """As ``DistanceAttention``, through every layer; ``meta`` (N, meta) for an a2l stage."""
        if self.meta is not None:
            h = self.meta(torch.cat([h, meta], 1))
        for layer in self.layers:
            h = layer(h, context, offset, pairs)
        return h


def unique_pairs(pairs: Tensor, size: int) -> Tensor:
    """(2, P) pairs over ``size`` rows, duplicates dropped, sorted by (first, second)."""
    key = torch.unique(pairs[0] * size + pairs[1])
    return torch.stack([key // size, key % size])


def compose(first: Tensor, second: Tensor, size: int) -> Tensor:
    """The pairs (u, w), sorted and unique, for which some v has (u, v) in ``first`` and (v, w) in
    ``second`` (both (2, P) over ``size`` rows): a join on v by index arithmetic. Each first pair
    is repeated once per second pair leaving its v (a CSR layout of ``second``), so the work is
    the number of joined paths, and no dense or sparse matrix is formed."""
    order = torch.argsort(second[0], stable=True)
    second = second[:, order]
    out_degree = torch.bincount(second[0], minlength=size)
    start = torch.cumsum(out_degree, 0) - out_degree
    fan = out_degree[first[1]]
    owner = torch.repeat_interleave(torch.arange(first.shape[1], device=first.device), fan)
    within = torch.arange(owner.shape[0], device=first.device) - (torch.cumsum(fan, 0) - fan)[owner]
    w = second[1, start[first[1, owner]] + within]
    return unique_pairs(torch.stack([first[0, owner], w]), size)


def lane_relations(edge_index: Tensor, edge_type: Tensor, num_lanes: int, scales: tuple[int, ...]) -> Tensor:
    """The lane convolution pairs (3, P): receiver u, sender v, relation r, for the relations, in
    this order, ``succ_s`` for each scale s (v exactly s successor hops ahead of u, branches
    followed), ``pred_s`` for each scale (the same pairs reversed), ``left``, ``right`` (v is u's
    nearest segment in the left / right neighbour lane: the data's LEFT / RIGHT edges, u = src).

    The s-hop pairs are composed from the SUCC_1 edges for the whole batch at once, doubling where
    it can (1, 2, 4, ... hops cost one composition each; 3 = 2 + 1). The data's PRED_1 edges are the
    SUCC_1 edges reversed, so only SUCC_1 is read."""
    one = edge_index[:, edge_type == EdgeType.SUCC_1]
    power, hops = unique_pairs(one, num_lanes), 1
    found: list[Tensor] = []
    for scale in scales:
        while hops < scale:
            if 2 * hops <= scale:
                power, hops = compose(power, power, num_lanes), 2 * hops
            else:
                power, hops = compose(power, one, num_lanes), hops + 1
        found.append(power)
    lateral = [edge_index[:, edge_type == kind] for kind in (EdgeType.LEFT, EdgeType.RIGHT)]
    relations = found + [pair.flip(0) for pair in found] + lateral
    ids = [torch.full((pair.shape[1],), r, dtype=torch.int64, device=one.device) for r, pair in enumerate(relations)]
    return torch.cat([torch.cat(relations, 1), torch.cat(ids)[None]], 0)


def _padded(pos: Tensor, owner: Tensor, num_samples: int) -> tuple[Tensor, Tensor]:
    """Rows of contiguous samples as (B, max rows, 2) with NaN padding, and each sample's first row."""
    counts = torch.bincount(owner, minlength=num_samples)
    start = torch.cumsum(counts, 0) - counts
    width = int(counts.max()) if pos.shape[0] else 0
    out = pos.new_full((num_samples, width, 2), math.nan)
    out[owner, torch.arange(pos.shape[0], device=pos.device) - start[owner]] = pos
    return out, start


def radius_pairs(target_pos: Tensor, target_batch: Tensor, context_pos: Tensor, context_batch: Tensor,
                 num_samples: int, radius: float) -> Tensor:
    """(2, P) global (target row, context row) of the same sample at distance <= ``radius``,
    sorted by (sample, target, context). Rows of a sample must be contiguous (as ``collate`` makes
    them). Distances are exact differences on per-sample padded blocks (B x max targets x max
    contexts), so a sample's pairs do not depend on what else is in the batch."""
    targets, t_start = _padded(target_pos, target_batch, num_samples)
    contexts, c_start = _padded(context_pos, context_batch, num_samples)
    # NaN padding compares False, which masks the padded rows and columns
    close = ((targets[:, :, None] - contexts[:, None]) ** 2).sum(-1) <= radius ** 2
    b, i, j = torch.nonzero(close, as_tuple=True)
    return torch.stack([t_start[b] + i, c_start[b] + j])


class LaneGcn(nn.Module):
    """``forward(batch) -> (B, future_steps, 3)``: the ego's x, y (m) and yaw (rad, in [-pi, pi),
    relative to its heading at t0) in each sample's ego frame."""

    def __init__(self, config: LaneGcnConfig = LaneGcnConfig()) -> None:
        super().__init__()
        self.config = config
        d = config.hidden
        relations = 2 * len(config.lane_scales) + 2
        self.actor_net = ActorNet(ACTOR_INPUTS, config.actor_channels, config.actor_blocks, d)
        self.map_net = MapNet(d, relations, config.map_blocks)
        self.fusion = nn.ModuleList(
            LaneConvStack(d, relations, config.map_blocks) if stage == "l2l"
            else AttentionStage(d, config.attention_layers, len(META_COLUMNS) if stage == "a2l" else 0)
            for stage in config.fusion_order)
        self.head = nn.Sequential(LinearRes(d), nn.Linear(d, config.future_steps * 3))
        if config.output == "cv-residual":
            zero_(self.head[-1])

    def actor_inputs(self, batch: TofgBatch) -> tuple[Tensor, Tensor]:
        """Per-step ActorNet inputs (A, ACTOR_INPUTS, T), zero at unobserved steps, and each agent's
        position at its last observed step (A, 2), metres."""
        history, valid = batch.agent_history, batch.agent_valid
        c = self.config
        xy = history[..., :2]
        both = (valid[:, 1:] & valid[:, :-1])[..., None]
        # displacement from the previous step; 0 at the first step and next to unobserved steps
        step = torch.where(both, xy[:, 1:] - xy[:, :-1], torch.zeros_like(xy[:, 1:]))
        displacement = torch.cat([torch.zeros_like(xy[:, :1]), step], 1)
        yaw = history[..., 2:3]
        mask = valid[..., None].to(history.dtype)
        inputs = torch.cat([displacement / c.position_scale_m, torch.cos(yaw), torch.sin(yaw),
                            history[..., 3:5] / c.speed_scale_mps, history[..., 5:7] / c.position_scale_m,
                            torch.ones_like(yaw)], -1) * mask
        steps = torch.arange(1, valid.shape[1] + 1, device=valid.device)
        last = (valid * steps).argmax(1)
        return inputs.transpose(1, 2), xy[torch.arange(xy.shape[0], device=xy.device), last]

    def forward(self, batch: TofgBatch) -> Tensor:
        """The prediction (B, steps, 3): x, y, yaw in the ego frame."""
        c = self.config
        samples = batch.num_samples
        inputs, agent_pos = self.actor_inputs(batch)
        agents = self.actor_net(inputs)
        lanes_in = batch.lane_features
        lane_pos = lanes_in[:, :2]
        with torch.no_grad():
            relations = lane_relations(batch.lane_edge_index, batch.lane_edge_type, lanes_in.shape[0], c.lane_scales)
        lanes = self.map_net(lane_pos / c.position_scale_m, lanes_in[:, 2:4] / c.position_scale_m, relations)
        meta = lanes_in[:, list(META_COLUMNS)]
        rows = {"a": (agent_pos, batch.agent_batch), "l": (lane_pos, batch.lane_batch)}
        radii = {"a2l": c.a2l_radius_m, "l2a": c.l2a_radius_m, "a2a": c.a2a_radius_m}
        for stage, module in zip(c.fusion_order, self.fusion):
            if stage == "l2l":
                lanes = module(lanes, relations)
                continue
            # "x2y": context rows x, target rows y
            (c_pos, c_batch), (t_pos, t_batch) = rows[stage[0]], rows[stage[2]]
            with torch.no_grad():
                pairs = radius_pairs(t_pos, t_batch, c_pos, c_batch, samples, radii[stage])
            offset = (t_pos[pairs[0]] - c_pos[pairs[1]]) / c.position_scale_m
            if stage == "a2l":
                lanes = module(lanes, agents, offset, pairs, meta)
            elif stage == "l2a":
                agents = module(agents, lanes, offset, pairs)
            else:
                agents = module(agents, agents, offset, pairs)
        ego = agents.index_select(0, first_rows(batch.agent_batch, samples))  # the first agent: the ego
        out = self.head(ego).view(samples, c.future_steps, 3)
        prior = history_prior(batch, c.future_steps) if c.output == "cv-residual" else None
        return trajectory(out[..., :2] * c.position_scale_m, out[..., 2], prior)


def parameter_breakdown(model: LaneGcn) -> dict[str, int]:
    """Parameters per part (actor_net, map_net, each fusion stage by name, head) and in all."""
    parts = {"actor_net": model.actor_net, "map_net": model.map_net}
    parts.update({f"{i}:{stage}": module for i, (stage, module) in enumerate(zip(model.config.fusion_order,
                                                                                  model.fusion))})
    parts["head"] = model.head
    counts = {name: sum(p.numel() for p in module.parameters()) for name, module in parts.items()}
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


def _builder(defaults: LaneGcnConfig) -> Callable[[dict | None], LaneGcn]:
    def build(config: dict | None = None) -> LaneGcn:
        return LaneGcn(LaneGcnConfig.from_dict({**defaults.to_dict(), **(config or {})}))

    build.__doc__ = f"LaneGCN from a config dict; missing keys take {defaults!r}."
    return build


# registry name -> builder from a config dict (missing keys take that name's defaults)
BUILDERS: dict[str, Callable[[dict | None], LaneGcn]] = {NAME: _builder(LaneGcnConfig()),
                                                         A2A_FIRST_NAME: _builder(A2A_FIRST)}


if __name__ == "__main__":
    for name, build in BUILDERS.items():
        counts = parameter_breakdown(build(None))
        print(f"{name}: " + ", ".join(f"{k} {v:,}" for k, v in counts.items()))
