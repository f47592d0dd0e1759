"""Small vectorised polyline helpers shared by the city builder and the traffic simulator."""

from __future__ import annotations

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of an (n, 2) polyline, starting at 0."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, step_m: float) -> np.ndarray:
    """The polyline resampled at (close to) uniform arc length, keeping both end points."""
    cum = arc_length(points)
    n = max(1, int(round(cum[-1] / step_m)))
    s = np.linspace(0.0, cum[-1], n + 1)
    return np.column_stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])])


def trim(points: np.ndarray, start_m: float, end_m: float) -> np.ndarray:
    """The part of the polyline between arc lengths ``start_m`` and ``length - end_m``."""
    cum = arc_length(points)
    s = np.linspace(start_m, cum[-1] - end_m, 400)
    return np.column_stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])])


def left_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals pointing left of the direction of travel, averaged at interior vertices."""
    d = np.diff(points, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.empty_like(points)
    t[0], t[-1] = d[0], d[-1]
    t[1:-1] = d[:-1] + d[1:]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.column_stack([-t[:, 1], t[:, 0]])


def offset(points: np.ndarray, normals: np.ndarray, left_m: float | np.ndarray) -> np.ndarray:
    """The polyline moved ``left_m`` metres to the left (negative: right)."""
    return points + normals * np.asarray(left_m, dtype=float)[..., None]


def headings(points: np.ndarray) -> np.ndarray:
    """Heading of each segment of the polyline (radians, counter-clockwise from +x)."""
    d = np.diff(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def cubic_bezier(p0, p1, p2, p3, n: int) -> np.ndarray:
    """``n`` points of the cubic Bezier curve with control points p0..p3."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    u = 1.0 - t
    return u**3 * p0 + 3 * u**2 * t * p1 + 3 * u * t**2 * p2 + t**3 * p3
