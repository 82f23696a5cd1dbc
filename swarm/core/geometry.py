"""Shared geometry: obstacles and their size rule, signed distances, pairwise separation.

An obstacle's `size` means, by kind: box [x, y, z] full extents; sphere [radius]; cylinder [radius,
height] standing upright (axis along z) centred on `center`. Every process reads sizes through this
module (scenario loader, planner grid, physics, recorder).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm.core.choices import ObstacleKind

Vec3 = tuple[float, float, float]

SIZE_LENGTHS = {ObstacleKind.BOX: 3, ObstacleKind.SPHERE: 1, ObstacleKind.CYLINDER: 2}
SIZE_MEANINGS = {ObstacleKind.BOX: "[x, y, z] full extents", ObstacleKind.SPHERE: "[radius]",
                 ObstacleKind.CYLINDER: "[radius, height]"}


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle (world frame, metres); see the module docstring for `size`."""

    kind: ObstacleKind
    center: Vec3
    size: tuple[float, ...]

    def contains(self, point_m: Sequence[float]) -> bool:
        """True if the point is inside the obstacle or on its surface (plain geometry, no inflation)."""
        dx, dy, dz = (p - c for p, c in zip(point_m, self.center))
        if self.kind == ObstacleKind.BOX:
            return all(abs(d) <= s / 2.0 for d, s in zip((dx, dy, dz), self.size))
        if self.kind == ObstacleKind.SPHERE:
            return math.sqrt(dx * dx + dy * dy + dz * dz) <= self.size[0]
        radius_m, height_m = self.size
        return math.hypot(dx, dy) <= radius_m and abs(dz) <= height_m / 2.0

    def half_extents_m(self) -> np.ndarray:
        """(3,) half extents of the axis-aligned bounding box."""
        return bounding_half_extents(self.kind, np.asarray(self.size, float))

    def full_extents_m(self) -> np.ndarray:
        """(3,) full extents of the axis-aligned bounding box."""
        return 2.0 * self.half_extents_m()


def check_size(kind: str, size: Sequence[float]) -> str | None:
    """None if `size` fits `kind` (right length, finite, positive), else what is wrong."""
    kind = ObstacleKind(kind)
    values = np.atleast_1d(np.asarray(size, dtype=float)).reshape(-1)
    if values.shape != (SIZE_LENGTHS[kind],) or not np.all(np.isfinite(values)) or np.any(values <= 0):
        return f"{kind} size must be {SIZE_LENGTHS[kind]} positive numbers {SIZE_MEANINGS[kind]}"
    return None


def bounding_half_extents(kind: str, size: np.ndarray) -> np.ndarray:
    """(3,) half extents of an obstacle's axis-aligned bounding box."""
    if kind == ObstacleKind.BOX:
        return 0.5 * size
    if kind == ObstacleKind.SPHERE:
        return np.full(3, size[0])
    return np.array([size[0], size[0], 0.5 * size[1]])


def distance_to_box(points_m: np.ndarray, center_m: np.ndarray, extents_m: np.ndarray) -> np.ndarray:
    """Signed distance (N,) from points (N, 3) to an axis-aligned box with FULL extents (3,); < 0 inside."""
    q = np.abs(points_m - center_m) - 0.5 * extents_m
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def distance_to_sphere(points_m: np.ndarray, center_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Signed distance (N,) from points (N, 3) to a solid sphere; < 0 inside."""
    return np.linalg.norm(points_m - center_m, axis=-1) - radius_m


def distance_to_cylinder(points_m: np.ndarray, center_m: np.ndarray, radius_m: float, height_m: float) -> np.ndarray:
    """Signed distance (N,) from points (N, 3) to a solid finite cylinder, axis along z through center_m.

    The cylinder is the intersection of an infinite z-column (radial excess ``r - radius``) and a slab
    (axial excess ``|dz| - height/2``); as for a box, the distance is the norm of the positive excesses
    outside and the largest (negative) excess inside.
    """
    d = points_m - center_m
    radial = np.hypot(d[..., 0], d[..., 1]) - radius_m
    axial = np.abs(d[..., 2]) - 0.5 * height_m
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
    inside = np.minimum(np.maximum(radial, axial), 0.0)
    return outside + inside


def obstacle_distance(points_m: np.ndarray, kind: str, center_m: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Signed distance (N,) from points (N, 3) to one obstacle of `kind`, `center_m`, `size`."""
    if kind == ObstacleKind.BOX:
        return distance_to_box(points_m, center_m, size)
    if kind == ObstacleKind.SPHERE:
        return distance_to_sphere(points_m, center_m, float(size[0]))
    if kind == ObstacleKind.CYLINDER:
        return distance_to_cylinder(points_m, center_m, float(size[0]), float(size[1]))
    raise ValueError(f"unknown obstacle kind {kind!r}, expected one of {', '.join(ObstacleKind)}")


def pair_distances(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distances, rows i, rows j) of every pair of points (N, 3), i < j, in `np.triu_indices` order."""
    i, j = np.triu_indices(len(points_m), 1)
    return np.linalg.norm(points_m[i] - points_m[j], axis=-1), i, j


def closest_pair(points_m: np.ndarray) -> tuple[float, int, int] | None:
    """(distance, row i, row j) of the closest pair of points (N, 3), i < j; None for fewer than two."""
    if len(points_m) < 2:
        return None
    d, i, j = pair_distances(points_m)
    k = int(np.argmin(d))
    return float(d[k]), int(i[k]), int(j[k])


def min_pairwise_distance(points_m: np.ndarray) -> float | None:
    """The smallest distance between two of the points (N, 3); None for fewer than two."""
    pair = closest_pair(points_m)
    return None if pair is None else pair[0]
