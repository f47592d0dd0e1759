"""Departures from a stop, mined from the ego's logged speed: the moments a standing ego drives off.

A planner that cannot tell a stop it should hold from one it should leave never starts again in
closed loop (results/cpu/DISCUSSION.md). Random anchors hold few such moments: the ego waits
seconds at a light or in a queue, and leaves in one. So they are mined as lane changes are, with
several anchors stepping back from the event, each with the ego still standing.

A **stop** is a run of frames slower than ``standing_mps`` lasting at least ``min_standing_s``
(shorter runs are a slow roll, or speed noise around the threshold); its **departure** is the first
frame after it at or above ``standing_mps``. A stop the log ends in has no departure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepartureConfig:
    """What counts as a stop and its end. ``standing_mps`` is also where ``tofg-model breakdown``
    and ``simulate.md`` call an ego standing, so that their groups mean these stops."""

    standing_mps: float = 0.5
    min_standing_s: float = 1.0

    def __post_init__(self) -> None:
        for name, high in (("standing_mps", 10.0), ("min_standing_s", 600.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value <= high):  # NaN fails too
                raise ValueError(f"DepartureConfig.{name} must be in (0, {high:g}], got {value!r}")


@dataclass(frozen=True)
class Departure:
    """One stop and the frame that ends it."""

    stop_us: int  # the stop's first frame
    departure_us: int  # the first frame after it at or above standing_mps


def detect_departures(timestamp_us: np.ndarray, speed_mps: np.ndarray,
                      config: DepartureConfig = DepartureConfig()) -> list[Departure]:
    """The departures of one log's frames (timestamps ascending, speeds (T,)), in time order."""
    t = np.asarray(timestamp_us, dtype=np.int64)
    speed = np.asarray(speed_mps, dtype=np.float64)
    if t.shape != speed.shape or t.ndim != 1:
        raise ValueError(f"timestamps {t.shape} and speeds {speed.shape} must be two arrays of one length")
    if len(t) > 1 and (np.diff(t) <= 0).any():
        raise ValueError("frame timestamps must increase strictly")
    if not np.isfinite(speed).all():
        raise ValueError("frame speeds must be finite")
    standing = (speed < config.standing_mps).astype(np.int8)
    change = np.diff(np.concatenate([[0], standing, [0]]))
    starts, ends = np.flatnonzero(change == 1), np.flatnonzero(change == -1)  # ends: first frame moving again
    left = ends < len(t)  # a stop the log ends in is not left
    starts, ends = starts[left], ends[left]
    long_enough = t[ends] - t[starts] >= round(config.min_standing_s * 1e6)
    return [Departure(int(t[s]), int(t[e])) for s, e in zip(starts[long_enough], ends[long_enough])]
