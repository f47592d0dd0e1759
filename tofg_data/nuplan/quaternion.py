"""Heading from nuPlan's (qw, qx, qy, qz) pose quaternions, and back, vectorised."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def yaw_from_quaternion(qw: ArrayLike, qx: ArrayLike, qy: ArrayLike, qz: ArrayLike) -> np.ndarray:
    """Heading in radians, in [-pi, pi), counter-clockwise from +x, of each quaternion.

    This is the devkit's ``Quaternion(qw, qx, qy, qz).yaw_pitch_roll[0]`` (pyquaternion), which
    normalises first and then takes ``atan2(2 (qw qz - qx qy), 1 - 2 (qy^2 + qz^2))``. Written in the
    scale-free form ``atan2(2 (qw qz - qx qy), qw^2 + qx^2 - qy^2 - qz^2)``, which equals it for any
    non-zero norm without dividing. For a pure rotation about z (qx = qy = 0) the sign of the
    ``qx qy`` term is immaterial; with roll and pitch it follows pyquaternion so that headings agree
    with the devkit's ``EgoState``. A zero quaternion gives 0; callers validate norms.
    """
    w, x, y, z = (np.asarray(q, dtype=np.float64) for q in (qw, qx, qy, qz))
    yaw = np.arctan2(2.0 * (w * z - x * y), w * w + x * x - y * y - z * z)
    return wrap_angle(yaw)


def quaternion_from_yaw(yaw: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unit quaternions (qw, qx, qy, qz) of rotations by ``yaw`` radians about +z."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.cos(half), zero, zero.copy(), np.sin(half)


def wrap_angle(angle: ArrayLike) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    wrapped = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    # mod can round to exactly +pi; and in-range values pass unchanged (a + pi - pi is inexact)
    wrapped = np.where(wrapped >= np.pi, wrapped - 2.0 * np.pi, wrapped)
    return np.where((a >= -np.pi) & (a < np.pi), a, wrapped)
