"""The picture of ``tofg-model attention`` (the paper's Fig. 5): the ego's attention drawn on the map
in the ego frame at t0, one panel per TOFG-GAT head plus their mean (the current frame's nodes as
segments coloured by weight), or one per LaneGCN attention stage (lane nodes as segments, agents as
boxes coloured by weight); every agent's box at t0, the ego's in red; the panel's most attended
rows numbered; one colour bar, by rank, labelled with the weights; and the definition of what is
drawn under the panels. The figure is sized to its panels. Drawn only where matplotlib is
installed (``tofg_model.pictures``)."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np

from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M
from tofg_data.plots.tofg_sample import frame_nodes
from tofg_data.tofg.sample import LANE_FEATURES
from tofg_model.attention.weights import CROSS, DEFINITIONS, Attention
from tofg_model.attention.sample import SampleAttention
from tofg_model.pictures import pyplot

CMAP = "viridis"
STAGE_TITLES = {"a2l": "A2L: ego -> lane nodes", "l2a": "L2A: lane nodes -> ego", "a2a": "A2A: agents -> ego"}
# The weights of a few thousand nodes span several decades: on a linear scale all but the heaviest
# few read as zero. Colours go by rank instead: each colour band holds the rows between two of
# these percentiles of the drawn weights (pooled over the panels, so that panels compare), finer
# at the top, where the attention is; the colour bar gives the weight at each band's edge.
PERCENTILES = (0, 25, 50, 75, 90, 95, 99, 99.9, 100)
# the rows numbered on each panel, 1 the heaviest: where the attention peaks, even where colours
# are close
TOP_K = 5
PANEL_WIDTH_IN = 5.2  # one panel of a grid; a wide scene's single column is WIDE_PANEL_IN
WIDE_PANEL_IN = 12.0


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


def colour_scale(weights: list[np.ndarray]):
    """The panels' shared colour scale by rank: a ``BoundaryNorm`` whose bands run between the
    ``PERCENTILES`` of all of ``weights`` (bands that would be empty, where many weights are equal,
    merge), and the percentile of each band edge."""
    from matplotlib.colors import BoundaryNorm

    flat = np.concatenate([w for w in weights if len(w)] + [np.zeros(0)])
    if not len(flat):
        flat = np.zeros(1)
    edges = np.quantile(flat, np.array(PERCENTILES) / 100)
    keep = np.concatenate([[True], np.diff(edges) > 0])
    edges, percent = edges[keep], np.array(PERCENTILES, dtype=float)[keep]
    if len(edges) < 2:  # one value everywhere (uniform attention): a single band around it
        edges, percent = np.array([edges[0] * 0.999 - 1e-12, edges[0] * 1.001 + 1e-12]), np.array([0.0, 100.0])
    percent[-1] = 100.0
    return BoundaryNorm(edges, 256), percent


def top_rows(weight: np.ndarray, k: int = TOP_K) -> np.ndarray:
    """Positions in ``weight`` of its ``k`` heaviest entries, heaviest first (ties: first row)."""
    return np.argsort(-weight, kind="stable")[:k]


def _number(ax, points: np.ndarray) -> None:
    """Number ``points`` (heaviest first) 1, 2, ... with labels set around them, so that adjacent
    nodes (0.3 m apart at the paper preset) keep apart labels."""
    for rank, (x, y) in enumerate(points):
        angle = np.deg2rad(90 + 360 * rank / max(len(points), 1))
        ax.plot([x], [y], marker="o", markersize=7, markerfacecolor="none", markeredgecolor="#d62728",
                markeredgewidth=1.4, zorder=5)
        ax.annotate(str(rank + 1), (x, y), xytext=(18 * np.cos(angle), 18 * np.sin(angle)),
                    textcoords="offset points", ha="center", va="center", fontsize=7, zorder=6,
                    bbox={"boxstyle": "circle,pad=0.2", "facecolor": "white", "edgecolor": "#d62728", "lw": 0.8},
                    arrowprops={"arrowstyle": "-", "color": "#d62728", "lw": 0.8, "shrinkA": 0, "shrinkB": 3})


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
    norm, percent = colour_scale([w for _, _, w in shown])
    cmap = plt.get_cmap(CMAP).with_extremes(bad=(1, 1, 1, 0))  # agents without a weight: outline only
    # the map's and the boxes' bounding box, 2 m around it: the panels take the scene's shape
    corners = np.concatenate([segments.reshape(-1, 2), boxes.reshape(-1, 2)])
    low, high = corners.min(0) - 2.0, corners.max(0) + 2.0
    shape = (high[1] - low[1]) / (high[0] - low[0])
    # a scene much wider than deep (a straight road) reads best as wide panels one above the other
    columns = 1 if shape < 0.4 else min(len(shown), 3)
    rows = math.ceil(len(shown) / columns)
    width = WIDE_PANEL_IN if columns == 1 else PANEL_WIDTH_IN
    # the figure fits the panels (equal-aspect axes): their width, their height at the scene's
    # shape, and room for titles, the colour bar and the caption; "compressed" packs them
    panel_height = width * float(np.clip(shape, 0.08, 1.5))
    fig, axes = plt.subplots(rows, columns, figsize=(width * columns + 1.4, panel_height * rows + 1.6),
                             squeeze=False, sharex=True, sharey=True, layout="compressed")
    for i, (ax, (title, attention, weight)) in enumerate(zip(axes.flat, shown)):
        ax.add_collection(LineCollection(segments, colors="#dddddd", linewidths=1.0, zorder=1))
        order = np.argsort(weight, kind="stable")  # the most attended drawn last, on top
        top = top_rows(weight)
        if attention.kind in ("node", "lane"):
            lines = (segments[attention.rows % len(segments)] if attention.kind == "node"
                     else lane_segments(sample, attention.rows))
            ax.add_collection(LineCollection(lines[order], array=weight[order], cmap=cmap,
                                             norm=norm, linewidths=3.5, zorder=2))
            points = lines[top].mean(axis=1)
        by_agent = np.full(len(sample["agent_valid"]), np.nan)
        if attention.kind == "agent":
            by_agent[attention.rows] = weight
            where = {int(r): j for j, r in enumerate(box_rows)}
            points = np.array([boxes[where[int(r)]].mean(axis=0) for r in attention.rows[top] if int(r) in where])
        faces = by_agent[box_rows]
        patches = PolyCollection(boxes, array=np.ma.masked_invalid(faces), cmap=cmap, norm=norm, zorder=3,
                                 edgecolors=np.where(box_rows[:, None] == 0, [[0.84, 0.15, 0.16, 1.0]],
                                                     [[0.1, 0.1, 0.1, 1.0]]),
                                 linewidths=np.where(box_rows == 0, 2.2, 0.9))
        ax.add_collection(patches)
        if len(attention.rows) == 0:
            ax.text(0.5, 0.5, "the ego has no pair in this stage", transform=ax.transAxes, ha="center")
        elif len(points):
            _number(ax, points.reshape(-1, 2))
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        if i // columns == rows - 1 or i + columns >= len(shown):
            ax.set_xlabel("x (m, ego forward)", fontsize=8)
            ax.xaxis.set_tick_params(labelbottom=True)
        if i % columns == 0:
            ax.set_ylabel("y (m, ego left)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(shown):]:
        ax.remove()
    prov = result.provenance
    fig.suptitle(f"{result.model}: the ego's attention, {result.split} sample {result.index} "
                 f"({prov.get('log', '')} @ {prov.get('anchor_token', '')}); ego box in red", fontsize=10)
    bar = fig.colorbar(plt.cm.ScalarMappable(cmap=cmap, norm=norm), ax=list(axes.flat)[:len(shown)],
                       shrink=0.85, pad=0.02, spacing="uniform", ticks=norm.boundaries)
    bar.ax.set_yticklabels([f"p{p:g}: {w:.2g}" for p, w in zip(percent, norm.boundaries)], fontsize=7)
    bar.set_label("weight, coloured by rank (percentile p of the drawn rows: weight)", fontsize=8)
    # where every panel ranks the same N rows (TOFG-GAT's heads), the even share 1 / N tells the
    # rows that get more than their share from those that get less
    sizes = {len(a.rows) for a in result.stages.values() if len(a.rows)}
    even = (f" An even share over all N = {next(iter(sizes)):,} rows is {1 / next(iter(sizes)):.2g}."
            if len(sizes) == 1 else "")
    caption = (" ".join(DEFINITIONS[stage] for stage in result.stages)
               + f" Colours by rank: each band holds the drawn rows between two percentiles of the weight.{even}"
               + f" Numbered: the {TOP_K} most attended rows of each panel, 1 the most.")
    fig.supxlabel("\n".join(textwrap.wrap(caption, int(15 * (width * columns + 1.4)))), fontsize=8, x=0.01,
                  ha="left", multialignment="left")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out_png
