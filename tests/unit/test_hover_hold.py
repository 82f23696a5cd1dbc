"""HoverHold: LQR position hold, on PyBullet and on the model's nonlinear plant."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.hold import HoverHold
from swarm.core.vehicle import CF2X, NonlinearQuadrotor
from world.physics import PhysicsWorld

HOLD = np.array([0.5, -0.2, 1.0])
OFFSET = np.array([0.3, -0.3, 0.3])


def settle_time(positions: np.ndarray, target: np.ndarray, dt_s: float, tol_m: float = 0.02) -> float:
    """First time after which the distance to target stays below tol_m (inf if never)."""
    err = np.linalg.norm(positions - target, axis=1)
    outside = np.nonzero(err >= tol_m)[0]
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(err) - 1:
        return np.inf
    return (outside[-1] + 1) * dt_s


def test_gain_is_stabilising_and_equilibrium_gives_hover():
    hold = HoverHold(1 / 48)
    closed = hold.model.a - hold.model.b @ hold.k
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 0.999
    x = np.zeros(12)
    x[:3] = HOLD
    np.testing.assert_allclose(hold.rpm(x, HOLD), np.full(4, CF2X.hover_rpm), rtol=1e-9)


def test_position_error_is_clipped():
    hold = HoverHold(1 / 48, max_position_error_m=0.5)
    far, edge = np.zeros(12), np.zeros(12)
    far[:3] = HOLD + [10.0, -10.0, 10.0]
    edge[:3] = HOLD + [0.5, -0.5, 0.5]
    np.testing.assert_allclose(hold.rpm(far, HOLD), hold.rpm(edge, HOLD))
    assert np.all(hold.rpm(far, HOLD) <= CF2X.max_rpm)


@pytest.mark.parametrize("yaw_rad", [0.0, 2.0])
@pytest.mark.parametrize("substeps", [1, 5])
def test_returns_from_offset_in_pybullet(yaw_rad, substeps):
    hz = 240
    dt_s = substeps / hz
    hold = HoverHold(dt_s)
    n = int(6.0 / dt_s)
    positions = np.empty((n, 3))
    max_tilt = 0.0
    with PhysicsWorld(physics_hz=hz) as world:
        world.add_drone(0, HOLD + OFFSET, yaw_rad=yaw_rad)
        for k in range(n):
            x = world.state_vector(0)
            positions[k] = x[:3]
            max_tilt = max(max_tilt, abs(x[6]), abs(x[7]))
            world.set_rpm(0, hold.rpm(x, HOLD, yaw_rad=yaw_rad))
            world.step(substeps)
        final = world.state_vector(0)
    assert settle_time(positions, HOLD, dt_s) < 5.0
    assert np.linalg.norm(final[:3] - HOLD) < 5e-3
    assert abs(final[8] - yaw_rad) < 0.02
    assert max_tilt < 0.35  # gentle, no lurch


def test_returns_from_offset_on_nonlinear_model():
    dt_s = 1 / 48
    hold = HoverHold(dt_s)
    plant = NonlinearQuadrotor(CF2X)
    x = np.zeros(12)
    x[:3] = HOLD + OFFSET
    x[8] = -1.0
    n = int(6.0 / dt_s)
    positions = np.empty((n, 3))
    for k in range(n):
        positions[k] = x[:3]
        wrench = hold.mixer.wrench_from_rpm(hold.rpm(x, HOLD))
        x = plant.step(x, wrench, dt_s)
    assert settle_time(positions, HOLD, dt_s) < 5.0
    assert np.linalg.norm(x[:3] - HOLD) < 5e-3
    assert np.linalg.norm(x[3:6]) < 1e-2


def test_far_displacement_stays_gentle():
    dt_s = 1 / 48
    hold = HoverHold(dt_s)
    plant = NonlinearQuadrotor(CF2X)
    x = np.zeros(12)
    x[:3] = HOLD + [3.0, 0.0, 0.0]
    speeds, tilts = [], []
    for _ in range(int(8.0 / dt_s)):
        x = plant.step(x, hold.mixer.wrench_from_rpm(hold.rpm(x, HOLD)), dt_s)
        speeds.append(np.linalg.norm(x[3:6]))
        tilts.append(abs(x[7]))
    assert max(speeds) < 1.0 and max(tilts) < 0.3
    assert np.linalg.norm(x[:3] - HOLD) < 0.02


def test_following_a_moving_point_keeps_the_drone_moving_with_it():
    """The world bridges a gap in a drone's commands by following its agent's predicted trajectory."""
    hold = HoverHold(1.0 / 48.0)
    plant = NonlinearQuadrotor()
    x = np.zeros(12)
    x[:3] = [0.0, 0.0, 1.0]
    x[3] = 0.5  # flying +x at 0.5 m/s, exactly on the moving point
    point = x[:3].copy()
    for _ in range(48):
        x = plant.step(x, hold.wrench(x, point, 0.0, velocity_mps=np.array([0.5, 0.0, 0.0])), 1.0 / 48.0)
        point = point + np.array([0.5, 0.0, 0.0]) / 48.0
    assert np.linalg.norm(x[:3] - point) < 0.01 and abs(x[3] - 0.5) < 0.01
    stopped = np.zeros(12)
    stopped[:3], stopped[3] = [0.0, 0.0, 1.0], 0.5
    braking = hold.wrench(stopped, stopped[:3])  # no velocity given: the point stands still
    assert braking[2] < 0  # pitch back (negative tau_y) to brake the +x motion


# fast, tilted, spinning states (from a drone handed to the hold mid-manoeuvre on a loaded machine)
# that flipped the drone onto the ground when each motor was clipped on its own
HARD_RECOVERIES = [  # velocity m/s, roll and pitch rad, yaw rad, world angular velocity rad/s
    ((-1.71, 2.26, -1.73), (0.01, -0.43), -1.34, (-2.93, -3.63, -2.6)),
    ((-1.68, -2.38, -2.17), (0.56, 0.17), -0.9, (2.04, -3.48, -2.67)),
]


@pytest.mark.parametrize("velocity, roll_pitch, yaw_rad, spin", HARD_RECOVERIES)
def test_a_fast_tilted_spinning_drone_is_caught_without_losing_height(velocity, roll_pitch, yaw_rad, spin):
    dt_s = 5 / 240
    hold = HoverHold(dt_s)
    start = np.array([0.0, 0.0, 1.3])
    lowest = np.inf
    with PhysicsWorld(physics_hz=240) as world:
        world.add_drone(0, start)
        world.reset_drone(0, start, yaw_rad=yaw_rad, velocity=velocity, roll_pitch_rad=roll_pitch,
                          angular_velocity_radps=spin)
        for _ in range(int(4.0 / dt_s)):
            x = world.state_vector(0)
            lowest = min(lowest, x[2])
            world.set_rpm(0, hold.rpm(x, start, yaw_rad=yaw_rad))
            world.step(5)
        final = world.state_vector(0)
        assert not world.contacts()
    assert lowest > 0.6, lowest
    assert np.linalg.norm(final[:3] - start) < 0.05


def test_a_state_on_the_ground_approach_line_is_never_caught_by_the_worlds_ground_guard():
    from swarm.core.hold import GUARD_BRAKE_MPS2, GUARD_HEIGHT_M, GUARD_LOOKAHEAD_S, ground_approach

    v_max = 2.0
    k, clearance_m = ground_approach(v_max)
    for vz in np.linspace(-v_max, 0.0, 41):
        height_m = clearance_m - k * vz  # on the line: z + k vz = clearance
        stopping_m = -vz * GUARD_LOOKAHEAD_S + vz * vz / (2.0 * GUARD_BRAKE_MPS2)
        assert height_m - stopping_m >= GUARD_HEIGHT_M  # the guard's own test of a drone it lets fly
