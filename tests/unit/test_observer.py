import numpy as np
import pytest

from agents.control.observer import DisturbanceObserver
from agents.control.pilot import Pilot, PilotConfig
from swarm.core.vehicle import CF2X, LinearModel, NonlinearQuadrotor

DT = 1 / 48


def hover_at(plant, gain, seconds=6.0, point=(0.0, 0.0, 1.0)):
    pilot = Pilot(0, point, point, PilotConfig.paper(observer_gain=gain))
    x = np.zeros(12)
    x[:3] = point
    track = []
    for tick in range(int(seconds / DT)):
        x = plant.step(x, pilot.step(tick, x, []).result.wrench, DT)
        track.append(x[:3].copy())
    return np.array(track) - point, pilot


def test_disturbance_input_is_a_constant_acceleration_over_one_step():
    bd = LinearModel.hover(DT).disturbance_b
    np.testing.assert_allclose(bd[3:6], DT * np.eye(3), rtol=1e-12)  # velocity gains a*dt
    np.testing.assert_allclose(bd[0:3], 0.5 * DT**2 * np.eye(3), rtol=1e-12)  # position a*dt^2/2


@pytest.mark.parametrize("plant, axis", [
    (NonlinearQuadrotor(mass_kg=1.2 * CF2X.mass_kg), 2),  # 20 % heavier than the model
    (NonlinearQuadrotor(force_world_n=np.array([0.01, 0.0, 0.0])), 0),  # a steady 10 mN wind
])
def test_the_observer_removes_the_offset_a_plain_output_mpc_keeps(plant, axis):
    plain, _ = hover_at(plant, gain=None)
    offset_free, pilot = hover_at(plant, gain=0.2)
    assert abs(plain[-1, axis]) > 0.015  # the model error shows as a steady offset
    assert np.abs(offset_free[-48:]).max() < 0.002  # gone with the estimate
    assert np.abs(offset_free).max() < np.abs(plain).max()
    assert abs(pilot.observer.estimate_mps2[axis]) > 0.3


def test_a_nominal_plant_gives_no_disturbance_and_bad_gains_are_refused():
    _, pilot = hover_at(NonlinearQuadrotor(), gain=0.2, seconds=2.0)
    assert np.abs(pilot.observer.estimate_mps2).max() < 1e-3
    with pytest.raises(ValueError):
        DisturbanceObserver(LinearModel.hover(DT), gain=0.0)


def test_a_step_flown_otherwise_is_judged_from_the_same_state_with_the_same_known_disturbance():
    model = LinearModel.hover(1.0 / 48.0)
    state, wake = np.zeros(12), np.zeros(12)
    state[2], wake[5] = 1.0, -0.05  # a wake pushing down this step
    observer = DisturbanceObserver(model, gain=1.0)
    observer.predict(state, np.array([0.01, 0.0, 0.0, 0.0]), wake)
    flown = np.zeros(4)  # the world flew hover instead (a hold)
    observer.flown(flown)
    observer.update(model.a @ state + model.b @ flown + wake)  # what that step, wake and all, gives
    np.testing.assert_allclose(observer.estimate_mps2, 0.0, atol=1e-12)  # nothing left to learn
    observer.forget()
    observer.flown(flown)  # nothing to judge again after a gap
    observer.update(state)
    np.testing.assert_allclose(observer.estimate_mps2, 0.0, atol=1e-12)
