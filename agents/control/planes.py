"""Separating planes between an ego drone and its neighbours over the prediction horizon.

For predicted stage k and neighbour i the ego drone must satisfy  a_kᵀ p_k >= b_k, where a_k = S n_k,
S = diag(1, 1, 1/vertical_scale) maps world positions into a space where the safety region is a ball
of radius r, and n_k is a unit normal in that space pointing from the neighbour towards the ego drone,
turned by a small fixed angle about +z. Both drones turn the same way (a right-hand traffic rule), so a
head-on pair slides past instead of deadlocking.

A *cooperative* neighbour (one that shares a fresh plan and applies the same rule) takes half of the
margin: the plane passes r/2 from the midpoint of the two predicted positions (buffered Voronoi cell).
Any other neighbour gets the whole margin r from its predicted position. Either way the margin grows
by v_max * age of the neighbour's data, since it may have moved that far unseen, and by what it can
cover while this drone's command is late (`lateness_s`: |v| t + a t^2 / 2 at its speed now).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarm.core.scenario import MpcConfig
from swarm.core.vehicle import CF2X, MAX_SPEED_MPS, MAX_TILT_RAD

_RUN_DEFAULTS = MpcConfig()  # a scenario's [mpc] defaults: the library's too
SLOT_RANKS = ("approach", "distance")  # PlaneSettings.slot_rank
PLAN_FRESH_TICKS = 6  # a neighbour's plan older than this is not used (it is treated as uncooperative)
# how fast a neighbour's velocity may change while this drone's command is late: what its tilt limit gives
LATE_ACCEL_MPS2 = CF2X.gravity_mps2 * float(np.tan(MAX_TILT_RAD))
# A drone that plans ahead or answers late keeps, at the stages whose predicted pair has swapped sides,
# the side of the neighbour it is on now (within this range, scaled m): predictions that lag reality
# can cross, and planes between crossed predictions push in any direction (PlaneBuilder._keep_sides).
KEEP_SIDE_RANGE_M = 1.0


@dataclass
class NeighbourTrack:
    """What the ego drone knows of one neighbour.

    position_m / velocity_mps: last measured state (world frame), taken at `state_tick`.
    plan_positions_m: (H+1, 3) its latest predicted positions, stage 0 at `plan_tick`, or None.
    """

    drone_id: int
    position_m: np.ndarray
    velocity_mps: np.ndarray
    state_tick: int
    plan_positions_m: np.ndarray | None = None
    plan_tick: int = -1
    plan_fresh_ticks: int = PLAN_FRESH_TICKS


@dataclass
class Neighbours:
    """What the ego drone knows of its neighbours at one tick, a row per neighbour (the agent builds it
    straight from a states message, without a Python object per drone).

    state_ticks: (m,) the tick each position/velocity was measured at. plans_m: (m, H+1, 3) predicted
    positions, stage 0 at plan_ticks (-1: no usable plan, that row is uncooperative), or None.
    """

    ids: np.ndarray
    positions_m: np.ndarray
    velocities_mps: np.ndarray
    state_ticks: np.ndarray
    plans_m: np.ndarray | None = None
    plan_ticks: np.ndarray | None = None
    plan_fresh_ticks: int = PLAN_FRESH_TICKS

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def at_tick(cls, tick: int, ids: np.ndarray, positions_m: np.ndarray, velocities_mps: np.ndarray,
                plans_m: np.ndarray | None = None, plan_ticks: np.ndarray | None = None,
                flown: np.ndarray | None = None) -> Neighbours:
        """The others as one states message of `tick` shows them (every row measured at that tick). A
        relayed plan counts (its neighbour is cooperative) only when it was made before this tick and its
        drone is flown by its agent (flown (m,) bool): the world does not fly a held drone's plan."""
        if plans_m is not None and plan_ticks is not None:
            plan_ticks = plan_ticks.astype(np.int64)
            usable = (plan_ticks >= 0) & (plan_ticks < tick)
            if flown is not None:
                usable &= flown
            plan_ticks[~usable] = -1
        return cls(ids=ids, positions_m=positions_m, velocities_mps=velocities_mps,
                   state_ticks=np.full(len(ids), tick, dtype=np.int64), plans_m=plans_m, plan_ticks=plan_ticks)

    def predicted_paths(self, rows: np.ndarray, tick_now: int, n_stages: int, dt_s: float,
                        lead_ticks: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(paths (n_stages+1, k, 3), from_plan (k,), plan_ticks (k,)) of the neighbours in `rows`, at
        ticks tick_now..tick_now+n_stages (tick_now lies lead_ticks past the caller's present: it plans
        ahead, see agents.control.delay). A fresh plan is shifted to tick_now and continued past its
        end at its final velocity; otherwise the measured state moves on at constant velocity."""
        k = len(rows)
        stages = np.arange(n_stages + 1)
        lead_s = ((tick_now - self.state_ticks[rows])[None, :] + stages[:, None]) * dt_s
        paths = self.positions_m[rows][None, :, :] + lead_s[:, :, None] * self.velocities_mps[rows][None, :, :]
        from_plan = np.zeros(k, bool)
        plan_ticks = np.full(k, -1, dtype=np.int64)
        plans = self.plans_m
        if plans is None or self.plan_ticks is None or plans.shape[1] < 2:
            return paths, from_plan, plan_ticks
        plan_ticks = self.plan_ticks[rows]
        age = tick_now - lead_ticks - plan_ticks
        from_plan = (plan_ticks >= 0) & (age >= 0) & (age <= self.plan_fresh_ticks)
        if from_plan.any():
            chosen = rows[from_plan]
            last = plans.shape[1] - 1
            idx = (age[from_plan] + lead_ticks)[None, :] + stages[:, None]  # (n_stages+1, kp)
            inside = np.minimum(idx, last)
            planned = plans[chosen[None, :], inside]
            beyond = idx - inside
            if beyond.any():
                tail_velocity = plans[chosen, last] - plans[chosen, last - 1]
                planned += beyond[:, :, None] * tail_velocity[None, :, :]
            paths[:, from_plan] = planned
        return paths, from_plan, plan_ticks

    @classmethod
    def from_tracks(cls, tracks: list[NeighbourTrack]) -> Neighbours:
        m = len(tracks)
        lengths = {len(t.plan_positions_m) for t in tracks if t.plan_positions_m is not None}
        plans = None
        plan_ticks = np.full(m, -1, dtype=np.int64)
        if lengths:
            plans = np.zeros((m, max(lengths), 3))
            for row, t in enumerate(tracks):
                if t.plan_positions_m is not None and t.plan_tick >= 0 and len(t.plan_positions_m) >= 2:
                    plan = np.asarray(t.plan_positions_m, float)
                    plans[row, : len(plan)] = plan
                    extra = np.arange(1, plans.shape[1] - len(plan) + 1)[:, None]  # a shorter plan, continued
                    plans[row, len(plan):] = plan[-1] + (plan[-1] - plan[-2]) * extra
                    plan_ticks[row] = t.plan_tick
        return cls(
            ids=np.array([t.drone_id for t in tracks], dtype=np.int64),
            positions_m=np.array([t.position_m for t in tracks], float).reshape(m, 3),
            velocities_mps=np.array([t.velocity_mps for t in tracks], float).reshape(m, 3),
            state_ticks=np.array([t.state_tick for t in tracks], dtype=np.int64),
            plans_m=plans, plan_ticks=plan_ticks,
            plan_fresh_ticks=min((t.plan_fresh_ticks for t in tracks), default=PLAN_FRESH_TICKS),
        )


@dataclass(frozen=True)
class PlaneSettings:
    """How the separating planes are built: safety radius, vertical scale, traffic angle, range and slot ranking."""

    safety_radius_m: float = _RUN_DEFAULTS.safety_radius_m
    """The planes keep drones this far apart (m, centre to centre, in scaled space)."""
    vertical_scale: float = 1.0  # a ball (a run's: agents.control.config.plane_vertical_scale)
    """The safety region's vertical over its horizontal semi-axis."""
    max_speed_mps: float = MAX_SPEED_MPS
    """How fast a neighbour may fly unseen: the margin grows by this times the data's age."""
    traffic_angle_rad: float = 0.15  # turn of the normals about +z that breaks head-on symmetry
    """The turn of the normals about +z (a right-hand traffic rule)."""
    interaction_range_m: float = 3.0  # neighbours farther than this (now) are ignored
    """Neighbours farther than this now get no plane."""
    expected_lag_ticks: int = 1  # data this old is normal on the bus; shifting the plan accounts for it
    """The data age (ticks) the bus always has: no margin for it."""
    # which neighbours get the slots: those whose predicted paths come nearest to the ego drone's over the
    # horizon ("approach"), or the nearest now ("distance"). In-process (swarm.analysis.floor, attitude@24)
    # a 32-drone swap kept 0.215 m with 8 slots by approach and 0.214 m with 32 by distance (12 by
    # distance: 0.078 m), at 40 % less solver time; 64 drones kept 0.211 m with 8 by approach, and
    # came to 0.086 m with 32 by distance.
    slot_rank: str = "approach"
    """Which neighbours get the slots: "approach" or "distance" (SLOT_RANKS)."""

    def __post_init__(self):
        if self.slot_rank not in SLOT_RANKS:
            raise ValueError(f"slot_rank must be one of {', '.join(SLOT_RANKS)}, got {self.slot_rank!r}")


@dataclass
class PlaneSet:
    """Planes for stages 1..N and K neighbour slots (unused slots have active False).

    normals_scaled: (N, K, 3) unit normals in scaled space; anchors_scaled: (N, K, 3) point the plane is
    measured from; margins_m: (N, K); offsets: b = nᵀ anchor + margin, so the constraint in world
    coordinates is (S n)ᵀ p >= b.
    """

    normals_scaled: np.ndarray
    anchors_scaled: np.ndarray
    margins_m: np.ndarray
    active: np.ndarray
    neighbour_ids: np.ndarray  # (K,) id in each slot, -1 if empty
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))

    @classmethod
    def empty(cls, n_stages: int, n_slots: int, scale: np.ndarray) -> PlaneSet:
        normals = np.zeros((n_stages, n_slots, 3))
        normals[..., 0] = 1.0
        return cls(
            normals_scaled=normals,
            anchors_scaled=np.zeros((n_stages, n_slots, 3)),
            margins_m=np.zeros((n_stages, n_slots)),
            active=np.zeros((n_stages, n_slots), bool),
            neighbour_ids=np.full(n_slots, -1),
            scale=scale,
        )

    def offsets(self, normals_scaled: np.ndarray, stages: np.ndarray | None = None) -> np.ndarray:
        """(N, K) offsets b for the given normals (which may be older ones still in the QP); with stages
        (indices into 0..N-1), (len(stages), K) for those stages only, normals_scaled given for them."""
        if stages is None:
            return np.einsum("nkd,nkd->nk", normals_scaled, self.anchors_scaled) + self.margins_m
        return np.einsum("nkd,nkd->nk", normals_scaled, self.anchors_scaled[stages]) + self.margins_m[stages]

    def world_coefficients(self, normals_scaled: np.ndarray) -> np.ndarray:
        """(N, K, 3) row coefficients a = S n acting on world positions."""
        return normals_scaled * self.scale


def as_upper_bounds(coefficients: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plane rows a . p >= b (k, 3), (k,) — the MPC's convention — as unit normals n and offsets c with
    n . p <= c, the plan message's convention (swarm.protocol.wire.Plan). A zero row stays zero."""
    norms = _norms(coefficients, axis=1) if len(coefficients) else np.zeros(0)
    norms = np.where(norms > 0, norms, 1.0)
    return -coefficients / norms[:, None], -offsets / norms


def _squares(vectors: np.ndarray) -> np.ndarray:
    """Squared Euclidean norms of 3-vectors along the last axis: x² + y² + z² added in the order
    np.add.reduce adds three (the same bits), at a fifth of its time on arrays this size (its reduction
    over a short inner axis is the slow path; three plain adds are not)."""
    squared = vectors * vectors
    return squared[..., 0] + squared[..., 1] + squared[..., 2]


def _norms(vectors: np.ndarray, axis: int) -> np.ndarray:
    """Euclidean norms along axis: what np.linalg.norm computes for real arrays (the same sums, so the
    same bits), without its checks and dispatch, which cost more than the sums at these sizes."""
    if vectors.shape[axis] == 3 and axis in (-1, vectors.ndim - 1):
        return np.sqrt(_squares(vectors))
    return np.sqrt(np.add.reduce(vectors * vectors, axis=axis))


class PlaneBuilder:
    """Builds a PlaneSet each control step; allocation happens once here, not per step."""

    def __init__(self, n_stages: int, n_slots: int, dt_s: float, settings: PlaneSettings = PlaneSettings()):
        self.n_stages = n_stages
        self.n_slots = n_slots
        self.dt_s = dt_s
        self.settings = settings
        self.scale = np.array([1.0, 1.0, 1.0 / settings.vertical_scale])
        c, s = np.cos(settings.traffic_angle_rad), np.sin(settings.traffic_angle_rad)
        self._turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self._no_paths = np.zeros((n_stages + 1, 0, 3))
        # the predicted paths (N+1, k, 3) of the neighbours the last build chose (the wake prediction
        # reads them: agents.control.pilot), and whether that build looked at all of the neighbours
        self.paths_m = self._no_paths
        self.saw_every_neighbour = True
        # every neighbour's predicted path (N+1, m, 3) when the last build's ranking predicted them all
        # (by approach), else None: the wake prediction takes its rows from it instead of a second prediction
        self.everyone_paths_m: np.ndarray | None = None
        self._slot_ids = np.full(n_slots, -1, dtype=np.int64)  # the neighbour in each slot at the last build
        self.sides_kept = 0  # stage-slot planes turned to keep the side of a neighbour (_keep_sides), so far

    def _slots_for(self, ids: np.ndarray) -> np.ndarray:
        """(k,) a slot for each of these neighbour ids: the one it had at the last build if it had one,
        else the lowest free one. A slot that keeps its neighbour keeps its normals nearly as they were,
        so the QP needs no new factorisation for it (slots in distance order changed hands all the time)."""
        match = self._slot_ids[None, :] == ids[:, None]
        kept = match.any(axis=1)
        slots = match.argmax(axis=1)
        new = ~kept
        if new.any():
            taken = np.zeros(self.n_slots, bool)
            taken[slots[kept]] = True
            slots[new] = np.flatnonzero(~taken)[: np.count_nonzero(new)]
        self._slot_ids[:] = -1
        self._slot_ids[slots] = ids
        return slots

    def build(
        self,
        ego_id: int,
        ego_predicted_m: np.ndarray,
        tick_now: int,
        neighbours: Neighbours | list[NeighbourTrack],
        lead_ticks: int = 0,
        lateness_s: float = 0.0,
    ) -> PlaneSet:
        """ego_predicted_m: (N+1, 3) the ego drone's own best guess of its positions at ticks tick_now..;
        lead_ticks: how far tick_now lies past the caller's present (planning ahead is no data age);
        lateness_s: how much later than planned this drone's command may be flown (its agent falls behind):
        every margin grows by what the neighbour can cover meanwhile."""
        st = self.settings
        planes = PlaneSet.empty(self.n_stages, self.n_slots, self.scale)
        if not isinstance(neighbours, Neighbours):
            neighbours = Neighbours.from_tracks(neighbours)
        self.paths_m = self._no_paths
        self.everyone_paths_m = None
        self.saw_every_neighbour = self.n_slots > 0
        if len(neighbours) == 0 or self.n_slots == 0:
            self._slot_ids[:] = -1
            return planes
        ego_now = ego_predicted_m[0]
        now = neighbours.positions_m
        distances = _norms(now - ego_now, axis=1)
        rank = self._by_approach if st.slot_rank == "approach" else self._by_distance
        order, paths, plan_ticks, cooperative = rank(ego_predicted_m, distances, neighbours, tick_now, lead_ticks)
        if len(order) == 0:
            self._slot_ids[:] = -1
            return planes
        self.paths_m = paths
        state_ticks = neighbours.state_ticks[order]
        age_ticks = tick_now - lead_ticks - np.where(cooperative, plan_ticks, state_ticks)
        slots = self._slots_for(neighbours.ids[order])
        planes.neighbour_ids[slots] = neighbours.ids[order]
        others = paths[1:] * self.scale
        ego = (ego_predicted_m[1:] * self.scale)[:, None, :]
        diff = ego - others
        norm = _norms(diff, axis=2)
        degenerate = norm < 1e-6
        if degenerate.any():  # coincident predictions: split by id so the two pick opposite sides
            side = np.where(ego_id > neighbours.ids[order], 1.0, -1.0)
            stage_idx, slot_idx = np.nonzero(degenerate)
            diff[stage_idx, slot_idx] = 0.0
            diff[stage_idx, slot_idx, 0] = side[slot_idx]
            norm[degenerate] = 1.0
        planes.normals_scaled[:, slots] = (diff / norm[..., None]) @ self._turn.T
        coop = cooperative[None, :, None]
        planes.anchors_scaled[:, slots] = np.where(coop, 0.5 * (ego + others), others)
        if lead_ticks > 0 or lateness_s > 0.0:
            self._keep_sides(planes, slots, ego_predicted_m[0] * self.scale, paths[0] * self.scale, diff, cooperative)
        age_s = np.maximum(0.0, age_ticks - st.expected_lag_ticks) * self.dt_s
        margin = np.where(cooperative, 0.5 * st.safety_radius_m, st.safety_radius_m)
        margin = margin + st.max_speed_mps * age_s
        if lateness_s > 0.0:
            speed = _norms(neighbours.velocities_mps[order], axis=1)
            margin = margin + speed * lateness_s + 0.5 * LATE_ACCEL_MPS2 * lateness_s * lateness_s
        planes.margins_m[:, slots] = margin[None, :]
        planes.active[:, slots] = True
        return planes

    def _keep_sides(self, planes: PlaneSet, slots: np.ndarray, ego_now: np.ndarray, others_now: np.ndarray,
                    diff: np.ndarray, cooperative: np.ndarray) -> None:
        """Ahead of time or late, the predictions of a pair may cross where the drones are not (the ego's
        plan from a state it has not reached, a neighbour's from ticks ago): at each stage whose predicted
        pair lies on the other side of where the two are at stage 0, the plane separates them as they are
        there (a buffered Voronoi cell: the midpoint, or the neighbour's predicted position when it does
        not cooperate), so a drone keeps its side instead of being pushed through its neighbour.
        ego_now (3,), others_now (k, 3), diff (N, k, 3): scaled; slots (k,) where the rows go."""
        now = ego_now[None, :] - others_now  # (k, 3)
        gap = _norms(now, axis=1)
        near = (gap <= KEEP_SIDE_RANGE_M) & (gap > 1e-6)
        swapped = (np.einsum("nkd,kd->nk", diff, now) < 0.0) & near[None, :]
        if not swapped.any():
            return
        self.sides_kept += int(np.count_nonzero(swapped))
        stage_idx, slot_idx = np.nonzero(swapped)
        unit = (now / np.where(near, gap, 1.0)[:, None]) @ self._turn.T
        columns = slots[slot_idx]
        planes.normals_scaled[stage_idx, columns] = unit[slot_idx]
        middle = 0.5 * (ego_now[None, :] + others_now)
        planes.anchors_scaled[stage_idx, columns] = np.where(cooperative[slot_idx, None], middle[slot_idx],
                                                             planes.anchors_scaled[stage_idx, columns])

    def _by_distance(self, ego_m: np.ndarray, distances: np.ndarray, neighbours: Neighbours, tick_now: int,
                     lead_ticks: int):
        """(order, paths (N+1, k, 3), plan_ticks, cooperative) with the slots given to the nearest
        neighbours in range now."""
        order = np.argsort(distances, kind="stable")
        order = order[distances[order] <= self.settings.interaction_range_m]
        self.saw_every_neighbour = len(order) <= self.n_slots  # the rest are out of range
        order = order[: self.n_slots]
        paths, has_plan, plan_ticks = neighbours.predicted_paths(order, tick_now, self.n_stages, self.dt_s, lead_ticks)
        cooperative = has_plan & self._sees_us(ego_m[0], neighbours.positions_m, order)
        return order, paths, plan_ticks, cooperative

    def _by_approach(self, ego_m: np.ndarray, distances: np.ndarray, neighbours: Neighbours, tick_now: int,
                     lead_ticks: int):
        """(order, paths, plan_ticks, cooperative) with the slots given to the neighbours in
        range whose predicted paths come nearest to ego_m (N+1, 3) over the horizon (scaled space). A
        chosen one is cooperative when it has a plan and would choose us by the same rule: fewer than
        n_slots of the others (us included) come nearer to it than we do."""
        st = self.settings
        everyone = np.arange(len(neighbours))
        paths, has_plan, plan_ticks = neighbours.predicted_paths(everyone, tick_now, self.n_stages, self.dt_s, lead_ticks)
        self.everyone_paths_m = paths
        scaled = np.concatenate((ego_m[:, None, :], paths), axis=1) * self.scale  # (N+1, m+1, 3), us first
        gap = scaled[:, 1:] - scaled[:, :1]
        approach = np.sqrt(_squares(gap).min(axis=0))  # (m,)
        in_range = np.flatnonzero(distances <= st.interaction_range_m)
        self.saw_every_neighbour = len(in_range) <= self.n_slots
        order = in_range[np.argsort(approach[in_range], kind="stable")][: self.n_slots]
        if len(order) == 0:
            return order, paths[:, order], plan_ticks[order], has_plan[order]
        # the chosen ones' approaches to everyone, us included: (k, m+1)
        rel = scaled[:, None, :, :] - scaled[:, order + 1][:, :, None, :]
        near = np.sqrt(_squares(rel).min(axis=0))
        near[np.arange(len(order)), order + 1] = np.inf  # itself
        closer = np.count_nonzero(near < near[:, :1], axis=1)
        cooperative = has_plan[order] & (closer < self.n_slots)
        return order, paths[:, order], plan_ticks[order], cooperative

    def _sees_us(self, ego_now: np.ndarray, others_now: np.ndarray, chosen: np.ndarray) -> np.ndarray:
        """(k,) whether each chosen neighbour (rows of others_now) also has us among *its* nearest
        n_slots drones.

        Only then does it keep its half of the margin; otherwise we must keep all of it. Both sides
        decide from the same positions, so in a dense crowd the split stays consistent.
        """
        points = np.vstack([ego_now[None, :], others_now])
        diff = points[None, :, :] - others_now[chosen][:, None, :]
        d2 = _squares(diff)  # (k, m+1) squared distances: the same order, no roots
        d2_us = d2[:, 0].copy()
        d2[np.arange(len(chosen)), chosen + 1] = np.inf  # itself
        closer = np.count_nonzero(d2 < d2_us[:, None], axis=1)
        return (closer < self.n_slots) & (d2_us <= self.settings.interaction_range_m**2)
