"""Shared by the model tests: one torch thread (the machine is shared), and four real samples."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tofg_data.mining.mine import MineConfig, mine
from tofg_data.tofg.config import preset
from tofg_data.tofg.scenario_samples import ScenarioSampler


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def samples(exact_scenes) -> list[dict[str, np.ndarray]]:
    """Four fast-preset samples spread over both logs (both cities) of the ``exact_scenes`` world."""
    rows = mine(exact_scenes, MineConfig(kind="random")).scenarios.sort(["log", "anchor_timestamp_us"]).to_dicts()
    sampler = ScenarioSampler(exact_scenes, preset("fast"))
    return [sampler.build(rows[i]) for i in (0, len(rows) // 3, len(rows) // 2, len(rows) - 5)]
