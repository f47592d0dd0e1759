"""The simulator's ground truth, written next to each log DB (never inside it).

``<log>.gt_lanes.parquet``: the true lane of every vehicle box (and of the ego) at every lidar
frame, and the second lane while the box straddles two. ``<log>.gt_lane_changes.parquet``: every
lane change of the ego, and of every vehicle in range at its boundary crossing, that overlaps
the log, with its start, crossing and end times. Column
meanings are documented in data_cards/synth.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tofg_data.atomic_files import atomic_output
from tofg_data.synth.recorder import PED_BASE, Recording
from tofg_data.synth.tokens import hex_tokens

LANES_SUFFIX = ".gt_lanes.parquet"
LANE_CHANGES_SUFFIX = ".gt_lane_changes.parquet"
EGO_ACTOR = 0


def sidecar_paths(db_path: Path) -> tuple[Path, Path]:
    """(lanes, lane changes) sidecar paths of a log DB."""
    stem = db_path.with_suffix("")
    return Path(f"{stem}{LANES_SUFFIX}"), Path(f"{stem}{LANE_CHANGES_SUFFIX}")


def _write_parquet(table: pa.Table, path: Path) -> None:
    with atomic_output(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def _hex_or_null(raw: np.ndarray, valid: np.ndarray) -> pa.Array:
    values = hex_tokens(raw).astype(object)
    values[~valid] = None
    return pa.array(values, pa.string())


def write_sidecars(db_path: Path, rec: Recording, lidar_us: np.ndarray, pc_tok: np.ndarray,
                   box_tok_of_row: np.ndarray, track_tok_of_row: np.ndarray, t0_us: int) -> None:
    """Write both sidecars; ``*_of_row`` arrays are aligned with the recording's box rows (which
    are the DB's lidar_box rows)."""
    n = rec.n_frames
    vehicles = np.flatnonzero((rec.lane >= 0) & (rec.actor < PED_BASE))
    ego = rec.ego
    frames = np.concatenate([rec.frame[vehicles], np.arange(n)])
    rows = np.concatenate([vehicles, np.zeros(n, np.int64)])
    is_box = np.arange(len(rows)) < len(vehicles)  # the ego's rows have no box
    lanes = pa.table({
        "lidar_pc_token": hex_tokens(pc_tok[frames]),
        "timestamp_us": lidar_us[frames],
        "lidar_box_token": _hex_or_null(box_tok_of_row[rows], is_box),
        "track_token": _hex_or_null(track_tok_of_row[rows], is_box),
        "actor_id": np.concatenate([rec.actor[vehicles], np.full(n, EGO_ACTOR)]),
        "is_ego": np.concatenate([np.zeros(len(vehicles), bool), np.ones(n, bool)]),
        "lane_id": np.concatenate([rec.lane[vehicles], ego["lane"][:n]]),
        "other_lane_id": np.concatenate([rec.other_lane[vehicles], ego["other_lane"][:n]]),
    })

    def us(t_s: np.ndarray) -> np.ndarray:
        return t0_us + np.round((t_s - rec.t_record_s) * 1e6).astype(np.int64)

    t_end = rec.t_record_s + n * rec.dt_s
    events = [lc for lc in rec.lane_changes if lc.end_s > rec.t_record_s and lc.start_s < t_end]
    start = np.array([lc.start_s for lc in events])
    crossing = np.array([lc.crossing_s for lc in events])
    end = np.array([lc.end_s for lc in events])
    actor = np.array([lc.vehicle for lc in events], dtype=np.int64)
    # the track that was in range at the crossing, if any (the tracker's id for the actor then)
    row = rec.row_of(actor, np.round((crossing - rec.t_record_s) / rec.dt_s).astype(np.int64))
    observed = (row >= 0) | (actor == EGO_ACTOR)
    events = [lc for lc, keep in zip(events, observed) if keep]
    start, crossing, end, actor, row = start[observed], crossing[observed], end[observed], actor[observed], row[observed]
    track = _hex_or_null(track_tok_of_row[np.maximum(row, 0)] if len(track_tok_of_row) else np.zeros((len(row), 8),
                         np.uint8), row >= 0)
    net = rec.sim.net
    changes = pa.table({
        "actor_id": actor,
        "is_ego": actor == EGO_ACTOR,
        "track_token_at_crossing": track,
        "from_lane_id": np.array([net.fid[lc.from_object] for lc in events], dtype=np.int64),
        "to_lane_id": np.array([net.fid[lc.to_object] for lc in events], dtype=np.int64),
        "direction": pa.array([lc.direction for lc in events], pa.string()),
        "start_us": us(start),
        "crossing_us": us(crossing),
        "end_us": us(end),
        "complete": (start >= rec.t_record_s) & (end <= t_end),
    })
    lanes_path, changes_path = sidecar_paths(db_path)
    _write_parquet(lanes, lanes_path)
    _write_parquet(changes, changes_path)
