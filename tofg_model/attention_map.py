"""The picture of ``tofg-model attention`` (the paper's Fig. 5): the ego's attention drawn on the map
in the ego frame at t0, one panel per TOFG-GAT head plus their mean (the current frame's nodes as
segments coloured by weight), or one per LaneGCN attention stage (lane nodes as segments, agents as
boxes coloured by weight); every agent's box at t0, the ego's in red; one colour bar, and the
definition of what is drawn under the panels. Drawn only where matplotlib is installed
(``tofg_model.pictures``)."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np

from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M
from tofg_data.plots.tofg_sample import frame_nodes
from tofg_data.tofg.sample import LANE_FEATURES
from tofg_model.attention import CROSS, DEFINITIONS, Attention
from tofg_model.attention_sample import SampleAttention
from tofg_model.pictures import pyplot

CMAP = "viridis"
STAGE_TITLES = {"a2l": "A2L: ego -> lane nodes", "l2a": "L2A: lane nodes -> ego", "a2a": "A2A: agents -> ego"}


def agent_boxes(sample: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The box corners (A', 4, 2) at t0 of the agents observed then, and their agent rows (A',).
    The ego's row is its rear axle, so its box centre lies ``EGO_REAR_AXLE_TO_CENTER_M`` ahead."""
    rows = np.flatnonzero(sample["agent_valid"][:, -1])
    x, y, yaw, _, _, length, width = sample["agent_history"][rows, -1].astype(np.float64).T
    ahead = np.where(rows == 0, EGO_REAR_AXLE_TO_CENTER_M, 0.0)
    cx, cy = x + ahead * np.cos(yaw), y + ahead * np.sin(yaw)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64) / 2
    along, across = corners[:, 0] * length[:, None], corners[:, 1] * width[:, None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return np.stack([cx[:, None] + along * c - across * s, cy[:, None] + along * s + across * c], -1), rows


def lane_segments(sample: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """(R, 2, 2) start and end of coarse lane graph nodes ``rows`` (their midpoint and vector)."""
    f = sample["lane_features"][rows].astype(np.float64)
    mid, vec = f[:, [LANE_FEATURES.index("mid_x"), LANE_FEATURES.index("mid_y")]], f[:, [2, 3]]
    return np.stack([mid - vec / 2, mid + vec / 2], axis=1)


def panels(result: SampleAttention) -> list[tuple[str, Attention, np.ndarray]]:
    """(title, attention, weight per row) of each panel: TOFG-GAT's heads and their mean over the
    current frame's nodes, or LaneGCN's stages."""
    if CROSS in result.stages:
        current = result.stages[CROSS].last_frame()
        mass = current.mass
        heads = [(f"head {h + 1}: {mass[h]:.1%} of its weight on this frame", current, current.weights[:, h])
                 for h in range(current.weights.shape[1])]
        return heads + [(f"mean over heads: {mass.mean():.1%} on this frame", current, current.mean)]
    return [(STAGE_TITLES[stage], a, a.mean) for stage, a in result.stages.items()]


def draw_attention(result: SampleAttention, out_png: Path) -> Path | None:
    """Draw ``result`` to ``out_png`` and return the path; None without matplotlib."""
    plt = pyplot()
    if plt is None:
        return None
    from matplotlib.collections import LineCollection, PolyCollection

    sample = result.sample
    _, segments = frame_nodes(sample)
    boxes, box_rows = agent_boxes(sample)
    shown = panels(result)
    vmax = max([float(w.max()) for _, _, w in shown if len(w)] + [1e-12])
    norm = plt.Normalize(0.0, vmax)
    cmap = plt.get_cmap(CMAP).with_extremes(bad=(1, 1, 1, 0))  # agents without a weight: outline only
    # the map's and the boxes' bounding box, 2 m around it: the panels take the scene's shape
    corners = np.concatenate([segments.reshape(-1, 2), boxes.reshape(-1, 2)])
    low, high = corners.min(0) - 2.0, corners.max(0) + 2.0
    shape = (high[1] - low[1]) / (high[0] - low[0])
    # a scene much wider than deep (a straight road) reads best as wide panels one above the other
    columns = 1 if shape < 0.4 else min(len(shown), 3)
    width = 12.0 if columns == 1 else 5.2
    height = width * float(np.clip(shape, 0.1, 1.0)) + 0.9
    fig, axes = plt.subplots(math.ceil(len(shown) / columns), columns,
                             figsize=(width * columns, height * math.ceil(len(shown) / columns)), squeeze=False)
    for ax, (title, attention, weight) in zip(axes.flat, shown):
        ax.add_collection(LineCollection(segments, colors="#dddddd", linewidths=1.0, zorder=1))
        order = np.argsort(weight, kind="stable")  # the most attended drawn last, on top
        if attention.kind in ("node", "lane"):
            lines = (segments[attention.rows % len(segments)] if attention.kind == "node"
                     else lane_segments(sample, attention.rows))
            ax.add_collection(LineCollection(lines[order], array=weight[order], cmap=cmap, norm=norm,
                                             linewidths=3.5, zorder=2))
        by_agent = np.full(len(sample["agent_valid"]), np.nan)
        if attention.kind == "agent":
            by_agent[attention.rows] = weight
        faces = by_agent[box_rows]
        patches = PolyCollection(boxes, array=np.ma.masked_invalid(faces), cmap=cmap, norm=norm, zorder=3,
                                 edgecolors=np.where(box_rows[:, None] == 0, [[0.84, 0.15, 0.16, 1.0]],
                                                     [[0.1, 0.1, 0.1, 1.0]]),
                                 linewidths=np.where(box_rows == 0, 2.2, 0.9))
        ax.add_collection(patches)
        if len(attention.rows) == 0:
            ax.text(0.5, 0.5, "the ego has no pair in this stage", transform=ax.transAxes, ha="center")
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (m, ego forward)", fontsize=8)
        ax.set_ylabel("y (m, ego left)", fontsize=8)
    for ax in list(axes.flat)[len(shown):]:
        ax.set_visible(False)
    prov = result.provenance
    fig.suptitle(f"{result.model}: the ego's attention, {result.split} sample {result.index} "
                 f"({prov.get('log', '')} @ {prov.get('anchor_token', '')}); ego box in red", fontsize=10)
    fig.colorbar(plt.cm.ScalarMappable(cmap=cmap, norm=norm), ax=list(axes.flat), shrink=0.7, label="weight")
    caption = " ".join(DEFINITIONS[stage] for stage in result.stages)
    fig.text(0.02, 0.0, "\n".join(textwrap.wrap(caption, int(8 * width * columns))), fontsize=8, va="top")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out_png
