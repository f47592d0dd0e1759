"""HiVT (Zhou et al., CVPR 2022) cut down to single-mode ego prediction with heading, on the baseline
inputs of a ``TofgBatch`` (agent histories, coarse lane graph). Written from the paper's and
docs/MODELS.md §3's descriptions; structure, configuration and parameter counts:
``tofg_model/models/hivt.md``.

- Local encoder, per agent in its own frame (its last valid position and true yaw), so that the
  encoder is invariant to a rotation or translation of the scene:
  agent-agent gated attention at every history step, a temporal transformer over the steps (learned
  padding, CLS and positional tokens, causal mask), agent-lane gated attention at the current step.
- Global interactor: gated attention between the agents of a sample, edges carrying the relative
  pose in the receiver's frame.
- Decoder: the ego's [global || local] embedding to 12 (x, y) offsets and (cos, sin) of the yaw in
  the ego's frame, turned into the sample's ego frame.

Graphs are edge lists over the whole batch (pairs formed within each sample with index arithmetic,
softmax per receiver with ``segment_softmax``); nothing loops over samples.

``.venv/bin/python -m tofg_model.models.hivt`` prints the parameter count of the default
configuration, by part."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tofg_model.data.batch import TofgBatch, first_rows
from tofg_model.models.model_config import ModelConfig
from tofg_model.models.prior import check_output, history_prior, trajectory, zero_
from tofg_model.models.ops import segment_softmax
from tofg_model.models.parameters import parameters_by_part

NAME = "hivt"

# agent_history columns (tofg_data.tofg.sample.AGENT_FEATURES) and lane_features columns (LANE_FEATURES)
_X, _YAW, _VEL, _SIZE = slice(0, 2), 2, slice(3, 5), slice(5, 7)
_MID, _VEC, _LIGHTS, _ON_ROUTE, _CONNECTOR = slice(0, 2), slice(2, 4), slice(4, 8), 8, 9
AGENT_STEP_FEATURES = 9  # displacement 2, velocity 2, cos/sin of yaw 2, has-displacement flag, length, width
NEIGHBOUR_FEATURES = 11  # relative position 2 + the neighbour's step features
LANE_EDGE_FEATURES = 4  # relative position 2, segment vector 2
GLOBAL_EDGE_FEATURES = 4  # relative position 2, cos/sin of the relative yaw 2


@dataclass(frozen=True)
class HivtConfig(ModelConfig):
    """Widths and depths of HiVT. The defaults are HiVT-128 (8 heads, FFN 4x) with 2 temporal and 2
    global layers and one mode: 1,685,552 parameters, the TOFG paper's "1.7M" (hivt.md)."""

    LABEL = "HiVT"

    hidden: int = 128
    heads: int = 8
    temporal_layers: int = 2
    global_layers: int = 2
    ffn_factor: int = 4  # FFN inner width = ffn_factor * hidden
    dropout: float = 0.1
    history_steps: int = 5  # T of agent_history: the temporal encoder's positional embeddings
    future_steps: int = 12
    local_radius_m: float = 50.0  # agent-agent and agent-lane edges up to this distance
    # fixed input / output scales so that the layers see O(1) numbers
    position_scale_m: float = 10.0
    speed_scale_mps: float = 10.0
    # "cv-residual": the head predicts a correction to the ego's constant-velocity extrapolation
    # and starts at it; "absolute": the published form, the trajectory itself (prior.py)
    output: str = "cv-residual"

    def __post_init__(self) -> None:
        for name in ("hidden", "heads", "temporal_layers", "global_layers", "ffn_factor", "history_steps",
                     "future_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"HivtConfig.{name} must be an int >= 1, got {value!r}")
        if self.hidden % self.heads:
            raise ValueError(f"HivtConfig: hidden {self.hidden} is not divisible by heads {self.heads}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"HivtConfig.dropout must be in [0, 1), got {self.dropout!r}")
        for name in ("local_radius_m", "position_scale_m", "speed_scale_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HivtConfig.{name} must be > 0, got {getattr(self, name)!r}")
        check_output("HivtConfig", self.output)


def sample_pairs(row_batch: Tensor, col_batch: Tensor, num_samples: int) -> tuple[Tensor, Tensor]:
    """Every (row, col) pair of indices whose rows and cols belong to the same sample, as two (P,)
    tensors, rows ascending and cols ascending within a row. Both batch vectors must be sorted
    (each sample's rows contiguous, as ``collate`` makes them); formed by index arithmetic, with no
    (rows x cols) mask over the whole batch."""
    col_counts = torch.bincount(col_batch, minlength=num_samples)
    col_start = torch.cumsum(col_counts, 0) - col_counts
    per_row = col_counts[row_batch]
    rows = torch.repeat_interleave(torch.arange(len(row_batch), device=row_batch.device), per_row)
    first_of_row = torch.cumsum(per_row, 0) - per_row
    cols = col_start[row_batch][rows] + torch.arange(len(rows), device=row_batch.device) - first_of_row[rows]
    return rows, cols


def into_frame(v: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """2-vectors ``v`` (..., 2) expressed in frames rotated by yaw (given as cos, sin, shape (...))."""
    return torch.stack([cos * v[..., 0] + sin * v[..., 1], cos * v[..., 1] - sin * v[..., 0]], dim=-1)


def embedding_mlp(n_in: int, hidden: int) -> nn.Sequential:
    """HiVT's input embedding: three linear layers with LayerNorm, ReLU between them, LayerNorm last."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.LayerNorm(hidden), nn.ReLU(),
                         nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ReLU(),
                         nn.Linear(hidden, hidden), nn.LayerNorm(hidden))


class GatedAttention(nn.Module):
    """HiVT's interaction block: pre-LN multi-head attention of each receiver node over its incoming
    edges, a sigmoid gate mixing the aggregated message with the receiver's own projection
    (``m + g * (W_self h - m)``), an output projection, then a pre-LN FFN; both residual.

    Keys and values come from the edge embeddings; with ``node_keys`` (the global interactor) the
    projections of the sending node are added to them."""

    def __init__(self, hidden: int, heads: int, ffn_factor: int, dropout: float, node_keys: bool = False) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, hidden // heads
        self.norm_node, self.norm_edge = nn.LayerNorm(hidden), nn.LayerNorm(hidden)
        self.query, self.key, self.value = (nn.Linear(hidden, hidden) for _ in range(3))
        self.node_key = nn.Linear(hidden, hidden, bias=False) if node_keys else None
        self.node_value = nn.Linear(hidden, hidden, bias=False) if node_keys else None
        self.gate_message, self.gate_self = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)
        self.self_projection, self.out = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)
        self.norm_ffn = nn.LayerNorm(hidden)
        self.ffn = nn.Sequential(nn.Linear(hidden, ffn_factor * hidden), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(ffn_factor * hidden, hidden))
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, edges: Tensor, src: Tensor, dst: Tensor) -> Tensor:
        """Receivers ``x`` (N, D), edge embeddings ``edges`` (E, D) of edges ``src`` -> ``dst`` (E,) ->
        new ``x`` (N, D). ``src`` indexes ``x`` (only read with ``node_keys``). A node without
        incoming edges gets a zero message."""
        n, e = x.shape[0], edges.shape[0]
        h = self.norm_node(x)
        context = self.norm_edge(edges)
        key, value = self.key(context), self.value(context)
        if self.node_key is not None:
            sender = h.index_select(0, src)
            key, value = key + self.node_key(sender), value + self.node_value(sender)
        query = self.query(h).index_select(0, dst).view(e, self.heads, self.head_dim)
        logits = (query * key.view(e, self.heads, self.head_dim)).sum(-1) / math.sqrt(self.head_dim)
        weights = self.dropout(segment_softmax(logits, dst, n))
        message = h.new_zeros((n, self.heads, self.head_dim)).index_add(
            0, dst, weights[..., None] * value.view(e, self.heads, self.head_dim)).view(n, x.shape[1])
        gate = torch.sigmoid(self.gate_message(message) + self.gate_self(h))
        x = x + self.dropout(self.out(message + gate * (self.self_projection(h) - message)))
        return x + self.dropout(self.ffn(self.norm_ffn(x)))


class TemporalEncoder(nn.Module):
    """Per agent, a transformer over its T step embeddings (missing steps replaced by a learned
    padding token) followed by a learned CLS token, with learned positional embeddings and a causal
    mask (a step sees itself and earlier steps; the CLS sees all); the CLS output, normalised."""

    def __init__(self, config: HivtConfig) -> None:
        super().__init__()
        d = config.hidden
        self.padding = nn.Parameter(torch.zeros(d))
        self.cls = nn.Parameter(torch.zeros(d))
        self.position = nn.Parameter(torch.zeros(config.history_steps + 1, d))
        for p in (self.padding, self.cls, self.position):
            nn.init.normal_(p, std=0.02)
        layer = nn.TransformerEncoderLayer(d, config.heads, config.ffn_factor * d, config.dropout, batch_first=True,
                                           norm_first=True)
        self.layers = nn.TransformerEncoder(layer, config.temporal_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        # True above the diagonal: a later position is hidden
        mask = torch.ones(config.history_steps + 1, config.history_steps + 1, dtype=torch.bool).triu(1)
        self.register_buffer("causal", mask, persistent=False)

    def forward(self, steps: Tensor, valid: Tensor) -> Tensor:
        """``steps`` (A, T, D), ``valid`` (A, T) -> (A, D)."""
        seq = torch.where(valid[..., None], steps, self.padding)
        seq = torch.cat([seq, self.cls.expand(seq.shape[0], 1, -1)], dim=1) + self.position
        out = self.layers(seq, mask=self.causal, is_causal=True)
        return self.norm(out[:, -1])


class Hivt(nn.Module):
    """``forward(batch) -> (B, future_steps, 3)``: x, y (m) and yaw (rad, in [-pi, pi), relative to
    the ego heading at t0) of the ego in each sample's ego frame at t0."""

    def __init__(self, config: HivtConfig = HivtConfig()) -> None:
        super().__init__()
        self.config = config
        d, c = config.hidden, config
        self.center_embed = embedding_mlp(AGENT_STEP_FEATURES, d)
        self.neighbour_embed = embedding_mlp(NEIGHBOUR_FEATURES, d)
        self.agent_agent = GatedAttention(d, c.heads, c.ffn_factor, c.dropout)
        self.temporal = TemporalEncoder(config)
        self.lane_embed = embedding_mlp(LANE_EDGE_FEATURES, d)
        # categorical lane attributes, as HiVT's learned embeddings of intersection / turn / control
        self.light_embed = nn.Embedding(4, d)  # red, yellow, green, none (the one-hot's index)
        self.route_embed = nn.Embedding(2, d)
        self.connector_embed = nn.Embedding(2, d)
        self.agent_lane = GatedAttention(d, c.heads, c.ffn_factor, c.dropout)
        self.pose_embed = embedding_mlp(GLOBAL_EDGE_FEATURES, d)
        self.interactor = nn.ModuleList(GatedAttention(d, c.heads, c.ffn_factor, c.dropout, node_keys=True)
                                        for _ in range(c.global_layers))
        self.global_norm = nn.LayerNorm(d)
        self.global_out = nn.Linear(d, d)  # HiVT's per-mode projection, for one mode
        self.decoder_in = nn.Sequential(nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU())
        self.location = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, 2 * c.future_steps))
        self.heading = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, 2 * c.future_steps))
        if c.output == "cv-residual":
            zero_(self.location[-1])
            zero_(self.heading[-1])

    def forward(self, batch: TofgBatch) -> Tensor:
        """The prediction (B, steps, 3): x, y, yaw in the ego frame."""
        c = self.config
        history, valid, agent_batch = batch.agent_history, batch.agent_valid, batch.agent_batch
        agents, steps = valid.shape
        if steps != c.history_steps:
            raise ValueError(f"HiVT was built for {c.history_steps} history steps, the batch has {steps}")
        samples, ps, d = batch.num_samples, c.position_scale_m, c.hidden

        # each agent's frame: its pose at its last valid step (the true yaw, not a displacement's)
        last = steps - 1 - torch.argmax(valid.flip(1).to(torch.int64), dim=1)
        everyone = torch.arange(agents, device=valid.device)
        ref_pos, ref_yaw = history[everyone, last, _X], history[everyone, last, _YAW]
        cos, sin = torch.cos(ref_yaw), torch.sin(ref_yaw)
        present = valid.any(dim=1)

        # (agent, step) nodes, node a * T + t; a displacement only where the step before is valid too
        pos = history[..., _X]
        has_disp = torch.zeros_like(valid)
        has_disp[:, 1:] = valid[:, 1:] & valid[:, :-1]
        disp = torch.cat([torch.zeros_like(pos[:, :1]), pos[:, 1:] - pos[:, :-1]], dim=1) * has_disp[..., None]
        motion = torch.cat([disp / ps, history[..., _VEL] / c.speed_scale_mps, history[..., _YAW, None],
                            has_disp[..., None].to(history.dtype), history[..., _SIZE] / ps], dim=-1).flatten(0, 1)
        node_agent = torch.repeat_interleave(everyone, steps)
        node_valid, node_pos = valid.flatten(), pos.flatten(0, 1)

        # agent-agent attention at every step, each receiver in its own frame
        dst_agent, src_agent = sample_pairs(agent_batch, agent_batch, samples)
        others = dst_agent != src_agent
        step = torch.arange(steps, device=valid.device)
        dst = (dst_agent[others, None] * steps + step).flatten()
        src = (src_agent[others, None] * steps + step).flatten()
        keep = node_valid[dst] & node_valid[src]
        keep &= torch.linalg.vector_norm(node_pos[src] - node_pos[dst], dim=-1) <= c.local_radius_m
        src, dst = src[keep], dst[keep]
        frame = node_agent[dst]
        center = self.center_embed(self._framed(motion, node_agent, ref_yaw, cos, sin))
        relative = into_frame(node_pos[src] - node_pos[dst], cos[frame], sin[frame]) / ps
        neighbour = self.neighbour_embed(torch.cat([relative, self._framed(motion[src], frame, ref_yaw, cos, sin)], -1))
        local = self.agent_agent(center, neighbour, src, dst).view(agents, steps, d)
        local = self.temporal(local, valid)

        # agent-lane attention at the current step
        lanes = batch.lane_features
        lane_dst, lane_src = sample_pairs(agent_batch, batch.lane_batch, samples)
        offset = lanes[lane_src, _MID] - ref_pos[lane_dst]
        keep = present[lane_dst] & (torch.linalg.vector_norm(offset, dim=-1) <= c.local_radius_m)
        lane_dst, lane_src, offset = lane_dst[keep], lane_src[keep], offset[keep]
        lane = lanes[lane_src]
        rc, rs = cos[lane_dst], sin[lane_dst]
        geometry = torch.cat([into_frame(offset, rc, rs), into_frame(lane[:, _VEC], rc, rs)], dim=-1) / ps
        lane_edges = (self.lane_embed(geometry)
                      + self.light_embed(torch.argmax(lane[:, _LIGHTS], dim=1))
                      + self.route_embed(lane[:, _ON_ROUTE].to(torch.int64))
                      + self.connector_embed(lane[:, _CONNECTOR].to(torch.int64)))
        local = self.agent_lane(local, lane_edges, lane_src, lane_dst)

        # global interaction between the agents of a sample at their current poses
        g_dst, g_src = sample_pairs(agent_batch, agent_batch, samples)
        keep = (g_dst != g_src) & present[g_dst] & present[g_src]
        g_dst, g_src = g_dst[keep], g_src[keep]
        relative = into_frame(ref_pos[g_src] - ref_pos[g_dst], cos[g_dst], sin[g_dst]) / ps
        turn = ref_yaw[g_src] - ref_yaw[g_dst]
        pose = self.pose_embed(torch.cat([relative, torch.cos(turn)[:, None], torch.sin(turn)[:, None]], -1))
        interacted = local
        for layer in self.interactor:
            interacted = layer(interacted, pose, g_src, g_dst)
        interacted = self.global_out(self.global_norm(interacted))

        # the ego's future in its own frame, then in the sample's ego frame at t0
        ego = first_rows(agent_batch, samples)
        h = self.decoder_in(torch.cat([interacted[ego], local[ego]], dim=-1))
        offsets = self.location(h).view(samples, c.future_steps, 2) * ps
        heading = self.heading(h).view(samples, c.future_steps, 2)
        ec, es = cos[ego, None], sin[ego, None]
        moved = into_frame(offsets, ec, -es)  # the sine negated: rotated by +yaw, out of the frame
        if c.output == "cv-residual":
            # the heading output is (cos, sin) of the turn from the prior's heading, offset by (1, 0)
            # so that the zeroed head gives no turn (and atan2 stays away from its pole at 0)
            turn = torch.atan2(heading[..., 1], 1 + heading[..., 0])
            return trajectory(moved, turn, history_prior(batch, c.future_steps))
        yaw = torch.atan2(heading[..., 1], heading[..., 0]) + ref_yaw[ego, None]
        return trajectory(moved + ref_pos[ego, None], yaw, None)

    @staticmethod
    def _framed(motion: Tensor, frame: Tensor, ref_yaw: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        """Step features (R, 9) of ``motion`` rows (R, 8: displacement 2, velocity 2, yaw, flag, size 2)
        in the frames of agents ``frame`` (R,): vectors rotated, the yaw as cos/sin relative to theirs."""
        fc, fs = cos[frame], sin[frame]
        turn = motion[:, 4] - ref_yaw[frame]
        return torch.cat([into_frame(motion[:, 0:2], fc, fs), into_frame(motion[:, 2:4], fc, fs),
                          torch.cos(turn)[:, None], torch.sin(turn)[:, None], motion[:, 5:8]], dim=-1)


def parameter_breakdown(model: Hivt) -> dict[str, int]:
    """Parameters per part (local encoder: agent-agent, temporal, agent-lane; global interactor;
    decoder) and in all."""
    parts = {"agent_agent": ("center_embed", "neighbour_embed", "agent_agent"), "temporal": ("temporal",),
             "agent_lane": ("lane_embed", "light_embed", "route_embed", "connector_embed", "agent_lane"),
             "global": ("pose_embed", "interactor", "global_norm", "global_out"),
             "decoder": ("decoder_in", "location", "heading")}
    return parameters_by_part(model, parts)


if __name__ == "__main__":
    print("default: " + ", ".join(f"{k} {v:,}" for k, v in parameter_breakdown(Hivt()).items()))
