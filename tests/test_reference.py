"""The reference the core flies (control/reference.py): set point, waypoint path, take-off."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavdob.config import ConfigError, ReferenceSpec, load_scenario, scenario_from_dict
from mavdob.control.core import ControllerCore
from mavdob.control.reference import AIRBORNE_HEIGHT_M, reference_arrays, reference_step
from mavdob.studies.experiment import run_inprocess, summarize
from sim_bridge.simulator import Simulator

DT = 1e-3


def _fly_reference(spec: ReferenceSpec, start, seconds: float):
    rc, rs = reference_arrays(spec, DT)
    p, v, a = np.empty(3), np.empty(3), np.empty(3)
    out = []
    for _ in range(int(seconds / DT)):
        reference_step(np.array(start, dtype=float), np.zeros(3), np.array(spec.setpoint_m), rc, rs, p, v, a)
        out.append(np.concatenate([p, v, a]))
    return np.array(out)


def test_a_set_point_is_held_as_the_paper_has_it():
    out = _fly_reference(ReferenceSpec(setpoint_m=(1.0, 2.0, 3.0)), (0.0, 0.0, 0.0), 0.5)
    np.testing.assert_array_equal(out[:, 0:3], [[1.0, 2.0, 3.0]] * len(out))
    np.testing.assert_array_equal(out[:, 3:9], 0.0)


def test_the_path_keeps_its_speed_and_acceleration_limits_and_reaches_each_waypoint():
    spec = ReferenceSpec(setpoint_m=(0.0, 0.0, 1.0), speed_m_s=2.0, accel_m_s2=2.0, dwell_s=1.0,
                         waypoints_m=((10.0, 0.0, 1.0), (10.0, 3.0, 1.0)))
    out = _fly_reference(spec, (0.0, 0.0, 1.0), 25.0)
    pos, vel, acc = out[:, 0:3], out[:, 3:6], out[:, 6:9]
    assert np.linalg.norm(vel, axis=1).max() <= 2.0 + 1e-9
    assert np.linalg.norm(acc, axis=1).max() <= 2.0 + 1e-9
    # p_d'' is continuous (smoothed): no step bigger than what a bounded jerk allows in 1 ms
    assert np.abs(np.diff(acc, axis=0)).max() < 0.02
    # the derivatives are those of p_d
    np.testing.assert_allclose(np.diff(pos, axis=0) / DT, vel[:-1], atol=0.01)
    # along x first, then y: 1 s dwell on the set point, 6 s of trapezoid (10 m at 2 m/s, 1 s each
    # to speed up and stop), the smoothed reference about 1 s (2 / smoothing_rad_s) behind
    k7 = int(7.0 / DT)
    assert np.all(pos[:k7, 1] == 0.0) and 7.0 < pos[k7, 0] < 10.0
    # it ends on the last waypoint
    np.testing.assert_allclose(pos[-1], [10.0, 3.0, 1.0], atol=1e-6)


def test_the_path_starts_where_the_vehicle_is():
    spec = ReferenceSpec(setpoint_m=(0.0, 0.0, 1.0), speed_m_s=0.5)
    out = _fly_reference(spec, (0.2, -0.1, 0.0), 0.01)
    np.testing.assert_allclose(out[0, 0:3], [0.2, -0.1, 0.0])


def test_reference_keys_are_validated():
    with pytest.raises(ConfigError, match=r"'reference.speed_m_s' must be a float in \[0, 100\]"):
        scenario_from_dict({"reference": {"speed_m_s": -1.0}})
    with pytest.raises(ConfigError, match=r"'reference.waypoints_m\[0\]' must be an array of 3 numbers"):
        scenario_from_dict({"reference": {"waypoints_m": [[1.0, 2.0]]}})


def test_setting_the_set_point_reaches_the_compiled_core():
    """ControllerCore.setpoint_m is written in place: the kernel holds the array, not the attribute."""
    sc = load_scenario("realistic")
    core = ControllerCore.from_scenario(sc, "none")
    held = core._kernel_args[2]
    core.setpoint_m = (3.0, 0.0, 1.0)
    assert held is core.setpoint_m and held.tolist() == [3.0, 0.0, 1.0]


def test_takeoff_holds_the_observers_on_the_ground_then_flies_to_the_set_point():
    sc = load_scenario("takeoff")
    assert sc.ground.enabled and sc.reference.start_on_ground and sc.reference.initial_position_m[2] == 0.0
    # a controller that thinks the vehicle lighter (nominal 0.8 kg) waits on the ground for the
    # ramp; here at the set point's height 0 for 2 s first
    ref = dataclasses.replace(sc.reference, setpoint_m=(0.0, 0.0, 0.0), waypoints_m=((0.0, 0.0, 1.0),), dwell_s=2.0)
    sc = dataclasses.replace(sc, duration_s=10.0, reference=ref, uncertainty=dataclasses.replace(sc.uncertainty, mass_factor=0.8))
    sim = Simulator(sc, np.random.default_rng(0))
    core = ControllerCore.from_scenario(sc, "proposed")
    assert not core.airborne
    on_ground = 0
    for k in range(int(sc.duration_s / sc.dt_s)):
        cmd = core.update(sim.measure())
        if not core.airborne:
            on_ground += 1
            assert sim.state[2] - sc.ground.height_m < AIRBORNE_HEIGHT_M
            np.testing.assert_array_equal(core.telemetry.f_hat_m_s2, 0.0)  # held: no integration
            np.testing.assert_array_equal(core.telemetry.tau_hat_rad_s2, 0.0)
            np.testing.assert_array_equal(core.abdob.filter.x, 0.0)
            np.testing.assert_array_equal(core.vbdob.filter.x, 0.0)
        sim.step(cmd.omega_rad_s)
    assert on_ground * sc.dt_s > 1.5  # it waited on the ground through the dwell
    assert core.airborne
    assert np.linalg.norm(sim.state[0:3] - [0.0, 0.0, 1.0]) < 0.1


@pytest.mark.parametrize("observer", ["none", "conventional", "proposed", "conventional-matched"])
def test_takeoff_scenario_reaches_one_metre_with_every_observer(observer):
    sc = dataclasses.replace(load_scenario("takeoff"), duration_s=8.0)
    r = run_inprocess(sc, observer)
    s = summarize(r, sc.settle_time_s)
    assert s["status"] == "ok"
    assert r.position_m[0, 2] == 0.0  # from the ground
    tol = 0.5 if observer == "none" else 0.05  # none: the 10 % mass error stays as a z offset
    assert abs(r.position_m[-1, 2] - 1.0) < tol
    assert np.abs(r.euler_rad[:, 0:2]).max() < np.radians(15.0)


@pytest.mark.parametrize("observer", ["none", "proposed", "conventional-matched"])
def test_landing_segment_touches_down_and_idles(observer):
    """takeoff with [reference] land: up to 1 m, 3 s there, down at 0.5 m/s; once back at the
    take-off height the observers are held and the rotors idle, and the vehicle rests on the ground."""
    sc = load_scenario("takeoff")
    sc = dataclasses.replace(sc, duration_s=14.0, reference=dataclasses.replace(sc.reference, land=True, dwell_s=3.0))
    sim = Simulator(sc, np.random.default_rng(0))
    core = ControllerCore.from_scenario(sc, observer)
    touchdown_speed, top, tilt = None, 0.0, 0.0
    for _ in range(int(sc.duration_s / sc.dt_s)):
        vz_before = sim.state[5]
        cmd = core.update(sim.measure())
        sim.step(cmd.omega_rad_s)
        top = max(top, sim.state[2])
        tilt = max(tilt, np.abs(sim.state[6:8]).max())
        if touchdown_speed is None and top > 0.5 and sim.state[2] == 0.0:
            touchdown_speed = -vz_before
    assert top > 0.9 and core.landed and not core.airborne
    assert touchdown_speed is not None and touchdown_speed < 1.0
    np.testing.assert_array_equal(sim.state[3:6], 0.0)  # resting
    np.testing.assert_allclose(cmd.omega_rad_s, sc.vehicle.omega_min_rad_s)  # idle
    np.testing.assert_array_equal(core.telemetry.tau_hat_rad_s2, 0.0)  # held
    assert np.degrees(tilt) < 10.0


def test_land_now_from_a_held_set_point():
    """The node's --land-after: a vehicle holding a set point (no path configured) is told to land
    at 6 s; it descends to the ground at the given speed and idles there."""
    sc = load_scenario("takeoff")
    sc = dataclasses.replace(sc, duration_s=12.0, reference=dataclasses.replace(
        sc.reference, initial_position_m=(0.0, 0.0, 1.0), start_on_ground=False, speed_m_s=0.0))
    sim = Simulator(sc, np.random.default_rng(0))
    core = ControllerCore.from_scenario(sc, "proposed")
    with pytest.raises(RuntimeError):
        core.land_now()
    vz_min = 0.0
    for k in range(int(sc.duration_s / sc.dt_s)):
        if k == int(6.0 / sc.dt_s):
            assert abs(sim.state[2] - 1.0) < 0.05 and core.airborne
            core.land_now(speed_m_s=0.4, ground_height_m=sc.ground.height_m)
        cmd = core.update(sim.measure())
        sim.step(cmd.omega_rad_s)
        vz_min = min(vz_min, sim.state[5])
    assert core.landed and sim.state[2] == 0.0
    assert -0.6 < vz_min < -0.3  # it came down at about the speed asked for
    np.testing.assert_allclose(cmd.omega_rad_s, sc.vehicle.omega_min_rad_s)
