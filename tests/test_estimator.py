"""The `estimate` state source (control/estimator.py) on our simulator's sensor output."""

from __future__ import annotations

import numpy as np

from mavdob.config import load_scenario
from mavdob.control.core import ControllerCore
from mavdob.control.estimator import EstimatorParams, StateEstimator
from mavdob.frames import flip_yz, rotation_zyx
from mavdob.params import EARTH_FIELD_NED_GAUSS
from sim_bridge.simulator import Simulator

MAG_STD_GAUSS = 0.005  # jMAVSim's setNoise_Mag(0.005)
BARO_STD_M = 0.1
GPS_EVERY = 100  # 10 Hz at 1 kHz, as our simulator's HIL_GPS

def _hover_with_estimator(seconds: float, euler0_rad, seed: int = 0, keep: bool = False):
    """The realistic scenario flown from its own state; the estimator fed only the raw sensors:
    gyro, accelerometer, a magnetometer, a barometer and a 10 Hz GPS.  Returns the truth and the
    estimates per sample."""
    sc = load_scenario("realistic")
    rng = np.random.default_rng(seed)
    sim = Simulator(sc, rng)
    core = ControllerCore.from_scenario(sc, "conventional")
    params = EstimatorParams(gps_position_std_m=sc.noise.position_std_m,
                             gps_velocity_std_m_s=sc.noise.velocity_std_m_s, baro_std_m=BARO_STD_M)
    est = StateEstimator(params, sc.dt_s, sc.vehicle.gravity_m_s2, euler0_rad, pos0_m=(0.0, 0.0, 0.0))
    field_nwu = flip_yz(EARTH_FIELD_NED_GAUSS)
    n = int(seconds / sc.dt_s)
    truth, att, pos = np.empty((n, 16)), np.empty((n, 3)), np.empty((n, 6))
    for k in range(n):
        m = sim.measure()
        s = sim.state
        mag = rotation_zyx(*s[6:9]).T @ field_nwu + rng.normal(0.0, MAG_STD_GAUSS, 3)
        gps = (m.pos_world_m, m.vel_world_m_s) if k % GPS_EVERY == 0 else None
        est.update(m.omega_body_rad_s, m.specific_force_body_m_s2, mag, s[2] + rng.normal(0.0, BARO_STD_M), gps)
        truth[k], att[k], pos[k] = s, est.attitude.euler_rad, np.concatenate([est.position.pos_m, est.position.vel_m_s])
        sim.step(core.update(m).omega_rad_s)
    return (sc, truth, att, pos, est) if keep else (sc, truth, att, pos)

def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi

def test_attitude_converges_from_a_wrong_start_and_position_tracks_the_truth():
    sc, truth, att, pos = _hover_with_estimator(15.0, euler0_rad=(0.35, -0.2, 1.0))  # 20, -11, 57 deg off
    t = np.arange(len(truth)) * sc.dt_s
    err_deg = np.degrees(np.abs(_wrap(att - truth[:, 6:9])))
    assert err_deg[0].max() > 50.0
    late = t >= 10.0
    rms_deg = np.sqrt(np.mean(err_deg[late] ** 2, axis=0))
    assert np.all(rms_deg < 1.0), rms_deg
    # position and velocity against the truth, from 10 s on (issue 7's bound: 5 cm per axis)
    pos_rms = np.sqrt(np.mean((pos[late, 0:3] - truth[late, 0:3]) ** 2, axis=0))
    assert np.all(pos_rms < 0.05), pos_rms
    vel_rms = np.sqrt(np.mean((pos[late, 3:6] - truth[late, 3:6]) ** 2, axis=0))
    assert np.all(vel_rms < 0.1), vel_rms

def test_gyro_bias_is_learnt_at_rest_on_the_ground():
    """The takeoff scenario's vehicle resting on the ground (rotors at idle: no motion), from a
    wrong start: the realistic gyro bias (0.001, -0.001, 0.0005) rad/s is learnt by the integral
    term, and the attitude settles to a small fraction of a degree.  (In hover the vehicle's own
    accelerations, which the accelerometer reads as tilt, leave about 0.7 deg; test above.)"""
    sc = load_scenario("takeoff")
    rng = np.random.default_rng(3)
    sim = Simulator(sc, rng)
    est = StateEstimator(EstimatorParams(), sc.dt_s, sc.vehicle.gravity_m_s2, (0.2, -0.1, 0.5))
    field_nwu = flip_yz(EARTH_FIELD_NED_GAUSS)
    idle = sim.state[12:16].copy()
    for _ in range(int(40.0 / sc.dt_s)):
        m = sim.measure()
        mag = rotation_zyx(*sim.state[6:9]).T @ field_nwu + rng.normal(0.0, MAG_STD_GAUSS, 3)
        est.update(m.omega_body_rad_s, m.specific_force_body_m_s2, mag)
        sim.step(idle)
    assert sim.state[2] == 0.0  # it stayed on the ground
    np.testing.assert_allclose(est.attitude.bias_rad_s, sc.noise.gyro_bias_rad_s, atol=2e-4)
    assert np.degrees(np.abs(_wrap(est.attitude.euler_rad - sim.state[6:9]))).max() < 0.2
