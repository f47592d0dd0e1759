"""Does a model read the traffic lights? Every lit light of a batch (red, yellow or green, in the
TOFG nodes and in the baselines' coarse lane nodes alike) is shown one colour, and the model's
predicted end point is compared with its prediction on the batch as it is.

A planner that moves its end point by centimetres when every red turns green has learned nothing
from the lights, whatever its error (results/cpu/DISCUSSION.md, Planners that do not leave a
stop). The egos standing at t0 are reported apart: for them the light decides whether to go."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from tofg_data.mining.departures import DepartureConfig
from tofg_data.tofg.sample import FEATURE, LANE_FEATURES
from tofg_model.data.batch import TofgBatch
from tofg_model.models.kinematic import ego_state

LIT = ("tl_red", "tl_yellow", "tl_green")  # tl_none stays: a lane without a light keeps none
COLOURS = ("green", "red")
_LANE_FEATURE = {name: i for i, name in enumerate(LANE_FEATURES)}


@dataclass(frozen=True)
class LightSensitivity:
    """How one colour everywhere moves the predictions of the evaluated samples."""

    colour: str  # every lit light shown this colour
    shift_m_mean: float  # how far the predicted end point moves, mean over samples (m)
    shift_m_max: float
    standing: int  # samples whose ego stands at t0 (below DepartureConfig's standing speed)
    standing_travel_m: float  # their predicted end point's distance from the ego, mean (m; nan if none)
    standing_travel_m_as_is: float  # the same on the batch as it is


def relit(batch: TofgBatch, colour: str) -> TofgBatch:
    """``batch`` with every lit light (any of red, yellow, green) showing ``colour`` instead."""
    if colour not in COLOURS:
        raise ValueError(f"relit: colour must be one of {COLOURS}, got {colour!r}")

    def recolour(rows: Tensor, index: dict[str, int]) -> Tensor:
        rows = rows.clone()
        columns = [index[name] for name in LIT]
        lit = rows[:, columns].amax(1) > 0.5
        for name in LIT:
            rows[lit, index[name]] = float(name == f"tl_{colour}")
        return rows

    return replace(batch, x=recolour(batch.x, FEATURE), lane_features=recolour(batch.lane_features, _LANE_FEATURE))


def light_sensitivity(model: nn.Module, batches: Sequence[TofgBatch]) -> list[LightSensitivity]:
    """Per colour of ``COLOURS``: how far ``model``'s predicted end point moves on ``batches`` when
    every lit light shows that colour."""
    standing_mps = DepartureConfig().standing_mps
    shifts: dict[str, list[Tensor]] = {c: [] for c in COLOURS}
    travel: dict[str, list[Tensor]] = {c: [] for c in ("as is", *COLOURS)}
    model.eval()
    with torch.no_grad():
        for batch in batches:
            standing = torch.linalg.vector_norm(ego_state(batch)[2], dim=-1) < standing_mps
            end = model(batch)[:, -1, :2].double()
            travel["as is"].append(torch.linalg.vector_norm(end[standing], dim=-1))
            for colour in COLOURS:
                moved = model(relit(batch, colour))[:, -1, :2].double()
                shifts[colour].append(torch.linalg.vector_norm(moved - end, dim=-1))
                travel[colour].append(torch.linalg.vector_norm(moved[standing], dim=-1))
    as_is = torch.cat(travel["as is"])
    return [LightSensitivity(c, float(torch.cat(shifts[c]).mean()), float(torch.cat(shifts[c]).max()), len(as_is),
                             _mean(torch.cat(travel[c])), _mean(as_is)) for c in COLOURS]


def _mean(values: Tensor) -> float:
    return float(values.mean()) if len(values) else float("nan")
