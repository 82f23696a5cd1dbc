"""Voxel occupancy map of the flight volume, obstacles inflated by the drone radius plus a margin.

Frames and conventions
    World frame, metres. The grid covers the axis-aligned box ``lower_m .. upper_m`` with cubic cells of
    edge ``resolution_m``; cell (i, j, k) spans ``lower_m + [i, i+1) * resolution_m`` (per axis) and its
    centre is ``lower_m + (i + 0.5) * resolution_m``. Negative coordinates are ordinary coordinates.

Inflation rule (exact, no integer truncation)
    A cell is occupied when the Euclidean distance from its CENTRE to the obstacle's solid is
    ``<= inflate_m`` (centres inside the solid count, their distance is negative). Distances are the
    exact point-to-shape distances (box, sphere, finite upright cylinder), evaluated with numpy over
    the cell centres near each obstacle.

What a free cell guarantees
    The centre of a free cell is more than ``inflate_m`` from every obstacle. Any point of a segment
    between two 26-neighbouring free centres lies within ``resolution_m * sqrt(3) / 2`` of one of its
    endpoints, so a grid path keeps a clearance of at least ``inflate_m - resolution_m * sqrt(3) / 2``.
    Choose ``inflate_m`` = drone radius + margin + that term when the clearance must be strict; it also
    keeps obstacles thinner than a cell from slipping between the cell centres unmapped.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from swarm.core.choices import ObstacleKind
from swarm.core.geometry import (
    bounding_half_extents,
    check_size,
    distance_to_box,
    distance_to_cylinder,
    distance_to_sphere,
    obstacle_distance,
)

OBSTACLE_KINDS = tuple(ObstacleKind)
__all__ = ["OBSTACLE_KINDS", "OccupancyGrid", "OutOfBounds", "PaddedIndex", "distance_to_box", "distance_to_cylinder",
           "distance_to_sphere", "obstacle_distance"]


class OutOfBounds(ValueError):
    """A point (or cell index) lies outside the mapped workspace."""


def _as_point(point_m: Any, name: str = "point") -> np.ndarray:
    p = np.asarray(point_m, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be a finite 3-vector, got {point_m!r}")
    return p


def _obstacle_fields(obstacle: Any) -> tuple[str, np.ndarray, np.ndarray]:
    """(kind, center (3,), size) from a (kind, center, size) tuple or an object with those attributes."""
    if hasattr(obstacle, "kind"):
        kind, center, size = obstacle.kind, obstacle.center, obstacle.size
    else:
        kind, center, size = obstacle
    kind = str(kind).lower()
    center = _as_point(center, "obstacle center")
    if kind not in OBSTACLE_KINDS:
        raise ValueError(f"unknown obstacle kind {kind!r}, expected one of {', '.join(OBSTACLE_KINDS)}")
    problem = check_size(kind, size)
    if problem:
        raise ValueError(f"{problem}, got {np.atleast_1d(np.asarray(size, dtype=float)).tolist()}")
    return ObstacleKind(kind), center, np.atleast_1d(np.asarray(size, dtype=float)).reshape(-1)


@dataclass(frozen=True)
class PaddedIndex:
    """The grid flattened with a one-cell occupied border, for graph searches in pure Python.

    With the border every neighbour of a free cell is a valid flat index, so the searches need no
    per-neighbour bounds test: a border cell is simply "blocked". Flat index of cell (i, j, k) is
    ``(i + 1) * stride_i + (j + 1) * stride_j + (k + 1)``.

    blocked: bytearray (size,), 1 for occupied or border cells.
    ci, cj, ck: lists (size,) of the UNPADDED cell index per flat index (border cells get -1 / n).
    moves26: list of (flat offset, move length in cells) for the 26 neighbours.
    """

    shape: tuple[int, int, int]
    stride_i: int
    stride_j: int
    size: int
    blocked: bytearray
    ci: list
    cj: list
    ck: list
    moves26: list

    def flat(self, idx: Sequence[int]) -> int:
        return (idx[0] + 1) * self.stride_i + (idx[1] + 1) * self.stride_j + (idx[2] + 1)

    def flat_many(self, idx: np.ndarray) -> np.ndarray:
        """Flat indices (N,) of unpadded cell indices (N, 3) (assumed in range)."""
        idx = np.asarray(idx, dtype=np.int64)
        return (idx[:, 0] + 1) * self.stride_i + (idx[:, 1] + 1) * self.stride_j + (idx[:, 2] + 1)

    def unflat(self, flat: int) -> tuple[int, int, int]:
        return self.ci[flat], self.cj[flat], self.ck[flat]


class OccupancyGrid:
    """Boolean voxel map; build with `from_obstacles`. Immutable after construction.

    lower_m, upper_m: (3,) workspace bounds (m, world frame); shape: (nx, ny, nz) cells;
    resolution_m: cell edge (m); occupancy: read-only bool array of `shape`.
    """

    def __init__(self, lower_m: Any, upper_m: Any, resolution_m: float, occupancy: np.ndarray):
        self.lower_m = _as_point(lower_m, "lower bound")
        self.upper_m = _as_point(upper_m, "upper bound")
        if not resolution_m > 0:
            raise ValueError(f"resolution must be > 0, got {resolution_m}")
        self.resolution_m = float(resolution_m)
        occ = np.array(occupancy, dtype=bool)
        expected = self.shape_for(self.lower_m, self.upper_m, self.resolution_m)
        if occ.shape != expected:
            raise ValueError(f"occupancy shape {occ.shape} does not match the bounds' {expected}")
        occ.setflags(write=False)
        self.occupancy = occ

    # ------------------------------------------------------------------ construction
    @staticmethod
    def shape_for(lower_m: np.ndarray, upper_m: np.ndarray, resolution_m: float) -> tuple[int, int, int]:
        """Cells per axis: the extent over the resolution, rounded up (a partial last cell is kept)."""
        if np.any(np.asarray(upper_m) <= np.asarray(lower_m)):
            raise ValueError(f"upper bound {upper_m} must exceed lower bound {lower_m} on every axis")
        ratio = (np.asarray(upper_m) - np.asarray(lower_m)) / resolution_m
        # 3.0 / 0.1 is 29.999999999999996: round ratios that are integers up to float noise.
        n = np.where(np.abs(ratio - np.round(ratio)) < 1e-9, np.round(ratio), np.ceil(ratio))
        nx, ny, nz = (int(max(v, 1)) for v in n)
        return nx, ny, nz

    @classmethod
    def from_obstacles(
        cls,
        bounds: Any,
        obstacles: Iterable[Any],
        resolution_m: float,
        inflate_m: float,
        inflate_bounds: bool = True,
    ) -> OccupancyGrid:
        """Map `obstacles` inflated by `inflate_m` inside `bounds` = (lower (3,), upper (3,)) metres.

        obstacles: (kind, center (3,), size) tuples or objects with .kind/.center/.size; kind "box"
        (size = full extents (3,)), "sphere" (size = [radius]), "cylinder" (size = [radius, height],
        axis along z, centred on center). inflate_bounds: also occupy cells whose centre is closer than
        inflate_m to a face of the workspace (the drone must not scrape the walls, floor, ceiling).
        """
        lower, upper = (_as_point(b, "bound") for b in bounds)
        if not inflate_m >= 0:
            raise ValueError(f"inflate_m must be >= 0, got {inflate_m}")
        res = float(resolution_m)
        shape = cls.shape_for(lower, upper, res)
        occ = np.zeros(shape, dtype=bool)
        axes = [lower[a] + (np.arange(shape[a]) + 0.5) * res for a in range(3)]
        for obstacle in obstacles:
            kind, center, size = _obstacle_fields(obstacle)
            # Only centres inside the obstacle's box grown by inflate_m can be within inflate_m of it.
            half = bounding_half_extents(kind, size) + inflate_m
            lo = np.floor((center - half - lower) / res - 0.5).astype(int)
            hi = np.ceil((center + half - lower) / res - 0.5).astype(int) + 1
            lo = np.clip(lo, 0, shape)
            hi = np.clip(hi, 0, shape)
            if np.any(hi <= lo):
                continue
            gx, gy, gz = np.meshgrid(*(axes[a][lo[a]: hi[a]] for a in range(3)), indexing="ij")
            centres = np.stack([gx, gy, gz], axis=-1)
            near = obstacle_distance(centres, kind, center, size) <= inflate_m
            occ[lo[0]: hi[0], lo[1]: hi[1], lo[2]: hi[2]] |= near
        if inflate_bounds and inflate_m > 0:
            gx, gy, gz = np.meshgrid(*axes, indexing="ij")
            centres = np.stack([gx, gy, gz], axis=-1)
            to_wall = np.minimum(centres - lower, upper - centres).min(axis=-1)
            occ |= to_wall < inflate_m
        return cls(lower, upper, res, occ)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int, int]:
        return self.occupancy.shape

    @property
    def resolution(self) -> float:
        return self.resolution_m

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lower_m.copy(), self.upper_m.copy()

    def contains(self, point_m: Any) -> bool:
        """True if the point lies in the workspace box (faces included)."""
        p = _as_point(point_m)
        return bool(np.all(p >= self.lower_m) and np.all(p <= self.upper_m))

    def index_of(self, point_m: Any) -> tuple[int, int, int]:
        """Cell (i, j, k) containing the point; raises OutOfBounds outside lower_m..upper_m."""
        p = _as_point(point_m)
        if not (np.all(p >= self.lower_m) and np.all(p <= self.upper_m)):
            raise OutOfBounds(f"point {p.tolist()} is outside the workspace {self.lower_m.tolist()}..{self.upper_m.tolist()}")
        idx = np.floor((p - self.lower_m) / self.resolution_m).astype(int)
        # A point on the upper face belongs to the last cell.
        idx = np.minimum(idx, np.array(self.shape) - 1)
        return int(idx[0]), int(idx[1]), int(idx[2])

    def _check_index(self, idx: Sequence[int]) -> tuple[int, int, int]:
        i, j, k = (int(v) for v in idx)
        if not (0 <= i < self.shape[0] and 0 <= j < self.shape[1] and 0 <= k < self.shape[2]):
            raise OutOfBounds(f"cell {(i, j, k)} is outside the grid of shape {self.shape}")
        return i, j, k

    def point_of(self, idx: Sequence[int]) -> np.ndarray:
        """Centre (3,) of cell idx, metres."""
        i, j, k = self._check_index(idx)
        return self.lower_m + (np.array([i, j, k], dtype=float) + 0.5) * self.resolution_m

    def points_of(self, idx: np.ndarray) -> np.ndarray:
        """Centres (N, 3) of cells (N, 3) (not bounds-checked)."""
        return self.lower_m + (np.asarray(idx, dtype=float) + 0.5) * self.resolution_m

    def occupied(self, idx: Sequence[int]) -> bool:
        """True if cell idx is occupied; raises OutOfBounds for an index outside the grid."""
        return bool(self.occupancy[self._check_index(idx)])

    def free_point(self, point_m: Any) -> bool:
        """True if the point is inside the workspace and its cell is free."""
        try:
            return not self.occupancy[self.index_of(point_m)]
        except OutOfBounds:
            return False

    def _sample_count(self, length_m: float) -> int:
        """Segments to cut a line of length_m into so samples are <= resolution/2 apart.

        The count is made odd so that a 26-neighbour move between two cell centres is never sampled at
        its midpoint, which lies exactly on a shared cell face, edge or corner: float rounding would
        put that sample into an arbitrary one of the touching cells.
        """
        n = max(1, int(math.ceil(length_m / (0.5 * self.resolution_m))))
        return n if n % 2 == 1 else n + 1

    def segment_free(self, p_m: Any, q_m: Any) -> bool:
        """True if every sample of segment p->q (spacing <= resolution/2, both ends included) is free."""
        p, q = _as_point(p_m), _as_point(q_m)
        lo, hi = self.lower_m, self.upper_m
        # The workspace is a box (convex): ends inside means every sample inside.
        if not (np.all(p >= lo) and np.all(p <= hi) and np.all(q >= lo) and np.all(q <= hi)):
            return False
        n = self._sample_count(float(np.linalg.norm(q - p)))
        t = np.linspace(0.0, 1.0, n + 1)[:, None]
        samples = p + t * (q - p)
        idx = np.floor((samples - lo) / self.resolution_m).astype(np.int64)
        np.minimum(idx, np.array(self.shape) - 1, out=idx)
        np.maximum(idx, 0, out=idx)
        return not bool(self.occupancy[idx[:, 0], idx[:, 1], idx[:, 2]].any())

    def nearest_free(self, point_m: Any, max_radius_m: float) -> np.ndarray | None:
        """The point itself if free, else the nearest free cell centre within max_radius_m, else None.

        The point may lie outside the workspace (then a free centre inside it is sought).
        """
        p = _as_point(point_m)
        if self.free_point(p):
            return p.copy()
        res = self.resolution_m
        lo = np.floor((p - max_radius_m - self.lower_m) / res).astype(int)
        hi = np.floor((p + max_radius_m - self.lower_m) / res).astype(int) + 1
        lo = np.clip(lo, 0, self.shape)
        hi = np.clip(hi, 0, self.shape)
        if np.any(hi <= lo):
            return None
        block = self.occupancy[lo[0]: hi[0], lo[1]: hi[1], lo[2]: hi[2]]
        free_idx = np.argwhere(~block) + lo
        if len(free_idx) == 0:
            return None
        centres = self.points_of(free_idx)
        d = np.linalg.norm(centres - p, axis=1)
        best = int(np.argmin(d))
        return centres[best] if d[best] <= max_radius_m else None

    # ------------------------------------------------------------------ graph view
    @cached_property
    def padded(self) -> PaddedIndex:
        """Flat padded view for the pure-Python searches (built once per grid)."""
        nx, ny, nz = self.shape
        blocked = np.ones((nx + 2, ny + 2, nz + 2), dtype=np.uint8)
        blocked[1:-1, 1:-1, 1:-1] = self.occupancy
        stride_j = nz + 2
        stride_i = (ny + 2) * stride_j
        ii, jj, kk = np.meshgrid(np.arange(-1, nx + 1), np.arange(-1, ny + 1), np.arange(-1, nz + 1), indexing="ij")
        moves = []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                for dk in (-1, 0, 1):
                    if di or dj or dk:
                        moves.append((di * stride_i + dj * stride_j + dk, math.sqrt(di * di + dj * dj + dk * dk)))
        return PaddedIndex(
            shape=self.shape,
            stride_i=stride_i,
            stride_j=stride_j,
            size=blocked.size,
            blocked=bytearray(blocked.ravel().tobytes()),
            ci=ii.ravel().tolist(),
            cj=jj.ravel().tolist(),
            ck=kk.ravel().tolist(),
            moves26=moves,
        )
