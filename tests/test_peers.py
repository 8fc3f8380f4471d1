"""Peer profiles (mavdob/scenarios/jmavsim.toml, gazebo-iris.toml): the peers' vehicles and
conventions as read from their sources, and our own simulator set to them, flown from the ground."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavdob import airframe
from mavdob.config import load_scenario
from mavdob.control.core import ControllerCore
from mavdob.params import ActuatorMap
from sim_bridge.simulator import Simulator

OBSERVERS = ["none", "conventional", "proposed", "conventional-matched"]


def test_jmavsim_profile_is_what_jmavsim_builds():
    sc = load_scenario("jmavsim")
    v = sc.vehicle
    # Rotor.java: thrust = 4.0 N x c, yaw torque 0.05 N m x c
    np.testing.assert_allclose(airframe.thrust_from_control([0.25, 1.0], v), [1.0, 4.0], rtol=1e-12)
    assert v.drag_factor_d * v.omega_max_rad_s**2 == pytest.approx(0.05)
    hover_c = airframe.control_from_thrust(v.mass_kg * v.gravity_m_s2 / 4, v)
    assert hover_c == pytest.approx(0.8 * 9.80665 / 16.0)
    # Quadcopter.java "default" x: 1 front-right, 2 rear-left, 3 front-left, 4 rear-right (FLU y left)
    pos, spin = airframe.rotor_layout(v.frame, v.arm_length_m, v.rotor_offsets_m)
    np.testing.assert_allclose(np.sign(pos), [[1, -1], [-1, 1], [1, 1], [-1, -1]])
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), 0.165)
    assert spin.tolist() == [1.0, 1.0, -1.0, -1.0]
    assert sc.control_rate_hz == 250.0 and v.motor_time_constant_s == 0.005
    assert (sc.peer.system_id, sc.peer.component_id, sc.peer.hil_state_alt) == (0, 51, "ned-down")
    assert sc.peer.needs_armed_heartbeat and sc.ground.enabled and sc.reference.start_on_ground


def test_gazebo_iris_profile_is_what_the_sdf_says():
    sc = load_scenario("gazebo-iris")
    v = sc.vehicle
    # (c + 0) * 1000 + 100 rad/s; thrust 5.84e-6 w^2
    np.testing.assert_allclose(airframe.omega_from_control([0.0, 0.5, 1.0], v), [100.0, 600.0, 1100.0])
    assert airframe.thrust_from_control(1.0, v) == pytest.approx(5.84e-6 * 1100.0**2)
    assert v.drag_factor_d / v.thrust_factor_b == pytest.approx(0.06)
    hover_c = airframe.control_from_thrust(v.mass_kg * v.gravity_m_s2 / 4, v)
    assert 0.68 < hover_c < 0.70
    pos, spin = airframe.rotor_layout(v.frame, v.arm_length_m, v.rotor_offsets_m)
    np.testing.assert_allclose(pos, [[0.13, -0.21], [-0.13, 0.21], [0.13, 0.21], [-0.13, -0.21]])
    assert spin.tolist() == [1.0, 1.0, -1.0, -1.0]  # ccw, ccw, cw, cw
    assert (sc.peer.system_id, sc.peer.component_id, sc.peer.hil_state_alt) == (1, 200, "msl")


def _fly(sim_scenario, ctl_scenario, observer: str):
    """Our simulator with one scenario's conventions, the controller with another's; c on the wire."""
    sim = Simulator(sim_scenario, np.random.default_rng(0))
    core = ControllerCore.from_scenario(ctl_scenario, observer)
    n = int(sim_scenario.duration_s / sim_scenario.dt_s)
    pos, tilt = np.empty((n, 3)), np.empty(n)
    for k in range(n):
        cmd = core.update(sim.measure())
        sim.step_controls(core.mixer.controls(cmd.omega_rad_s))
        pos[k], tilt[k] = sim.state[0:3], np.abs(sim.state[6:8]).max()
        if np.abs(pos[k] - ctl_scenario.reference.setpoint_m).max() > 50.0:
            return pos[: k + 1], tilt[: k + 1]
    return pos, tilt


@pytest.mark.parametrize("profile", ["jmavsim", "gazebo-iris"])
@pytest.mark.parametrize("observer", OBSERVERS)
def test_each_profile_takes_off_and_holds_one_metre_with_every_observer(profile, observer):
    """Issue 7's done-when, against our simulator set to the peer: from the ground, within 0.5 m of
    the set point from 10 s on (3-D), tilt under 30 deg."""
    sc = dataclasses.replace(load_scenario(profile), duration_s=14.0)
    pos, tilt = _fly(sc, sc, observer)
    assert pos[0, 2] == pytest.approx(0.0, abs=1e-3)
    t = np.arange(len(pos)) * sc.dt_s
    err = np.linalg.norm(pos - sc.reference.setpoint_m, axis=1)
    assert len(pos) == int(sc.duration_s / sc.dt_s)
    assert err[t >= 10.0].max() < 0.05
    assert np.degrees(tilt).max() < 30.0


def test_jmavsim_told_our_map():
    """The issue's first flight: our c = omega / omega_max sent to jMAVSim's thrust-linear rotors,
    1.4x the hover thrust at the hover command.  Without an observer the PD settles 1.6 m too high;
    the DOBs, told the applied thrust (abdob_input = "attitude"), take the excess for a disturbance
    and hold 1 m.  With the matched map (the test above) none of this arises."""
    sc = dataclasses.replace(load_scenario("jmavsim"), duration_s=10.0)
    ours = dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, actuator=ActuatorMap()))
    pos, _ = _fly(sc, ours, "none")
    assert pos[-1, 2] - 1.0 > 1.0
    pos, _ = _fly(sc, ours, "proposed")
    assert abs(pos[-1, 2] - 1.0) < 0.1
