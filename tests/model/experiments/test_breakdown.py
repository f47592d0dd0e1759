"""``tofg-model breakdown``'s groups, on hand-built targets of known motion."""

from __future__ import annotations

import numpy as np

from tofg_model.experiments.breakdown import sample_groups


def _straight(speeds_mps: list[float], y_end: float = 0.0) -> np.ndarray:
    """A target (12, 3) moving along +x at the given speed per 0.5 s step, drifting linearly to y_end."""
    x = np.cumsum(np.array(speeds_mps) * 0.5)
    return np.stack([x, np.linspace(0, y_end, 13)[1:], np.zeros(12)], -1)


def test_groups_by_lateral_motion_and_future_speed():
    targets = np.stack([
        _straight([10.0] * 12),                  # steady, keeps its lane
        _straight([10.0] * 12, y_end=3.0),       # moves 3 m sideways: a lane change
        _straight([10.0] * 6 + [0.2] * 6),       # stops
        _straight([6.0] * 12),                   # slows down from 10 m/s
        _straight([14.0] * 12),                  # speeds up
        _straight([0.0] * 12),                   # standing, stays
        _straight([0.0] * 6 + [0.3, 0.45] * 3),  # standing, creeps below STANDING_MPS: stays
        _straight([0.0] * 8 + [1.0, 2.0, 3.0, 4.0]),  # standing, departs
    ])
    speeds = np.array([10.0, 10.0, 10.0, 10.0, 10.0, 0.1, 0.0, 0.0])
    kinds = ["random"] * 5 + ["lane-change"] + ["random"] * 2
    groups = sample_groups(targets, speeds, kinds)
    assert list(groups["lateral"]) == ["keeps its lane", "lane change", "keeps its lane", "keeps its lane",
                                       "keeps its lane", "lane change",  # by its scenario kind
                                       "keeps its lane", "keeps its lane"]
    assert list(groups["motion at t0"]) == ["moving"] * 5 + ["standing"] * 3
    assert list(groups["future speed"]) == ["steady", "steady", "stops", "slows down", "speeds up",
                                            "stays", "stays", "departs"]
