"""Time-parametrised references: a polyline path becomes positions and velocities at the control rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    """positions_m, velocities_mps: (T, 3) samples every dt_s, world frame; the last sample is the goal, at rest."""

    positions_m: np.ndarray
    velocities_mps: np.ndarray
    dt_s: float

    @property
    def goal_m(self) -> np.ndarray:
        return self.positions_m[-1]

    @property
    def duration_s(self) -> float:
        return (len(self.positions_m) - 1) * self.dt_s


def trapezoid_progress(length_m: float, max_speed_mps: float, max_accel_mps2: float, dt_s: float):
    """Arc length s(t) and speed s'(t) sampled every dt_s of a rest-to-rest trapezoidal profile."""
    if length_m <= 1e-9:
        return np.zeros(1), np.zeros(1)
    v = min(max_speed_mps, np.sqrt(length_m * max_accel_mps2))  # triangle profile when too short
    t_acc = v / max_accel_mps2
    d_acc = 0.5 * max_accel_mps2 * t_acc**2
    t_cruise = (length_m - 2 * d_acc) / v
    total = 2 * t_acc + t_cruise
    t = np.arange(0.0, total + dt_s, dt_s)
    t = np.minimum(t, total)
    s = np.where(
        t < t_acc,
        0.5 * max_accel_mps2 * t**2,
        np.where(
            t < t_acc + t_cruise,
            d_acc + v * (t - t_acc),
            length_m - 0.5 * max_accel_mps2 * np.maximum(total - t, 0.0) ** 2,
        ),
    )
    speed = np.where(t < t_acc, max_accel_mps2 * t, np.where(t < t_acc + t_cruise, v, max_accel_mps2 * (total - t)))
    s[-1], speed[-1] = length_m, 0.0
    return np.clip(s, 0.0, length_m), np.maximum(speed, 0.0)


def polyline_reference(
    waypoints_m: np.ndarray, max_speed_mps: float, max_accel_mps2: float, dt_s: float
) -> Reference:
    """Fly the polyline through waypoints (W, 3) with one trapezoidal speed profile along its length."""
    pts = np.asarray(waypoints_m, float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1 or not np.all(np.isfinite(pts)):
        raise ValueError("waypoints must be a finite (W, 3) array with W >= 1")
    if max_speed_mps <= 0 or max_accel_mps2 <= 0 or dt_s <= 0:
        raise ValueError("max speed, max acceleration and dt must be positive")
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = np.r_[True, seg_len > 1e-9]
    pts = pts[keep]
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.r_[0.0, np.cumsum(seg_len)]
    s, speed = trapezoid_progress(float(cum[-1]), max_speed_mps, max_accel_mps2, dt_s)
    if len(pts) == 1:
        return Reference(pts.copy(), np.zeros((1, 3)), dt_s)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / seg_len[idx]
    positions = pts[idx] + frac[:, None] * seg[idx]
    directions = seg[idx] / seg_len[idx][:, None]
    velocities = directions * speed[:, None]
    return Reference(positions, velocities, dt_s)


class ReferenceTracker:
    """Hands the MPC a window of the reference, holding progress back while the drone lags behind.

    Without this a drone that yields to a neighbour would see its reference run away, and the growing
    tracking cost would press it through the separating planes.
    """

    def __init__(self, reference: Reference, max_lag_m: float = 0.3):
        self.reference = reference
        self.max_lag_m = max_lag_m
        self.index = 0
        self._fraction = 0.0  # progress past `index`, in samples (a slowed reference)
        self._positions = np.empty((0, 3))
        self._velocities = np.empty((0, 3))

    def window(self, position_m: np.ndarray, n_stages: int, pace: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(n_stages+1, 3) reference positions and velocities from the current progress on (one call
        per control tick: progress moves at most one sample per call). pace < 1 slows the reference
        (an agent that falls behind): progress moves on by that fraction of a sample per call, the
        window spans pace samples a stage and its velocities are scaled by it."""
        ref = self.reference
        last = len(ref.positions_m) - 1
        slow = pace < 1.0
        if self.index < last and self._advances(position_m):
            if slow or self._fraction:
                self._fraction += max(pace, 0.0)
                whole = int(self._fraction)
                self.index = min(self.index + whole, last)
                self._fraction -= whole
                if self.index >= last:
                    self._fraction = 0.0
            else:
                self.index += 1
        if self._positions.shape[0] != n_stages + 1:
            self._positions = np.empty((n_stages + 1, 3))
            self._velocities = np.empty((n_stages + 1, 3))
        if not slow and not self._fraction:
            idx = np.minimum(self.index + np.arange(n_stages + 1), last)
            np.take(ref.positions_m, idx, axis=0, out=self._positions)
            np.take(ref.velocities_mps, idx, axis=0, out=self._velocities)
            return self._positions, self._velocities
        at = np.minimum(self.index + self._fraction + pace * np.arange(n_stages + 1), last)
        lower = np.floor(at).astype(np.int64)
        upper = np.minimum(lower + 1, last)
        w = (at - lower)[:, None]
        self._positions[:] = (1.0 - w) * ref.positions_m[lower] + w * ref.positions_m[upper]
        self._velocities[:] = pace * ((1.0 - w) * ref.velocities_mps[lower] + w * ref.velocities_mps[upper])
        return self._positions, self._velocities

    def _advances(self, position_m: np.ndarray) -> bool:
        """Progress moves on when the drone is near the current point, or ahead of it (the next point is
        closer): a drone that got past its held-back schedule, e.g. around a neighbour, must not settle
        at the end of its window, more than max_lag_m from the window's start, for ever."""
        here_m = np.linalg.norm(self.reference.positions_m[self.index] - position_m)
        next_m = np.linalg.norm(self.reference.positions_m[self.index + 1] - position_m)
        return bool(here_m < self.max_lag_m or next_m < here_m)

    @property
    def finished(self) -> bool:
        return self.index >= len(self.reference.positions_m) - 1
