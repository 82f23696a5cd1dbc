"""swarm.core.wake and world.aero's downwash: the limits it must keep, momentum conservation, and the classical jet's decay."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.core import wake
from world import aero

HOVER_THRUST_N = 0.027 * 9.81  # a Crazyflie's weight
ROUND_JET_DECAY_CONSTANT = 5.8  # u_c = B u_J d / (x - x0) far from a round nozzle (Pope, Turbulent Flows, 5.2)


def _u(depth_m, radial_m=0.0, thrust_n=HOVER_THRUST_N):
    return wake.wake_velocity_mps(np.asarray(depth_m, float), np.asarray(radial_m, float), np.asarray(thrust_n, float))


def test_no_wake_at_or_above_the_source_s_rotor_plane_and_it_grows_smoothly_below():
    assert np.all(_u([0.0, -0.01, -0.5]) == 0.0)
    depths = np.linspace(0.0, 0.02, 201)
    u = _u(depths)
    assert u[1] < 0.01 * _u(0.1)  # no step at the plane: 0.1 mm below it the wake has barely begun
    assert np.all(np.diff(u) > 0)  # and it builds up over the onset depth
    assert np.max(np.abs(np.diff(u, 2))) < 1e-3 * _u(0.1)  # smoothly


def test_a_drone_beside_another_at_about_its_height_feels_nothing():
    for depth in (0.0, 0.003, 0.01):
        for offset in (0.2, 0.25, 0.3):
            assert wake.wake_force_n(_u(depth, offset)) < 1e-6 * HOVER_THRUST_N, (depth, offset)


def test_the_wake_carries_the_source_s_thrust_as_its_momentum_flux():
    r = np.linspace(0.0, 3.0, 30001)
    for depth in (0.3, 1.0, 2.0):
        u = _u(depth, r)
        integrand = u**2 * 2 * np.pi * r
        flux = wake.DEFAULT_WAKE.air_density_kg_m3 * np.sum((integrand[1:] + integrand[:-1]) / 2 * np.diff(r))
        assert flux == pytest.approx(HOVER_THRUST_N * (1 - np.exp(-depth / wake.DEFAULT_WAKE.wake_onset_m)) ** 2,
                                     rel=1e-3)


def test_far_below_it_decays_as_one_over_distance_like_a_classical_round_jet():
    a = wake.DEFAULT_WAKE
    u1, u2 = _u(1.0), _u(2.0)
    s0 = (2.0 * u2 - 1.0 * u1) / (u1 - u2)  # u (s + s0) is constant
    assert _u(3.0) * (3.0 + s0) == pytest.approx(u1 * (1.0 + s0), rel=1e-9)
    # the same momentum flux from a round nozzle: rho u_J^2 pi d^2 / 4 = T
    nozzle_u_d = np.sqrt(4.0 * HOVER_THRUST_N / (a.air_density_kg_m3 * np.pi))
    decay_constant = u1 * (1.0 + s0) / nozzle_u_d
    assert decay_constant == pytest.approx(ROUND_JET_DECAY_CONSTANT, rel=0.10)  # stated tolerance: 10 %
    # its half-velocity radius grows at the spread rate
    r_half = a.jet_spread_rate * (1.0 + s0)
    assert _u(1.0, r_half) == pytest.approx(0.5 * u1, rel=1e-9)
    # at the rotor plane the jet would move at momentum theory's contracted wake speed, 2 v_h
    v_h = np.sqrt(HOVER_THRUST_N / (2.0 * a.air_density_kg_m3 * a.rotor_disk_area_m2))
    assert u1 * (1.0 + s0) / s0 == pytest.approx(2.0 * v_h, rel=1e-9)


def test_the_push_weakens_with_depth_and_is_zero_without_thrust():
    forces = wake.wake_force_n(_u([0.25, 0.4, 1.0, 2.0]))
    assert np.all(np.diff(forces) < 0) and forces[0] < HOVER_THRUST_N
    assert wake.wake_force_n(_u(0.3, 0.0, 0.0)) == 0.0


def test_the_world_force_is_symmetric_additive_and_capped():
    below, left, right = [0.0, 0.0, 1.0], [-0.05, 0.0, 1.3], [0.05, 0.0, 1.3]
    one = aero.downwash_force_world_n(np.array([below, left]), np.array([HOVER_THRUST_N] * 2))
    other = aero.downwash_force_world_n(np.array([below, right]), np.array([HOVER_THRUST_N] * 2))
    both = aero.downwash_force_world_n(np.array([below, left, right]), np.array([HOVER_THRUST_N] * 3))
    assert one[0, 2] < 0 and one[0, 2] == pytest.approx(other[0, 2])  # mirror images push alike
    assert both[0, 2] == pytest.approx(one[0, 2] + other[0, 2])
    assert np.all(one[1] == 0) and np.all(one[:, :2] == 0)  # nothing upward, nothing sideways
    strong = aero.AeroParams(wake=wake.WakeParams(wake_drag_coefficient=1e6))
    capped = aero.downwash_force_world_n(np.array([below, left]), np.array([HOVER_THRUST_N] * 2), aero=strong)
    assert capped[0, 2] == pytest.approx(-HOVER_THRUST_N)


def test_only_the_pairs_within_the_wake_s_reach_are_computed_and_the_rest_would_add_nothing():
    rng = np.random.default_rng(3)
    pos = rng.uniform([-2.0, -2.0, 0.3], [2.0, 2.0, 2.5], (64, 3))
    thrust = np.full(64, HOVER_THRUST_N)
    culled = aero.downwash_force_world_n(pos, thrust)
    # every pair, straight from the model
    depth = pos[None, :, 2] - pos[:, None, 2]  # [i, j]: j above i
    radial = np.linalg.norm(pos[None, :, :2] - pos[:, None, :2], axis=2)
    push = np.minimum(wake.wake_force_n(_u(depth, radial, np.full(depth.shape, HOVER_THRUST_N))), HOVER_THRUST_N)
    everything = -push.sum(axis=1)
    assert np.sum(culled[:, 2] < 0) >= 5
    np.testing.assert_allclose(culled[:, 2], everything, atol=1e-5 * HOVER_THRUST_N)
    assert np.all(culled[:, :2] == 0.0)


def test_the_wake_s_reach_is_where_its_push_falls_to_a_trace_of_the_push_on_its_axis():
    depth = np.array([0.0, 0.05, 0.3, 1.0, 2.5])
    reach = wake.wake_reach_m(depth)
    on_axis = wake.wake_force_n(_u(depth + 1e-9))
    at_reach = wake.wake_force_n(_u(depth + 1e-9, reach))
    np.testing.assert_allclose(at_reach / on_axis, wake.WAKE_EDGE_PUSH_SHARE, rtol=1e-6)
    assert np.all(np.diff(reach) > 0) and 0.1 < reach[0] < 0.15 and reach[-1] < wake.WAKE_RADIUS_M


def test_the_planes_vertical_scale_keeps_a_drone_out_of_the_strong_part_of_a_wake():
    depth = wake.wake_depth_m(wake.WAKE_PUSH_LIMIT_WEIGHTS, HOVER_THRUST_N, HOVER_THRUST_N)
    push = wake.wake_force_n(_u([depth - 0.01, depth, depth + 0.5])) / HOVER_THRUST_N
    assert push[0] > wake.WAKE_PUSH_LIMIT_WEIGHTS >= push[1] > push[2]  # the depth where it falls to the limit
    assert 0.25 < depth < 0.35  # (0.30 m below a hovering Crazyflie)
    assert wake.wake_depth_m(1.0, HOVER_THRUST_N, HOVER_THRUST_N) == 0.0  # it never pushes a whole weight
    assert wake.wake_depth_m(0.1, 0.0, HOVER_THRUST_N) == 0.0  # no thrust, no wake
    assert wake.wake_depth_m(0.1, HOVER_THRUST_N, HOVER_THRUST_N) > depth  # a stricter limit reaches deeper
    scale = wake.wake_vertical_scale(0.22, HOVER_THRUST_N)
    assert scale == pytest.approx(depth / 0.22)
    assert wake.wake_vertical_scale(1.0, HOVER_THRUST_N) == 1.0  # never flatter than a ball


def test_pairs_screened_once_for_a_control_tick_give_the_same_downwash_as_every_pair_at_each_step_of_it():
    rng = np.random.default_rng(5)
    n, horizon_s = 64, 10 / 240
    pos = rng.uniform([-1.5, -1.5, 0.5], [1.5, 1.5, 2.0], (n, 3))
    vel = rng.uniform(-2.0, 2.0, (n, 3))
    accel = rng.uniform(-2.0, 2.0, (n, 3)) * 9.81 / np.sqrt(3.0)  # up to 2 g
    thrust = np.full(n, HOVER_THRUST_N)
    pairs = aero.downwash_pairs(pos, vel, horizon_s)
    assert len(pairs[0]) < n * (n - 1) / 4  # a screen, not every pair
    felt = 0
    for t in np.linspace(0.0, horizon_s, 11):
        now = pos + vel * t + 0.5 * accel * t * t
        every = aero.downwash_force_world_n(now, thrust)
        screened = aero.downwash_force_world_n(now, thrust, pairs=pairs)
        np.testing.assert_array_equal(screened, every)
        felt += int(np.sum(every[:, 2] < 0))
    assert felt >= 10  # pairs in each other's wake were there to find


def test_a_world_whose_wakes_push_harder_than_the_model_pushes_that_many_times_harder_and_nothing_else_changes():
    pos = np.array([[0.0, 0.0, 1.0], [0.05, 0.0, 1.3]])
    thrust = np.full(2, HOVER_THRUST_N)
    base = aero.downwash_force_world_n(pos, thrust)
    strong_params = aero.aero_params(1.5)
    strong = aero.downwash_force_world_n(pos, thrust, aero=strong_params)
    assert base[0, 2] < -0.1 * HOVER_THRUST_N and base[1, 2] == 0.0
    np.testing.assert_allclose(strong, 1.5 * base, rtol=1e-12)
    assert aero.aero_params(1.0) is aero.DEFAULT_AERO
    assert dataclasses.replace(strong_params, wake=aero.DEFAULT_AERO.wake) == aero.DEFAULT_AERO  # the wake alone
