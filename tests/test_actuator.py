"""Actuator maps (params.ACTUATOR_MAPS, airframe.py): c <-> thrust for each peer's convention.

Each map round-trips c -> thrust -> c; each has the physical shape its source states; the wire
(real HIL_ACTUATOR_CONTROLS bytes) carries c through the map both ways; and in closed loop a
controller whose map differs from the simulator's loses hover while a matched one holds it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from mavdob import airframe
from mavdob.config import ConfigError, load_scenario, scenario_from_dict
from mavdob.control.core import ControllerCore
from mavdob.control.mixer import Mixer
from mavdob.link import codec
from mavdob.params import ActuatorMap, VehicleParams
from sim_bridge.simulator import Simulator

BASE = VehicleParams(omega_min_rad_s=100.0, omega_max_rad_s=450.0)
MAPS = {
    "speed-linear": ActuatorMap(),
    "speed-linear offset": ActuatorMap("speed-linear", omega_offset_rad_s=100.0),
    "thrust-linear": ActuatorMap("thrust-linear"),
    "pwm": ActuatorMap("pwm", thrust_expo=0.65),
}


def _vehicle(am: ActuatorMap) -> VehicleParams:
    return dataclasses.replace(BASE, actuator=am)


@pytest.mark.parametrize("name", MAPS)
def test_each_map_round_trips_c_to_thrust_to_c(name):
    v = _vehicle(MAPS[name])
    lo, hi = airframe.control_range(v)
    assert 0.0 <= lo < hi == 1.0
    c = np.linspace(lo, 1.0, 201)
    thrust = airframe.thrust_from_control(c, v)
    assert np.all(np.diff(thrust) > 0)  # more command, more thrust
    np.testing.assert_allclose(airframe.control_from_thrust(thrust, v), c, rtol=0, atol=1e-12)
    # and the rotor speeds the mixer works in, both ways
    w = airframe.omega_from_control(c, v)
    np.testing.assert_allclose(airframe.control_from_omega(w, v), c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(thrust, v.thrust_factor_b * w**2, rtol=1e-12)


def test_the_maps_have_the_shapes_their_sources_state():
    t_max = BASE.thrust_factor_b * BASE.omega_max_rad_s**2
    c = np.array([0.25, 0.5, 1.0])
    # jMAVSim Rotor.java: thrust = fullThrust * c
    np.testing.assert_allclose(airframe.thrust_from_control(c, _vehicle(MAPS["thrust-linear"])), t_max * c)
    # Gazebo motor plugin: omega = offset + c (omega_max - offset), thrust = b omega^2
    v = _vehicle(MAPS["speed-linear offset"])
    np.testing.assert_allclose(airframe.omega_from_control([0.0, 0.5, 1.0], v), [100.0, 275.0, 450.0])
    # ArduPilot MOT_THST_EXPO / PX4 THR_MDL_FAC: T / T_max = (1 - e) c + e c^2
    e = 0.65
    np.testing.assert_allclose(airframe.thrust_from_control(c, _vehicle(MAPS["pwm"])) / t_max, (1 - e) * c + e * c**2)
    # ours (the default): c = omega / omega_max, and reversible rotors keep their sign
    paper = load_scenario("paper").vehicle
    np.testing.assert_allclose(airframe.control_from_omega([-5000.0, 2500.0], paper), [-0.5, 0.25])


@pytest.mark.parametrize("name", MAPS)
def test_the_mixer_inverts_the_map_to_what_the_wire_carries(name):
    """Mixer output -> c (mixer.controls) -> HIL_ACTUATOR_CONTROLS bytes -> the simulator's decode."""
    v = _vehicle(MAPS[name])
    mixer = Mixer(v)
    hover_u = np.array([BASE.mass_kg * BASE.gravity_m_s2, 0.01, -0.02, 0.001])
    cmd = mixer.mix(hover_u)
    tx, rx = common.MAVLink(None, srcSystem=1, srcComponent=1), common.MAVLink(None)
    (msg,) = rx.parse_buffer(codec.encode_actuator_controls(7, cmd.omega_rad_s, v).pack(tx))
    np.testing.assert_allclose(msg.controls[0:4], mixer.controls(cmd.omega_rad_s), rtol=1e-6)
    decoded = codec.decode_actuator_controls(msg, v)
    # the thrusts decoded by the peer's map give back the demanded (U1..U4) to float32 rounding
    np.testing.assert_allclose(mixer.forward(decoded.omega_rad_s), hover_u, rtol=1e-5, atol=2e-6)


def test_actuator_table_is_validated_with_key_and_range():
    s = scenario_from_dict({"actuator": {"map": "thrust-linear"}, "vehicle": {"omega_min_rad_s": 0.0}})
    assert s.actuator.map == "thrust-linear" and s.vehicle.actuator is s.actuator
    with pytest.raises(ConfigError, match=r"'actuator.map' must be one of 'speed-linear', 'thrust-linear', 'pwm'"):
        scenario_from_dict({"actuator": {"map": "linear"}})
    with pytest.raises(ConfigError, match=r"'actuator.thrust_expo' must be a float in \[0, 1\], got 1.5"):
        scenario_from_dict({"actuator": {"map": "pwm", "thrust_expo": 1.5}})
    with pytest.raises(ConfigError, match=r"unknown key 'actuator.expo'"):
        scenario_from_dict({"actuator": {"expo": 0.5}})
    with pytest.raises(ConfigError, match=r"'vehicle.omega_min_rad_s' must be at least 'actuator.omega_offset_rad_s'"):
        scenario_from_dict({"actuator": {"omega_offset_rad_s": 150.0},
                            "vehicle": {"omega_min_rad_s": 100.0, "omega_max_rad_s": 450.0}})
    with pytest.raises(ConfigError, match=r"only 'speed-linear' rotors are reversible"):
        scenario_from_dict({"actuator": {"map": "pwm"}})  # the default range is reversible


def _fly(controller_map: ActuatorMap, simulator_map: ActuatorMap, seconds: float) -> float:
    """The realistic scenario, the controller sending c by its map, the simulator reading c by its
    own (as over the wire); returns the largest 3-D position error (m)."""
    sc = load_scenario("realistic")

    def with_map(am):
        return dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, actuator=am))

    sim = Simulator(with_map(simulator_map), np.random.default_rng(1))
    core = ControllerCore.from_scenario(with_map(controller_map), "conventional")
    worst = 0.0
    for _ in range(int(seconds * sc.control_rate_hz)):
        cmd = core.update(sim.measure())
        sim.step_controls(core.mixer.controls(cmd.omega_rad_s))
        worst = max(worst, float(np.linalg.norm(sim.state[0:3] - sc.reference.setpoint_m)))
        if worst > 5.0:
            break
    return worst


def test_a_mismatched_map_loses_hover_and_the_matched_one_holds_it():
    """jMAVSim's thrust-linear rotors: sent our c = omega / omega_max they give T_max c instead of
    T_max c^2, 1.6x the hover thrust, and the vehicle climbs away; told the map, the same vehicle hovers."""
    jmavsim = ActuatorMap("thrust-linear")
    assert _fly(jmavsim, jmavsim, 4.0) < 0.1
    assert _fly(ActuatorMap(), jmavsim, 4.0) > 5.0


@pytest.mark.parametrize("name", list(MAPS))
def test_the_answers_control_list_is_control_from_omega_bit_for_bit(name):
    """codec.encode_actuator_controls takes its controls from control_list_from_omega (plain floats
    for the speed-linear map): the same numbers as control_from_omega, clipping, NaN and Inf included."""
    v = dataclasses.replace(BASE, actuator=MAPS[name])
    rng = np.random.default_rng(7)
    for _ in range(500):
        w = rng.uniform(-600.0, 600.0, 4)
        w[rng.integers(4)] = rng.choice([np.nan, np.inf, -np.inf, 100.0, 450.0, w[0]])
        got = airframe.control_list_from_omega(w, v)
        assert isinstance(got, list) and all(type(c) is float for c in got)
        np.testing.assert_array_equal(np.array(got), airframe.control_from_omega(w, v))
    msg = codec.encode_actuator_controls(1, w, v)
    np.testing.assert_array_equal(np.array(msg.controls[:4]), airframe.control_from_omega(w, v))
    assert list(msg.controls[4:]) == [0.0] * 12


def test_one_decoded_command_clips_like_numpy_and_keeps_a_nan():
    """The simulator's decode of one HIL_ACTUATOR_CONTROLS (a list of floats, clipped by
    comparisons) gives what the array path (np.minimum(np.maximum())) gives: commands beyond
    control_range go to its ends, a NaN stays NaN (the guard drops it before; the decode must
    not turn it into a speed)."""
    v = _vehicle(MAPS["speed-linear offset"])
    lo, hi = airframe.control_range(v)
    c = [lo - 0.5, lo, 0.3, hi, hi + 2.0, -0.0, float("nan")]
    one = airframe.omega_from_control(c, v)
    many = airframe.omega_from_control(np.array([c, c]), v)  # 2-D: numpy's clip
    np.testing.assert_array_equal(one, many[0])
    assert one[4] == v.omega_max_rad_s
    assert one[0] == one[1] and one[4] == one[3] and np.isnan(one[6])
