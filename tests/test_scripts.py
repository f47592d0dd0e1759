"""The scripts' own pieces: scripts/planner_first_step.py's lane offset of the ego."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tofg_data.tofg.sample import FEATURE, NODE_FEATURES

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _node(mid: tuple[float, float], vec: tuple[float, float]) -> np.ndarray:
    row = np.zeros(len(NODE_FEATURES), dtype=np.float32)
    row[[FEATURE["mid_x"], FEATURE["mid_y"], FEATURE["vec_x"], FEATURE["vec_y"]]] = (*mid, *vec)
    return row


def test_the_lane_offset_is_the_ego_from_its_nearest_segments_centre_line_left_positive():
    lane_offsets = _script("planner_first_step").lane_offsets
    nodes = np.stack([_node((10.0, 3.0), (2.0, 0.0)),  # sample 0, farther
                      _node((1.0, -0.5), (2.0, 0.0)),  # sample 0, nearest: the ego 0.5 m left of its line
                      _node((0.0, 1.0), (0.6, 0.8)),  # sample 1: a line heading 53 degrees left, 1 m to the left
                      _node((3.0, 3.0), (1.0, 0.0))])  # no ego node: sample 2 is on no segment
    batch = SimpleNamespace(x=torch.from_numpy(nodes), ego_nodes=torch.tensor([0, 1, 2]),
                            ego_batch=torch.tensor([0, 0, 1]), num_samples=3)
    offset, heading = lane_offsets(batch)
    assert offset[:2] == pytest.approx([0.5, -0.6]) and heading[:2] == pytest.approx([0.0, np.arctan2(0.8, 0.6)])
    assert np.isnan(offset[2]) and np.isnan(heading[2])
