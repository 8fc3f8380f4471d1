"""mavdob.control.supervisor and mavdob.control.failsafe without sockets: the mode machine at its
documented ages, dead reckoning, the failsafe law on small models, and the recapture.

The models here are the simplest that show each fact: a rigid body with the nominal mass and
inertia (or a heavier one, for the integral), thrust along body z, small-angle attitude kinematics
for the brake.  Everything is on the sample clock at 1 kHz."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.control import supervisor as sv
from mavdob.control.failsafe import DeadReckoning, FailsafeLaw, FailsafeParams
from mavdob.control.mixer import Mixer
from mavdob.control.supervisor import MODE_FAILSAFE, MODE_HOLD, MODE_NORMAL, MODE_STARTUP, Supervisor
from mavdob.frames import rotation_zyx
from mavdob.signals import StateEstimate

DT_US = 1000
SCEN = load_scenario("realistic")
VEHICLE = SCEN.nominal_vehicle()
G = VEHICLE.gravity_m_s2
SETPOINT = np.array(SCEN.reference.setpoint_m, dtype=float)
AT_REST = (np.zeros(3), np.array([0.0, 0.0, G]))  # gyro, accelerometer (FLU) of a vehicle level at rest


def supervisor(**params) -> Supervisor:
    return Supervisor(FailsafeParams(**params), VEHICLE, SETPOINT, 0.0)


def at(pos=SETPOINT, vel=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0)) -> StateEstimate:
    return StateEstimate(np.array(euler, dtype=float), np.array(pos, dtype=float), np.array(vel, dtype=float))


def test_modes_change_at_the_documented_ages():
    """The state is stamped t = 0 and then stops: normal to 50 ms of age, hold to 250 ms, then the
    failsafe; back, it takes 50 ms of fresh and slow state for a rebuilt core to take over where
    the vehicle is."""
    s = supervisor()
    state = at()
    modes, events = {}, {}
    for k in range(0, 400):
        d = s.step(k * DT_US, *AT_REST, state, k * DT_US)  # the age grows with the sample time
        modes[k], events[k] = d.mode, d.event
    assert all(modes[k] == MODE_NORMAL for k in range(0, 51))
    assert all(modes[k] == MODE_HOLD for k in range(51, 251)) and events[51] == sv.HOLD
    assert all(modes[k] == MODE_FAILSAFE for k in range(251, 400)) and events[251] == sv.FAILSAFE
    assert [e for e in events.values() if e] == [sv.HOLD, sv.FAILSAFE]
    # fresh again, 0.3 m below the set point and at rest: 50 ms in the failsafe, then a core there
    low = at(pos=SETPOINT - [0.0, 0.0, 0.3])
    ds = [s.step(k * DT_US, *AT_REST, low, 0) for k in range(400, 460)]
    assert [d.mode for d in ds[:50]] == [MODE_FAILSAFE] * 50
    assert ds[50].mode == MODE_NORMAL and ds[50].event == sv.RECOVERED
    np.testing.assert_array_equal(ds[50].setpoint_m, low.pos_world_m)
    # a short gap, inside the hold: hold, and the core resumes (no rebuild)
    gap = [s.step(k * DT_US, *AT_REST, low, max(0, k - 460) * DT_US) for k in range(460, 560)]
    fresh_again = s.step(560 * DT_US, *AT_REST, low, 0)
    assert gap[51].mode == MODE_HOLD and gap[-1].mode == MODE_HOLD
    assert fresh_again.mode == MODE_NORMAL and fresh_again.event == sv.HOLD_OVER


def test_without_any_state_startup_for_the_timeout_plus_hold_then_failsafe():
    s = supervisor(state_timeout_s=0.02, hold_s=0.1)
    modes = [s.step(5000 + k * DT_US, *AT_REST, None, None).mode for k in range(200)]
    assert modes[:121] == [MODE_STARTUP] * 121  # 120 ms after the first sample, not after t = 0
    assert set(modes[121:]) == {MODE_FAILSAFE}


def test_dead_reckoned_attitude_from_a_constant_gyro_and_vertical_speed_from_the_accelerometer():
    """From level: a constant roll rate integrates to phi = p t, a pitch rate to theta = q t, a yaw
    rate to psi = r t (eq. 11 at zero roll and pitch).  1 m/s^2 above g on the accelerometer,
    level, is 1 m/s of climb per second."""
    for axis, rate in ((0, 0.2), (1, -0.3), (2, 0.5)):
        dr = DeadReckoning(FailsafeParams(), G, 0.0)
        dr.update(0, np.zeros(3), [0, 0, G], fresh_euler_rad=np.zeros(3), fresh_vz_m_s=0.0)
        omega = np.zeros(3)
        omega[axis] = rate
        for k in range(1, 1001):
            dr.update(k * DT_US, omega, [0.0, 0.0, G])
        expected = np.zeros(3)
        expected[axis] = rate * 1.0
        np.testing.assert_allclose(dr.euler_rad, expected, atol=1e-9)
    dr = DeadReckoning(FailsafeParams(), G, 0.0)
    dr.update(0, np.zeros(3), [0, 0, G], fresh_euler_rad=np.zeros(3), fresh_vz_m_s=-0.2)
    for k in range(1, 2001):
        dr.update(k * DT_US, np.zeros(3), [0.0, 0.0, G + 1.0])
    assert dr.vz_m_s == pytest.approx(-0.2 + 2.0, abs=1e-9)
    # a roll of 90 deg, seen only by the gyro, turns the same accelerometer reading sideways
    dr = DeadReckoning(FailsafeParams(), G, 0.0)
    dr.update(0, np.zeros(3), [0, 0, G], fresh_euler_rad=[math.pi / 2, 0.0, 0.0])
    dr.update(DT_US, np.zeros(3), [0.0, 0.0, G])
    assert dr.vz_m_s == pytest.approx(-G * 1e-3, rel=1e-9)


def _fly_vertical(law: FailsafeLaw, mass_kg: float, seconds: float, vz0: float = 0.0):
    """A level point mass: m dv/dt = U1 - m g, with U1 what the mixer's rotor speeds give (eq. 10)."""
    mixer = Mixer(VEHICLE)
    dr = DeadReckoning(law.params, G, 0.0)
    dr.update(0, np.zeros(3), [0, 0, G], fresh_euler_rad=np.zeros(3), fresh_vz_m_s=vz0)
    vz, f_z = vz0, G
    out = []
    for k in range(1, int(seconds * 1000) + 1):
        dr.update(k * DT_US, np.zeros(3), [0.0, 0.0, f_z])  # the accelerometer of the last step
        omega = law.omega(dr.euler_rad, dr.vz_m_s, np.zeros(3), dr.dt_s)
        thrust = mixer.forward(omega)[0]
        f_z = thrust / mass_kg
        vz += (f_z - G) * 1e-3
        out.append((vz, dr.vz_m_s, thrust))
    return np.array(out)


def test_descent_pi_holds_half_a_metre_per_second_with_a_heavier_vehicle():
    """10 % heavier than the nominal mass the law knows: the integral takes up the error."""
    law = FailsafeLaw(FailsafeParams(), VEHICLE)
    run = _fly_vertical(law, 1.1 * VEHICLE.mass_kg, 6.0)
    vz, vz_reckoned = run[:, 0], run[:, 1]
    assert abs(vz[-1000:].mean() + 0.5) < 0.01 and np.abs(vz[-1000:] + 0.5).max() < 0.02
    # the accelerometer tells it exactly, one sample late (it reads the specific force of the step before)
    np.testing.assert_allclose(vz_reckoned[1:], vz[:-1], atol=1e-9)
    assert law.integral_m_s2 == pytest.approx(0.1 * G, rel=0.02)  # the 10 % of g the nominal mass leaves out
    # a law without the integral would settle short of 0.5 m/s: the integral is what holds it
    run_p = _fly_vertical(FailsafeLaw(FailsafeParams(vertical_ki_1_s2=0.0), VEHICLE), 1.1 * VEHICLE.mass_kg, 6.0)
    assert run_p[-1, 0] < -0.6


def test_failsafe_thrust_stays_within_its_bounds():
    fs = FailsafeParams()
    law = FailsafeLaw(fs, VEHICLE)
    hover = VEHICLE.mass_kg * G
    up = law.demand(np.zeros(3), -20.0, np.zeros(3), 1e-3)  # falling fast: full thrust, no more
    assert up[0] == pytest.approx(fs.thrust_max_fraction * hover)
    law.reset()
    down = law.demand(np.zeros(3), 20.0, np.zeros(3), 1e-3)  # climbing fast: the least thrust, no less
    assert down[0] == pytest.approx(fs.thrust_min_fraction * hover)
    # tilted 30 deg, the hover thrust is divided by cos(roll) cos(pitch); at 40 deg that is beyond the bound
    for roll_deg, thrust in ((30, hover / math.cos(math.radians(30))), (40, fs.thrust_max_fraction * hover)):
        law.reset()
        tilted = law.demand(np.array([math.radians(roll_deg), 0.0, 0.0]), -0.5, np.zeros(3), 1e-3)
        assert tilted[0] == pytest.approx(thrust)
    # and the integral is bounded (anti-windup)
    for _ in range(100000):
        law.demand(np.zeros(3), -20.0, np.zeros(3), 1e-3)
    assert law.integral_m_s2 == fs.vertical_integral_max_m_s2


def test_brake_then_recapture_and_the_set_point_returns_at_return_speed():
    """A rigid body with the nominal mass and inertia, drifting at 1 m/s north with fresh state:
    the failsafe brakes (tilting at most about 0.2 rad) until the speed has been below 0.1 m/s for
    50 ms, then hands over with the set point where the vehicle is; that set point then moves back
    to the scenario's at 0.05 m/s."""
    fs = FailsafeParams()
    s = supervisor()
    mixer = Mixer(VEHICLE)
    inertia = np.array(VEHICLE.inertia_kg_m2)
    pos, vel = SETPOINT + [2.0, 0.0, 0.0], np.array([1.0, 0.0, 0.0])
    euler, rates = np.zeros(3), np.zeros(3)
    d = s.step(0, *AT_REST, at(pos, vel, euler), 0)
    assert d.mode == MODE_FAILSAFE and d.event == sv.RECAPTURE  # a first state 2 m away and moving
    tilt_max, k = 0.0, 0
    while d.mode == MODE_FAILSAFE:
        u = mixer.forward(d.omega_rad_s)
        accel = rotation_zyx(*euler) @ [0.0, 0.0, u[0] / VEHICLE.mass_kg] - [0.0, 0.0, G]
        rates = rates + u[1:] / inertia * 1e-3
        euler = euler + rates * 1e-3  # small angles: Euler rates = body rates
        vel = vel + accel * 1e-3
        pos = pos + vel * 1e-3
        tilt_max = max(tilt_max, abs(euler[0]), abs(euler[1]))
        k += 1
        assert k < 10000, "no hand-over within 10 s"
        d = s.step(k * DT_US, rates, rotation_zyx(*euler).T @ (accel + [0.0, 0.0, G]), at(pos, vel, euler), 0)
    assert d.event == sv.RECOVERED
    assert np.linalg.norm(vel) < fs.recover_speed_m_s and tilt_max < fs.brake_tilt_max_rad * 1.15
    assert 500 < k < 5000  # from 1 m/s at 2 /s, below 0.1 m/s after about a second
    np.testing.assert_array_equal(d.setpoint_m, pos)
    assert pos[0] > SETPOINT[0] + 2.0  # braked, not brought back: the set point does that
    sp, n = d.setpoint_m.copy(), 0
    start = float(np.linalg.norm(sp - SETPOINT))
    while not np.array_equal(sp, SETPOINT):
        sp = s.returning_setpoint(sp, DT_US)
        n += 1
        if n == 1000:
            assert float(np.linalg.norm(sp - SETPOINT)) == pytest.approx(start - fs.return_speed_m_s * 1.0, abs=1e-9)
    assert abs(n - start / (fs.return_speed_m_s * DT_US * 1e-6)) <= 1  # all the way at that speed, then exactly there


@pytest.mark.parametrize("pos_offset, vel, braked", [
    ((0.05, 0.0, -0.05), (0.05, 0.0, 0.0), False),  # at rest on the set point, within the noise
    ((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), True),  # 1 m low (a fresh core diverged from 1 m low)
    ((0.0, 0.0, 0.0), (0.0, 0.0, -0.5), True),  # on the set point but falling
])
def test_taking_over_brakes_first_when_far_or_moving(pos_offset, vel, braked):
    s = supervisor()
    d = s.step(3_000_000, *AT_REST, at(SETPOINT + pos_offset, vel), 0)
    assert (d.mode, d.event) == ((MODE_FAILSAFE, sv.RECAPTURE) if braked else (MODE_NORMAL, None))
    # once the core has flown, the same state is just flown on (the takeover rule is for a session's start)
    if not braked:
        assert s.step(3_001_000, *AT_REST, at(SETPOINT + (0.0, 0.0, -1.0), vel), 0).mode == MODE_NORMAL


def test_a_tilted_first_state_brakes_first_and_the_hand_over_waits_for_level():
    """On the set point and at rest, but rolled 4.9 deg and pitched -4.5 deg (what a controller
    restarted mid-flight found on realistic, FailsafeParams.takeover_tilt_rad): braked first.  The
    hand-over then waits until the vehicle has been slow and level for recover_s on end."""
    fs = FailsafeParams()
    s = supervisor()
    tilted = np.radians([4.9, -4.5, 0.0])
    d = s.step(0, *AT_REST, at(euler=tilted), 0)
    assert (d.mode, d.event) == (MODE_FAILSAFE, sv.RECAPTURE) and "tilted 6.6 deg" in d.detail
    assert d.omega_rad_s[0] != d.omega_rad_s[2]  # the failsafe rights it (a torque), it does not just hover
    recover_samples = round(fs.recover_s * 1e6 / DT_US)
    for k in range(1, 3 * recover_samples):  # slow but still tilted: no hand-over however long
        assert s.step(k * DT_US, *AT_REST, at(euler=tilted), 0).mode == MODE_FAILSAFE
    just_level = np.array([fs.takeover_tilt_rad * 0.99, 0.0, 0.0])
    k0 = 3 * recover_samples
    modes = [s.step((k0 + k) * DT_US, *AT_REST, at(euler=just_level), 0).mode for k in range(recover_samples + 1)]
    assert modes[:recover_samples] == [MODE_FAILSAFE] * recover_samples and modes[-1] == MODE_NORMAL
    # just past the bound, a first state is braked too
    over = np.array([fs.takeover_tilt_rad * 1.01, 0.0, 0.0])
    assert supervisor().step(0, *AT_REST, at(euler=over), 0).event == sv.RECAPTURE
    assert supervisor().step(0, *AT_REST, at(euler=just_level), 0).mode == MODE_NORMAL


def test_the_hand_over_waits_for_level_only_so_long_a_vehicle_in_a_steady_wind_is_handed_back():
    """A vehicle that must stay tilted to stay put (a steady wind) is slow but never level: after
    recover_level_wait_s of slow flight the recovery no longer waits for level, and hands over
    recover_s later; any fast sample restarts that clock."""
    fs = FailsafeParams()
    s = supervisor()
    leaning = np.radians([6.0, 0.0, 0.0])  # past takeover_tilt_rad (2.9 deg), held against the wind
    assert s.step(0, *AT_REST, at(euler=leaning), 0).event == sv.RECAPTURE
    wait = round(fs.recover_level_wait_s * 1e6 / DT_US)
    recover = round(fs.recover_s * 1e6 / DT_US)
    # one fast sample half-way: the wait starts again from the next slow one
    k_fast = wait // 2
    fast = at(vel=np.array([0.0, 2 * fs.recover_speed_m_s, 0.0]), euler=leaning)
    modes = {}
    for k in range(1, k_fast + wait + recover + 3):
        state = fast if k == k_fast else at(euler=leaning)
        modes[k] = s.step(k * DT_US, *AT_REST, state, 0)
        if modes[k].mode == MODE_NORMAL:
            break
    handed = [k for k, d in modes.items() if d.mode == MODE_NORMAL]
    assert handed and handed[0] == k_fast + 1 + wait + recover, (handed[:1], k_fast + 1 + wait + recover)
    assert modes[handed[0]].event == sv.RECOVERED
