"""Scenario anchors from ingested scenes: geometric lane changes, departures from a stop, random
frames, tagged frames.

Only logs with an ingest marker (complete logs) are read. Every anchor has the full history and
future of docs/TOFG_SPEC.md §1 inside its log; anchors without are dropped and counted.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from tofg_data.atomic_files import atomic_output
from tofg_data.mining.departures import DepartureConfig, detect_departures
from tofg_data.mining.lane_changes import LaneChangeConfig, detect_lane_changes
from tofg_data.scenes.scene_map import SceneMap
from tofg_data.nuplan.vehicle import EGO_REAR_AXLE_TO_CENTER_M

LANE_CHANGE, DEPARTURE, RANDOM, TAG_PREFIX = "lane-change", "departure", "random", "tag:"
EVENT_KINDS = (LANE_CHANGE, DEPARTURE)  # kinds anchored on events, several anchors stepping back from each
EGO = "ego"
FRAME_TOLERANCE_US = 25_000  # history frames are the nearest lidar frame (docs/TOFG_SPEC.md §1)
SCENARIO_COLUMNS = {
    "log": pl.Utf8, "location": pl.Utf8, "kind": pl.Utf8, "anchor_token": pl.Utf8, "anchor_timestamp_us": pl.Int64,
    "window_start_us": pl.Int64, "window_end_us": pl.Int64, "actor": pl.Utf8, "direction": pl.Utf8,
    "start_us": pl.Int64, "crossing_us": pl.Int64, "end_us": pl.Int64, "from_lane_id": pl.Int64,
    "to_lane_id": pl.Int64, "confidence": pl.Float64,
}


@dataclass(frozen=True)
class MineConfig:
    """One mining run; horizons default to docs/TOFG_SPEC.md §1 (1.5 s history, 6 s future)."""

    kind: str = LANE_CHANGE
    actors: str = EGO  # "ego" or "all" (every tracked vehicle)
    history_s: float = 1.5
    future_s: float = 6.0
    # the first anchor relative to the event (a lane change's crossing, a departure): the future holds it
    anchor_offset_s: float = -1.0
    # anchors per event, at anchor_offset_s, anchor_offset_s - anchor_spacing_s, ... (nuPlan's
    # scenarios are per frame: several frames of one change are several scenarios); of a
    # departure, only those inside its stop (the ego still standing)
    anchors_per_change: int = 1
    anchor_spacing_s: float = 0.5
    spacing_s: float = 1.0  # random anchors: minimum spacing within a log
    count: int | None = None  # random anchors: how many in all (None: every spaced anchor)
    seed: int = 0
    lane_change: LaneChangeConfig = field(default_factory=LaneChangeConfig)
    departure: DepartureConfig = field(default_factory=DepartureConfig)

    def __post_init__(self) -> None:
        if self.kind not in (*EVENT_KINDS, RANDOM) and not (self.kind.startswith(TAG_PREFIX) and len(self.kind) > 4):
            raise ValueError(f"--kind must be lane-change, departure, random or tag:<type>, got {self.kind!r}")
        if self.kind == DEPARTURE and self.actors != EGO:
            raise ValueError("--kind departure mines the ego's departures only (--actors ego)")
        if self.actors not in (EGO, "all"):
            raise ValueError(f"--actors must be ego or all, got {self.actors!r}")
        # the ranges of tofg-data mine's flags: an anchor time is counted in frames of a log, and
        # anchors_per_change rows are made per change (10^9 was a MemoryError)
        for name, low, high in (("history_s", 0, 60), ("future_s", 0, 60), ("anchor_offset_s", -60, 60),
                                ("anchor_spacing_s", 0.05, 60), ("spacing_s", 0.05, 86_400)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and low <= value <= high):  # NaN fails too
                raise ValueError(f"--{name.replace('_', '-')} must be in [{low}, {high}], got {value!r}")
        for name, value, high in (("anchors-per-change", self.anchors_per_change, 1000),
                                  ("count", 1 if self.count is None else self.count, 10**9)):
            if not (isinstance(value, int) and 1 <= value <= high):
                raise ValueError(f"--{name} must be an int in [1, {high}], got {value!r}")


@dataclass
class MineResult:
    scenarios: pl.DataFrame
    dropped: int  # anchors without full history and future
    tag_agreement: dict[str, float] | None  # mined ego lane changes vs changing_lane tags


def write_scenarios(scenarios: pl.DataFrame, path: Path) -> None:
    """The scenario table as zstd Parquet, atomically."""
    with atomic_output(Path(path)) as tmp:
        scenarios.write_parquet(tmp, compression="zstd")


def complete_logs(scenes: Path) -> list[tuple[str, str]]:
    """(log, location) of every log ingest finished, sorted."""
    markers = sorted((Path(scenes) / "_logs").glob("*.json"))
    out = []
    for path in markers:
        if path.name.startswith("map."):
            continue
        data = json.loads(path.read_text(encoding="utf-8"))
        out.append((data["log"], data["location"]))
    if not out:
        raise FileNotFoundError(f"{scenes}: no ingested logs (no _logs/<log>.json markers); run tofg-data ingest")
    return out


def _read(scenes: Path, table: str, location: str, log: str, columns: list[str]) -> pl.DataFrame:
    path = Path(scenes) / table / f"location={location}" / f"log={log}" / "part-0.parquet"
    try:
        return pl.read_parquet(path, columns=columns)
    except (OSError, pl.exceptions.ColumnNotFoundError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def _anchor_rows(log: str, location: str, kind: str, frames: pl.DataFrame, anchor_us: np.ndarray,
                 config: MineConfig) -> tuple[pl.DataFrame, np.ndarray]:
    """Anchors snapped to the nearest frame, with their windows; the mask of those kept."""
    t = frames["timestamp_us"].to_numpy()
    tokens = frames["token"].to_numpy()
    k = np.clip(np.searchsorted(t, anchor_us), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(anchor_us), int)
    if len(t) > 1:
        k -= (anchor_us - t[k - 1]) < (t[k] - anchor_us)
    at = t[k]
    start = at - int(config.history_s * 1e6)
    end = at + int(config.future_s * 1e6)
    keep = (start >= t[0] - FRAME_TOLERANCE_US) & (end <= t[-1]) if len(t) else np.zeros(0, bool)
    rows = pl.DataFrame({
        "log": [log] * len(k), "location": [location] * len(k), "kind": [kind] * len(k),
        "anchor_token": tokens[k], "anchor_timestamp_us": at, "window_start_us": start, "window_end_us": end,
    })
    return rows, keep


def _lane_change_scenarios(scenes: Path, log: str, location: str, m: SceneMap, config: MineConfig) -> list[dict]:
    frames = _read(scenes, "frames", location, log, ["token", "timestamp_us", "x", "y", "yaw"])
    actors: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    yaw = frames["yaw"].to_numpy()
    actors.append((EGO, frames["timestamp_us"].to_numpy(),
                   frames["x"].to_numpy() + EGO_REAR_AXLE_TO_CENTER_M * np.cos(yaw),
                   frames["y"].to_numpy() + EGO_REAR_AXLE_TO_CENTER_M * np.sin(yaw), yaw))
    if config.actors == "all":
        boxes = _read(scenes, "boxes", location, log, ["track_token", "timestamp_us", "category", "x", "y", "yaw"]) \
            .filter(pl.col("category") == "vehicle").sort(["track_token", "timestamp_us"])
        for (track,), g in boxes.group_by("track_token", maintain_order=True):
            actors.append((track, g["timestamp_us"].to_numpy(), g["x"].to_numpy(), g["y"].to_numpy(),
                           g["yaw"].to_numpy()))
    out = []
    for actor, t, x, y, h in actors:
        for e in detect_lane_changes(m, t, x, y, h, config.lane_change):
            out.append({"actor": actor, "direction": e.direction, "start_us": e.start_us, "crossing_us": e.crossing_us,
                        "end_us": e.end_us, "from_lane_id": e.from_lane_id, "to_lane_id": e.to_lane_id,
                        "confidence": e.confidence})
    return out


def _departure_scenarios(log: str, location: str, frames: pl.DataFrame,
                         config: MineConfig) -> tuple[pl.DataFrame, np.ndarray]:
    """The anchors of the ego's departures in ``frames`` (token, timestamp_us, vx, vy) that lie
    inside their stop, with the event's times, and the mask of those with a full horizon."""
    t = frames["timestamp_us"].to_numpy()
    events = detect_departures(t, np.hypot(frames["vx"].to_numpy(), frames["vy"].to_numpy()), config.departure)
    ev = pl.DataFrame({"actor": [EGO] * len(events), "start_us": [e.stop_us for e in events],
                       "end_us": [e.departure_us for e in events]}, schema={"actor": pl.Utf8, "start_us": pl.Int64,
                                                                            "end_us": pl.Int64})
    ev = ev.join(pl.DataFrame({"offset_us": _offsets_us(config)}), how="cross")
    anchors, keep = _anchor_rows(log, location, DEPARTURE, frames, ev["end_us"].to_numpy() + ev["offset_us"].to_numpy(),
                                 config)
    at = anchors["anchor_timestamp_us"].to_numpy()
    standing = (at >= ev["start_us"].to_numpy()) & (at < ev["end_us"].to_numpy())
    rows = pl.concat([anchors, ev.drop("offset_us")], how="horizontal")
    return rows.filter(pl.Series(standing)), keep[standing]


def _offsets_us(config: MineConfig) -> np.ndarray:
    """The anchors' offsets from their event: anchor_offset_s, then back by anchor_spacing_s."""
    return np.round((config.anchor_offset_s - config.anchor_spacing_s * np.arange(config.anchors_per_change))
                    * 1e6).astype(np.int64)


def _first_change_per_anchor(rows: pl.DataFrame, keep: np.ndarray) -> tuple[pl.DataFrame, np.ndarray]:
    """``rows`` with one row per (anchor frame, actor) among those kept (dropped rows stay, still
    counted as dropped): of several, the one whose crossing is the soonest at or after the anchor,
    else the latest before it."""
    if rows.height <= 1:
        return rows, keep
    ahead = rows["crossing_us"] - rows["anchor_timestamp_us"]
    order = pl.DataFrame({"i": np.arange(rows.height), "token": rows["anchor_token"], "actor": rows["actor"],
                          "behind": ahead < 0, "gap": ahead.abs(), "keep": keep})
    first = order.filter(pl.col("keep")).sort(["behind", "gap", "i"]).unique(["token", "actor"], keep="first")
    chosen = np.zeros(rows.height, bool)
    chosen[first["i"].to_numpy()] = True
    chosen |= ~keep
    return rows.filter(pl.Series(chosen)), keep[chosen]


def _spaced(t: np.ndarray, spacing_us: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of frames picked in random order, each at least ``spacing_us`` from all before."""
    picked: list[int] = []
    taken = np.zeros(0, dtype=np.int64)
    for i in rng.permutation(len(t)):
        pos = np.searchsorted(taken, t[i])
        if (pos == 0 or t[i] - taken[pos - 1] >= spacing_us) and (pos == len(taken) or taken[pos] - t[i] >= spacing_us):
            taken = np.insert(taken, pos, t[i])
            picked.append(int(i))
    return np.sort(np.array(picked, dtype=np.int64))


def mine(scenes: Path, config: MineConfig = MineConfig()) -> MineResult:
    """Anchors of ``config.kind`` over every complete log in ``scenes``."""
    scenes = Path(scenes)
    maps: dict[str, SceneMap] = {}
    parts: list[pl.DataFrame] = []
    dropped = 0
    agree_events = agree_hits = tag_runs = tag_hits = 0
    tag_types: set[str] = set()
    columns = ["token", "timestamp_us"] + (["vx", "vy"] if config.kind == DEPARTURE else [])
    for log, location in complete_logs(scenes):
        frames = _read(scenes, "frames", location, log, columns)
        if not frames.height:  # a log without lidar frames (ingest keeps it) has no anchor of any kind
            continue
        if config.kind == LANE_CHANGE:
            m = maps.setdefault(location, SceneMap.read(scenes, location))
            events = _lane_change_scenarios(scenes, log, location, m, config)
            if not events:
                continue
            ev = pl.DataFrame(events)
            ev = ev.join(pl.DataFrame({"offset_us": _offsets_us(config)}), how="cross")
            anchors, keep = _anchor_rows(log, location, LANE_CHANGE, frames,
                                         ev["crossing_us"].to_numpy() + ev["offset_us"].to_numpy(), config)
            rows = pl.concat([anchors, ev.drop("offset_us")], how="horizontal")
            # two changes of one actor close together can snap an anchor of each to one frame: keep
            # the anchor of the change that crosses first after it
            rows, keep = _first_change_per_anchor(rows, keep)
            if config.actors == EGO:
                tags = _read(scenes, "tags", location, log, ["timestamp_us", "type"]).filter(
                    pl.col("type") == "changing_lane")["timestamp_us"].to_numpy()
                if len(tags):
                    a, b, c, d = _tag_agreement(ev, tags, frames["timestamp_us"].to_numpy())
                    agree_events, agree_hits, tag_runs, tag_hits = agree_events + a, agree_hits + b, tag_runs + c, tag_hits + d
        elif config.kind == DEPARTURE:
            rows, keep = _departure_scenarios(log, location, frames, config)
        else:
            t = frames["timestamp_us"].to_numpy()
            if config.kind == RANDOM:
                # per log, so a log's anchors do not change when other logs are added
                log_key = int.from_bytes(hashlib.blake2b(log.encode(), digest_size=8).digest(), "little")
                rng = np.random.default_rng([config.seed, log_key])
                horizon = (t - int(config.history_s * 1e6) >= t[0] - FRAME_TOLERANCE_US) & \
                    (t + int(config.future_s * 1e6) <= t[-1])
                idx = np.flatnonzero(horizon)
                anchor_us = t[idx[_spaced(t[idx], int(config.spacing_s * 1e6), rng)]]
            else:
                tags = _read(scenes, "tags", location, log, ["timestamp_us", "type"])
                tag_types.update(tags["type"].unique().to_list())
                anchor_us = np.unique(tags.filter(pl.col("type") == config.kind[len(TAG_PREFIX):])["timestamp_us"]
                                      .to_numpy())
            rows, keep = _anchor_rows(log, location, config.kind, frames, anchor_us, config)
        dropped += int((~keep).sum())
        parts.append(rows.filter(pl.Series(keep)))
    wanted = config.kind[len(TAG_PREFIX):]
    if config.kind.startswith(TAG_PREFIX) and wanted not in tag_types:  # a typo, not a tag that is rare
        raise ValueError(f"{scenes}: no log has a tag of type {wanted!r} (types there: "
                         f"{', '.join(sorted(tag_types)) or 'none'})")
    scenarios = _as_scenarios(pl.concat(parts, how="diagonal") if parts else pl.DataFrame())
    if config.kind == RANDOM and config.count is not None and scenarios.height > config.count:
        pick = np.sort(np.random.default_rng(config.seed).choice(scenarios.height, config.count, replace=False))
        scenarios = scenarios[pick]
    agreement = None
    if agree_events or tag_runs:
        agreement = {"mined_with_tag": agree_hits / max(agree_events, 1), "tag_runs_mined": tag_hits / max(tag_runs, 1)}
    return MineResult(scenarios, dropped, agreement)


def _as_scenarios(df: pl.DataFrame) -> pl.DataFrame:
    """Every scenario column in order (NULL where a kind has no such field), sorted."""
    cols = [pl.col(c).cast(t) if c in df.columns else pl.lit(None, dtype=t).alias(c) for c, t in SCENARIO_COLUMNS.items()]
    if not df.height:
        return pl.DataFrame(schema=SCENARIO_COLUMNS)
    return df.select(cols).sort(["log", "anchor_timestamp_us", "actor"])


def _tag_agreement(events: pl.DataFrame, tag_us: np.ndarray, frame_us: np.ndarray) -> tuple[int, int, int, int]:
    """(ego events, those with a changing_lane tag inside them, tag runs, runs inside an event)."""
    ego = events.filter(pl.col("actor") == EGO)
    starts, ends = ego["start_us"].to_numpy(), ego["end_us"].to_numpy()
    tag_us = np.sort(tag_us)
    hits = sum(bool(((tag_us >= s) & (tag_us <= e)).any()) for s, e in zip(starts, ends))
    # runs: tag frames on consecutive lidar frames
    k = np.searchsorted(frame_us, tag_us)
    run_start = np.concatenate([[True], np.diff(k) > 1])
    runs = tag_us[run_start]
    run_hits = sum(bool(((runs_ >= starts - 500_000) & (runs_ <= ends)).any()) for runs_ in runs)
    return len(starts), hits, len(runs), run_hits
