"""Fixed-time signal plans: the light of every lane connector at any time, vectorised."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.synth.city import City

YELLOW_S = 3.0
ALL_RED_S = 2.0
GREEN, YELLOW, RED, NO_SIGNAL = 0, 1, 2, 3  # the devkit's TrafficLightStatusType order
STATUS_TEXT = ("green", "yellow", "red", "unknown")


MAX_GREENS = 2  # a turn across traffic is green in its axis phase (yielding) and its own phase


@dataclass
class SignalPlan:
    """Per connector (indexed like Network objects): where its greens sit in its cycle.

    A connector has up to MAX_GREENS green windows per cycle (consecutive phases); unused windows
    have zero length.
    """

    signalised: np.ndarray  # (M,) bool
    cycle_s: np.ndarray  # (M,)
    green_start_s: np.ndarray  # (M, MAX_GREENS)
    green_s: np.ndarray  # (M, MAX_GREENS)
    offset_s: np.ndarray  # (M,)

    def status(self, t_s: float) -> np.ndarray:
        """Status code of every object at time ``t_s`` (NO_SIGNAL where not signalised)."""
        u = np.mod(t_s + self.offset_s[:, None] - self.green_start_s, self.cycle_s[:, None])
        green = (u < self.green_s).any(axis=1)
        # yellow follows the end of the last window of a run of consecutive windows
        end = self.green_start_s + self.green_s
        last = np.argmax(np.where(self.green_s > 0, end, -1.0), axis=1)
        rows = np.arange(len(u))
        u_last = u[rows, last]
        g_last = self.green_s[rows, last]
        yellow = ~green & (u_last >= g_last) & (u_last < g_last + YELLOW_S)
        out = np.where(green, GREEN, np.where(yellow, YELLOW, RED))
        return np.where(self.signalised, out, NO_SIGNAL)


def build_signal_plan(city: City, object_fids: np.ndarray) -> SignalPlan:
    """Signal timing for each object in ``object_fids`` order (lanes get NO_SIGNAL)."""
    n = len(object_fids)
    plan = SignalPlan(np.zeros(n, bool), np.ones(n), np.zeros((n, MAX_GREENS)), np.zeros((n, MAX_GREENS)),
                      np.zeros(n))
    used = np.zeros(n, dtype=np.int64)
    for inter in city.intersections.values():
        if not inter.phases:
            continue
        cycle = sum(g + YELLOW_S + ALL_RED_S for g in inter.green_s)
        start = 0.0
        for phase, green in zip(inter.phases, inter.green_s):
            k = np.searchsorted(object_fids, phase)
            slot = used[k]
            if slot.max() >= MAX_GREENS:
                raise ValueError(f"intersection {inter.fid}: a connector is green in more than {MAX_GREENS} phases")
            if (slot > 0).any():  # a second window extends the first: no yellow or all-red between
                prev = slot > 0
                plan.green_s[k[prev], 0] += YELLOW_S + ALL_RED_S
            plan.signalised[k] = True
            plan.cycle_s[k] = cycle
            plan.green_start_s[k, slot] = start
            plan.green_s[k, slot] = green
            plan.offset_s[k] = inter.offset_s
            used[k] += 1
            start += green + YELLOW_S + ALL_RED_S
    return plan
