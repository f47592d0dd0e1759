"""TOFG-GAT (paper section III.A): node embedding MLP, four residual TOFG graph layers over all TOFG
edges, one 4-head cross-attention from the ego to the nodes of its own sample, and an MLP decoder
to 12 future (x, y, yaw) in the ego frame. Architecture, parameter counts and choices:
``tofg_model/models/README.md``.

``.venv/bin/python -m tofg_model.models.tofg_gat`` prints the parameter count of the default
configuration and of ``PAPER_542K``, by part."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tofg_data.tofg.sample import AGENT_FEATURES, FEATURE, NODE_FEATURES, EdgeType
from tofg_model.data.batch import TofgBatch, ego_track_features
from tofg_model.models.model_config import ModelConfig
from tofg_model.models.graph_layer import (AGGREGATIONS, EDGE_KERNELS, GRAPH_IMPLS, TofgGraphLayer, group_edges,
                                           use_fused_kernel)
from tofg_model.models.ops import mlp, segment_mean, segment_softmax
from tofg_model.models.parameters import parameters_by_part
from tofg_model.models.prior import check_output, tofg_prior, trajectory, zero_


MESSAGE_INITS = ("default", "zero")
DECODER_INPUTS = ("attention", "attention+ego")


@dataclass(frozen=True)
class TofgGatConfig(ModelConfig):
    """Widths and switches of TOFG-GAT. The widths are the paper read literally (every layer 128
    wide); the conditioning defaults are the measured best form (README.md, Conditioning: 438,308
    parameters), ``LITERAL_TOFG_GAT`` is eq. 1 and 2 as written (354,212) and ``PAPER_542K`` the
    literal form matching the paper's 542K."""

    LABEL = "TOFG-GAT"

    hidden: int = 128  # node embedding, graph layers, attention
    embed_layers: int = 4
    embed_hidden: int = 128  # inner width of the embedding MLP
    graph_layers: int = 4
    heads: int = 4
    decoder_layers: int = 3
    decoder_hidden: int = 128  # inner width of the decoder MLP
    future_steps: int = 12
    edge_types: bool = False  # a learned vector per edge type in each graph layer's pre-activation
    graph_impl: str = "optimised"  # or "direct": the per-edge formula, the reference
    # optimised layer only. edge_kernel: "auto" runs the per-edge part in the fused CPU kernel
    # (edge_kernel.py) where it applies, else in torch; "fused" requires the kernel, "torch" never
    # uses it. The torch form: recompute_edges runs the per-edge part in chunks of edge_chunk edges
    # (None: picked per device, EDGE_CHUNK) and recomputes them in backward instead of keeping them:
    # memory O(N D) instead of O(E D). False: plain autograd over all edges. All change speed and
    # memory only, never results (to float rounding) or the state dict.
    edge_kernel: str = "auto"
    recompute_edges: bool = True
    edge_chunk: int | None = None
    # fixed input / output scales so that the MLPs see O(1) numbers: node positions and the
    # predicted x, y in units of position_scale_m, flow velocities in units of speed_scale_mps
    position_scale_m: float = 10.0
    speed_scale_mps: float = 10.0
    # "cv-residual": the decoder predicts a correction to constant velocity (read from the ego's
    # TOFG nodes) and starts at it; "absolute": the paper's form, the trajectory itself (prior.py)
    output: str = "cv-residual"
    # conditioning (README.md, Conditioning; LITERAL_TOFG_GAT is the form as written). aggregation:
    # "sum" is eq. 1 as written, "mean" divides each node's summed messages by its in-degree.
    # message_init "zero" starts every graph layer as the identity (W2 and its bias zero).
    # attention_norm: LayerNorm on the nodes and the query before the cross-attention, and on the
    # decoder's input. decoder_input: "attention" is the paper's (y_att alone), "attention+ego"
    # adds h_ego, the residual path of a Transformer attention layer. ego_history: h_ego also reads
    # the ego's nodes of every history frame (its own past, which the current frame's nodes lack).
    # mlp_norm: a LayerNorm before every hidden ReLU of the embedding and decoder MLPs (eq. 1's
    # phi), so that no step can push a whole hidden layer below zero for every sample.
    # ego_track (off: a departure from the TOFG as the only input): h_ego also reads an MLP of the
    # ego's logged track (`agent_history`, what the baselines read), for where the TOFG's 1 m
    # segments lose the ego's own past positions and speeds.
    aggregation: str = "mean"
    message_init: str = "zero"
    attention_norm: bool = True
    decoder_input: str = "attention+ego"
    ego_history: bool = True
    mlp_norm: bool = True
    ego_track: bool = False
    history_frames: int = 5  # TOFG frames per sample (the spec's 1.5 s history), read by ego_history

    def __post_init__(self) -> None:
        counts = ("hidden", "embed_layers", "embed_hidden", "graph_layers", "heads", "decoder_layers",
                  "decoder_hidden", "future_steps", "history_frames")
        counts += ("edge_chunk",) if self.edge_chunk is not None else ()
        for name in counts:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"TofgGatConfig.{name} must be an int >= 1, got {value!r}")
        if self.embed_layers < 2 or self.decoder_layers < 2:
            raise ValueError("TofgGatConfig: embed_layers and decoder_layers must be >= 2 (an MLP with a hidden layer)")
        if self.hidden % self.heads:
            raise ValueError(f"TofgGatConfig: hidden {self.hidden} is not divisible by heads {self.heads}")
        if self.graph_impl not in GRAPH_IMPLS:
            raise ValueError(f"TofgGatConfig.graph_impl must be one of {GRAPH_IMPLS}, got {self.graph_impl!r}")
        if self.edge_kernel not in EDGE_KERNELS:
            raise ValueError(f"TofgGatConfig.edge_kernel must be one of {EDGE_KERNELS}, got {self.edge_kernel!r}")
        if not self.position_scale_m > 0 or not self.speed_scale_mps > 0:
            raise ValueError("TofgGatConfig: position_scale_m and speed_scale_mps must be > 0")
        check_output("TofgGatConfig", self.output)
        for name, allowed in (("aggregation", AGGREGATIONS), ("message_init", MESSAGE_INITS),
                              ("decoder_input", DECODER_INPUTS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"TofgGatConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("attention_norm", "ego_history", "mlp_norm", "ego_track"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TofgGatConfig.{name} must be true or false, got {getattr(self, name)!r}")


# the conditioning settings that read eq. 1 and eq. 2 as written (the form first built): a sum over
# in-edges, default initialisation, no normalisation around the attention, the decoder reading y_att
# alone, h_ego from the current frame only, plain ReLU MLPs
LITERAL_TOFG_GAT = {"aggregation": "sum", "message_init": "default", "attention_norm": False,
                    "decoder_input": "attention", "ego_history": False, "mlp_norm": False}

# the literal form with 256-wide inner layers in the embedding and decoder MLPs, 128 everywhere
# else: 541,732 parameters, the paper's "542K" (README.md in this folder has the arithmetic)
PAPER_542K = TofgGatConfig(embed_hidden=256, decoder_hidden=256, **LITERAL_TOFG_GAT)


def node_frames(batch: TofgBatch, frames: int) -> Tensor:
    """The frame (0 oldest .. frames - 1 current) of every node (N,), from its ``time_s``: a
    sample's nodes of one frame share its time, so each sample's distinct times, in order, are its
    frames (read from the features, not the row order, so the model stays invariant to it)."""
    time_s = batch.x[:, FEATURE["time_s"]].double()
    key = batch.batch.double() * 1e3 + time_s  # history times lie within (-1e3, 0]: one key per (sample, frame)
    _, inverse = torch.unique(key, return_inverse=True)  # ascending: by sample, then by time
    first = inverse.new_full((batch.num_samples,), len(key)).scatter_reduce(0, batch.batch, inverse, "amin")
    return (inverse - first.index_select(0, batch.batch)).clamp(max=frames - 1)


def ego_frame_rows(batch: TofgBatch, frames: int) -> tuple[Tensor, Tensor]:
    """The rows of the nodes the ego occupies in any frame (``occupant_is_ego``), and for each its
    (sample, frame) slot, ``sample * frames + frame``: a ``segment_mean`` over the slots gives the
    ego's nodes per frame, (B * frames, D)."""
    rows = torch.nonzero(batch.x[:, FEATURE["occupant_is_ego"]] > 0.5).squeeze(1)
    slot = batch.batch.index_select(0, rows) * frames + node_frames(batch, frames).index_select(0, rows)
    return rows, slot


class EgoCrossAttention(nn.Module):
    """Multi-head attention from one query per sample to the nodes of that sample only (eq. 2):
    ``softmax(Q K^T / sqrt(d_k)) V`` per head, heads concatenated, then ``W_att``. The softmax is
    grouped by the node -> sample vector (``segment_softmax``), so there is no padding or dense
    (samples x nodes) mask; Q, K, V and W_att are single linear layers."""

    def __init__(self, hidden: int, heads: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, hidden // heads
        self.q, self.k, self.v = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, hidden)

    def forward(self, query: Tensor, h: Tensor, batch: Tensor) -> tuple[Tensor, Tensor]:
        """``query`` (B, D), node embeddings ``h`` (N, D), ``batch`` (N,) -> (``y_att`` (B, D), the
        attention weights (N, heads), summing to 1 over each sample's nodes per head). A sample
        without nodes attends to nothing: its heads are 0 before ``W_att``."""
        samples, nodes = query.shape[0], h.shape[0]
        q = self.q(query).view(samples, self.heads, self.head_dim)
        k = self.k(h).view(nodes, self.heads, self.head_dim)
        v = self.v(h).view(nodes, self.heads, self.head_dim)
        logits = (k * q.index_select(0, batch)).sum(-1) / math.sqrt(self.head_dim)
        weights = segment_softmax(logits, batch, samples)
        heads = torch.zeros_like(q).index_add(0, batch, weights[..., None] * v)
        return self.out(heads.reshape(samples, -1)), weights


class TofgGat(nn.Module):
    """``forward(batch) -> (B, future_steps, 3)``: x, y (m) and yaw (rad, in [-pi, pi), relative to the
    ego heading at t0) in each sample's ego frame at t0."""

    def __init__(self, config: TofgGatConfig = TofgGatConfig()) -> None:
        super().__init__()
        self.config = config
        d = config.hidden
        scale = torch.ones(len(NODE_FEATURES))
        for name in ("mid_x", "mid_y"):
            scale[FEATURE[name]] = 1 / config.position_scale_m
        for name in ("flow_vx", "flow_vy"):
            scale[FEATURE[name]] = 1 / config.speed_scale_mps
        # derived from the config, so not part of the state dict
        self.register_buffer("feature_scale", scale, persistent=False)
        self.embed = mlp([len(NODE_FEATURES)] + [config.embed_hidden] * (config.embed_layers - 1) + [d],
                         config.mlp_norm)
        self.graph = nn.ModuleList(
            TofgGraphLayer(d, len(EdgeType), config.edge_types, config.graph_impl, config.recompute_edges,
                           config.edge_chunk, config.edge_kernel, config.aggregation, config.message_init == "zero")
            for _ in range(config.graph_layers))
        # the query of a sample whose ego occupies no node at the current frame (e.g. off the map)
        self.no_ego_query = nn.Parameter(torch.zeros(d))
        # the ego's nodes of each history frame, pooled per frame, concatenated, projected into h_ego
        self.ego_history = nn.Linear(config.history_frames * d, d) if config.ego_history else None
        # the ego's track: per history frame its AGENT_FEATURES and a valid flag
        track_in = config.history_frames * (len(AGENT_FEATURES) + 1)
        self.ego_track = mlp([track_in, d, d], config.mlp_norm) if config.ego_track else None
        track_scale = torch.ones(len(AGENT_FEATURES))
        track_scale[[AGENT_FEATURES.index("x"), AGENT_FEATURES.index("y")]] = 1 / config.position_scale_m
        track_scale[[AGENT_FEATURES.index("vx"), AGENT_FEATURES.index("vy")]] = 1 / config.speed_scale_mps
        self.register_buffer("track_scale", track_scale, persistent=False)
        self.node_norm = nn.LayerNorm(d) if config.attention_norm else None
        self.query_norm = nn.LayerNorm(d) if config.attention_norm else None
        self.attention = EgoCrossAttention(d, config.heads)
        self.decoder_norm = nn.LayerNorm(d) if config.attention_norm else None
        self.decoder = mlp([d] + [config.decoder_hidden] * (config.decoder_layers - 1) + [config.future_steps * 3],
                           config.mlp_norm)
        if config.output == "cv-residual":
            zero_(self.decoder[-1])

    def encode(self, batch: TofgBatch) -> Tensor:
        """Node embeddings after the graph layers, (N, hidden)."""
        h = self.embed(batch.x * self.feature_scale)
        groups = None
        if self.config.graph_impl == "optimised" and use_fused_kernel(self.config.edge_kernel, h):
            groups = group_edges(batch.edge_index, batch.edge_type, len(h))  # once for all layers
        for layer in self.graph:
            h = layer(h, batch.edge_index, batch.edge_type, groups)
        return h

    def ego_query(self, h: Tensor, batch: TofgBatch) -> Tensor:
        """Per sample the mean embedding of the ego's current-frame nodes, or the learned
        ``no_ego_query`` where it has none; (B, hidden)."""
        samples = batch.num_samples
        has_ego = torch.bincount(batch.ego_batch, minlength=samples)[:, None] > 0
        mean = segment_mean(h.index_select(0, batch.ego_nodes), batch.ego_batch, samples)
        return torch.where(has_ego, mean, self.no_ego_query.expand(samples, -1))

    def ego_embedding(self, h: Tensor, batch: TofgBatch) -> Tensor:
        """h_ego (B, hidden): ``ego_query``, plus with ``ego_history`` the projection of the ego's
        nodes in each of the ``history_frames`` frames (mean per frame, 0 where it has none), plus
        with ``ego_track`` the MLP of its logged track (``track_features``)."""
        h_ego = self.ego_query(h, batch)
        frames, samples = self.config.history_frames, batch.num_samples
        if self.ego_history is not None:
            rows, slot = ego_frame_rows(batch, frames)
            per_frame = segment_mean(h.index_select(0, rows), slot, samples * frames)
            h_ego = h_ego + self.ego_history(per_frame.view(samples, -1))
        if self.ego_track is not None:
            h_ego = h_ego + self.ego_track(self.track_features(batch))
        return h_ego

    def track_features(self, batch: TofgBatch) -> Tensor:
        """The ego's ``agent_history`` rows (the first agent of each sample), scaled like the node
        features, zero where not valid, with the valid flags: (B, history_frames * 8)."""
        frames = batch.agent_history.shape[1]
        if frames != self.config.history_frames:
            raise ValueError(f"TOFG-GAT ego_track: the samples carry {frames} history frames, "
                             f"the model reads history_frames={self.config.history_frames}")
        return ego_track_features(batch, self.track_scale)

    def attention_inputs(self, h: Tensor, h_ego: Tensor) -> tuple[Tensor, Tensor]:
        """The query (B, hidden) and the nodes (N, hidden) the cross-attention reads: h_ego and h,
        each through its LayerNorm with ``attention_norm``."""
        if self.node_norm is None:
            return h_ego, h
        return self.query_norm(h_ego), self.node_norm(h)

    def attend(self, batch: TofgBatch) -> tuple[Tensor, Tensor]:
        """The prediction (B, steps, 3) and the ego's attention weights over the nodes (N, heads)."""
        h = self.encode(batch)
        h_ego = self.ego_embedding(h, batch)
        y, weights = self.attention(*self.attention_inputs(h, h_ego), batch.batch)
        c = self.config
        if c.decoder_input == "attention+ego":
            y = y + h_ego
        if self.decoder_norm is not None:
            y = self.decoder_norm(y)
        out = self.decoder(y).view(batch.num_samples, c.future_steps, 3)
        prior = tofg_prior(batch, c.future_steps) if c.output == "cv-residual" else None
        return trajectory(out[..., :2] * c.position_scale_m, out[..., 2], prior), weights

    def forward(self, batch: TofgBatch) -> Tensor:
        """The prediction (B, steps, 3): x, y, yaw in the ego frame."""
        return self.attend(batch)[0]


def parameter_breakdown(model: TofgGat) -> dict[str, int]:
    """Parameters per top-level part (embed, graph, no_ego_query, attention, decoder) and in all."""
    return parameters_by_part(model)


if __name__ == "__main__":
    for label, config in (("default", TofgGatConfig()), ("literal", TofgGatConfig(**LITERAL_TOFG_GAT)),
                          ("PAPER_542K", PAPER_542K)):
        counts = parameter_breakdown(TofgGat(config))
        print(f"{label}: " + ", ".join(f"{k} {v:,}" for k, v in counts.items()))
