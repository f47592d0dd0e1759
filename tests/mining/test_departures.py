"""Departures from a stop (``detect_departures``) on speed profiles whose stops are known by construction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_data.mining.departures import Departure, DepartureConfig, detect_departures

FRAME_US = 50_000  # 20 Hz, as nuPlan's lidar frames


def _profile(segments: list[tuple[int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps and speeds of consecutive segments of (frames, speed)."""
    speed = np.concatenate([np.full(n, v) for n, v in segments])
    return 1_000_000 + FRAME_US * np.arange(len(speed)), speed


def test_a_stop_and_the_frame_that_ends_it():
    # moving 2 s, standing 3 s, then 0.5 m/s exactly: the threshold counts as moving
    t, v = _profile([(40, 5.0), (60, 0.0), (40, 0.5)])
    assert detect_departures(t, v) == [Departure(stop_us=t[40], departure_us=t[100])]


def test_short_dips_and_a_stop_the_log_ends_in_are_not_departures():
    # a 0.5 s dip below the threshold (a slow roll), then a stop the log ends in
    t, v = _profile([(40, 5.0), (10, 0.3), (40, 5.0), (80, 0.0)])
    assert detect_departures(t, v) == []
    # the same dip counts once the stop may be that short
    assert detect_departures(t, v, DepartureConfig(min_standing_s=0.5)) == [Departure(t[40], t[50])]


def test_a_log_that_starts_standing_departs_from_its_first_frame():
    t, v = _profile([(30, 0.0), (30, 3.0)])
    assert detect_departures(t, v) == [Departure(t[0], t[30])]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 80), st.booleans()), min_size=1, max_size=12),
       st.floats(0.05, 3.0))
def test_departures_are_the_long_stops_followed_by_motion(segments, min_standing_s):
    # alternate standing (0.1 m/s) and moving (4 m/s) segments; merge neighbours of one kind
    merged: list[list] = []
    for frames, standing in segments:
        if merged and merged[-1][1] == standing:
            merged[-1][0] += frames
        else:
            merged.append([frames, standing])
    t, v = _profile([(n, 0.1 if s else 4.0) for n, s in merged])
    starts = np.cumsum([0] + [n for n, _ in merged])
    expected = [Departure(int(t[starts[i]]), int(t[starts[i + 1]])) for i, (n, s) in enumerate(merged)
                if s and i + 1 < len(merged) and n * FRAME_US >= round(min_standing_s * 1e6)]
    assert detect_departures(t, v, DepartureConfig(min_standing_s=min_standing_s)) == expected


def test_bad_input_is_refused():
    t, v = _profile([(10, 0.0), (10, 2.0)])
    with pytest.raises(ValueError, match="one length"):
        detect_departures(t, v[:-1])
    with pytest.raises(ValueError, match="increase strictly"):
        detect_departures(t[::-1], v)
    with pytest.raises(ValueError, match="finite"):
        detect_departures(t, np.where(np.arange(20) == 3, np.nan, v))
    for bad in (0.0, -1.0, float("nan"), 11.0):
        with pytest.raises(ValueError, match="standing_mps"):
            DepartureConfig(standing_mps=bad)
    with pytest.raises(ValueError, match="min_standing_s"):
        DepartureConfig(min_standing_s=0)
