"""Small synthetic worlds shared by the tests (generated once per session; the four-city world once
for all xdist workers)."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Callable
from pathlib import Path

import pytest

from tofg_data.ingest.run import ingest
from tofg_data.nuplan.locations import LOCATIONS
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate

# two cities, right- and left-hand traffic, exact (no perception noise)
EXACT = SynthConfig(logs=2, duration_s=40, seed=3, locations=("us-nv-las-vegas-strip", "sg-one-north"), noise=False)
# one exact 40 s log per city, in LOCATIONS order
FOUR_CITIES = SynthConfig(logs=4, duration_s=40, seed=8, locations=tuple(loc.map_name for loc in LOCATIONS),
                          noise=False)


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


def made_once(tmp_path_factory, name: str, make: Callable[[Path], None]) -> Path:
    """The folder ``name`` that ``make(folder)`` fills, made once per test run: with ``-n 2`` both
    workers get the one the first made (under the base temp folder they share, behind a lock), since
    a world takes the better part of a minute. Its users only read it."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    folder, done = root / name, root / f"{name}.done"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            make(folder)
            done.touch()
    return folder


@pytest.fixture(scope="session")
def four_cities(tmp_path_factory) -> Path:
    """The ``FOUR_CITIES`` world (logs and maps)."""
    return made_once(tmp_path_factory, "four_cities", lambda folder: generate(folder, FOUR_CITIES))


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
