"""PyBullet rigid-body world for the swarm: the only module in the project that imports pybullet.

Frames: world is z-up, gravity -z. Each drone is a single rigid base link whose frame is the body frame
of swarm.core.vehicle (x forward, y left, z up, origin at the centre of mass). Motors are driven by rpm; each
substep applies the wrench of a thrust KF rpm^2 along body z at each motor's position and the rotor drag
torque KM sum(sign_i rpm_i^2) about body z, i.e. exactly the wrench swarm.core.vehicle.Mixer predicts (as
one force at the centre of mass and one torque).
A drone given setpoints instead of rpm is flown by its own attitude loop (swarm.core.attitude), which
sets its rpm from its attitude before every substep, as the drone's board would.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pybullet as p

from swarm.core.attitude import AttitudeLoop
from swarm.core.choices import ContactKind, ObstacleKind
from swarm.core.vehicle import CF2X, PHYSICS_HZ, DroneParams
from world import aero as aero_model
from world.urdf import default_urdf_path

log = logging.getLogger(__name__)

GROUND = -1
"""Body id reported for the ground plane in contacts()."""

# Bullet reports manifold points that are still a few mm apart (distance > 0); only points at or below
# this distance count as touching. Distances include Bullet's ~1 mm collision margin per convex shape, so
# 0 means "within about a millimetre"; penetration is negative.
CONTACT_TOLERANCE_M = 0.0


# Column layout of PhysicsWorld._raw().
_POS, _QUAT, _VEL, _OMEGA, _EULER, _ROT = (
    slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13), slice(13, 16), slice(16, 25)
)
_RAW_WIDTH = 25


@dataclass(frozen=True)
class DroneStates:
    """States of all drones, rows in ascending drone id order.

    ids (n,) int; position (n, 3) m world; quaternion (n, 4) xyzw body->world; euler (n, 3) roll, pitch,
    yaw Z-Y-X rad; velocity (n, 3) m/s world; body_rates (n, 3) rad/s body frame; t_s sim time.
    """

    ids: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    euler: np.ndarray
    velocity: np.ndarray
    body_rates: np.ndarray
    t_s: float

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @property
    def state12(self) -> np.ndarray:
        """(n, 12) rows in swarm.core.vehicle layout [pos, vel, euler, body rates]."""
        return np.hstack([self.position, self.velocity, self.euler, self.body_rates])

    def index(self, drone_id: int) -> int:
        """Row of `drone_id` (KeyError if absent)."""
        i = int(np.searchsorted(self.ids, drone_id))
        if i >= len(self.ids) or self.ids[i] != drone_id:
            raise KeyError(drone_id)
        return i


class PhysicsWorld:
    """A PyBullet world with quadrotors driven by motor rpm and static obstacles.

    physics_hz: physics rate (one step() substep = 1 / physics_hz s). bounds: optional
    ((xmin, ymin, zmin), (xmax, ymax, zmax)) arena in m, used by out_of_bounds(). ground: add a z = 0
    plane. aero: apply ground effect, rotor drag and downwash (world.aero).
    """

    def __init__(
        self,
        physics_hz: float = PHYSICS_HZ,
        params: DroneParams = CF2X,
        bounds=None,
        ground: bool = True,
        aero: bool = False,
        aero_params: aero_model.AeroParams = aero_model.DEFAULT_AERO,
    ):
        if not physics_hz > 0:
            raise ValueError(f"physics_hz must be positive, got {physics_hz}")
        self.physics_hz = float(physics_hz)
        self.dt_s = 1.0 / self.physics_hz
        self.params = params
        self.aero = bool(aero)
        self.aero_params = aero_params
        self.bounds = None if bounds is None else np.asarray(bounds, float).reshape(2, 3)
        self.t_s = 0.0
        self.physics_step = 0

        # Own client: never the implicit default, so several worlds can live in one process.
        self._cid = p.connect(p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("pybullet.connect(DIRECT) failed")
        p.resetSimulation(physicsClientId=self._cid)
        p.setGravity(0.0, 0.0, -params.gravity_mps2, physicsClientId=self._cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt_s, numSubSteps=0, physicsClientId=self._cid)
        self._urdf = str(default_urdf_path(params))

        self._ground_body: int | None = None
        if ground:
            shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self._cid)
            self._ground_body = p.createMultiBody(
                baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=self._cid
            )
        self._obstacles: dict[int, str] = {}

        self._body_of: dict[int, int] = {}  # drone id -> pybullet body
        self._drone_of: dict[int, int] = {}  # pybullet body -> drone id
        self._rpm_of: dict[int, np.ndarray] = {}
        self._setpoint_of: dict[int, np.ndarray | None] = {}  # None: flown by rpm
        # Sorted views, rebuilt on add/remove.
        self._ids = np.zeros(0, dtype=int)
        self._bodies: list[int] = []
        self._rpm = np.zeros((0, 4))
        self._setpoints = np.zeros((0, 4))
        self._on_loop = np.zeros(0, dtype=bool)
        self._loop_rows = np.zeros(0, dtype=np.int64)  # rows on their attitude loop
        self.attitude_loop = AttitudeLoop(params)

        self._motor_xy = np.asarray(params.motor_positions_m, float)  # (4, 2) in the body frame
        self._yaw_signs = params.motor_yaw_signs

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._cid is not None and self._cid >= 0:
            try:
                p.disconnect(physicsClientId=self._cid)
            except p.error:
                log.debug("pybullet client %s already disconnected", self._cid)
            self._cid = -1

    def __enter__(self) -> PhysicsWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def client_id(self) -> int:
        return self._cid

    # ------------------------------------------------------------------ bodies
    def add_obstacle(self, kind: str, center, size) -> int:
        """Static collision body; box size = full extents (3,), sphere [radius], cylinder [radius, height] (z-axis)."""
        size = np.atleast_1d(np.asarray(size, float))
        center = [float(c) for c in np.asarray(center, float).reshape(3)]
        if kind == ObstacleKind.BOX:
            shape = p.createCollisionShape(
                p.GEOM_BOX, halfExtents=(size.reshape(3) / 2.0).tolist(), physicsClientId=self._cid
            )
        elif kind == ObstacleKind.SPHERE:
            shape = p.createCollisionShape(p.GEOM_SPHERE, radius=float(size[0]), physicsClientId=self._cid)
        elif kind == ObstacleKind.CYLINDER:
            shape = p.createCollisionShape(
                p.GEOM_CYLINDER, radius=float(size[0]), height=float(size[1]), physicsClientId=self._cid
            )
        else:
            raise ValueError(f"unknown obstacle kind {kind!r}, expected one of {', '.join(ObstacleKind)}")
        body = p.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=center, physicsClientId=self._cid
        )
        self._obstacles[body] = kind
        return body

    def add_drone(self, drone_id: int, position, yaw_rad: float = 0.0, mass_kg: float | None = None) -> None:
        """Spawn drone `drone_id` at rest at world `position` (m) with heading yaw_rad; motors off.

        mass_kg overrides the physical mass (the controller still assumes params.mass_kg); the inertia
        is scaled by the same ratio, as for a uniformly denser body.
        """
        drone_id = int(drone_id)
        if drone_id in self._body_of:
            raise ValueError(f"drone {drone_id} already exists")
        quat = p.getQuaternionFromEuler([0.0, 0.0, float(yaw_rad)])
        body = p.loadURDF(
            self._urdf,
            basePosition=[float(c) for c in np.asarray(position, float).reshape(3)],
            baseOrientation=quat,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=self._cid,
        )
        # Drag is modelled explicitly (world.aero); Bullet's default damping would add hidden drag.
        p.changeDynamics(
            body,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=self._cid,
        )
        if mass_kg is not None:
            ratio = float(mass_kg) / self.params.mass_kg
            # Both in one call: a mass change alone makes Bullet recompute inertia from the collision shape.
            p.changeDynamics(
                body,
                -1,
                mass=float(mass_kg),
                localInertiaDiagonal=(np.diag(self.params.inertia_kgm2) * ratio).tolist(),
                physicsClientId=self._cid,
            )
        self._body_of[drone_id] = body
        self._drone_of[body] = drone_id
        self._rpm_of[drone_id] = np.zeros(4)
        self._setpoint_of[drone_id] = None
        self._rebuild()

    def remove_drone(self, drone_id: int) -> None:
        """Delete drone `drone_id` from the world (KeyError if absent)."""
        body = self._body_of.pop(int(drone_id))
        del self._drone_of[body]
        del self._rpm_of[int(drone_id)]
        del self._setpoint_of[int(drone_id)]
        p.removeBody(body, physicsClientId=self._cid)
        self._rebuild()

    def _rebuild(self) -> None:
        self._ids = np.array(sorted(self._body_of), dtype=int)
        self._bodies = [self._body_of[i] for i in self._ids]
        self._rpm = np.array([self._rpm_of[i] for i in self._ids]).reshape(-1, 4)
        # Keep per-drone rpm rows as views into the sorted array so set_rpm writes one place.
        for row, i in enumerate(self._ids):
            self._rpm_of[int(i)] = self._rpm[row]
        setpoints = [self._setpoint_of[int(i)] for i in self._ids]
        self._on_loop = np.array([sp is not None for sp in setpoints], dtype=bool)
        self._loop_rows = np.flatnonzero(self._on_loop)
        self._setpoints = np.array([np.zeros(4) if sp is None else sp for sp in setpoints]).reshape(-1, 4)
        for row, i in enumerate(self._ids):
            if self._on_loop[row]:
                self._setpoint_of[int(i)] = self._setpoints[row]

    @property
    def drone_ids(self) -> list[int]:
        """Drone ids in ascending order."""
        return [int(i) for i in self._ids]

    @property
    def obstacle_ids(self) -> list[int]:
        return sorted(self._obstacles)

    def mass_properties(self, drone_id: int) -> tuple[float, np.ndarray]:
        """(mass kg, (3,) principal inertia kg m^2) of a drone as PyBullet simulates it."""
        info = p.getDynamicsInfo(self._body_of[int(drone_id)], -1, physicsClientId=self._cid)
        return float(info[0]), np.array(info[2], float)

    def body_id(self, drone_id: int) -> int:
        """PyBullet body of a drone (for tests and tooling)."""
        return self._body_of[int(drone_id)]

    # ------------------------------------------------------------------ actuation
    def set_rpm(self, drone_id: int, rpm) -> None:
        """Command motor speeds (4,) rpm, clipped to [0, params.max_rpm]; held until changed. NaN -> 0."""
        rpm = np.asarray(rpm, float).reshape(4)
        if not np.all(np.isfinite(rpm)):
            # A NaN force would poison the whole Bullet world, not just this drone.
            log.warning("drone %s: non-finite rpm %s, motors set to 0", drone_id, rpm)
            rpm = np.nan_to_num(rpm, nan=0.0, posinf=self.params.max_rpm, neginf=0.0)
        np.clip(rpm, 0.0, self.params.max_rpm, out=self._rpm_of[int(drone_id)])
        if self._setpoint_of[int(drone_id)] is not None:
            self._setpoint_of[int(drone_id)] = None
            self._rebuild()

    def set_setpoint(self, drone_id: int, setpoint) -> None:
        """Fly a drone by its attitude loop from now on: (4,) [thrust N, roll rad, pitch rad, yaw rate
        rad/s], clipped to the loop's limits; held until changed. Non-finite: level, hover thrust."""
        drone_id = int(drone_id)
        sp = np.asarray(setpoint, float).reshape(4)
        if not np.all(np.isfinite(sp)):
            log.warning("drone %s: non-finite setpoint %s, levelled at hover thrust", drone_id, sp)
            sp = self.params.hover_input.copy()
        sp = np.clip(sp, self.attitude_loop.lower, self.attitude_loop.upper)
        row = self._setpoint_of[drone_id]
        if row is None:
            self._setpoint_of[drone_id] = sp
            self._rebuild()
        else:
            row[:] = sp

    def all_setpoints(self) -> np.ndarray:
        """(n, 4) copy of each drone's attitude-loop setpoint (zeros for a drone flown by rpm)."""
        return np.where(self._on_loop[:, None], self._setpoints, 0.0)

    def rpm(self, drone_id: int) -> np.ndarray:
        """Copy of the commanded (clipped) rpm (4,)."""
        return self._rpm_of[int(drone_id)].copy()

    def all_rpm(self) -> np.ndarray:
        """(n, 4) copy of every drone's commanded (clipped) rpm, rows in `drone_ids` order."""
        return self._rpm.copy()

    def step(self, n_substeps: int = 1) -> None:
        """Advance n_substeps physics steps. Before each one the attitude loops set their drones' rpm,
        and each drone gets its motors' wrench (with the aero forces) as one force at its centre of mass
        and one torque, in its body frame: the wrench of a thrust at each motor, in two PyBullet calls
        per drone instead of five (calls are most of the world's time)."""
        cid = self._cid
        kf, km = self.params.kf_n_per_rpm2, self.params.km_nm_per_rpm2
        apply_force, apply_torque = p.applyExternalForce, p.applyExternalTorque
        link_frame = p.LINK_FRAME
        looped = bool(self._on_loop.any())
        origin = [0.0, 0.0, 0.0]
        forces: list = []
        torques: list = []
        wake_pairs = None
        add = np.add.reduce  # (ufunc calls: numpy's Python wrappers cost more than the sums of 4-64 rows)
        for substep in range(int(n_substeps)):
            if self._bodies and (looped or self.aero or substep == 0):
                kinematics = self._kinematics() if looped or self.aero else None
                if looped:
                    self._run_attitude_loops(kinematics)
                rpm2 = self._rpm * self._rpm
                thrust = kf * rpm2  # (n, 4) N per motor
                force = np.zeros((len(self._bodies), 3))
                if self.aero:
                    if wake_pairs is None:  # the pairs that may meet in a wake before this call ends
                        wake_pairs = aero_model.downwash_pairs(kinematics[0], kinematics[1], n_substeps * self.dt_s,
                                                               self.aero_params)
                    thrust, extra_world = self._aero_terms(thrust, kinematics, wake_pairs)
                    force += np.matmul(extra_world[:, None, :], kinematics[3])[:, 0]  # R^T f: in the body frame
                force[:, 2] += add(thrust, axis=1)
                torque = np.empty_like(force)
                torque[:, 0] = thrust @ self._motor_xy[:, 1]  # sum of r_i x (0, 0, f_i)
                torque[:, 1] = -(thrust @ self._motor_xy[:, 0])
                torque[:, 2] = km * (rpm2 @ self._yaw_signs)
                forces, torques = force.tolist(), torque.tolist()
            # PyBullet clears external forces after every stepSimulation, so re-apply each substep.
            for body, f, tau in zip(self._bodies, forces, torques):
                apply_force(body, -1, f, origin, link_frame, physicsClientId=cid)
                apply_torque(body, -1, tau, link_frame, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
            self.physics_step += 1
        # Recomputed from the count so a long run does not accumulate float error.
        self.t_s = self.physics_step * self.dt_s

    def _kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position (n, 3), velocity (n, 3), angular velocity (n, 3) world, R (n, 3, 3) body->world) of
        every drone, in three PyBullet calls each."""
        cid = self._cid
        get_pose, get_vel, to_matrix = p.getBasePositionAndOrientation, p.getBaseVelocity, p.getMatrixFromQuaternion
        rows = []
        for body in self._bodies:
            pos, quat = get_pose(body, physicsClientId=cid)
            vel, omega = get_vel(body, physicsClientId=cid)
            rows.append(pos + vel + omega + to_matrix(quat))
        raw = np.array(rows, dtype=float)
        return raw[:, 0:3], raw[:, 3:6], raw[:, 6:9], raw[:, 9:18].reshape(-1, 3, 3)

    def _run_attitude_loops(self, kinematics) -> None:
        """Set the rpm of every drone on its attitude loop from its attitude now."""
        _, _, omega, rot = kinematics
        every = len(self._loop_rows) == len(self._bodies)
        if not every:
            rows = self._loop_rows
            rot, omega = rot[rows], omega[rows]
        body_rates = np.matmul(omega[:, None, :], rot)[:, 0]  # R^T w
        # Z-Y-X Euler angles from R (as PyBullet's getEulerFromQuaternion gives them)
        euler = np.empty((len(rot), 3))
        euler[:, 0] = np.arctan2(rot[:, 2, 1], rot[:, 2, 2])
        euler[:, 1] = np.arcsin(np.minimum(np.maximum(-rot[:, 2, 0], -1.0), 1.0))
        euler[:, 2] = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
        if every:
            self._rpm[:] = self.attitude_loop.rpm(euler, body_rates, self._setpoints)
        else:
            self._rpm[rows] = self.attitude_loop.rpm(euler, body_rates, self._setpoints[rows])

    def _aero_terms(self, thrust: np.ndarray, kinematics, wake_pairs) -> tuple[np.ndarray, np.ndarray]:
        """(per-motor thrust incl. ground effect (n, 4), extra world force (n, 3): drag and downwash
        within the (below, above) pairs that may meet in a wake, aero.downwash_pairs)."""
        pos, vel, _, rot = kinematics
        a = self.aero_params
        motor_thrust = thrust
        if self._ground_body is not None:
            # Height of each rotor above the ground plane: z + (R [x_i, y_i, 0])_z.
            prop_z = pos[:, 2:3] + rot[:, 2, :2] @ self._motor_xy.T
            upright = rot[:, 2, 2] > 0.0
            motor_thrust = thrust + aero_model.ground_effect_thrust_n(thrust, prop_z, upright, a)
        vel_body = np.matmul(vel[:, None, :], rot)[:, 0]  # R^T v
        drag_world = np.matmul(rot, aero_model.drag_force_body_n(self._rpm, vel_body, a)[:, :, None])[:, :, 0]
        downwash = aero_model.downwash_force_world_n(pos, thrust.sum(axis=1), aero=a, pairs=wake_pairs)
        return motor_thrust, drag_world + downwash

    # ------------------------------------------------------------------ state
    def _raw(self) -> np.ndarray:
        """(n, 25) rows [pos 3, quat 4, vel 3, omega_world 3, euler 3, R row-major 9] for the sorted drones.

        One tuple per drone and a single array conversion: PyBullet's C helpers for Euler angles and
        the rotation matrix are cheaper than numpy on such small arrays.
        """
        cid = self._cid
        get_pose = p.getBasePositionAndOrientation
        get_vel = p.getBaseVelocity
        to_euler = p.getEulerFromQuaternion
        to_matrix = p.getMatrixFromQuaternion
        rows = []
        for body in self._bodies:
            pos, quat = get_pose(body, physicsClientId=cid)
            vel, omega = get_vel(body, physicsClientId=cid)
            rows.append(pos + quat + vel + omega + to_euler(quat) + to_matrix(quat))
        return np.array(rows, dtype=float).reshape(-1, _RAW_WIDTH)

    def states(self) -> DroneStates:
        """All drone states (fresh arrays each call, safe to keep)."""
        raw = self._raw()
        rot = raw[:, _ROT].reshape(-1, 3, 3)
        # getBaseVelocity gives world-frame angular velocity; the model wants body rates R^T w.
        body_rates = np.matmul(raw[:, None, _OMEGA], rot)[:, 0, :]
        return DroneStates(
            ids=self._ids.copy(),
            position=raw[:, _POS],
            quaternion=raw[:, _QUAT],
            euler=raw[:, _EULER],
            velocity=raw[:, _VEL],
            body_rates=body_rates,
            t_s=self.t_s,
        )

    def state_vector(self, drone_id: int) -> np.ndarray:
        """(12,) state of one drone in swarm.core.vehicle layout [pos, vel, euler, body rates]."""
        cid = self._cid
        body = self._body_of[int(drone_id)]
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        vel, (wx, wy, wz) = p.getBaseVelocity(body, physicsClientId=cid)
        m = p.getMatrixFromQuaternion(quat)  # R row-major; body rates = R^T w
        rates = (
            m[0] * wx + m[3] * wy + m[6] * wz,
            m[1] * wx + m[4] * wy + m[7] * wz,
            m[2] * wx + m[5] * wy + m[8] * wz,
        )
        return np.array(pos + vel + p.getEulerFromQuaternion(quat) + rates, dtype=float)

    def reset_drone(self, drone_id: int, position, yaw_rad: float = 0.0, velocity=(0.0, 0.0, 0.0),
                    roll_pitch_rad=(0.0, 0.0), angular_velocity_radps=(0.0, 0.0, 0.0)) -> None:
        """Teleport a drone: Z-Y-X Euler attitude (roll, pitch, yaw_rad), world velocity and world
        angular velocity (by default level, not rotating)."""
        body = self._body_of[int(drone_id)]
        roll, pitch = (float(a) for a in roll_pitch_rad)
        quat = p.getQuaternionFromEuler([roll, pitch, float(yaw_rad)])
        p.resetBasePositionAndOrientation(
            body, [float(c) for c in np.asarray(position, float).reshape(3)], quat, physicsClientId=self._cid
        )
        p.resetBaseVelocity(
            body, [float(v) for v in np.asarray(velocity, float).reshape(3)],
            [float(w) for w in np.asarray(angular_velocity_radps, float).reshape(3)], physicsClientId=self._cid,
        )

    # ------------------------------------------------------------------ queries
    def contacts(self) -> list[tuple[ContactKind, int, int]]:
        """Touching pairs after the last step, sorted and unique.

        ("drone-drone", a, b) drone ids a < b; ("drone-obstacle", drone id, obstacle body id);
        ("drone-ground", drone id, GROUND).
        """
        found: set[tuple[ContactKind, int, int]] = set()
        drone_of = self._drone_of
        for pt in p.getContactPoints(physicsClientId=self._cid):
            if pt[8] > CONTACT_TOLERANCE_M:
                continue
            a, b = pt[1], pt[2]
            da, db = drone_of.get(a), drone_of.get(b)
            if da is None and db is None:
                continue
            if da is not None and db is not None:
                found.add((ContactKind.DRONE_DRONE, min(da, db), max(da, db)))
                continue
            drone, other = (da, b) if da is not None else (db, a)
            if other == self._ground_body:
                found.add((ContactKind.DRONE_GROUND, drone, GROUND))
            elif other in self._obstacles:
                found.add((ContactKind.DRONE_OBSTACLE, drone, other))
        return sorted(found)

    def min_separation(self) -> float:
        """Smallest centre-to-centre distance between any two drones (m); inf with fewer than two."""
        if len(self._bodies) < 2:
            return float("inf")
        pos = self._raw()[:, _POS]
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
        d[np.diag_indices_from(d)] = np.inf
        return float(d.min())

    def out_of_bounds(self) -> list[int]:
        """Ids of drones whose centre is outside `bounds` (empty if no bounds)."""
        if self.bounds is None or not self._bodies:
            return []
        pos = self._raw()[:, _POS]
        outside = np.any((pos < self.bounds[0]) | (pos > self.bounds[1]), axis=1)
        return [int(i) for i in self._ids[outside]]
