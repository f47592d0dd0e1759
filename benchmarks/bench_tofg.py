"""TOFG build speed: our builder against the straightforward reference (tests/tofg/reference_tofg.py:
per-segment shapely polygons and intersections) on the same scenarios, side by side in one run;
samples per second per core at the `paper` and `fast` presets; node and edge counts; how the cost
grows with the radius and the segment length.

Generates a synthetic world (default density, Las Vegas and Singapore), ingests it, picks random
anchors, and times single-process builds (one core). The static per-map part is built once and
timed separately; per-sample times exclude it for both builders (the reference caches its
whole-map work too).

    .venv/bin/python benchmarks/bench_tofg.py [--logs 2] [--duration-s 60] [--reference-samples 6]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from bench_world import random_anchor_world

from tofg_data.scenes.scene_map import SceneMap
from tofg_data.tofg.build import build_tofg
from tofg_data.tofg.config import PRESETS, TofgConfig
from tofg_data.tofg.scenario_samples import ScenarioSampler

# the reference builder is the tests' oracle, imported by its one name; a script's sys.path holds
# only the script's folder, so the repository root is added for it
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.tofg.reference_tofg import reference_build  # noqa: E402


def timed_builds(sampler: ScenarioSampler, rows: list[dict], reference: bool) -> tuple[float, list[dict]]:
    """Mean seconds per sample (static maps and logs loaded beforehand) and the samples."""
    jobs = []
    for row in rows:
        log = sampler.scene_log(row["location"], row["log"])
        jobs.append((row, log, log.frame_of_token(row["anchor_token"])))
    samples, seconds = [], 0.0
    maps: dict[str, SceneMap] = {}
    for row, log, frame in jobs:
        if reference:
            if row["location"] not in maps:
                maps[row["location"]] = SceneMap.read(sampler.scenes, row["location"])
            scene_map = maps[row["location"]]
            reference_build(scene_map, log, frame, sampler.config)  # warm its whole-map cache
            t = time.perf_counter()
            samples.append(reference_build(scene_map, log, frame, sampler.config))
        else:
            static = sampler.static_map(row["location"])
            t = time.perf_counter()
            samples.append(build_tofg(static, log, frame, sampler.config))
        seconds += time.perf_counter() - t
    return seconds / len(jobs), samples


def counts(samples: list[dict], frames: int) -> tuple[float, float]:
    nodes = np.mean([len(s["node_features"]) / frames for s in samples])
    edges = np.mean([len(s["edge_type"]) for s in samples])
    return float(nodes), float(edges)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=2)
    parser.add_argument("--duration-s", type=int, default=60)
    parser.add_argument("--samples", type=int, default=40, help="scenarios timed for our builder")
    parser.add_argument("--reference-samples", type=int, default=6, help="of those, timed for the reference too")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scenes, scenarios = random_anchor_world(root, args.logs, args.duration_s, seed=11)
        rows = scenarios.sample(n=min(args.samples, len(scenarios)), seed=0).sort(["log", "anchor_timestamp_us"]) \
            .to_dicts()
        ref_rows = rows[:: max(1, len(rows) // args.reference_samples)][: args.reference_samples]
        print(f"{len(rows)} scenarios from {args.logs} x {args.duration_s:g} s logs; "
              f"{len(ref_rows)} also built by the reference\n")

        print("| preset | static per map (s) | nodes / frame | edges | ours ms/sample | reference ms/sample | speed-up "
              "| ours samples/s/core |")
        print("|---|---|---|---|---|---|---|---|")
        for name in ("paper", "fast"):
            config = PRESETS[name]
            sampler = ScenarioSampler(scenes, config)
            t = time.perf_counter()
            for location in sorted({r["location"] for r in rows}):
                sampler.static_map(location)
            static_s = (time.perf_counter() - t) / len({r["location"] for r in rows})
            ours, samples = timed_builds(sampler, rows, reference=False)
            ours_ref_rows, _ = timed_builds(sampler, ref_rows, reference=False)
            theirs, _ = timed_builds(sampler, ref_rows, reference=True)
            nodes, edges = counts(samples, config.history_frames)
            print(f"| {name} | {static_s:.2f} | {nodes:.0f} | {edges:.0f} | {ours * 1e3:.1f} | {theirs * 1e3:.0f} | "
                  f"{theirs / ours_ref_rows:.0f}x | {1 / ours:.1f} |")

        print("\nscaling (our builder, paper preset otherwise):\n")
        print("| map radius m | segment m | nodes / frame | edges | ms/sample | us per node-frame |")
        print("|---|---|---|---|---|---|")
        fit_nodes, fit_ms = [], []
        for radius, segment in [(25, 0.3), (50, 0.3), (100, 0.3), (50, 0.6), (50, 1.0)]:
            config = replace(TofgConfig(), map_radius_m=float(radius), segment_length_m=segment)
            sampler = ScenarioSampler(scenes, config)
            for location in sorted({r["location"] for r in rows}):
                sampler.static_map(location)
            ms, samples = timed_builds(sampler, rows, reference=False)
            nodes, edges = counts(samples, config.history_frames)
            print(f"| {radius} | {segment} | {nodes:.0f} | {edges:.0f} | {ms * 1e3:.1f} | "
                  f"{ms * 1e6 / (nodes * config.history_frames):.2f} |")
            fit_nodes.append(nodes)
            fit_ms.append(ms * 1e3)
        slope, intercept = np.polyfit(fit_nodes, fit_ms, 1)
        residual = np.max(np.abs(np.polyval([slope, intercept], fit_nodes) - fit_ms))
        print(f"\nlinear fit: ms/sample = {intercept:.1f} + {slope * 1e3:.2f} x (nodes per frame / 1000); "
              f"largest residual {residual:.1f} ms")


if __name__ == "__main__":
    main()
