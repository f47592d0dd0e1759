"""Lane-change mining against the generator's ground truth, with and without perception noise.

Generates synthetic worlds, ingests them, mines lane changes of the ego (and of every tracked
vehicle), and matches mined events to true ones (same actor, same direction, crossing within
1.5 s, one to one). Prints precision, recall and the crossing-time error.

    .venv/bin/python benchmarks/bench_mining.py [--logs 4] [--duration-s 600]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.ingest.run import IngestConfig, ingest
from tofg_data.mining.mine import EGO, MineConfig, mine
from tofg_data.synth.generate import LOGS_DIR, MAPS_DIR, SynthConfig, generate
from tofg_data.synth.ground_truth import sidecar_paths

MATCH_US = 1_500_000


def truth(world: Path) -> pl.DataFrame:
    parts = []
    for db in sorted((world / LOGS_DIR).glob("*.db")):
        gt = pl.read_parquet(sidecar_paths(db)[1]).filter(pl.col("complete"))
        parts.append(gt.with_columns(pl.lit(db.stem).alias("log"),
                                     pl.when(pl.col("is_ego")).then(pl.lit(EGO))
                                     .otherwise(pl.col("track_token_at_crossing")).alias("actor")))
    return pl.concat(parts)


def score(mined: pl.DataFrame, gt: pl.DataFrame) -> tuple[int, int, int, list[float]]:
    """(true positives, false positives, false negatives, crossing errors in s), per (log, actor)."""
    tp = fp = fn = 0
    errors: list[float] = []
    keys = set(zip(gt["log"], gt["actor"])) | set(zip(mined["log"], mined["actor"]))
    for log, actor in keys:
        g = gt.filter((pl.col("log") == log) & (pl.col("actor") == actor))
        m = mined.filter((pl.col("log") == log) & (pl.col("actor") == actor))
        used: set[int] = set()
        for row in g.iter_rows(named=True):
            d = np.abs(m["crossing_us"].to_numpy() - row["crossing_us"]).astype(float)
            d[[i for i in range(len(d)) if i in used or m["direction"][i] != row["direction"]]] = np.inf
            if len(d) and d.min() < MATCH_US:
                used.add(int(d.argmin()))
                tp += 1
                errors.append(d.min() / 1e6)
            else:
                fn += 1
        fp += m.height - len(used)
    return tp, fp, fn, errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=4)
    parser.add_argument("--duration-s", type=int, default=600)
    args = parser.parse_args()
    print(f"{'noise':>6} {'actors':>7} {'true':>5} {'tp':>5} {'fp':>4} {'fn':>4} {'precision':>9} {'recall':>6} "
          f"{'median err s':>12} {'p90 err s':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for noise in (False, True):
            world, scenes = Path(tmp) / f"world{noise}", Path(tmp) / f"scenes{noise}"
            generate(world, SynthConfig(logs=args.logs, duration_s=args.duration_s, seed=21, noise=noise,
                                        locations=("us-nv-las-vegas-strip", "sg-one-north")), workers=2)
            ingest([world / LOGS_DIR], world / MAPS_DIR, scenes, IngestConfig(workers=2))
            gt = truth(world)
            for actors in (EGO, "all"):
                # every event, not only those with full horizons: score the detector itself
                mined = mine(scenes, MineConfig(actors=actors, history_s=0.0, future_s=0.0)).scenarios
                g = gt if actors == "all" else gt.filter(pl.col("actor") == EGO)
                g = g.filter(pl.col("actor").is_not_null())
                tp, fp, fn, err = score(mined, g)
                print(f"{str(noise):>6} {actors:>7} {g.height:5d} {tp:5d} {fp:4d} {fn:4d} {tp / max(tp + fp, 1):9.3f} "
                      f"{tp / max(tp + fn, 1):6.3f} {np.median(err):12.3f} {np.percentile(err, 90):9.3f}")


if __name__ == "__main__":
    main()
