"""A picture of one TOFG sample, from its tensors alone: lane segments coloured by occupancy and
flow speed, frames faded by age, the ego's nodes in red, edges by type, the ego's future."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tofg_data.tofg.sample import FEATURE, NODE_FEATURES, EdgeType, decode_provenance

EDGE_NAMES = {t.name.lower(): t for t in EdgeType}
EDGE_COLOURS = {
    EdgeType.SUCC_1: "#7f7f7f", EdgeType.SUCC_2: "#999999", EdgeType.SUCC_3: "#b3b3b3", EdgeType.SUCC_4: "#cccccc",
    EdgeType.PRED_1: "#8c564b", EdgeType.PRED_2: "#a0705f", EdgeType.PRED_3: "#b48a7a", EdgeType.PRED_4: "#c8a496",
    EdgeType.LEFT: "#17becf", EdgeType.RIGHT: "#bcbd22", EdgeType.INTERACT: "#ff7f0e", EdgeType.TEMPORAL: "#9467bd",
}


def parse_edge_types(names: str) -> tuple[EdgeType, ...]:
    """'succ_1,left,temporal' -> edge types; 'all' for every type, 'none' for none."""
    if names.strip() in ("all", ""):
        return tuple(EdgeType)
    if names.strip() == "none":
        return ()
    out = []
    for name in (n.strip().lower() for n in names.split(",")):
        if name not in EDGE_NAMES:
            raise ValueError(f"unknown edge type {name!r}; choose from {', '.join(EDGE_NAMES)}, all, none")
        out.append(EDGE_NAMES[name])
    return tuple(out)


def frame_nodes(sample: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The node features by frame, (T, n, features) float64, and the segment of each node as its
    start and end points, (n, 2, 2), in the ego frame (the same segments in every frame)."""
    frames = sample["agent_history"].shape[1]
    per_frame = sample["node_features"].astype(np.float64).reshape(frames, -1, len(NODE_FEATURES))
    mid = per_frame[0][:, [FEATURE["mid_x"], FEATURE["mid_y"]]]
    vec = per_frame[0][:, [FEATURE["vec_x"], FEATURE["vec_y"]]]
    return per_frame, np.stack([mid - vec / 2, mid + vec / 2], axis=1)


def plot_sample(sample: dict[str, np.ndarray], out_png: Path, edge_types: Sequence[EdgeType] = (),
                radius_m: float | None = None) -> Path:
    """Draw ``sample`` (the tensors of one build) to ``out_png`` and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    x = sample["node_features"].astype(np.float64)
    per_frame, seg = frame_nodes(sample)
    frames, n = per_frame.shape[:2]
    mid = per_frame[0, :, [FEATURE["mid_x"], FEATURE["mid_y"]]].T

    fig, ax = plt.subplots(figsize=(10, 10))
    ax.add_collection(LineCollection(seg, colors="#d9d9d9", linewidths=1.0, zorder=1))
    speed_max = max(float(np.hypot(x[:, FEATURE["flow_vx"]], x[:, FEATURE["flow_vy"]]).max()) if len(x) else 0.0, 1.0)
    cmap = plt.get_cmap("viridis")
    for k in range(frames):
        f = per_frame[k]
        held = f[:, FEATURE["occupied"]] > 0
        ego = held & (f[:, FEATURE["occupant_is_ego"]] > 0)
        alpha = 0.2 + 0.8 * (k + 1) / frames  # older frames fainter
        speed = np.hypot(f[:, FEATURE["flow_vx"]], f[:, FEATURE["flow_vy"]]) / speed_max
        colours = cmap(speed[held & ~ego])
        colours[:, 3] = alpha
        ax.add_collection(LineCollection(seg[held & ~ego], colors=colours, linewidths=4.0, zorder=2 + k))
        ax.add_collection(LineCollection(seg[ego], colors=[(0.84, 0.15, 0.16, alpha)], linewidths=6.0, zorder=30 + k))
    current = per_frame[-1]
    held = current[:, FEATURE["occupied"]] > 0
    arrows = np.flatnonzero(held)[:: max(1, int(held.sum()) // 80)]  # velocity arrows, thinned to stay legible
    ax.quiver(mid[arrows, 0], mid[arrows, 1], -current[arrows, FEATURE["flow_vx"]], -current[arrows, FEATURE["flow_vy"]],
              angles="xy", scale_units="xy", scale=2.0, width=0.002, color="#333333", zorder=40)

    node_xy = np.tile(mid, (frames, 1))
    src, dst = sample["edge_index"].astype(np.int64)
    etype = sample["edge_type"]
    last = (frames - 1) * n
    handles = []
    for t in edge_types:
        pick = etype == t
        if t != EdgeType.TEMPORAL:
            pick &= src >= last  # per-frame edges: the current frame's copy
        if not pick.any():
            continue
        lines = np.stack([node_xy[src[pick]], node_xy[dst[pick]]], axis=1)
        # drawn under the nodes; interaction edges are many (one per node pair), so faint
        width, alpha = {EdgeType.TEMPORAL: (1.5, 0.9), EdgeType.INTERACT: (0.3, 0.25)}.get(t, (0.6, 0.7))
        ax.add_collection(LineCollection(lines, colors=EDGE_COLOURS[t], linewidths=width, alpha=alpha, zorder=1.5))
        handles.append(plt.Line2D([], [], color=EDGE_COLOURS[t], label=f"{t.name.lower()} ({int(pick.sum())})"))

    target = sample["target"]
    ax.plot(target[:, 0], target[:, 1], "k--", marker="o", markersize=3, linewidth=1.2, zorder=25)
    handles += [plt.Line2D([], [], color="k", linestyle="--", marker="o", label="ego future"),
                plt.Line2D([], [], color="#d62728", linewidth=4, label="ego nodes"),
                plt.Line2D([], [], color=cmap(0.9), linewidth=4, label="occupied (colour: speed)")]
    r = radius_m if radius_m else max(float(np.abs(mid).max()) if len(mid) else 10.0, 10.0)
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego forward)")
    ax.set_ylabel("y (m, ego left)")
    prov = decode_provenance(sample["provenance"])
    ax.set_title(f"{prov.get('log', '')}  {prov.get('kind', '')}  anchor {prov.get('anchor_token', '')}\n"
                 f"{n} nodes x {frames} frames, {len(etype)} edges; older frames fainter", fontsize=9)
    ax.legend(handles=handles, loc="upper right", fontsize=8)
    fig.colorbar(plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, speed_max)), ax=ax, shrink=0.6,
                 label="occupant speed (m/s)")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out_png
