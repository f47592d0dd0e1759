"""``simulate.png``: one scenario on its map, the expert's drive and every planner's, the replans
where the auto-correction fired marked, and the logged boxes at the start."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from tofg_data.scenes.drivable_area import DrivableArea
from tofg_data.scenes.scene_map import SceneMap
from tofg_model.pictures import pyplot
from tofg_model.simulation.nuplan_metrics.boxes import ego_corners_at

MARGIN_M = 25.0


def draw_scenario(result: dict, labels: dict[str, str], lanes: SceneMap, drivable: DrivableArea,
                  path: Path) -> bool:
    """Draw ``result`` (one scenario of ``run.simulate``'s record) to ``path``; False without
    matplotlib."""
    plt = pyplot()
    if plt is None:
        return False
    expert = result["expert"]
    xs = np.concatenate([expert["x"]] + [run["ego"]["x"] for run in result["runs"]])
    ys = np.concatenate([expert["y"]] + [run["ego"]["y"] for run in result["runs"]])
    box = shapely.box(xs.min() - MARGIN_M, ys.min() - MARGIN_M, xs.max() + MARGIN_M, ys.max() + MARGIN_M)
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    _fill(ax, shapely.intersection(drivable.union, box), "#e8e8e8", "none")
    for geometry in shapely.intersection(lanes.polygon[lanes.tree.query(box)], box):
        _fill(ax, geometry, "none", "#b0b0b0")
    ax.plot(expert["x"], expert["y"], "k--", lw=1.5, label="expert")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, run in enumerate(r for r in result["runs"] if r["planner"] != "expert"):
        colour = colours[i % len(colours)]
        ego = run["ego"]
        ax.plot(ego["x"], ego["y"], "-", color=colour, lw=1.8,
                label=f"{labels[run['planner']]} ({run['corrections']} corrections)")
        corners = ego_corners_at(np.array(ego["x"][-1:]), np.array(ego["y"][-1:]), np.array(ego["yaw"][-1:]))[0]
        ax.fill(corners[:, 0], corners[:, 1], color=colour, alpha=0.5)
        fired = [step for step, f in zip(run["replans"]["step"], run["replans"]["fraction"]) if f < 1]
        if fired:
            ax.plot(np.array(ego["x"])[fired], np.array(ego["y"])[fired], "x", color=colour, ms=8, mew=2)
    ax.plot(expert["x"][-1], expert["y"][-1], "*", color="gold", ms=16, mec="k", label="goal")
    ax.set_xlim(box.bounds[0], box.bounds[2])
    ax.set_ylim(box.bounds[1], box.bounds[3])
    ax.set_aspect("equal")
    ax.set_title(f"{result['scenario']}\n(x: replans where the auto-correction shortened the plan)", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("x (m, UTM)")
    ax.set_ylabel("y (m, UTM)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def _fill(ax: object, geometry: shapely.Geometry, face: str, edge: str) -> None:
    for part in shapely.get_parts(geometry):
        if isinstance(part, shapely.Polygon) and not part.is_empty:
            x, y = part.exterior.xy
            ax.fill(x, y, facecolor=face, edgecolor=edge, lw=0.5)
