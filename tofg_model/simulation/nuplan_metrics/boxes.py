"""Oriented boxes as corner arrays and shapely polygons, built in bulk."""

from __future__ import annotations

import numpy as np
import shapely

from tofg_data.nuplan.vehicle import EGO_LENGTH_M, EGO_REAR_AXLE_TO_CENTER_M, EGO_WIDTH_M

# corner order of the devkit's OrientedBox.all_corners(): front left, rear left, rear right, front right
_CORNER_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def box_corners(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, length_m: np.ndarray | float,
                width_m: np.ndarray | float) -> np.ndarray:
    """(N, 4, 2) corners FL, RL, RR, FR of boxes centred at (x, y) heading ``yaw``."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, yaw)))
    half = np.stack(np.broadcast_arrays(np.asarray(length_m, dtype=np.float64) / 2,
                                        np.asarray(width_m, dtype=np.float64) / 2), axis=-1)
    local = _CORNER_SIGNS * half[..., None, :]  # (N, 4, 2) in the box frame
    cos, sin = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    return np.stack([x[..., None] + cos * local[..., 0] - sin * local[..., 1],
                     y[..., None] + sin * local[..., 0] + cos * local[..., 1]], axis=-1)


def ego_corners(center_xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(S, 4, 2) corners of the ego box (EGO_LENGTH_M x EGO_WIDTH_M) about its centre."""
    return box_corners(center_xy[:, 0], center_xy[:, 1], yaw, EGO_LENGTH_M, EGO_WIDTH_M)


def polygons(corners: np.ndarray) -> np.ndarray:
    """Shapely polygons of (N, 4, 2) corner arrays."""
    return shapely.polygons(np.concatenate([corners, corners[:, :1]], axis=1))


def ego_corners_at(x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(S, 4, 2) corners of the ego box at rear-axle poses (the centre lies
    EGO_REAR_AXLE_TO_CENTER_M ahead)."""
    x, y, yaw = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, yaw))
    center = np.column_stack([x + EGO_REAR_AXLE_TO_CENTER_M * np.cos(yaw), y + EGO_REAR_AXLE_TO_CENTER_M * np.sin(yaw)])
    return ego_corners(center, yaw)
