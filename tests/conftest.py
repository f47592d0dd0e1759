"""Small synthetic worlds shared by the tests (generated once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tofg_data.ingest.run import ingest
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate

# two cities, right- and left-hand traffic, exact (no perception noise)
EXACT = SynthConfig(logs=2, duration_s=40, seed=3, locations=("us-nv-las-vegas-strip", "sg-one-north"), noise=False)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``long`` run first: with ``-n 2`` (``make test``) one worker takes the
    minutes-long ones while the other works through the rest, so both end at about the same time."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)


class World:
    def __init__(self, root: Path, config: SynthConfig, stats) -> None:
        self.root = root
        self.config = config
        self.stats = stats
        self.maps = root / MAPS_DIR
        self.logs = sorted((root / LOGS_DIR).glob("*.db"))


@pytest.fixture(scope="session")
def exact_world(tmp_path_factory) -> World:
    root = tmp_path_factory.mktemp("exact_world")
    return World(root, EXACT, generate(root, EXACT))


@pytest.fixture(scope="session")
def noisy_world(tmp_path_factory) -> World:
    config = SynthConfig(logs=1, duration_s=40, seed=4, density="busy", noise=True)
    root = tmp_path_factory.mktemp("noisy_world")
    return World(root, config, generate(root, config))


@pytest.fixture(scope="session")
def exact_scenes(exact_world, tmp_path_factory) -> Path:
    """``exact_world`` ingested: the scenes folder of the later stages."""
    out = tmp_path_factory.mktemp("exact_scenes")
    summary = ingest([exact_world.root / LOGS_DIR], exact_world.maps, out)
    assert not summary.failed
    return out
