"""How fast `tofg-data synth` makes driving, and how big its logs are beside nuPlan's.

Prints, for one log at each density: simulated seconds per wall-clock second (simulation alone
and with the DB + sidecar write), boxes per frame, and DB bytes per hour of log as a ratio to
nuPlan's ~2 GB per hour (14.35 GB for the 7.21 h of mini, docs/NUPLAN_FORMAT.md §1.5).

    .venv/bin/python benchmarks/bench_synth.py [--duration-s 300]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from tofg_data.synth.generate import DENSITIES, SynthConfig, city_of, log_specs
from tofg_data.synth.log_tables import write_log
from tofg_data.synth.network import build_network
from tofg_data.synth.recorder import simulate_log
from tofg_data.synth.signals import build_signal_plan

NUPLAN_BYTES_PER_HOUR = 14.35e9 / 7.21


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=int, default=300)
    args = parser.parse_args()
    print(f"{'density':>8} {'log s':>6} {'sim s/s':>8} {'total s/s':>9} {'boxes/frame':>11} "
          f"{'MB/h':>7} {'vs nuPlan':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for density in DENSITIES:
            config = SynthConfig(logs=1, duration_s=args.duration_s, density=density, seed=0)
            spec = log_specs(config)[0]
            t0 = time.perf_counter()
            city = city_of(config, spec.location)
            net = build_network(city)
            signals = build_signal_plan(city, net.fid)
            rec = simulate_log(spec, city, net, signals)
            t1 = time.perf_counter()
            stats = write_log(spec, city, net, rec, Path(tmp) / f"{spec.log_name}.db")
            t2 = time.perf_counter()
            per_hour = stats.db_bytes / (stats.duration_s / 3600)
            # warm-up (30 s of traffic before recording) counts as work, not as log time
            print(f"{density:>8} {stats.duration_s:6.0f} {stats.duration_s / (t1 - t0):8.1f} "
                  f"{stats.duration_s / (t2 - t0):9.1f} {stats.objects_per_frame:11.1f} "
                  f"{per_hour / 1e6:7.0f} {per_hour / NUPLAN_BYTES_PER_HOUR:9.2f}")


if __name__ == "__main__":
    main()
