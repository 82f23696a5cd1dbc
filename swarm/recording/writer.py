"""Rerun recording of a swarm run: the only module of the project that imports rerun for writing.

Entity tree (all coordinates in metres; world frame right-handed, z up). One entity per kind of thing,
every drone an instance of it, labelled with its id (selectable in the viewer), so the entity count does
not grow with the swarm:

    world                              ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/bounds                       Boxes3D wireframe of the flight volume (static)
    world/obstacles                    Boxes3D + Ellipsoids3D + Cylinders3D (static)
    world/goals                        Points3D, one labelled point per drone
    world/paths                        LineStrips3D + Points3D: each drone's planned global path
    world/terminal_sets                LineStrips3D: each drone's MPC terminal set at its goal (when on)
    world/drones                       Boxes3D: a box per drone, centre and orientation every tick
    world/trails                       LineStrips3D: each drone's last `trail_length` positions
    world/plans                        LineStrips3D: each drone's latest MPC predicted positions
    world/planes/<colour>              Mesh3D: one quad per separating plane, one mesh per palette
                                       colour (at most 12) holding the planes of its drones
    plots/solve_ms/<id>                Scalars, MPC solve time [ms] (a series per drone)
    plots/min_separation               Scalars, smallest pairwise distance [m]
    events                             TextLog (+ AnyValues `kind`)

Instances are in drone-id order within a row; a row's colours and labels are logged (at its time) only
when its drones change, so per-tick rows carry only geometry. Every value is a world-frame position.

Timelines: `tick` (sequence, control ticks) and `sim_time` (duration, seconds). Rerun's automatic
`log_time` timeline is switched off so the recording holds exactly these two and is deterministic.

Sinks: the recording goes to an .rrd file and/or a live viewer over gRPC. Both at once use
`RecordingStream.set_sinks(FileSink, GrpcSink)`, which rerun 0.41 supports (a "tee").

Cost: one row per entity per tick whatever the number of drones (plots: per drone), and per-tick rows
are buffered and sent as columns every `batch_ticks` ticks (see Recording).

Not thread-safe: use one Recording from one thread (rerun's time cursor is thread-local, and the
trail ring buffers and first-seen bookkeeping here are unguarded).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from swarm.core.choices import ObstacleKind
from swarm.core.geometry import Obstacle

log = logging.getLogger(__name__)

TICK_TIMELINE = "tick"
SIM_TIME_TIMELINE = "sim_time"
WORLD_ENTITY = "world"
# One entity for each kind of thing, holding every drone as an instance (labelled by drone id): a
# 64-drone recording has as many entities as a 4-drone one (rerun's viewer slows with entity count).
DRONES_ENTITY = f"{WORLD_ENTITY}/drones"
TRAILS_ENTITY = f"{WORLD_ENTITY}/trails"
PLANS_ENTITY = f"{WORLD_ENTITY}/plans"
PLANES_ENTITY = f"{WORLD_ENTITY}/planes"  # one child per palette colour (at most 12 whatever the drones)
PATHS_ENTITY = f"{WORLD_ENTITY}/paths"
TERMINAL_SETS_ENTITY = f"{WORLD_ENTITY}/terminal_sets"  # drawn when the set is on
LABELLED_DRONES_MAX = 16  # more drones than this: ids on hover only (their labels would hide them)
# Implicit transform frame of the `world` entity; children that carry world-frame data declare it.

# 5 s of a 24 Hz run, redrawn every half second: the whole trail goes out each time (a strip per drone;
# 200 positions every 4 ticks were 14 KB per drone and second before compression)
DEFAULT_TRAIL_LENGTH = 120
DEFAULT_TRAIL_EVERY_TICKS = 12
DEFAULT_BODY_HALF_SIZE_M = (0.05, 0.05, 0.015)  # ~cf2x: 92 mm motor to motor, flat body
DEFAULT_FLUSH_TIMEOUT_S = 10.0
DEFAULT_BATCH_TICKS = 25  # 0.5 s at a 50 Hz control rate; ~one rerun batcher chunk worth of rows

# Distinct, colour-blind-friendly-ish palette (Okabe-Ito + extras); drone id picks a colour.
DRONE_PALETTE_RGB = np.array(
    [
        [230, 159, 0],
        [86, 180, 233],
        [0, 158, 115],
        [240, 228, 66],
        [0, 114, 178],
        [213, 94, 0],
        [204, 121, 167],
        [120, 120, 120],
        [170, 68, 153],
        [68, 170, 153],
        [153, 153, 51],
        [136, 34, 85],
    ],
    dtype=np.uint8,
)
_OBSTACLE_RGBA = (150, 150, 160, 160)
_BOUNDS_RGBA = (200, 200, 200, 255)
_PLANE_ALPHA = 70
_LEVELS = {"TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL"}
_LEVEL_ALIASES = {"WARNING": "WARN", "FATAL": "CRITICAL"}


def drone_color_rgba(drone_id: int, alpha: int = 255) -> tuple[int, int, int, int]:
    """RGBA colour used for everything belonging to `drone_id` (body, trail, plan, plots)."""
    r, g, b = DRONE_PALETTE_RGB[colour_slot(drone_id)]
    return int(r), int(g), int(b), int(alpha)


def colour_slot(drone_id: int) -> int:
    """Which palette colour a drone has (drones this many ids apart share one)."""
    return int(drone_id) % len(DRONE_PALETTE_RGB)


def plane_quads(
    plane_points_m: np.ndarray, plane_normals: np.ndarray, half_size_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Square quads, two triangles each, one per plane.

    plane_points_m: (M, 3) quad centres, world frame. plane_normals: (M, 3), any non-zero length
    (normalised here); rows with a zero normal are dropped. Returns vertex positions (4K, 3)
    float32, triangle indices (2K, 3) uint32 and per-vertex unit normals (4K, 3) float32, K <= M.
    Quad k spans centre_k +- half_size_m along two unit vectors orthogonal to normal_k.
    """
    points = np.asarray(plane_points_m, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(plane_normals, dtype=np.float64).reshape(-1, 3)
    if points.shape != normals.shape:
        raise ValueError(f"plane_points {points.shape} and plane_normals {normals.shape} differ")
    lengths = np.linalg.norm(normals, axis=1)
    keep = lengths > 1e-12
    points, normals = points[keep], normals[keep] / lengths[keep, None]
    n_planes = len(points)
    nx, ny, nz = normals.T
    # In-plane axis u = n x helper, helper = z (or x if the normal is nearly vertical); written
    # out because np.cross costs more than the whole quad build for a handful of planes.
    nearly_vertical_normal = np.abs(nz) > 0.9
    u = np.where(
        nearly_vertical_normal[:, None],
        np.stack([np.zeros_like(nx), nz, -ny], axis=1),  # n x e_x
        np.stack([ny, -nx, np.zeros_like(nx)], axis=1),  # n x e_z
    )
    u /= np.sqrt(np.einsum("ij,ij->i", u, u))[:, None]
    ux, uy, uz = u.T
    v = np.stack([ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux], axis=1)  # n x u
    u *= half_size_m
    v *= half_size_m
    corners = np.stack(
        [points - u - v, points + u - v, points + u + v, points - u + v], axis=1
    )  # (K, 4, 3)
    base = (4 * np.arange(n_planes, dtype=np.uint32))[:, None]
    triangles = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    vertex_normals = np.repeat(normals, 4, axis=0)
    return (
        corners.reshape(-1, 3).astype(np.float32),
        triangles.astype(np.uint32),
        vertex_normals.astype(np.float32),
    )


@dataclass
class _Trail:
    """Ring buffer of the last `capacity` world-frame positions of one drone."""

    positions_m: np.ndarray  # (capacity, 3) float32
    head: int = 0  # index the next position is written to
    count: int = 0

    def push(self, position_m: np.ndarray) -> None:
        self.positions_m[self.head] = position_m
        self.head = (self.head + 1) % len(self.positions_m)
        self.count = min(self.count + 1, len(self.positions_m))

    def ordered(self) -> np.ndarray:
        """(count, 3) positions, oldest first."""
        if self.count < len(self.positions_m):
            return self.positions_m[: self.count]
        return np.concatenate((self.positions_m[self.head :], self.positions_m[: self.head]))


@dataclass
class _PendingRows:
    """Per-tick rows of one entity waiting to be sent as columns (see Recording.batch_ticks).

    fields maps an archetype field to one value per row: an ndarray of that row's instances
    (k_i, ...) for regular components, or a list of ragged instances (line strips).
    """

    archetype: type
    ticks: list[int]
    sim_times_s: list[float]
    fields: dict[str, list[np.ndarray | list[np.ndarray]]]

    def columns(self) -> list[rr.ComponentColumn]:
        columns: list[rr.ComponentColumn] = []
        for name, rows in self.fields.items():
            lengths = [len(row) for row in rows]
            if isinstance(rows[0], list):
                flat: np.ndarray | list[np.ndarray] = [item for row in rows for item in row]
            else:
                flat = np.concatenate(rows)
            # Partition per field: e.g. a mesh row has 4M vertices but 2M triangles.
            columns.extend(self.archetype.columns(**{name: flat}).partition(lengths))
        return columns


class Recording:
    """A rerun recording of one swarm run, written to an .rrd file and/or streamed to a viewer.

    path: .rrd file to write (parent directories are created), or None for viewer only.
    recording_id: rerun recording id; processes logging with the same id merge into one recording.
    viewer_url: gRPC proxy of a running viewer, e.g. "rerun+http://127.0.0.1:9876/proxy", or None.
    With a viewer_url that nobody listens on, the constructor blocks ~5 s (rerun waits for the
    connection when it swaps in the sinks) and the data still goes to the file.
    trail_length: positions kept per drone for its trail; trail_every_ticks: the trail is logged on
    ticks that are multiples of this (it is long, so logging it every tick would dominate the file).
    body_half_size_m: half extents of the box drawn for each drone, body frame.
    send_default_blueprint: send `default_blueprint()` as the layout right away.
    batch_ticks: per-tick data (poses, trails, plans, planes, scalars) is buffered and sent with one
    `send_columns` per entity every `batch_ticks` ticks. rerun's per-call overhead (~60-100 us per
    `log`) dominates these small rows, so this halves the cost per tick; each send_columns is one
    chunk in the file, so batches much smaller than rerun's own batcher (~0.2 s of rows) make the
    file bigger. The viewer lags by up to batch_ticks ticks; 1 = log immediately (lowest latency).
    flush() and close() send whatever is pending.
    """

    def __init__(
        self,
        path: Path | str | None,
        recording_id: str,
        application_id: str = "swarm",
        viewer_url: str | None = None,
        *,
        trail_length: int = DEFAULT_TRAIL_LENGTH,
        trail_every_ticks: int = DEFAULT_TRAIL_EVERY_TICKS,
        body_half_size_m: Sequence[float] = DEFAULT_BODY_HALF_SIZE_M,
        send_default_blueprint: bool = True,
        batch_ticks: int = DEFAULT_BATCH_TICKS,
        flush_timeout_s: float = DEFAULT_FLUSH_TIMEOUT_S,
        _stream: rr.RecordingStream | None = None,
    ) -> None:
        if path is None and viewer_url is None:
            # A stream with no sink buffers everything in memory forever.
            raise ValueError("Recording needs a file path, a viewer_url, or both")
        if trail_length < 2 or trail_every_ticks < 1 or batch_ticks < 1:
            raise ValueError("need trail_length >= 2, trail_every_ticks >= 1, batch_ticks >= 1")
        self.path = Path(path) if path is not None else None
        self.recording_id = recording_id
        self.application_id = application_id
        self.viewer_url = viewer_url
        self.trail_length = int(trail_length)
        self.trail_every_ticks = int(trail_every_ticks)
        self.body_half_size_m = np.asarray(body_half_size_m, dtype=np.float32).reshape(3)
        self.flush_timeout_s = float(flush_timeout_s)
        self.batch_ticks = int(batch_ticks)

        # Own stream, never the global one: several recordings (or tests) may live in one process.
        # A part after the first (next_part) goes on in its predecessor's stream.
        if _stream is None:
            _stream = rr.RecordingStream(
                application_id, recording_id=recording_id, make_default=False, make_thread_default=False
            )
            _stream.set_log_time_enabled(False)
        self._stream = _stream
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(self.path))
        if viewer_url is not None:
            sinks.append(rr.GrpcSink(viewer_url))
        self._stream.set_sinks(*sinks)

        self._closed = False
        self._time_cursor: tuple[int, float] | None = None
        self._trails: dict[int, _Trail] = {}
        self._rosters: dict[str, tuple[int, ...]] = {}  # the drones of each entity's last styled row
        self._paths: dict[int, np.ndarray] = {}
        self._plans: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # latest: plan, vertices, triangles
        self._plans_changed = False
        self._plans_time: tuple[int, float] | None = None
        self._styled_drones = False
        self._styled_plans = False
        self._plane_slots: set[int] = set()  # the colours whose planes entity has been styled
        self._styled_solve_plots: set[int] = set()
        self._styled_min_separation = False
        self._pending: dict[str, _PendingRows] = {}
        self._pending_first_tick: int | None = None

        self._stream.log(WORLD_ENTITY, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if send_default_blueprint:
            self.send_blueprint()

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Send buffered rows and block until they reached the sinks (at most flush_timeout_s).

        An unreachable viewer makes rerun's flush time out; that is logged, not raised, since the
        file sink keeps working.
        """
        self._check_open()
        self._emit_plans()
        self._send_pending()
        self._flush_stream()

    def _flush_stream(self) -> None:
        try:
            self._stream.flush(timeout_sec=self.flush_timeout_s)
        except RuntimeError as error:  # rerun raises RuntimeError("Flush timed out ...")
            log.warning("rerun flush did not complete: %s", error)

    def next_part(self, path: Path | str) -> Recording:
        """Finish this file (its footer written) and go on in a new one, same stream and recording id:
        the returned Recording on `path` has this one's settings and nothing of its static data (log
        it again) nor the blueprint (the first part's lays out all of them). rerun keeps about 0.8 MB
        of every stream it makes until the process ends, and sending a blueprint makes one: an hour
        of 60 parts, each a new stream with its blueprint, grew the recorder by 66 MB."""
        self._check_open()
        self._emit_plans()
        self._send_pending()
        self._flush_stream()
        self._closed = True
        # the new Recording's set_sinks drops this part's FileSink, which writes its footer
        return Recording(path, self.recording_id, self.application_id, self.viewer_url,
                         trail_length=self.trail_length, trail_every_ticks=self.trail_every_ticks,
                         body_half_size_m=self.body_half_size_m, batch_ticks=self.batch_ticks,
                         flush_timeout_s=self.flush_timeout_s, send_default_blueprint=False, _stream=self._stream)

    def close(self) -> None:
        """Send buffered rows, flush and close all sinks: the .rrd is complete (footer) on return.

        Must be called (or use the context manager): rows buffered for batching are otherwise lost
        and the file lacks its footer. Idempotent. With an unreachable viewer this takes up to
        flush_timeout_s plus rerun's ~5 s gRPC shutdown grace; the file is finalised regardless.
        """
        if self._closed:
            return
        try:
            self._emit_plans()
        finally:
            self._closed = True
        try:
            self._send_pending()
            self._flush_stream()
        finally:
            # disconnect() drops every sink; dropping the FileSink writes the footer and closes it.
            self._stream.disconnect()
        log.debug("closed recording %s (%s)", self.recording_id, self.path)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("Recording is closed")

    def _set_time(self, tick: int, sim_time_s: float) -> None:
        cursor = (int(tick), float(sim_time_s))
        if cursor == self._time_cursor:
            return  # several log_* calls per control tick share one cursor update
        self._stream.set_time(TICK_TIMELINE, sequence=cursor[0])
        self._stream.set_time(SIM_TIME_TIMELINE, duration=cursor[1])
        self._time_cursor = cursor

    def _set_time_or_static(self, tick: int | None, sim_time_s: float | None) -> bool:
        """Set the time cursor if a time is given; return True when the data should be static."""
        self._check_open()
        if tick is None and sim_time_s is None:
            return True
        if tick is None or sim_time_s is None:
            raise ValueError("give both tick and sim_time_s, or neither (static)")
        self._set_time(tick, sim_time_s)
        return False

    def _emit(
        self, entity: str, archetype: type, tick: int, sim_time_s: float, **fields: object
    ) -> None:
        """One per-tick row of `archetype` fields on `entity`: logged now, or buffered.

        Field values are ndarrays of the row's instances, or lists of ragged instances (strips).
        """
        if self.batch_ticks <= 1:
            self._set_time(tick, sim_time_s)
            self._stream.log(entity, archetype.from_fields(**fields))
            return
        pending = self._pending.get(entity)
        if (
            pending is None
            or pending.archetype is not archetype
            or pending.fields.keys() != fields.keys()
        ):
            self._send_entity(entity)  # rows of another archetype/field set cannot share columns
            pending = _PendingRows(archetype, [], [], {name: [] for name in fields})
            self._pending[entity] = pending
        pending.ticks.append(int(tick))
        pending.sim_times_s.append(float(sim_time_s))
        for name, value in fields.items():
            # Copy: callers (and the trail ring buffer) reuse their arrays before we send.
            if isinstance(value, list):
                pending.fields[name].append([np.array(item, copy=True) for item in value])
            else:
                pending.fields[name].append(np.array(value, copy=True))
        if self._pending_first_tick is None:
            self._pending_first_tick = int(tick)

    def _maybe_send_pending(self, tick: int) -> None:
        """Send the buffered rows once `tick` is batch_ticks away from the first buffered one.

        abs(): a message for an older tick arriving late does not cut a batch short, but a jump
        back (a restarted run) still sends.
        """
        first = self._pending_first_tick
        if first is not None and abs(int(tick) - first) >= self.batch_ticks:
            self._send_pending()

    def _send_entity(self, entity: str) -> None:
        pending = self._pending.pop(entity, None)
        if pending is None or not pending.ticks:
            return
        self._stream.send_columns(
            entity,
            indexes=[
                rr.TimeColumn(TICK_TIMELINE, sequence=np.asarray(pending.ticks, dtype=np.int64)),
                rr.TimeColumn(
                    SIM_TIME_TIMELINE, duration=np.asarray(pending.sim_times_s, dtype=np.float64)
                ),
            ],
            columns=pending.columns(),
        )

    def _send_pending(self) -> None:
        for entity in list(self._pending):
            self._send_entity(entity)
        self._pending_first_tick = None

    # ------------------------------------------------------------------ blueprint

    @staticmethod
    def default_blueprint(show_terminal_sets: bool = True, drone_count: int | None = None) -> rrb.Blueprint:
        """3-D world view on the left; solve times, min separation and events on the right. The terminal
        sets and the separating planes have their own visibility entries in the 3-D view (the eye in
        the blueprint panel toggles them); with more than LABELLED_DRONES_MAX drones the planes start
        hidden (at 64 drones they hide the drones)."""
        show_planes = drone_count is None or drone_count <= LABELLED_DRONES_MAX
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin=WORLD_ENTITY, name="world",
                                  overrides={TERMINAL_SETS_ENTITY: rrb.EntityBehavior(visible=show_terminal_sets),
                                             PLANES_ENTITY: rrb.EntityBehavior(visible=show_planes)}),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="plots/solve_ms", name="MPC solve time [ms]"),
                    rrb.TimeSeriesView(origin="plots/min_separation", name="min separation [m]"),
                    rrb.TextLogView(origin="events", name="events"),
                ),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline=SIM_TIME_TIMELINE),
            collapse_panels=False,
        )

    def send_blueprint(self, blueprint: rrb.Blueprint | None = None) -> None:
        """Send `blueprint` (default: `default_blueprint()`) and make it the active layout."""
        self._check_open()
        self._stream.send_blueprint(
            blueprint if blueprint is not None else self.default_blueprint(),
            make_active=True,
            make_default=True,
        )

    # ------------------------------------------------------------------ static world

    def log_static_world(
        self,
        bounds: np.ndarray | Sequence[Sequence[float]] | None,
        obstacles: Iterable[Obstacle],
    ) -> None:
        """Flight volume and obstacles, static (valid at all times).

        bounds: (2, 3) [min_xyz, max_xyz] in metres, world frame, or None -> `world/bounds`.
        obstacles: the scenario's (swarm.core.geometry.Obstacle: box, sphere, upright cylinder).
        One log call -> `world/obstacles`.
        """
        self._check_open()
        if bounds is not None:
            lo_hi = np.asarray(bounds, dtype=np.float32).reshape(2, 3)
            self._stream.log(
                "world/bounds",
                rr.Boxes3D(
                    mins=lo_hi[:1],
                    sizes=lo_hi[1:] - lo_hi[:1],
                    colors=[_BOUNDS_RGBA],
                    fill_mode=rr.components.FillMode.MajorWireframe,
                ),
                static=True,
            )
        groups: dict[ObstacleKind, tuple[list[np.ndarray], list[np.ndarray]]] = {kind: ([], []) for kind in ObstacleKind}
        for obstacle in obstacles:  # each as its bounding box's centre and full extents
            groups[ObstacleKind(obstacle.kind)][0].append(np.asarray(obstacle.center, dtype=np.float32).reshape(3))
            groups[ObstacleKind(obstacle.kind)][1].append(obstacle.full_extents_m().astype(np.float32))

        archetypes: list[rr.AsComponents] = []
        box_centers, box_sizes = groups[ObstacleKind.BOX]
        if box_centers:
            archetypes.append(
                rr.Boxes3D(
                    centers=np.stack(box_centers),
                    half_sizes=np.stack(box_sizes) / 2,
                    colors=[_OBSTACLE_RGBA],
                    fill_mode=rr.components.FillMode.Solid,
                )
            )
        sphere_centers, sphere_sizes = groups[ObstacleKind.SPHERE]
        if sphere_centers:
            archetypes.append(
                rr.Ellipsoids3D(
                    centers=np.stack(sphere_centers),
                    half_sizes=np.stack(sphere_sizes) / 2,
                    colors=[_OBSTACLE_RGBA],
                    fill_mode=rr.components.FillMode.Solid,
                )
            )
        cylinder_centers, cylinder_sizes = groups[ObstacleKind.CYLINDER]
        if cylinder_centers:
            sizes = np.stack(cylinder_sizes)
            archetypes.append(
                rr.Cylinders3D(
                    centers=np.stack(cylinder_centers),
                    radii=np.maximum(sizes[:, 0], sizes[:, 1]) / 2,
                    lengths=sizes[:, 2],
                    colors=[_OBSTACLE_RGBA],
                    fill_mode=rr.components.FillMode.Solid,
                )
            )
        if archetypes:
            self._stream.log("world/obstacles", *archetypes, static=True)

    def log_goals(
        self,
        ids: Sequence[int] | np.ndarray,
        goals: np.ndarray,
        *,
        tick: int | None = None,
        sim_time_s: float | None = None,
    ) -> None:
        """Goal positions `goals`, (n, 3) metres, world frame, labelled by id -> `world/goals`.

        Static unless tick and sim_time_s are given (goals that change during the run). Use one
        mode per run: in rerun static data of a component shadows all its temporal data.
        """
        static = self._set_time_or_static(tick, sim_time_s)
        id_list = [int(i) for i in np.asarray(ids).reshape(-1)]
        positions = np.asarray(goals, dtype=np.float32).reshape(len(id_list), 3)
        self._stream.log(
            "world/goals",
            rr.Points3D(
                positions,
                radii=0.04,
                colors=[drone_color_rgba(i) for i in id_list],
                labels=[f"goal {i}" for i in id_list],
                show_labels=False,  # 16 labels clutter the view; shown on hover
            ),
            static=static,
        )

    def log_terminal_sets(self, goals: dict[int, np.ndarray], outlines_m: Sequence[np.ndarray]) -> None:
        """Each drone's MPC terminal set drawn at its goal -> `world/terminal_sets` (static, one entity
        for all drones): the outlines (each (P, 3), metres, as offsets from the goal) of the set's
        slices, e.g. x-y at the goal's height and the x-z and y-z planes through it (the paper's
        Fig. 5), one strip per slice and drone, labelled by drone. The blueprint's visibility entry
        for the entity hides them."""
        strips = [np.asarray(o, dtype=np.float32).reshape(-1, 3) for o in outlines_m]
        ids = sorted(int(i) for i in goals)
        drawn = [s + np.asarray(goals[i], dtype=np.float32).reshape(1, 3) for i in ids for s in strips]
        owners = [i for i in ids for _ in strips]
        self._stream.log(
            TERMINAL_SETS_ENTITY,
            rr.LineStrips3D(drawn, radii=0.004, colors=[drone_color_rgba(i, alpha=200) for i in owners],
                            labels=[f"drone {i}" for i in owners], show_labels=False),
            static=True,
        )

    def log_path(
        self,
        drone_id: int,
        waypoints: np.ndarray,
        *,
        tick: int | None = None,
        sim_time_s: float | None = None,
    ) -> None:
        """Planned global path of one drone: waypoints (W, 3) metres, world frame, in flight
        order. Every drone's latest path is drawn on `world/paths` (one entity: a strip per drone
        and the waypoints), logged again whole when one changes.

        Static unless tick and sim_time_s are given (a path re-planned during the run; same
        static-shadows-temporal caveat as log_goals).
        """
        static = self._set_time_or_static(tick, sim_time_s)
        self._paths[int(drone_id)] = np.asarray(waypoints, dtype=np.float32).reshape(-1, 3)
        ids = sorted(self._paths)
        strips = [self._paths[i] for i in ids]
        self._stream.log(
            PATHS_ENTITY,
            rr.LineStrips3D(strips, radii=0.006, colors=[drone_color_rgba(i, alpha=140) for i in ids],
                            labels=[f"drone {i}" for i in ids], show_labels=False),
            rr.Points3D(np.concatenate(strips), radii=0.015,
                        colors=[drone_color_rgba(i, alpha=140) for i in ids for _ in self._paths[i]]),
            static=static,
        )

    # ------------------------------------------------------------------ per tick

    def _restyle(self, entity: str, archetype: type, ids: tuple[int, ...], tick: int, sim_time_s: float,
                 alpha: int = 255, show_labels: bool = False) -> None:
        """The colour and label of each instance of `entity` (one per drone of `ids`, in that order),
        logged at this time when its drones are not those of its last row."""
        if self._rosters.get(entity) == ids:
            return
        self._rosters[entity] = ids
        self._set_time(tick, sim_time_s)
        self._stream.log(entity, archetype.from_fields(
            colors=[drone_color_rgba(i, alpha) for i in ids], labels=[str(i) if show_labels else f"drone {i}"
                                                                      for i in ids],
            show_labels=show_labels))

    def forget_drone(self, drone_id: int) -> None:
        """Drop what this recording keeps of `drone_id` (its trail and last plan): for a drone that left
        or is flown by a new agent, whose trail starts again at its next pose."""
        self._trails.pop(int(drone_id), None)
        if self._plans.pop(int(drone_id), None) is not None:
            self._plans_changed = True
        self._styled_solve_plots.discard(int(drone_id))

    def log_states(
        self,
        tick: int,
        sim_time_s: float,
        ids: Sequence[int] | np.ndarray,
        position_m: np.ndarray,
        quaternion_xyzw: np.ndarray,
    ) -> None:
        """Poses of n drones at one tick.

        ids: (n,) drone ids. position_m: (n, 3) body origin in the world frame [m].
        quaternion_xyzw: (n, 4) rotation body -> world, scalar last (rerun's convention too).
        One row of `world/drones` (a box per drone) every call; the trails (`world/trails`, a strip
        per drone) on ticks that are multiples of trail_every_ticks.
        """
        self._check_open()
        self._maybe_send_pending(tick)
        id_list = tuple(int(i) for i in np.asarray(ids).reshape(-1))
        n = len(id_list)
        positions = np.asarray(position_m, dtype=np.float32).reshape(n, 3)
        quaternions = np.asarray(quaternion_xyzw, dtype=np.float32).reshape(n, 4)
        if not self._styled_drones:
            self._stream.log(DRONES_ENTITY, rr.Boxes3D.from_fields(
                half_sizes=[self.body_half_size_m], fill_mode=rr.components.FillMode.Solid), static=True)
            self._stream.log(TRAILS_ENTITY, rr.LineStrips3D.from_fields(radii=0.004), static=True)
            self._styled_drones = True
        self._restyle(DRONES_ENTITY, rr.Boxes3D, id_list, tick, sim_time_s, show_labels=n <= LABELLED_DRONES_MAX)
        self._emit(DRONES_ENTITY, rr.Boxes3D, tick, sim_time_s, centers=positions, quaternions=quaternions)
        for k, drone_id in enumerate(id_list):
            trail = self._trails.get(drone_id)
            if trail is None:
                trail = _Trail(np.zeros((self.trail_length, 3), dtype=np.float32))
                self._trails[drone_id] = trail
            trail.push(positions[k])
        if int(tick) % self.trail_every_ticks == 0:
            drawn = tuple(i for i in id_list if self._trails[i].count >= 2)
            if drawn:
                self._restyle(TRAILS_ENTITY, rr.LineStrips3D, drawn, tick, sim_time_s, alpha=180)
                self._emit(TRAILS_ENTITY, rr.LineStrips3D, tick, sim_time_s,
                           strips=[self._trails[i].ordered() for i in drawn])

    def log_plan(
        self,
        tick: int,
        sim_time_s: float,
        drone_id: int,
        positions_m: np.ndarray,
        plane_points: np.ndarray,
        plane_normals: np.ndarray,
        plane_half_size_m: float = 0.15,
    ) -> None:
        """One drone's MPC prediction and separating planes at one tick (world frame).

        positions_m: (N+1, 3) predicted positions, stage 0 first; plane_points: (M, 3) a point on
        each plane [m]; plane_normals: (M, 3) plane normals (any length), M may be 0. Kept as the
        drone's latest plan; every drone's latest goes out as one row of `world/plans` (a strip per
        drone) and one of `world/planes` (one Mesh3D of 2 triangles per plane, coloured by drone)
        once a plan of a later tick arrives (or at flush/close), at the time of the latest plan: one
        row per plan tick however the drones' plans and the states interleave on the bus.
        """
        self._check_open()
        self._maybe_send_pending(tick)
        if self._plans_time is not None and int(tick) > self._plans_time[0]:
            self._emit_plans()
        vertices, triangles, _ = plane_quads(plane_points, plane_normals, plane_half_size_m)
        self._plans[int(drone_id)] = (np.asarray(positions_m, dtype=np.float32).reshape(-1, 3), vertices, triangles)
        self._plans_changed = True
        if self._plans_time is None or int(tick) >= self._plans_time[0]:
            self._plans_time = (int(tick), float(sim_time_s))

    def _emit_plans(self) -> None:
        """One row of `world/plans` and `world/planes` with every drone's latest plan, if one changed."""
        if not self._plans_changed or self._plans_time is None:
            return
        self._plans_changed = False
        tick, sim_time_s = self._plans_time
        ids = tuple(sorted(self._plans))
        if not self._styled_plans:
            self._stream.log(PLANS_ENTITY, rr.LineStrips3D.from_fields(radii=0.006), static=True)
            self._styled_plans = True
        if ids:
            self._restyle(PLANS_ENTITY, rr.LineStrips3D, ids, tick, sim_time_s)
        self._emit(PLANS_ENTITY, rr.LineStrips3D, tick, sim_time_s, strips=[self._plans[i][0] for i in ids])
        # The planes by colour: one mesh per palette colour holds the planes of every drone of that
        # colour (a mesh has one colour; per-vertex colours would add a third to the file). Each
        # colour that had planes gets a row, empty if none are left, so stale planes do not linger;
        # all mesh components every row: latest-at is per component, so a stale triangle list would
        # otherwise index past an emptied vertex list. No vertex normals: unlit translucent quads.
        by_colour: dict[int, list[int]] = {}
        for i in ids:
            by_colour.setdefault(colour_slot(i), []).append(i)
        for slot in sorted(set(by_colour) | self._plane_slots):
            entity = f"{PLANES_ENTITY}/{slot}"
            if slot not in self._plane_slots:
                self._stream.log(entity, rr.Mesh3D.from_fields(
                    albedo_factor=drone_color_rgba(slot, _PLANE_ALPHA),
                    face_rendering=rr.components.MeshFaceRendering.DoubleSided), static=True)
                self._plane_slots.add(slot)
            members = by_colour.get(slot, [])
            vertices = [self._plans[i][1] for i in members]
            offsets = np.cumsum([0] + [len(v) for v in vertices[:-1]]).astype(np.uint32)
            self._emit(entity, rr.Mesh3D, tick, sim_time_s,
                       vertex_positions=np.concatenate(vertices) if members else np.zeros((0, 3), np.float32),
                       triangle_indices=(np.concatenate([self._plans[i][2] + off for i, off in zip(members, offsets)])
                                         if members else np.zeros((0, 3), np.uint32)))

    def log_scalars(
        self,
        tick: int,
        sim_time_s: float,
        solve_ms: Mapping[int, float],
        min_separation_m: float | None,
    ) -> None:
        """MPC solve times per drone [ms] -> `plots/solve_ms/<id>`; the smallest pairwise
        distance between drone centres [m] -> `plots/min_separation` (skipped if None/non-finite,
        e.g. with fewer than two drones)."""
        self._check_open()
        self._maybe_send_pending(tick)
        for drone_id, ms in solve_ms.items():
            drone_id = int(drone_id)
            entity = f"plots/solve_ms/{drone_id}"
            if drone_id not in self._styled_solve_plots:
                self._stream.log(
                    entity,
                    rr.SeriesLines(
                        names=[f"drone {drone_id}"], colors=[drone_color_rgba(drone_id)]
                    ),
                    static=True,
                )
                self._styled_solve_plots.add(drone_id)
            scalars = np.array([ms], dtype=np.float64)
            self._emit(entity, rr.Scalars, tick, sim_time_s, scalars=scalars)
        if min_separation_m is not None and np.isfinite(min_separation_m):
            if not self._styled_min_separation:
                self._stream.log(
                    "plots/min_separation",
                    rr.SeriesLines(names=["min separation"], colors=[(220, 50, 50, 255)]),
                    static=True,
                )
                self._styled_min_separation = True
            self._emit(
                "plots/min_separation",
                rr.Scalars,
                tick,
                sim_time_s,
                scalars=np.array([min_separation_m], dtype=np.float64),
            )

    def log_event(
        self, tick: int, sim_time_s: float, kind: str, text: str, level: str = "INFO"
    ) -> None:
        """A discrete event (collision, goal reached, solver failure...) -> `events` TextLog.

        level: TRACE/DEBUG/INFO/WARN(ING)/ERROR/CRITICAL; the kind is kept both in the text and as
        a separate `kind` component for filtering.
        """
        self._check_open()
        self._set_time(tick, sim_time_s)
        level_name = _LEVEL_ALIASES.get(level.upper(), level.upper())
        if level_name not in _LEVELS:
            log.warning("unknown log level %r, using INFO", level)
            level_name = "INFO"
        self._stream.log(
            "events",
            rr.TextLog(f"[{kind}] {text}", level=level_name),
            rr.AnyValues(kind=str(kind)),
        )
