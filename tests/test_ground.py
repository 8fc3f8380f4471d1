"""The simulator's ground ([ground], sim_bridge/model.py): no sinking, resting contact, lift-off."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavdob.config import GroundSpec, NoiseSpec, load_scenario, scenario_from_dict
from mavdob.link import codec
from sim_bridge.simulator import Simulator

QUIET = NoiseSpec(accel_std_m_s2=0.0, gyro_std_rad_s=0.0, attitude_std_rad=0.0, position_std_m=0.0, velocity_std_m_s=0.0)


def _sim(z0_m: float, ground: bool = True, height_m: float = 0.0) -> Simulator:
    sc = load_scenario("realistic")
    sc = dataclasses.replace(
        sc, noise=QUIET, ground=GroundSpec(enabled=ground, height_m=height_m),
        reference=dataclasses.replace(sc.reference, initial_position_m=(0.3, -0.2, z0_m)),
        disturbance=dataclasses.replace(sc.disturbance, scale=0.0),
        vehicle=dataclasses.replace(sc.vehicle, omega_min_rad_s=0.0),  # rotors that can stop
    )
    return Simulator(sc, np.random.default_rng(0))


def _frd_accel_z(sim: Simulator) -> float:
    """What HIL_SENSOR carries on z (FRD, m/s^2)."""
    return float(codec.encode_hil_sensor(1, sim.measure(), codec.SensorExtras()).zacc)


def test_a_falling_vehicle_lands_without_sinking_and_rests():
    sim = _sim(z0_m=0.5)
    sim.state[12:16] = 0.0
    lowest = np.inf
    for _ in range(2000):  # 2 s: a 0.5 m fall takes 0.32 s
        sim.step(np.zeros(4))
        lowest = min(lowest, sim.state[2])
    assert lowest >= 0.0  # never below the plane
    assert sim.state[2] == 0.0
    np.testing.assert_array_equal(sim.state[3:6], 0.0)  # restitution 0: no bounce, no sliding
    np.testing.assert_array_equal(sim.state[9:12], 0.0)
    np.testing.assert_allclose(sim.state[0:2], [0.3, -0.2])  # stuck where it touched down
    # at rest on the ground the accelerometer reads the support force: -g on FRD z
    assert _frd_accel_z(sim) == pytest.approx(-sim.scenario.vehicle.gravity_m_s2, abs=1e-5)
    np.testing.assert_allclose(sim.acceleration_world(), 0.0, atol=1e-12)


def test_it_rests_on_its_start_and_lifts_off_when_thrust_exceeds_weight():
    sim = _sim(z0_m=0.0, height_m=0.0)
    v = sim.scenario.vehicle
    assert np.all(sim.state[12:16] == 0.0)  # starts on the ground with the rotors at idle (here: stopped)
    w_weight = v.hover_omega_rad_s()
    for _ in range(500):  # 90 % of the weight: stays down, at rest
        sim.step(np.full(4, w_weight * np.sqrt(0.9)))
    assert sim.state[2] == 0.0 and np.all(sim.state[3:6] == 0.0)
    assert _frd_accel_z(sim) == pytest.approx(-v.gravity_m_s2, abs=1e-5)
    for _ in range(1000):  # 120 % of the weight for 1 s: it climbs at about 0.2 g
        sim.step(np.full(4, w_weight * np.sqrt(1.2)))
    assert sim.state[5] > 1.0 and sim.state[2] > 0.5
    # in the air the accelerometer reads the thrust: 1.2 g on FRD z
    assert _frd_accel_z(sim) == pytest.approx(-1.2 * v.gravity_m_s2, rel=1e-3)


def test_a_raised_ground_and_no_ground():
    sim = _sim(z0_m=5.0, height_m=2.0)
    sim.state[12:16] = 0.0
    for _ in range(2000):
        sim.step(np.zeros(4))
    assert sim.state[2] == 2.0
    # without [ground] (every existing scenario) nothing stops the fall: the paper's numbers stay the same
    sim = _sim(z0_m=0.5, ground=False)
    sim.state[12:16] = 0.0
    for _ in range(1000):
        sim.step(np.zeros(4))
    assert sim.state[2] < -3.0


def test_ground_table_is_read_and_validated():
    assert scenario_from_dict({"ground": {"enabled": True, "height_m": 0.5}}).ground == GroundSpec(True, 0.5)
    assert not load_scenario("paper").ground.enabled
    with pytest.raises(Exception, match="'ground.enabled' must be true or false"):
        scenario_from_dict({"ground": {"enabled": 1}})
