"""PhysicsWorld on real PyBullet (DIRECT, no sockets): forces, frames, contacts, bookkeeping, aero."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from swarm.core.vehicle import CF2X, Mixer, rotation_matrix
from world import aero
from world.physics import GROUND, PhysicsWorld
from world.urdf import SHIPPED_URDF, default_urdf_path, urdf_text, write_cf2x_urdf

HZ = 240
G = CF2X.gravity_mps2
HOVER = np.full(4, CF2X.hover_rpm)


@pytest.fixture
def world():
    with PhysicsWorld(physics_hz=HZ) as w:
        yield w


# ---------------------------------------------------------------- URDF
def test_shipped_urdf_matches_generator(tmp_path):
    written = write_cf2x_urdf(tmp_path / "cf2x.urdf")
    assert written.read_text() == urdf_text(CF2X)
    assert SHIPPED_URDF.read_text() == written.read_text(), "regenerate world/assets/cf2x.urdf"


def test_default_urdf_path_is_cached_and_keyed_by_params():
    a = default_urdf_path()
    assert a == default_urdf_path() and a.read_text() == urdf_text(CF2X)
    other = default_urdf_path(type(CF2X)(mass_kg=0.03))
    assert other != a and "0.03" in other.read_text()


def test_loaded_body_has_model_mass_and_inertia(world):
    world.add_drone(0, [0, 0, 1])
    mass, inertia = world.mass_properties(0)
    assert mass == pytest.approx(CF2X.mass_kg)
    np.testing.assert_allclose(inertia, np.diag(CF2X.inertia_kgm2), rtol=1e-9)


# ---------------------------------------------------------------- forces
def test_hover_rpm_holds_position(world):
    world.add_drone(0, [0.5, -0.5, 1.0], yaw_rad=0.7)
    world.set_rpm(0, HOVER)
    world.step(HZ)
    s = world.states()
    assert s.t_s == pytest.approx(1.0) and world.physics_step == HZ
    assert np.linalg.norm(s.position[0] - [0.5, -0.5, 1.0]) < 3e-3
    assert np.linalg.norm(s.velocity[0]) < 1e-2


def test_zero_rpm_free_fall_matches_gravity(world):
    z0 = 10.0
    world.add_drone(0, [0, 0, z0])
    world.step(HZ)  # 1 s
    x = world.state_vector(0)
    drop = z0 - x[2]
    assert drop == pytest.approx(0.5 * G * 1.0**2, rel=0.01)
    assert x[5] == pytest.approx(-G * 1.0, rel=0.01)
    assert np.abs(x[[0, 1, 3, 4]]).max() < 1e-9


def test_rpm_is_clipped(world):
    world.add_drone(0, [0, 0, 1])
    world.set_rpm(0, [-100.0, 0.0, 1e9, CF2X.hover_rpm])
    np.testing.assert_allclose(world.rpm(0), [0.0, 0.0, CF2X.max_rpm, CF2X.hover_rpm])
    world.set_rpm(0, [np.nan, CF2X.hover_rpm, CF2X.hover_rpm, CF2X.hover_rpm])
    np.testing.assert_allclose(world.rpm(0), [0.0, CF2X.hover_rpm, CF2X.hover_rpm, CF2X.hover_rpm])
    world.step(10)
    assert np.all(np.isfinite(world.state_vector(0)))


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torque_signs_and_magnitude_agree_with_mixer(world, axis, sign):
    mixer = Mixer(CF2X)
    tau = np.zeros(3)
    tau[axis] = sign * (2e-4 if axis < 2 else 1e-4)
    rpm = mixer.rpm(CF2X.hover_input + np.concatenate([[0.0], tau]))
    predicted = mixer.wrench_from_rpm(rpm)
    assert np.sign(predicted[1 + axis]) == sign
    world.add_drone(0, [0, 0, 2.0])
    world.set_rpm(0, rpm)
    n = 12
    world.step(n)
    rates = world.states().body_rates[0]
    expected = predicted[1 + axis] / np.diag(CF2X.inertia_kgm2)[axis] * n / HZ
    assert np.sign(rates[axis]) == sign
    assert rates[axis] == pytest.approx(expected, rel=0.03)
    others = np.delete(rates, axis)
    assert np.abs(others).max() < 0.02 * abs(expected)


def test_body_rates_are_in_body_frame_for_yawed_drone(world):
    yaw = np.pi / 2
    world.add_drone(0, [0, 0, 2.0], yaw_rad=yaw)
    rpm = Mixer(CF2X).rpm(CF2X.hover_input + [0.0, 2e-4, 0.0, 0.0])  # +roll torque
    world.set_rpm(0, rpm)
    world.step(12)
    s = world.states()
    p_rate, q_rate, _ = s.body_rates[0]
    # Rolling about body x, which points along world +y at yaw 90 deg: world omega is along +y,
    # so an unrotated world vector would show up as q, not p.
    assert p_rate > 0.1 and abs(q_rate) < 0.01 * p_rate
    assert s.euler[0, 2] == pytest.approx(yaw, abs=1e-3)
    assert s.euler[0, 0] > 0.0  # positive roll
    np.testing.assert_allclose(world.state_vector(0), s.state12[0], atol=1e-12)


def test_heavier_drone_sinks_at_hover_rpm(world):
    world.add_drone(0, [0, 0, 2.0])
    world.add_drone(1, [1, 0, 2.0], mass_kg=1.2 * CF2X.mass_kg)
    mass, inertia = world.mass_properties(1)
    assert mass == pytest.approx(1.2 * CF2X.mass_kg)
    np.testing.assert_allclose(inertia, 1.2 * np.diag(CF2X.inertia_kgm2), rtol=1e-9)
    for i in world.drone_ids:
        world.set_rpm(i, HOVER)
    world.step(HZ // 2)
    s = world.states()
    t = 0.5
    expected_drop = 0.5 * G * (1 - 1 / 1.2) * t**2
    assert 2.0 - s.position[1, 2] == pytest.approx(expected_drop, rel=0.02)
    assert abs(2.0 - s.position[0, 2]) < 1e-3


# ---------------------------------------------------------------- bookkeeping
def test_add_remove_mid_run_keeps_sorted_rows_and_commands(world):
    world.add_drone(5, [0, 0, 1])
    world.add_drone(2, [1, 0, 1])
    assert world.drone_ids == [2, 5]
    for i in world.drone_ids:
        world.set_rpm(i, HOVER)
    world.step(24)
    world.add_drone(9, [2, 0, 1])  # motors off: falls
    world.step(24)
    world.remove_drone(2)
    assert world.drone_ids == [5, 9]
    np.testing.assert_allclose(world.rpm(5), HOVER)
    world.step(48)
    s = world.states()
    np.testing.assert_array_equal(s.ids, [5, 9])
    assert s.position.shape == (2, 3) and s.body_rates.shape == (2, 3)
    assert abs(s.position[s.index(5), 2] - 1.0) < 1e-3  # still hovering
    t_fall = 72 / HZ
    assert 1.0 - s.position[s.index(9), 2] == pytest.approx(0.5 * G * t_fall**2, rel=0.02)
    with pytest.raises(KeyError):
        world.state_vector(2)
    with pytest.raises(ValueError):
        world.add_drone(5, [0, 0, 1])
    world.add_drone(2, [1, 0, 1])  # id can be reused
    assert world.drone_ids == [2, 5, 9]


def test_two_worlds_in_one_process_are_independent():
    with PhysicsWorld() as a, PhysicsWorld() as b:
        assert a.client_id != b.client_id
        a.add_drone(0, [0, 0, 5])
        b.add_drone(0, [0, 0, 5])
        a.step(HZ // 4)
        assert a.state_vector(0)[2] < 4.8
        assert b.state_vector(0)[2] == pytest.approx(5.0) and b.t_s == 0.0


def test_states_empty_world(world):
    s = world.states()
    assert len(s) == 0 and s.position.shape == (0, 3) and s.state12.shape == (0, 12)
    world.step(2)
    assert world.min_separation() == np.inf and world.contacts() == []


def _quat_to_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_euler_quaternion_body_rates_consistent_for_tumbling_drone(world):
    world.add_drone(0, [0, 0, 5.0], yaw_rad=0.4)
    world.set_rpm(0, Mixer(CF2X).rpm(CF2X.hover_input + [0.0, 3e-4, -2e-4, 1e-4]))
    prev = None
    for _ in range(60):
        world.step(1)
        s = world.states()
        euler, quat = s.euler[0], s.quaternion[0]
        rot = _quat_to_matrix(quat)
        np.testing.assert_allclose(rotation_matrix(euler), rot, atol=1e-9)
        if prev is not None:
            # The attitude increment over one step, seen in the body frame, is body_rates * dt (Bullet is
            # semi-implicit Euler: it rotates with the new angular velocity).
            increment = Rotation.from_matrix(prev.T @ rot).as_rotvec() * HZ
            np.testing.assert_allclose(increment, s.body_rates[0], rtol=1e-3, atol=1e-4)
        prev = rot
    assert abs(s.euler[0, 0]) > 0.3 and abs(s.euler[0, 1]) > 0.2  # really tumbled


# ---------------------------------------------------------------- contacts and queries
def test_drone_drone_contact_and_min_separation(world):
    world.add_drone(3, [0, 0, 1.0])
    world.add_drone(1, [0.11, 0, 1.0])  # cylinders of radius 0.06 overlap
    world.add_drone(7, [3, 0, 1.0])
    world.step(1)
    assert ("drone-drone", 1, 3) in world.contacts()
    assert not any(7 in c[1:] for c in world.contacts())
    assert world.min_separation() == pytest.approx(0.11, abs=1e-3)


def test_drone_ground_contact_only_when_touching(world):
    world.add_drone(0, [0, 0, CF2X.collision_height_m / 2])  # resting
    # 2 mm above the ground: Bullet already has a manifold point for it (at positive distance).
    world.add_drone(1, [1, 0, CF2X.collision_height_m / 2 + 0.002])
    world.add_drone(2, [0, 1, 1.0])
    world.add_drone(3, [0.123, 1, 1.0])  # 3 mm apart: also a manifold point at positive distance
    for i in (1, 2, 3):
        world.set_rpm(i, HOVER)
    world.step(24)
    assert world.contacts() == [("drone-ground", 0, GROUND)]


@pytest.mark.parametrize(
    "kind,center,size",
    [
        ("box", [0, 0, 0.5], [0.4, 0.4, 1.0]),
        ("sphere", [0, 0, 0.5], [0.5]),
        ("cylinder", [0, 0, 0.5], [0.2, 1.0]),
    ],
)
def test_drone_obstacle_contact(world, kind, center, size):
    obstacle = world.add_obstacle(kind, center, size)
    assert world.obstacle_ids == [obstacle]
    world.add_drone(4, [0, 0, 1.3])  # falls onto the top at z = 1.0
    world.add_drone(5, [2, 0, 1.3])
    world.set_rpm(5, HOVER)
    world.step(HZ // 2)
    contacts = world.contacts()
    assert ("drone-obstacle", 4, obstacle) in contacts
    assert not any(c[1] == 5 for c in contacts)
    assert world.state_vector(4)[2] == pytest.approx(1.0 + CF2X.collision_height_m / 2, abs=0.01)


def test_unknown_obstacle_kind_rejected(world):
    with pytest.raises(ValueError):
        world.add_obstacle("cone", [0, 0, 0], [1])


def test_out_of_bounds():
    with PhysicsWorld(bounds=[[-1, -1, 0], [1, 1, 2]]) as w:
        w.add_drone(0, [0, 0, 1])
        w.add_drone(1, [0, 1.5, 1])
        assert w.out_of_bounds() == [1]


# ---------------------------------------------------------------- aerodynamics
def test_aero_off_by_default_no_ground_effect(world):
    assert world.aero is False
    world.add_drone(0, [0, 0, 0.04])
    world.set_rpm(0, HOVER)
    world.step(HZ // 2)
    assert abs(world.state_vector(0)[2] - 0.04) < 1e-3


def test_aero_ground_effect_lifts_near_ground_only():
    with PhysicsWorld(aero=True) as w:
        w.add_drone(0, [0, 0, 0.04])
        w.add_drone(1, [1, 0, 2.0])
        for i in w.drone_ids:
            w.set_rpm(i, HOVER)
        w.step(HZ // 4)
        s = w.states()
        assert s.position[0, 2] - 0.04 > 5e-3
        assert abs(s.position[1, 2] - 2.0) < 1e-3


def test_aero_drag_slows_horizontal_motion():
    with PhysicsWorld(aero=True, ground=False) as w, PhysicsWorld(ground=False) as ref:
        for world in (w, ref):
            world.add_drone(0, [0, 0, 1.0])
            world.reset_drone(0, [0, 0, 1.0], velocity=[1.0, 0.0, 0.0])
            world.set_rpm(0, HOVER)
            world.step(HZ // 2)
        v_aero = w.state_vector(0)[3]
        v_ref = ref.state_vector(0)[3]
        assert v_ref == pytest.approx(1.0, abs=1e-6)
        # Drag coefficient ~ 9.18e-7 * 6060 rad/s / 0.027 kg ~ 0.2 1/s -> ~10 % loss over 0.5 s.
        assert 0.8 < v_aero < 0.97


def test_aero_downwash_pushes_lower_drone_down():
    with PhysicsWorld(aero=True, ground=False) as w:
        w.add_drone(0, [0, 0, 1.0])  # below
        w.add_drone(1, [0, 0, 1.5])  # above
        w.add_drone(2, [3, 0, 1.0])  # alone
        for i in w.drone_ids:
            w.set_rpm(i, HOVER)
        w.step(HZ // 4)
        s = w.states()
        assert s.position[0, 2] < 1.0 - 0.02
        assert abs(s.position[1, 2] - 1.5) < 1e-3
        assert abs(s.position[2, 2] - 1.0) < 1e-3


def test_aero_formulas():
    gain = aero.ground_effect_gain(np.array([0.01, 0.05, 0.1, 1.0]))
    assert np.all(np.diff(gain) < 0) and gain[0] == pytest.approx(aero.DEFAULT_AERO.ground_effect_max_gain)
    assert gain[-1] < 1e-3
    extra = aero.ground_effect_thrust_n(np.ones((2, 4)), np.full((2, 4), 0.05), np.array([True, False]))
    assert np.all(extra[0] > 0) and np.all(extra[1] == 0)
    drag = aero.drag_force_body_n(np.full((1, 4), CF2X.hover_rpm), np.array([[1.0, -2.0, 0.5]]))
    assert np.all(np.sign(drag) == [-1, 1, -1])
    pos = np.array([[0, 0, 1.0], [0, 0, 1.5], [5, 0, 2.0]])
    dw = aero.downwash_force_world_n(pos, np.array([0.26, 0.26, 0.26]), 0.26)
    assert dw[0, 2] < 0 and dw[1, 2] == 0 and dw[2, 2] == 0 and np.all(dw[:, :2] == 0)
    dead = aero.downwash_force_world_n(pos, np.array([0.26, 0.0, 0.26]), 0.26)
    assert dead[0, 2] == 0


# ---------------------------------------------------------------- the attitude loop
def test_a_drone_on_its_attitude_loop_hovers_and_flies_the_tilt_it_is_given(world):
    from swarm.core.attitude import FirmwarePlant

    world.add_drone(0, [0, 0, 1])
    world.add_drone(1, [1, 0, 1])
    world.set_setpoint(0, CF2X.hover_input)
    world.set_rpm(1, HOVER)
    world.step(HZ)  # one second
    hover = world.state_vector(0)
    assert np.linalg.norm(hover[:3] - [0, 0, 1]) < 0.01 and np.abs(hover[6:9]).max() < 1e-3
    # a roll step, in PyBullet as on the test plant with the same loop
    world.set_setpoint(0, [CF2X.weight_n, 0.2, 0.0, 0.0])
    plant, x = FirmwarePlant(1.0 / HZ), hover.copy()
    for _ in range(24):
        world.step(1)
        x = plant.step(x, np.array([CF2X.weight_n, 0.2, 0.0, 0.0]), 1.0 / HZ)
    rolled = world.state_vector(0)
    assert 0.15 < rolled[6] < 0.21
    assert abs(rolled[6] - x[6]) < 0.01
    # the rpm drone is not touched by it, and each reports what it flies
    np.testing.assert_allclose(world.rpm(1), HOVER)
    np.testing.assert_allclose(world.all_setpoints(), [[CF2X.weight_n, 0.2, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    # back to rpm: the loop lets go
    world.set_rpm(0, HOVER)
    world.step(1)
    np.testing.assert_allclose(world.rpm(0), HOVER)
    assert not world.all_setpoints().any()


def test_setpoints_are_clipped_and_a_non_finite_one_levels_the_drone(world):
    from swarm.core.attitude import MAX_TILT_SETPOINT_RAD

    world.add_drone(0, [0, 0, 1])
    world.set_setpoint(0, [CF2X.weight_n, 2.0, -2.0, 0.0])
    assert world.all_setpoints()[0, 1] == MAX_TILT_SETPOINT_RAD and world.all_setpoints()[0, 2] == -MAX_TILT_SETPOINT_RAD
    world.set_setpoint(0, [np.nan, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(world.all_setpoints()[0], CF2X.hover_input)


def test_each_drone_s_wrench_is_the_thrust_at_each_motor_and_the_rotor_drag_torque():
    """The world applies a drone's motors as one force and one torque; the same motion as each motor's
    thrust at its own position, integrated by PyBullet itself (the reference, applied here by hand)."""
    import pybullet as p

    rpm = CF2X.hover_rpm * np.array([1.08, 0.93, 1.05, 0.97])  # a tilting, yawing command
    quat = Rotation.from_euler("xyz", [0.3, -0.2, 1.1]).as_quat().tolist()
    with PhysicsWorld(ground=False) as ours, PhysicsWorld(ground=False) as reference:
        for w in (ours, reference):
            w.add_drone(0, [0.0, 0.0, 1.0])
            p.resetBasePositionAndOrientation(w.body_id(0), [0.0, 0.0, 1.0], quat, physicsClientId=w.client_id)
            p.resetBaseVelocity(w.body_id(0), [0.2, -0.1, 0.0], [1.0, -2.0, 0.5], physicsClientId=w.client_id)
        ours.set_rpm(0, rpm)
        thrust = CF2X.kf_n_per_rpm2 * rpm**2
        yaw_torque = CF2X.km_nm_per_rpm2 * float(rpm**2 @ CF2X.motor_yaw_signs)
        body, cid = reference.body_id(0), reference.client_id
        for _ in range(60):
            ours.step(1)
            for (x, y), f in zip(CF2X.motor_positions_m, thrust):
                p.applyExternalForce(body, -1, [0.0, 0.0, float(f)], [float(x), float(y), 0.0], p.LINK_FRAME,
                                     physicsClientId=cid)
            p.applyExternalTorque(body, -1, [0.0, 0.0, yaw_torque], p.LINK_FRAME, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
        got, want = ours.state_vector(0), reference.state_vector(0)
        assert np.abs(got[3:6]).max() > 0.2 and np.abs(got[9:12] - [1.0, -2.0, 0.5]).max() > 0.5  # it moved
        np.testing.assert_allclose(got, want, atol=1e-12)
