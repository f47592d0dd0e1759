"""The expert's label at a state a planner reached (DAgger's relabelling, ``dagger.py``): where the
logged ego (the expert) would have the simulated ego go from there, as the 12 target poses a
sample holds (x, y, yaw every 0.5 s, in the simulated ego's frame).

The simulated ego is placed on the expert's path, a polyline of the log's pose stream: its
station s_e (arc length along the path) and signed lateral offset d0 (left > 0) at the replan t.
Then, at each future time t + tau:
- **along the path** it follows the expert's schedule s_x(t + tau) from where it is: behind the
  expert (s_e < s_x(t)) it drives the expert's distances from its own station, s_e + s_x(t + tau)
  - s_x(t); ahead of the expert it holds its station until the expert's schedule passes it,
  max(s_e, s_x(t + tau)). So an ego that crept towards a car the expert waited behind is told to
  stay, and one that fell behind is told to drive on as the expert drove, never to reverse.
- **across the path** the offset recovers over the distance covered, d0 (1 - smoothstep(u)) with
  u the distance covered over ``recovery_m`` (the larger of ``min_recovery_m`` and what the
  expert covers in ``recovery_s``): ChauffeurNet's recovery target (tofg_data/tofg/perturbation.py
  builds the same kind on the logged drive), measured in distance so that an ego at a standstill
  is never told to slide sideways.
- **the heading** is the path's plus the recovery's slope, atan(d'(s)); over the first metre of
  motion it turns from the ego's own heading to that (a standing ego is not turned on the spot).

A state farther than ``max_offset_m`` from the path, or heading more than ``max_heading_rad`` away
from it, is not relabelled (``None``): the way back is no longer the expert's path (a wrong turn,
a car in another lane).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofg_data.nuplan.quaternion import wrap_angle
from tofg_data.scenes.scene_log import SceneLog
from tofg_data.tofg.geometry import to_frame

EXTEND_M = 50.0  # the path goes on straight this far past the poses at both ends
MIN_STEP_M = 1e-3  # pose-stream points closer than this to the last kept one add nothing to the path
TURN_IN_M = 1.0  # the distance over which the target's heading turns from the ego's to the path's


@dataclass(frozen=True)
class RelabelConfig:
    """How far a state may be from the expert's path and still be relabelled, and how its target
    recovers onto the path."""

    max_offset_m: float = 3.0  # most of a lane: farther, the ego is in another one
    max_heading_rad: float = 0.7854  # 45 degrees
    recovery_s: float = 3.0  # as perturbation.py's recovery: gone half-way through the 6 s future
    min_recovery_m: float = 5.0

    def __post_init__(self) -> None:
        for name, high in (("max_offset_m", 20.0), ("max_heading_rad", np.pi), ("recovery_s", 60.0),
                           ("min_recovery_m", 1000.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value <= high):
                raise ValueError(f"RelabelConfig.{name} must be in (0, {high:g}], got {value!r}")


@dataclass(frozen=True, eq=False)
class ExpertPath:
    """The logged ego's path: points (P,) at increasing stations ``s_m`` with the logged heading,
    and the expert's station at each pose time (``time_us``, ``station_m``)."""

    s_m: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray  # unwrapped along the path
    time_us: np.ndarray
    station_m: np.ndarray

    @classmethod
    def of_log(cls, log: SceneLog, start_us: int, end_us: int) -> ExpertPath:
        """The path of the pose stream from ``start_us`` to ``end_us`` (inclusive), extended
        ``EXTEND_M`` straight on at both ends; ValueError if no pose lies in that window."""
        t = log.pose_timestamp_us
        keep = (t >= start_us) & (t <= end_us)
        if not keep.any():
            raise ValueError(f"log {log.log}: no ego pose between {start_us} and {end_us} us")
        x, y, yaw = log.pose_x[keep], log.pose_y[keep], np.unwrap(log.pose_yaw[keep])
        station = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        # a point per millimetre of path at most (np.interp needs increasing stations); the first stays
        kept = np.concatenate([[True], np.diff(np.floor(station / MIN_STEP_M)) > 0])
        px, py, pyaw, ps = x[kept], y[kept], yaw[kept], station[kept]
        head = (px[0] - EXTEND_M * np.cos(pyaw[0]), py[0] - EXTEND_M * np.sin(pyaw[0]))
        tail = (px[-1] + EXTEND_M * np.cos(pyaw[-1]), py[-1] + EXTEND_M * np.sin(pyaw[-1]))
        return cls(s_m=np.concatenate([[-EXTEND_M], ps, [ps[-1] + EXTEND_M]]),
                   x=np.concatenate([[head[0]], px, [tail[0]]]), y=np.concatenate([[head[1]], py, [tail[1]]]),
                   yaw=np.concatenate([[pyaw[0]], pyaw, [pyaw[-1]]]), time_us=t[keep], station_m=station)

    def expert_station_m(self, time_us: np.ndarray) -> np.ndarray:
        """Where along its path the expert is at ``time_us`` (held at the window's ends)."""
        return np.interp(time_us, self.time_us, self.station_m)

    def pose_at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y and heading at stations ``s_m`` (within the extended path)."""
        return np.interp(s_m, self.s_m, self.x), np.interp(s_m, self.s_m, self.y), np.interp(s_m, self.s_m, self.yaw)

    def project(self, x: float, y: float) -> tuple[float, float]:
        """(station, signed lateral offset, left > 0) of the point on the path nearest (x, y)."""
        ax, ay = self.x[:-1], self.y[:-1]
        dx, dy = np.diff(self.x), np.diff(self.y)
        length2 = np.maximum(dx * dx + dy * dy, 1e-12)
        u = np.clip(((x - ax) * dx + (y - ay) * dy) / length2, 0.0, 1.0)
        gap2 = (ax + u * dx - x) ** 2 + (ay + u * dy - y) ** 2
        i = int(np.argmin(gap2))
        station = self.s_m[i] + u[i] * (self.s_m[i + 1] - self.s_m[i])
        side = np.sign(dx[i] * (y - ay[i]) - dy[i] * (x - ax[i]))
        return float(station), float(side * np.sqrt(gap2[i]))


def relabelled_target(path: ExpertPath, time_us: int, x: float, y: float, yaw: float, future_step_s: float,
                      future_steps: int, config: RelabelConfig) -> np.ndarray | None:
    """(future_steps, 3) float32: the expert's label (module docstring) for the ego at ``x, y, yaw``
    at ``time_us``, in the ego's frame there; None if the state is too far from the path."""
    s_e, d0 = path.project(x, y)
    _, _, heading_e = path.pose_at(np.array([s_e]))
    heading_error = float(wrap_angle(yaw - heading_e[0]))
    if abs(d0) > config.max_offset_m or abs(heading_error) > config.max_heading_rad:
        return None
    times = time_us + np.round(np.arange(1, future_steps + 1) * future_step_s * 1e6)
    s_now = float(path.expert_station_m(np.array([time_us]))[0])
    s_x = path.expert_station_m(times)
    s = np.maximum(s_e, s_x + min(0.0, s_e - s_now))
    covered = s - s_e
    horizon_s = future_steps * future_step_s
    recovery_m = max(config.min_recovery_m, (s_x[-1] - s_now) / horizon_s * config.recovery_s)
    u = np.clip(covered / recovery_m, 0.0, 1.0)
    d = d0 * (1.0 - u * u * (3.0 - 2.0 * u))
    slope = -d0 * 6.0 * u * (1.0 - u) / recovery_m  # dd/ds
    px, py, heading = path.pose_at(s)
    gx, gy = px - d * np.sin(heading), py + d * np.cos(heading)
    w = np.clip(covered / TURN_IN_M, 0.0, 1.0)
    target_yaw = yaw + w * wrap_angle(heading + np.arctan(slope) - yaw)
    lx, ly = to_frame(gx, gy, x, y, yaw)
    return np.stack([lx, ly, wrap_angle(target_yaw - yaw)], axis=1).astype(np.float32)
