"""mmTransformer (Liu et al., CVPR 2021) cut down to ego prediction with heading, on the baseline
inputs of a ``TofgBatch`` (agent histories, coarse lane graph). Written from the paper's and
docs/MODELS.md §4's descriptions; structure, configuration and parameter counts:
``tofg_model/models/mmtransformer.md``.

Stacked transformers over the scene in the ego frame at t0:

- motion extractor: per agent, an encoder over its history tokens and a decoder whose queries are
  K learned trajectory proposals (orthogonally initialised), fused with the agent's position;
- map aggregator: VectorNet-style polyline subgraphs of the lanes, a lane encoder over them and a
  lane decoder in which every proposal attends to the lanes of its sample;
- social constructor: each agent's K proposal features flattened into one, fused with its position,
  an encoder across the agents of a sample;
- heads, on the ego's proposals ([lane decoder || social] features): per-step (dx, dy, dyaw)
  summed over time into the trajectory, and one confidence logit per proposal.

``forward(batch)`` is the highest-confidence proposal, (B, 12, 3). Training needs the proposals and
their logits: ``forward_modes(batch) -> (modes (B, K, 12, 3), logits (B, K))`` and
``mode_loss(modes, logits, target)`` = the imitation loss of the best proposal (winner takes all)
+ the cross-entropy of the logits against that proposal.

Sets of different sizes (the history of an agent, the lanes or the agents of a sample) are padded
into dense (sets, longest, D) tensors with a validity mask, filled and read back by index; nothing
loops over samples.

``.venv/bin/python -m tofg_model.models.mmtransformer`` prints the parameter count of the default
configuration, by part."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tofg_model.data.batch import TofgBatch, first_rows
from tofg_model.models.parameters import parameters_by_part
from tofg_model.models.model_config import ModelConfig
from tofg_model.loss import imitation_loss
from tofg_model.metrics import most_confident, wrap_angle
from tofg_model.models.prior import check_output, history_prior, trajectory, zero_

NAME = "mmtransformer"

# agent_history columns (tofg_data.tofg.sample.AGENT_FEATURES) and lane_features columns (LANE_FEATURES)
_X, _YAW, _VEL, _SIZE = slice(0, 2), 2, slice(3, 5), slice(5, 7)
_MID, _VEC, _FLAGS = slice(0, 2), slice(2, 4), slice(4, 10)
HISTORY_TOKEN_FEATURES = 11  # displacement 2, has-displacement, velocity 2, cos/sin yaw 2, size 2, valid, time
LANE_VECTOR_FEATURES = 10  # start xy, end xy, lights 4, on route, connector


@dataclass(frozen=True)
class MmTransformerConfig(ModelConfig):
    """Widths and depths of mmTransformer. The defaults are the released model's widths (d_model
    128, 2 heads, FFN 256, 6 proposals, 32-wide lane subgraph) with 2 + 2 motion layers, 1 lane
    encoder, 2 lane decoder and 1 social layer: 1,633,637 parameters, the TOFG paper's "1.6M"
    (mmtransformer.md)."""

    LABEL = "mmTransformer"

    hidden: int = 128
    heads: int = 2
    ffn: int = 256  # FFN inner width of every transformer layer
    proposals: int = 6
    motion_encoder_layers: int = 2
    motion_decoder_layers: int = 2
    lane_encoder_layers: int = 1
    lane_decoder_layers: int = 2
    social_layers: int = 1
    subgraph_hidden: int = 32  # lane subgraph layer width; a lane's feature is twice this
    subgraph_layers: int = 2
    polyline_vectors: int = 10  # a lane's coarse nodes are cut into polylines of at most this many
    position_hidden: int = 64  # width of the agent position embedding
    confidence_hidden: int = 64  # last inner width of the confidence head
    # the confidence target: 0 = the winner alone (hard cross-entropy); > 0 = mmTransformer's
    # distance-based distribution softmax(-ADE_k / confidence_temperature_m) over the proposals
    confidence_temperature_m: float = 0.0
    # weight of an imitation term on the most confident proposal, the one forward() returns and
    # evaluation scores (0: plain winner-takes-all, the published loss; README.md, Learning)
    selected_weight: float = 1.0
    dropout: float = 0.0
    future_steps: int = 12
    # fixed input / output scales so that the layers see O(1) numbers
    position_scale_m: float = 10.0
    speed_scale_mps: float = 10.0
    # "cv-residual": the head predicts a correction to the ego's constant-velocity extrapolation
    # and starts at it; "absolute": the published form, the trajectory itself (prior.py)
    output: str = "cv-residual"

    def __post_init__(self) -> None:
        counts = ("hidden", "heads", "ffn", "proposals", "motion_encoder_layers", "motion_decoder_layers",
                  "lane_encoder_layers", "lane_decoder_layers", "social_layers", "subgraph_hidden",
                  "subgraph_layers", "polyline_vectors", "position_hidden", "confidence_hidden", "future_steps")
        for name in counts:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"MmTransformerConfig.{name} must be an int >= 1, got {value!r}")
        if self.hidden % self.heads:
            raise ValueError(f"MmTransformerConfig: hidden {self.hidden} is not divisible by heads {self.heads}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"MmTransformerConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if not self.position_scale_m > 0 or not self.speed_scale_mps > 0:
            raise ValueError("MmTransformerConfig: position_scale_m and speed_scale_mps must be > 0")
        if not self.confidence_temperature_m >= 0 or not self.selected_weight >= 0:
            raise ValueError("MmTransformerConfig: confidence_temperature_m (0: hard target) and selected_weight "
                             "must be >= 0")
        check_output("MmTransformerConfig", self.output)


def slots(batch_vector: Tensor, num_samples: int) -> Tensor:
    """Each row's place (N,) among the rows of its sample, for sorted samples ``batch_vector`` (N,)."""
    first = first_rows(batch_vector, num_samples)
    return torch.arange(len(batch_vector), device=batch_vector.device) - first[batch_vector]


def pad_by_sample(values: Tensor, batch_vector: Tensor, num_samples: int) -> tuple[Tensor, Tensor, Tensor]:
    """Rows ``values`` (N, ...) of sorted samples ``batch_vector`` (N,) as (B, M, ...) with M the
    largest sample, zeros after each sample's rows; the (B, M) validity mask and each row's slot
    (N,) in its sample (``padded[batch_vector, slot]`` gives the rows back)."""
    counts = torch.bincount(batch_vector, minlength=num_samples)
    slot = slots(batch_vector, num_samples)
    longest = int(counts.max()) if num_samples else 0
    padded = values.new_zeros((num_samples, longest, *values.shape[1:]))
    padded[batch_vector, slot] = values
    valid = torch.zeros((num_samples, longest), dtype=torch.bool, device=values.device)
    valid[batch_vector, slot] = True
    return padded, valid, slot


class Attention(nn.Module):
    """Multi-head scaled dot-product attention of ``query`` (S, Q, D) over ``key`` (S, K, D) (keys are
    also the values) with an optional key validity mask (S, K): masked keys get exactly zero weight,
    and a query with no valid key gets a zero mix (so the output is the output bias, never NaN)."""

    def __init__(self, hidden: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, hidden // heads
        self.q, self.k, self.v = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, hidden)
        self.dropout = nn.Dropout(dropout)

    def forward(self, query: Tensor, key: Tensor, key_valid: Tensor | None = None) -> Tensor:
        sets, nq, nk = query.shape[0], query.shape[1], key.shape[1]
        q = self.q(query).view(sets, nq, self.heads, self.head_dim).transpose(1, 2)
        k = self.k(key).view(sets, nk, self.heads, self.head_dim).transpose(1, 2)
        v = self.v(key).view(sets, nk, self.heads, self.head_dim).transpose(1, 2)
        logits = q @ k.transpose(-1, -2) / math.sqrt(self.head_dim)
        if key_valid is not None:
            mask = key_valid[:, None, None, :]
            # a finite fill: an all-masked row then softmaxes to uniform, and is zeroed just below
            weights = torch.softmax(logits.masked_fill(~mask, torch.finfo(logits.dtype).min), dim=-1) * mask
        else:
            weights = torch.softmax(logits, dim=-1)
        mixed = (self.dropout(weights) @ v).transpose(1, 2).reshape(sets, nq, self.heads * self.head_dim)
        return self.out(mixed)


class EncoderLayer(nn.Module):
    """Pre-LN transformer encoder layer: self-attention, then a ReLU FFN, both residual."""

    def __init__(self, hidden: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.norm_attention, self.norm_ffn = nn.LayerNorm(hidden), nn.LayerNorm(hidden)
        self.attention = Attention(hidden, heads, dropout)
        self.ffn = nn.Sequential(nn.Linear(hidden, ffn), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ffn, hidden))
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, valid: Tensor | None = None) -> Tensor:
        """``x`` (S, N, D) with the (S, N) validity of its rows -> (S, N, D)."""
        h = self.norm_attention(x)
        x = x + self.dropout(self.attention(h, h, valid))
        return x + self.dropout(self.ffn(self.norm_ffn(x)))


class DecoderLayer(nn.Module):
    """Pre-LN transformer decoder layer in three residual blocks, callable apart because the lane
    decoder runs self-attention per agent and cross-attention per sample."""

    def __init__(self, hidden: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.norm_self, self.norm_cross, self.norm_ffn = (nn.LayerNorm(hidden) for _ in range(3))
        self.self_attention = Attention(hidden, heads, dropout)
        self.cross_attention = Attention(hidden, heads, dropout)
        self.ffn = nn.Sequential(nn.Linear(hidden, ffn), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ffn, hidden))
        self.dropout = nn.Dropout(dropout)

    def self_block(self, x: Tensor) -> Tensor:
        h = self.norm_self(x)
        return x + self.dropout(self.self_attention(h, h))

    def cross_block(self, x: Tensor, memory: Tensor, memory_valid: Tensor | None = None) -> Tensor:
        return x + self.dropout(self.cross_attention(self.norm_cross(x), memory, memory_valid))

    def ffn_block(self, x: Tensor) -> Tensor:
        return x + self.dropout(self.ffn(self.norm_ffn(x)))

    def forward(self, x: Tensor, memory: Tensor) -> Tensor:
        """Queries ``x`` (S, Q, D) over ``memory`` (S, K, D), unmasked -> (S, Q, D)."""
        return self.ffn_block(self.cross_block(self.self_block(x), memory))


def sinusoidal_positions(length: int, hidden: int) -> Tensor:
    """The transformer's fixed sine / cosine positional encoding, (length, hidden)."""
    position = torch.arange(length, dtype=torch.float32)[:, None]
    rate = torch.exp(torch.arange(0, hidden, 2, dtype=torch.float32) * (-math.log(10000.0) / hidden))
    table = torch.zeros(length, hidden)
    table[:, 0::2] = torch.sin(position * rate)
    table[:, 1::2] = torch.cos(position * rate[: hidden // 2])
    return table


def polylines(lane_ids: Tensor, lane_batch: Tensor, max_vectors: int) -> Tensor:
    """The polyline of each coarse lane node (L,), numbered 0.. in order: a new one wherever the lane
    or the sample changes, and after every ``max_vectors`` nodes of one lane (nodes of a lane are
    consecutive, in driving order)."""
    n = len(lane_ids)
    index = torch.arange(n, device=lane_ids.device)
    starts_run = torch.ones(n, dtype=torch.bool, device=lane_ids.device)
    starts_run[1:] = (lane_ids[1:] != lane_ids[:-1]) | (lane_batch[1:] != lane_batch[:-1])
    run = torch.cumsum(starts_run.to(torch.int64), 0) - 1
    run_start = index[starts_run]
    in_run = index - run_start[run]
    return torch.cumsum((starts_run | (in_run % max_vectors == 0)).to(torch.int64), 0) - 1


class LaneSubgraph(nn.Module):
    """VectorNet's polyline subgraph: per layer, Linear + LayerNorm + ReLU on each vector, max-pooled
    over its polyline and the pool concatenated to every vector; a final max-pool gives one
    ``2 * width`` feature per polyline."""

    def __init__(self, width: int, layers: int) -> None:
        super().__init__()
        sizes = [LANE_VECTOR_FEATURES] + [2 * width] * (layers - 1)
        self.layers = nn.ModuleList(nn.Sequential(nn.Linear(n_in, width), nn.LayerNorm(width), nn.ReLU())
                                    for n_in in sizes)

    def forward(self, vectors: Tensor, polyline: Tensor, count: int) -> Tensor:
        """``vectors`` (L, 10) of polylines ``polyline`` (L,) numbered 0..count-1 -> (count, 2 width)."""
        h = vectors
        for layer in self.layers:
            h = layer(h)
            h = torch.cat([h, self._max_pool(h, polyline, count)[polyline]], dim=-1)
        return self._max_pool(h, polyline, count)

    @staticmethod
    def _max_pool(h: Tensor, polyline: Tensor, count: int) -> Tensor:
        index = polyline[:, None].expand(-1, h.shape[1])
        return h.new_zeros((count, h.shape[1])).scatter_reduce(0, index, h, "amax", include_self=False)


class MmTransformer(nn.Module):
    """``forward(batch) -> (B, future_steps, 3)``: the highest-confidence proposal, x, y (m) and yaw
    (rad, in [-pi, pi), relative to the ego heading at t0) in each sample's ego frame at t0."""

    def __init__(self, config: MmTransformerConfig = MmTransformerConfig()) -> None:
        super().__init__()
        self.config = config
        c, d = config, config.hidden
        layer_args = (d, c.heads, c.ffn, c.dropout)
        # motion extractor
        self.history_embed = nn.Linear(HISTORY_TOKEN_FEATURES, d)
        self.motion_encoder = nn.ModuleList(EncoderLayer(*layer_args) for _ in range(c.motion_encoder_layers))
        self.motion_encoder_norm = nn.LayerNorm(d)
        self.proposals = nn.Embedding(c.proposals, d)
        nn.init.orthogonal_(self.proposals.weight)
        self.motion_decoder = nn.ModuleList(DecoderLayer(*layer_args) for _ in range(c.motion_decoder_layers))
        self.motion_decoder_norm = nn.LayerNorm(d)
        self.position_embed = nn.Sequential(nn.Linear(2, c.position_hidden), nn.ReLU())
        self.motion_fuse = nn.Sequential(nn.Linear(d + c.position_hidden, d), nn.LayerNorm(d), nn.ReLU())
        # map aggregator
        self.subgraph = LaneSubgraph(c.subgraph_hidden, c.subgraph_layers)
        self.lane_embed = nn.Linear(2 * c.subgraph_hidden, d)
        self.lane_encoder = nn.ModuleList(EncoderLayer(*layer_args) for _ in range(c.lane_encoder_layers))
        self.lane_encoder_norm = nn.LayerNorm(d)
        self.lane_decoder = nn.ModuleList(DecoderLayer(*layer_args) for _ in range(c.lane_decoder_layers))
        self.lane_decoder_norm = nn.LayerNorm(d)
        # social constructor
        self.social_flatten = nn.Sequential(nn.Linear(c.proposals * d, d), nn.LayerNorm(d), nn.ReLU())
        self.social_fuse = nn.Sequential(nn.Linear(d + c.position_hidden, d), nn.LayerNorm(d), nn.ReLU())
        self.social_encoder = nn.ModuleList(EncoderLayer(*layer_args) for _ in range(c.social_layers))
        self.social_norm = nn.LayerNorm(d)
        # heads on [lane decoder || social] of each ego proposal
        self.regression = nn.Sequential(nn.Linear(2 * d, 2 * d), nn.LayerNorm(2 * d), nn.ReLU(),
                                        nn.Linear(2 * d, d), nn.ReLU(), nn.Linear(d, 3 * c.future_steps))
        self.confidence = nn.Sequential(nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU(),
                                        nn.Linear(d, c.confidence_hidden), nn.ReLU(), nn.Linear(c.confidence_hidden, 1))
        if c.output == "cv-residual":
            # every proposal starts at the prior; the head is shared, so the proposals' features
            # (different from the first step) move them apart once its weights are non-zero
            zero_(self.regression[-1])

    def forward(self, batch: TofgBatch) -> Tensor:
        """The highest-confidence proposal (B, steps, 3): x, y, yaw in the ego frame."""
        return most_confident(*self.forward_modes(batch))

    def training_loss(self, batch: TofgBatch, heading_weight: float) -> Tensor:
        """What it trains on (tofg_model.training.objective): the best proposal's imitation loss plus the
        confidence cross-entropy towards it (``mode_loss``)."""
        return mode_loss(*self.forward_modes(batch), batch.target, heading_weight,
                         temperature_m=self.config.confidence_temperature_m,
                         selected_weight=self.config.selected_weight)

    def forward_modes(self, batch: TofgBatch) -> tuple[Tensor, Tensor]:
        """All proposals of the ego (B, K, steps, 3) and their confidence logits (B, K)."""
        c, d = self.config, self.config.hidden
        samples, k = batch.num_samples, c.proposals
        agent_batch = batch.agent_batch
        agents = agent_batch.shape[0]
        position = self.position_embed(self._current_position(batch) / c.position_scale_m)  # (A, P)

        # motion extractor: history tokens -> K proposal features per agent
        tokens = self._history_tokens(batch)
        h = self.history_embed(tokens) * math.sqrt(d)
        h = h + sinusoidal_positions(tokens.shape[1], d).to(h)
        for layer in self.motion_encoder:
            h = layer(h)
        memory = self.motion_encoder_norm(h)
        x = self.proposals.weight.expand(agents, -1, -1)
        for layer in self.motion_decoder:
            x = layer(x, memory)
        x = self.motion_fuse(torch.cat([self.motion_decoder_norm(x), position[:, None].expand(-1, k, -1)], dim=-1))

        # map aggregator: polylines -> lane encoder -> every proposal attends to its sample's lanes
        lane_tokens, lane_owner = self._lane_memory(batch)
        lane_memory, lane_valid, _ = pad_by_sample(lane_tokens, lane_owner, samples)
        for layer in self.lane_encoder:
            lane_memory = layer(lane_memory, lane_valid)
        lane_memory = self.lane_encoder_norm(lane_memory)
        slot = slots(agent_batch, samples)
        for layer in self.lane_decoder:
            x = layer.self_block(x)  # among one agent's proposals
            per_sample, _, _ = pad_by_sample(x.reshape(agents, k * d), agent_batch, samples)
            per_sample = layer.cross_block(per_sample.view(samples, -1, d), lane_memory, lane_valid)
            x = layer.ffn_block(per_sample.view(samples, -1, k, d)[agent_batch, slot])
        x = self.lane_decoder_norm(x)  # (A, K, D)

        # social constructor: one feature per agent, an encoder across each sample's agents
        social = self.social_fuse(torch.cat([self.social_flatten(x.reshape(agents, k * d)), position], dim=-1))
        social, agent_valid, _ = pad_by_sample(social, agent_batch, samples)
        for layer in self.social_encoder:
            social = layer(social, agent_valid)
        social = self.social_norm(social[agent_batch, slot])

        # heads on the ego's proposals
        ego = first_rows(agent_batch, samples)
        features = torch.cat([x[ego], social[ego, None].expand(-1, k, -1)], dim=-1)  # (B, K, 2D)
        steps = self.regression(features).view(samples, k, c.future_steps, 3)
        xy = torch.cumsum(steps[..., :2], dim=2) * c.position_scale_m
        yaw = torch.cumsum(steps[..., 2], dim=2)  # a sum of yaw increments, wrapped by trajectory()
        prior = history_prior(batch, c.future_steps) if c.output == "cv-residual" else None
        return trajectory(xy, yaw, prior), self.confidence(features).squeeze(-1)

    @staticmethod
    def _current_position(batch: TofgBatch) -> Tensor:
        """Each agent's position at its last valid history step, (A, 2)."""
        valid = batch.agent_valid
        last = valid.shape[1] - 1 - torch.argmax(valid.flip(1).to(torch.int64), dim=1)
        return batch.agent_history[torch.arange(len(last), device=last.device), last, _X]

    def _history_tokens(self, batch: TofgBatch) -> Tensor:
        """(A, T, 11) one token per history step: the displacement from the step before (zero with
        its flag off where either is missing), velocity, cos/sin yaw, size, the valid flag and the
        time (-1 at the oldest step, 0 now); all zero but the time at a missing step."""
        c = self.config
        history, valid = batch.agent_history, batch.agent_valid
        agents, steps = valid.shape
        pos = history[..., _X]
        has_disp = torch.zeros_like(valid)
        has_disp[:, 1:] = valid[:, 1:] & valid[:, :-1]
        disp = torch.cat([torch.zeros_like(pos[:, :1]), pos[:, 1:] - pos[:, :-1]], dim=1)
        seen = valid[..., None].to(history.dtype)
        state = torch.cat([history[..., _VEL] / c.speed_scale_mps, torch.cos(history[..., _YAW, None]),
                           torch.sin(history[..., _YAW, None]), history[..., _SIZE] / c.position_scale_m], dim=-1)
        time = torch.linspace(-1.0, 0.0, steps, dtype=history.dtype, device=history.device)
        return torch.cat([disp / c.position_scale_m * has_disp[..., None], has_disp[..., None].to(history.dtype),
                          state * seen, seen, time.expand(agents, steps)[..., None]], dim=-1)

    def _lane_memory(self, batch: TofgBatch) -> tuple[Tensor, Tensor]:
        """One embedded feature per lane polyline (P, D) and the sample of each polyline (P,)."""
        c = self.config
        lanes = batch.lane_features
        polyline = polylines(batch.lane_ids, batch.lane_batch, c.polyline_vectors)
        count = int(polyline[-1]) + 1 if len(polyline) else 0
        half = lanes[:, _VEC] / 2
        vectors = torch.cat([(lanes[:, _MID] - half) / c.position_scale_m, (lanes[:, _MID] + half) / c.position_scale_m,
                             lanes[:, _FLAGS]], dim=-1)
        first = torch.ones_like(polyline, dtype=torch.bool)
        first[1:] = polyline[1:] != polyline[:-1]
        owner = batch.lane_batch[first]
        return self.lane_embed(self.subgraph(vectors, polyline, count)) * math.sqrt(c.hidden), owner


def mode_loss(modes: Tensor, logits: Tensor, target: Tensor, heading_weight: float = 1.0,
              confidence_weight: float = 1.0, temperature_m: float = 0.0, selected_weight: float = 0.0) -> Tensor:
    """Winner-takes-all training loss of ``forward_modes``: ``imitation_loss`` of the proposal with the
    smallest imitation cost (per sample; chosen without gradient) + ``confidence_weight`` x the
    cross-entropy of ``logits`` (B, K) with a target over the proposals: the winner alone when
    ``temperature_m`` is 0, else ``softmax(-ADE_k / temperature_m)`` (mmTransformer's distance-based
    target) + ``selected_weight`` x ``imitation_loss`` of the most confident proposal.
    ``modes`` (B, K, steps, 3), ``target`` (B, steps, 3). A scalar."""
    if modes.dim() != 4 or modes.shape[:2] != logits.shape or modes.shape[0] != target.shape[0]:
        raise ValueError(f"modes (B, K, steps, 3) and logits (B, K) do not match: {tuple(modes.shape)}, "
                         f"{tuple(logits.shape)}, target {tuple(target.shape)}")
    with torch.no_grad():
        distance = torch.linalg.vector_norm(modes[..., :2] - target[:, None, :, :2], dim=-1)  # (B, K, steps)
        heading = wrap_angle(modes[..., 2] - target[:, None, :, 2]).abs().sum(-1)
        best = torch.argmin(distance.sum(-1) + heading_weight * heading, dim=1)
        wanted = best if temperature_m == 0 else torch.softmax(-distance.mean(-1) / temperature_m, dim=1)
    chosen = modes[torch.arange(len(best), device=best.device), best]
    loss = imitation_loss(chosen, target, heading_weight) + confidence_weight * F.cross_entropy(logits, wanted)
    if selected_weight:
        loss = loss + selected_weight * imitation_loss(most_confident(modes, logits), target, heading_weight)
    return loss


def parameter_breakdown(model: MmTransformer) -> dict[str, int]:
    """Parameters per part (motion extractor, map aggregator, social constructor, heads) and in all."""
    parts = {"motion": ("history_embed", "motion_encoder", "motion_encoder_norm", "proposals", "motion_decoder",
                        "motion_decoder_norm", "position_embed", "motion_fuse"),
             "map": ("subgraph", "lane_embed", "lane_encoder", "lane_encoder_norm", "lane_decoder",
                     "lane_decoder_norm"),
             "social": ("social_flatten", "social_fuse", "social_encoder", "social_norm"),
             "heads": ("regression", "confidence")}
    return parameters_by_part(model, parts)


if __name__ == "__main__":
    print("default: " + ", ".join(f"{k} {v:,}" for k, v in parameter_breakdown(MmTransformer()).items()))
