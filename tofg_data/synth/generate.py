"""`tofg-data synth`: a folder laid out like a nuPlan download, made from procedural cities.

::

    OUT/maps/nuplan-maps-v1.0.json
    OUT/maps/<location>/<version>/map.gpkg                     all four locations
    OUT/nuplan-v1.1/splits/mini/<log>.db                       the logs
    OUT/nuplan-v1.1/splits/mini/<log>.gt_lanes.parquet         ground truth sidecars
    OUT/nuplan-v1.1/splits/mini/<log>.gt_lane_changes.parquet

so ``NUPLAN_DATA_ROOT=OUT NUPLAN_MAPS_ROOT=OUT/maps`` points the devkit's mini config at it.
The same config gives the same bytes: every random draw comes from seeds derived from
``SynthConfig.seed``, the map of a location from (seed, location), a log from (seed, log index).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from tofg_data.executors import make_executor
from tofg_data.executors.progress import ProgressCallback, progress_queue
from tofg_data.nuplan.locations import LOCATIONS, Location, location
from tofg_data.nuplan.map_writer import write_maps_root
from tofg_data.output_folders import claim_folder
from tofg_data.synth.city import City, CityConfig, build_city
from tofg_data.synth.log_tables import LogStats, write_log
from tofg_data.synth.map_export import city_layers
from tofg_data.synth.network import build_network
from tofg_data.synth.objects import ObjectsConfig
from tofg_data.synth.recorder import LogSpec, simulate_log
from tofg_data.synth.signals import build_signal_plan
from tofg_data.synth.traffic import TrafficConfig
from tofg_data.synth.world_record import write_world_record

# vehicles per km of lane; "busy" reaches a hundred-plus objects per frame near the ego
DENSITIES = {"sparse": 8.0, "default": 16.0, "busy": 28.0}
PEDESTRIANS_PER_KM = {"sparse": 10.0, "default": 35.0, "busy": 80.0}
MAPS_DIR = "maps"
LOGS_DIR = Path("nuplan-v1.1") / "splits" / "mini"
MIN_DURATION_S = 30


@dataclass(frozen=True)
class SynthConfig:
    """What `tofg-data synth` makes; hashable, defaults match the demo."""

    logs: int = 2
    duration_s: int = 120
    seed: int = 0
    locations: tuple[str, ...] = ("us-nv-las-vegas-strip",)
    density: str = "default"
    noise: bool = True
    city: CityConfig = field(default_factory=CityConfig)

    def __post_init__(self) -> None:
        if self.logs < 1:
            raise ValueError(f"--logs must be at least 1, got {self.logs}")
        if self.duration_s < MIN_DURATION_S:
            raise ValueError(f"--duration-s must be at least {MIN_DURATION_S} s (a log needs 5 scenes), "
                             f"got {self.duration_s}")
        if self.density not in DENSITIES:
            raise ValueError(f"--density must be one of {', '.join(DENSITIES)}, got {self.density!r}")
        for name in self.locations:
            location(name)


def city_of(config: SynthConfig, loc: Location) -> City:
    """The procedural city of one location: a function of (seed, location) only."""
    index = [x.map_name for x in LOCATIONS].index(loc.map_name)
    return build_city(loc, config.city, np.random.default_rng([config.seed, 1, index]))


def log_specs(config: SynthConfig) -> list[LogSpec]:
    """One spec per log: names in nuPlan's pattern, locations round robin over the chosen ones."""
    specs = []
    for i in range(config.logs):
        rng = np.random.default_rng([config.seed, 2, i])
        loc = location(config.locations[i % len(config.locations)])
        day = datetime(2021, 5, 12, tzinfo=timezone.utc) + timedelta(days=int(i // 3), hours=int(rng.integers(13, 23)),
                                                                      minutes=int(rng.integers(60)), seconds=int(rng.integers(60)))
        vehicle = int(rng.integers(12, 50))
        first_s = int(rng.integers(0, 3000))
        name = f"{day:%Y.%m.%d.%H.%M.%S}_veh-{vehicle:02d}_{first_s:05d}_{first_s + config.duration_s:05d}"
        start_us = int((day + timedelta(seconds=first_s)).timestamp() * 1_000_000) + int(rng.integers(0, 1_000_000))
        specs.append(LogSpec(
            log_name=name, vehicle_name=f"veh-{vehicle:02d}", location=loc, duration_s=float(config.duration_s),
            start_timestamp_us=start_us, seed=int(rng.integers(2**31)),
            traffic=TrafficConfig(vehicles_per_km_lane=DENSITIES[config.density]),
            objects=ObjectsConfig(pedestrians_per_km=PEDESTRIANS_PER_KM[config.density]),
            noise=config.noise,
        ))
    return specs


def _make_log(args: tuple[SynthConfig, LogSpec, Path, object | None]) -> LogStats:
    config, spec, logs_dir, progress = args

    def report(done: int, total: int, stage: str) -> None:
        if progress is not None:
            progress.put((spec.log_name, done, total, stage))

    city = city_of(config, spec.location)
    net = build_network(city)
    signals = build_signal_plan(city, net.fid)
    recording = simulate_log(spec, city, net, signals,
                             lambda done, total: report(done, total + 1, f"simulated {done * 0.05:.0f} s"))
    stats = write_log(spec, city, net, recording, logs_dir / f"{spec.log_name}.db")
    report(recording.n_frames + 1, recording.n_frames + 1, "written")
    return stats


def generate(out: Path, config: SynthConfig, workers: int = 1,
             on_log_done: Callable[[LogStats], None] | None = None,
             on_progress: ProgressCallback | None = None) -> list[LogStats]:
    """Write maps for all four locations, ``config.logs`` logs and ``synth.json`` under ``out``;
    ``on_progress(log, done, total, stage)`` follows each log as it is simulated."""
    out = Path(out)
    claim_folder(out, "tofg-data synth")  # never over a real nuPlan folder's maps and logs
    write_maps_root(out / MAPS_DIR, {loc.map_name: city_layers(city_of(config, loc)) for loc in LOCATIONS})
    logs_dir = out / LOGS_DIR
    logs_dir.mkdir(parents=True, exist_ok=True)
    stats: list[LogStats] = []
    with progress_queue(True, workers, on_progress) as progress:
        jobs = [(config, spec, logs_dir, progress) for spec in log_specs(config)]
        for s in make_executor("local", workers).map_unordered(_make_log, jobs):
            stats.append(s)
            if on_log_done:
                on_log_done(s)
    write_world_record(out, config)
    return sorted(stats, key=lambda s: [j[1].log_name for j in jobs].index(s.log_name))
