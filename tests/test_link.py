"""The MAVLink codec (mavdob/link/codec.py): frames, units and float32 on the wire, through pymavlink's own
packer and a fresh pymavlink parser.

Tolerances.  MAVLink floats are IEEE float32: a 24-bit significand, so rounding to nearest is off
by at most 2^-24 = 6e-8 of the value.  Float fields are compared with rtol = 1e-6 (16x that bound)
and an atol set by the field's unit: 1e-6 rad for Euler angles that go through a float32
quaternion (each component is off by <= 6e-8, and an angle by a few times that), 1e-9 elsewhere
(values near 0 are still float32-exact to their own magnitude).  Integer fields (degE7, mm, cm/s,
mG) are off by at most half their quantum, which is what the HIL_STATE_QUATERNION tests allow.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from mavdob.link import codec
from mavdob.config import NoiseSpec, load_scenario
from mavdob.frames import flip_yz
from mavdob.signals import Measurement, omega_to_unit_command
from sim_bridge.bridge import SimBridge

RTOL = 1e-6
ATOL = 1e-9
ATOL_QUAT_ANGLE_RAD = 1e-6
HOME = codec.DEFAULT_HOME
# Half a quantum of each integer field, in metres and m/s
LAT_HALF_QUANTUM_M = 0.5e-7 * math.pi / 180 * codec.EARTH_RADIUS_M  # 5.6 mm
LON_HALF_QUANTUM_M = LAT_HALF_QUANTUM_M * math.cos(math.radians(HOME.lat_deg))  # 3.8 mm
ALT_HALF_QUANTUM_M = 0.5e-3
VEL_HALF_QUANTUM_M_S = 0.5e-2


def _wire(*msgs):
    """Pack with one pymavlink MAVLink object, parse the bytes with a fresh one."""
    tx = common.MAVLink(None, srcSystem=1, srcComponent=200)
    data = b"".join(m.pack(tx) for m in msgs)
    rx = common.MAVLink(None)
    out = rx.parse_buffer(data) or []
    assert [m.get_type() for m in out] == [m.get_type() for m in msgs]
    return out


def _random_measurement(rng: np.random.Generator) -> Measurement:
    return Measurement(
        time_s=0.0,
        specific_force_body_m_s2=rng.normal(0.0, 3.0, 3) + np.array([0.0, 0.0, 9.8]),
        omega_body_rad_s=rng.normal(0.0, 1.0, 3),
        # away from theta = +-90 deg, where ZYX angles are singular and not unique
        euler_rad=np.array([rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)]),
        pos_world_m=rng.normal(0.0, 20.0, 3),
        vel_world_m_s=rng.normal(0.0, 3.0, 3),
    )


@pytest.mark.parametrize("seed", range(20))
def test_measurement_round_trip_attitude_path(seed):
    """NWU/FLU Measurement -> HIL_SENSOR + ATTITUDE + LOCAL_POSITION_NED -> bytes -> Measurement."""
    m = _random_measurement(np.random.default_rng(seed))
    t = 123_456_001
    sensor, att, pos = _wire(
        codec.encode_hil_sensor(t, m, codec.SensorExtras()), codec.encode_attitude(t, m), codec.encode_local_position_ned(t, m)
    )
    back = codec.measurement_from(codec.decode_hil_sensor(sensor), codec.state_from_attitude_position(att, pos))
    assert back.time_s == t * 1e-6
    np.testing.assert_allclose(back.specific_force_body_m_s2, m.specific_force_body_m_s2, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(back.omega_body_rad_s, m.omega_body_rad_s, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(back.euler_rad, m.euler_rad, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(back.pos_world_m, m.pos_world_m, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(back.vel_world_m_s, m.vel_world_m_s, rtol=RTOL, atol=ATOL)
    # ATTITUDE's body rates are the gyro's, in FRD
    _, omega = codec.decode_attitude(att)
    np.testing.assert_allclose(omega, m.omega_body_rad_s, rtol=RTOL, atol=ATOL)


def test_frames_on_the_wire_are_ned_frd():
    """Known values: NWU (x, y, z) reaches MAVLink as NED (x, -y, -z); (phi, theta, psi) as (phi, -theta, -psi)."""
    m = Measurement(
        time_s=0.0,
        specific_force_body_m_s2=np.array([0.1, 0.2, 9.8]),
        omega_body_rad_s=np.array([0.01, 0.02, 0.03]),
        euler_rad=np.array([0.1, 0.2, 0.3]),
        pos_world_m=np.array([1.0, 2.0, 3.0]),
        vel_world_m_s=np.array([0.4, 0.5, 0.6]),
    )
    sensor, att, pos = _wire(codec.encode_hil_sensor(1, m, codec.SensorExtras()), codec.encode_attitude(1, m), codec.encode_local_position_ned(1, m))
    np.testing.assert_allclose([sensor.xacc, sensor.yacc, sensor.zacc], [0.1, -0.2, -9.8], rtol=RTOL)
    np.testing.assert_allclose([sensor.xgyro, sensor.ygyro, sensor.zgyro], [0.01, -0.02, -0.03], rtol=RTOL)
    np.testing.assert_allclose([att.roll, att.pitch, att.yaw], [0.1, -0.2, -0.3], rtol=RTOL)
    np.testing.assert_allclose([pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz], [1.0, -2.0, -3.0, 0.4, -0.5, -0.6], rtol=RTOL)


@pytest.mark.parametrize("seed", range(20))
def test_wire_round_trip_from_mavlink_side(seed):
    """The other way: NED/FRD wire values -> Measurement -> the same wire values (float32-exact)."""
    rng = np.random.default_rng(100 + seed)
    f = rng.normal(0, 3, 3).astype(np.float32).astype(float)
    w = rng.normal(0, 1, 3).astype(np.float32).astype(float)
    e = np.array([rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)]).astype(np.float32).astype(float)
    p = rng.normal(0, 20, 3).astype(np.float32).astype(float)
    v = rng.normal(0, 3, 3).astype(np.float32).astype(float)
    sensor0, att0, pos0 = _wire(
        common.MAVLink_hil_sensor_message(7001, *f, *w, 0.2, 0.0, 0.4, 1000.0, 0.0, 10.0, 15.0, codec.HIL_SENSOR_ALL, 0),
        common.MAVLink_attitude_message(7, *e, *w),
        common.MAVLink_local_position_ned_message(7, *p, *v),
    )
    m = codec.measurement_from(codec.decode_hil_sensor(sensor0), codec.state_from_attitude_position(att0, pos0))
    sensor1, att1, pos1 = _wire(codec.encode_hil_sensor(7001, m, codec.SensorExtras()), codec.encode_attitude(7001, m), codec.encode_local_position_ned(7001, m))
    for name in ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro"):
        assert getattr(sensor1, name) == getattr(sensor0, name), name
    for name in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"):
        assert getattr(att1, name) == pytest.approx(getattr(att0, name), rel=RTOL, abs=ATOL), name
    for name in ("x", "y", "z", "vx", "vy", "vz"):
        assert getattr(pos1, name) == getattr(pos0, name), name
    assert att1.time_boot_ms == 7


@pytest.mark.parametrize("seed", range(20))
def test_measurement_round_trip_hil_state_path(seed):
    """Measurement -> HIL_STATE_QUATERNION -> bytes -> state: quaternion float32, the rest integer quanta."""
    m = _random_measurement(np.random.default_rng(200 + seed))
    (msg,) = _wire(codec.encode_hil_state_quaternion(5001, m, HOME))
    s = codec.decode_hil_state_quaternion(msg, HOME)
    assert s.time_usec == 5001
    d_euler = s.euler_nwu_rad - m.euler_rad
    d_euler[2] = (d_euler[2] + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(d_euler, 0.0, atol=ATOL_QUAT_ANGLE_RAD)
    np.testing.assert_allclose(s.omega_flu_rad_s, m.omega_body_rad_s, rtol=RTOL, atol=ATOL)
    err = np.abs(s.pos_nwu_m - m.pos_world_m)
    # the flat-earth inverse is exact up to float64 rounding; what is left is the integer quanta
    assert err[0] <= LAT_HALF_QUANTUM_M + 1e-9
    assert err[1] <= LON_HALF_QUANTUM_M + 1e-9
    assert err[2] <= ALT_HALF_QUANTUM_M + 1e-9
    assert np.all(np.abs(s.vel_nwu_m_s - m.vel_world_m_s) <= VEL_HALF_QUANTUM_M_S + 1e-12)
    mg = codec.STANDARD_GRAVITY_M_S2 * 1e-3
    assert np.all(np.abs(s.specific_force_flu_m_s2 - m.specific_force_body_m_s2) <= 0.5 * mg + 1e-12)


def test_hil_state_quaternion_units():
    """PX4 units: lat/lon degE7, alt mm, vx/vy/vz cm/s NED, xacc.. mG, quaternion w,x,y,z of FRD in NED."""
    north, west, up = 10.0, -5.0, 2.5  # NWU: 5 m east
    m = Measurement(
        time_s=0.0,
        specific_force_body_m_s2=np.array([0.0, 0.0, codec.STANDARD_GRAVITY_M_S2]),  # at rest: 1 g up, FLU
        omega_body_rad_s=np.array([0.1, 0.2, 0.3]),
        euler_rad=np.array([0.0, 0.0, math.pi / 2]),  # nose west (NWU yaw +90 deg) = NED yaw -90 deg
        pos_world_m=np.array([north, west, up]),
        vel_world_m_s=np.array([1.23, -0.45, 0.67]),
    )
    (msg,) = _wire(codec.encode_hil_state_quaternion(42, m, HOME))
    rad_to_e7 = 180.0 / math.pi * 1e7
    assert msg.lat == round((HOME.lat_deg + north / codec.EARTH_RADIUS_M * 180 / math.pi) * 1e7)
    east = -west
    assert msg.lon == round(HOME.lon_deg * 1e7 + east / (codec.EARTH_RADIUS_M * math.cos(math.radians(HOME.lat_deg))) * rad_to_e7)
    assert msg.alt == round((HOME.alt_m + up) * 1000)  # mm, up
    assert (msg.vx, msg.vy, msg.vz) == (123, 45, -67)  # cm/s NED
    assert (msg.xacc, msg.yacc, msg.zacc) == (0, 0, -1000)  # mG, FRD specific force
    np.testing.assert_allclose(msg.attitude_quaternion, [math.cos(-math.pi / 4), 0, 0, math.sin(-math.pi / 4)], atol=1e-7)
    np.testing.assert_allclose([msg.rollspeed, msg.pitchspeed, msg.yawspeed], [0.1, -0.2, -0.3], rtol=RTOL)
    # the vehicle faces west and moves 0.45 m/s west, 1.23 m/s north: forward airspeed 45 cm/s
    assert msg.ind_airspeed == 45 and msg.true_airspeed == 45


def test_hil_gps_units():
    (msg,) = _wire(codec.encode_hil_gps(77, [3.0, 4.0, 1.0], [0.0, -2.0, 0.5], HOME, eph_m=0.3, epv_m=0.5))
    assert msg.fix_type == 3
    assert msg.alt == round((HOME.alt_m + 1.0) * 1000)
    assert (msg.vn, msg.ve, msg.vd) == (0, 200, -50)
    assert msg.vel == 200  # ground speed cm/s
    assert msg.cog == 9000  # moving east: 90.00 deg
    assert (msg.eph, msg.epv) == (30, 50)  # cm
    pos, vel = codec.decode_hil_gps(msg, HOME)
    assert np.all(np.abs(pos - [3.0, 4.0, 1.0]) <= [LAT_HALF_QUANTUM_M, LON_HALF_QUANTUM_M, ALT_HALF_QUANTUM_M])
    np.testing.assert_allclose(vel, [0.0, -2.0, 0.5], atol=1e-12)


def test_geodetic_round_trip():
    for ned in ([0.0, 0.0, 0.0], [123.4, -56.7, -8.9], [-1000.0, 2000.0, 30.0]):
        lat, lon, alt = codec.ned_to_geodetic(ned, HOME)
        np.testing.assert_allclose(codec.geodetic_to_ned(lat, lon, alt, HOME), ned, atol=1e-9)


def _hover_bridge(name: str) -> SimBridge:
    """A bridge (no connection needed to build messages) on a noise-free copy of a scenario."""
    s = load_scenario(name)
    s = dataclasses.replace(s, noise=NoiseSpec(0.0, (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0))
    return SimBridge(None, s, seed=1)


def test_hil_sensor_at_rest_reads_minus_g_on_frd_z_and_all_fields_fresh():
    bridge = _hover_bridge("realistic")
    msgs = bridge.sample_messages(0, bridge.sim.measure())
    assert msgs[-1].get_type() == "HIL_SENSOR"  # the trigger comes last
    (sensor,) = _wire(msgs[-1])
    g = bridge.scenario.vehicle.gravity_m_s2
    assert sensor.zacc == pytest.approx(-g, rel=RTOL)  # FRD: specific force points up = -z
    assert sensor.xacc == pytest.approx(0.0, abs=1e-9) and sensor.yacc == pytest.approx(0.0, abs=1e-9)
    assert (sensor.xgyro, sensor.ygyro, sensor.zgyro) == (0.0, 0.0, 0.0)
    # level, nose north: the body sees Earth's NED field as it is
    np.testing.assert_allclose([sensor.xmag, sensor.ymag, sensor.zmag], [0.21, 0.0, 0.43], rtol=RTOL, atol=1e-9)
    # ISA at 489 m (home 488 m + 1 m): p0 (1 - L h / T0)^5.25588 = 955.87 hPa, 11.8 degC;
    # the baro altitude is the altitude
    assert sensor.abs_pressure == pytest.approx(1013.25 * (1 - 0.0065 * 489.0 / 288.15) ** 5.25588, rel=RTOL)
    assert sensor.abs_pressure == pytest.approx(955.87, abs=0.01)
    assert sensor.pressure_alt == pytest.approx(HOME.alt_m + 1.0, abs=1e-3)
    assert sensor.temperature == pytest.approx(15.0 - 0.0065 * 489.0, abs=1e-4)
    assert sensor.diff_pressure == 0.0  # at rest in still air
    assert sensor.id == 0
    assert sensor.time_usec == 1  # time_usec = 1 + k * dt_us


def test_fields_updated_bits():
    assert codec.HIL_SENSOR_ALL == 0x1FFF  # bits 0-12
    names = {
        "ACCEL": (codec.HIL_SENSOR_ACCEL, 0b111),
        "GYRO": (codec.HIL_SENSOR_GYRO, 0b111 << 3),
        "MAG": (codec.HIL_SENSOR_MAG, 0b111 << 6),
        "ABS_PRESSURE": (common.HIL_SENSOR_UPDATED_ABS_PRESSURE, 1 << 9),
        "DIFF_PRESSURE": (codec.HIL_SENSOR_DIFF_PRESSURE, 1 << 10),
        "PRESSURE_ALT": (common.HIL_SENSOR_UPDATED_PRESSURE_ALT, 1 << 11),
        "TEMPERATURE": (common.HIL_SENSOR_UPDATED_TEMPERATURE, 1 << 12),
    }
    for name, (have, want) in names.items():
        assert have == want, name
    m = _random_measurement(np.random.default_rng(0))
    (msg,) = _wire(codec.encode_hil_sensor(5, m, codec.SensorExtras(fields_updated=codec.HIL_SENSOR_ACCEL | codec.HIL_SENSOR_GYRO)))
    assert msg.fields_updated == 0b111111
    assert codec.decode_hil_sensor(msg).extras.fields_updated == 0b111111
    bridge = _hover_bridge("paper")
    (msg,) = _wire(bridge.sample_messages(3, bridge.sim.measure())[-1])
    assert msg.fields_updated == 0x1FFF


def test_sample_order_and_streams():
    bridge = _hover_bridge("realistic")
    kinds = [m.get_type() for m in bridge.sample_messages(0, bridge.sim.measure())]
    assert kinds == ["HEARTBEAT", "HIL_GPS", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_SENSOR"]
    kinds = [m.get_type() for m in bridge.sample_messages(1, bridge.sim.measure())]
    assert kinds == ["ATTITUDE", "LOCAL_POSITION_NED", "HIL_SENSOR"]
    px4 = SimBridge(None, bridge.scenario, seed=1, options=dataclasses.replace(bridge.options, profile="px4"))
    assert [m.get_type() for m in px4.sample_messages(0, px4.sim.measure())] == ["HEARTBEAT", "HIL_GPS", "HIL_SENSOR"]
    assert px4._set_interval(common.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 0) == common.MAV_RESULT_ACCEPTED
    assert [m.get_type() for m in px4.sample_messages(1, px4.sim.measure())] == ["HIL_STATE_QUATERNION", "HIL_SENSOR"]
    assert px4._set_interval(common.MAVLINK_MSG_ID_ATTITUDE, 0) == common.MAV_RESULT_UNSUPPORTED
    assert px4._set_interval(common.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 5000) == common.MAV_RESULT_ACCEPTED
    assert px4.streams[common.MAVLINK_MSG_ID_HIL_STATE_QUATERNION].period == 5  # 5 ms at 1 kHz
    assert px4._set_interval(common.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, -1) == common.MAV_RESULT_ACCEPTED
    assert not px4.streams[common.MAVLINK_MSG_ID_HIL_STATE_QUATERNION].due(5)


def test_actuator_controls_round_trip_reversible_rotors():
    """The paper's limit-free vehicle: omega in [-omega_max, omega_max], c = omega / omega_max in [-1, 1]."""
    v = load_scenario("paper").vehicle
    assert v.omega_min_rad_s < 0 and codec.control_range(v) == (-1.0, 1.0)
    omega = np.array([283.1234, -150.5, 9999.0, -10000.0])
    (msg,) = _wire(codec.encode_actuator_controls(9001, omega, v))
    np.testing.assert_allclose(msg.controls[0:4], omega / v.omega_max_rad_s, rtol=RTOL)
    assert msg.controls[4:] == [0.0] * 12
    cmd = codec.decode_actuator_controls(msg, v)
    assert cmd.time_usec == 9001 and cmd.armed and cmd.lockstep
    assert msg.mode & common.MAV_MODE_FLAG_SAFETY_ARMED and msg.flags & 1
    # float32 of c, times omega_max: relative 6e-8 of omega_max at worst
    np.testing.assert_allclose(cmd.omega_rad_s, omega, rtol=RTOL, atol=RTOL * v.omega_max_rad_s)
    # beyond the range: clipped, both ways
    (msg,) = _wire(codec.encode_actuator_controls(1, [2e4, -2e4, 0.0, 1.0], v))
    assert msg.controls[0:2] == [1.0, -1.0]


def test_actuator_controls_round_trip_ordinary_rotors():
    v = load_scenario("px4x").vehicle
    lo, hi = codec.control_range(v)
    assert lo == pytest.approx(100.0 / 900.0) and hi == 1.0
    omega = np.array([572.0, 100.0, 900.0, 640.5])
    (msg,) = _wire(codec.encode_actuator_controls(5, omega, v, armed=False, lockstep=False))
    assert all(0.0 <= c <= 1.0 for c in msg.controls[0:4])
    # inside the range it is the shared rule of signals.omega_to_unit_command
    np.testing.assert_allclose(msg.controls[0:4], omega_to_unit_command(omega, v.omega_max_rad_s), rtol=RTOL)
    cmd = codec.decode_actuator_controls(msg, v)
    assert not cmd.armed and not cmd.lockstep
    np.testing.assert_allclose(cmd.omega_rad_s, omega, rtol=RTOL)
    # below idle: clipped to omega_min; a PX4-style 0 decodes to idle (the disarm flag is what stops rotors)
    (msg,) = _wire(codec.encode_actuator_controls(5, [0.0, 50.0, 1000.0, 300.0], v))
    np.testing.assert_allclose(codec.decode_actuator_controls(msg, v).omega_rad_s, [100.0, 100.0, 900.0, 300.0], rtol=RTOL)


def test_disarmed_command_stops_the_rotors():
    """A HIL_ACTUATOR_CONTROLS without MAV_MODE_FLAG_SAFETY_ARMED: omega = 0, below the idle clamp."""
    bridge = _hover_bridge("px4x")
    v = bridge.vehicle
    (msg,) = _wire(codec.encode_actuator_controls(1, [572.0] * 4, v, armed=False))
    cmd = codec.decode_actuator_controls(msg, v)
    bridge._apply(cmd)
    np.testing.assert_array_equal(bridge.sim.omega_cmd, 0.0)
    assert bridge.sim.model.w_min == v.omega_min_rad_s  # the idle clamp is back for armed commands
    assert bridge.counters.disarmed_steps == 1
    (msg,) = _wire(codec.encode_actuator_controls(2, [50.0] * 4, v, armed=True))
    bridge._apply(codec.decode_actuator_controls(msg, v))
    np.testing.assert_allclose(bridge.sim.omega_cmd, v.omega_min_rad_s)


def test_flip_is_the_only_frame_change():
    """Sanity: the codec's vector convention is frames.flip_yz, an involution."""
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(flip_yz(flip_yz(v)), v)


def test_the_simulators_refilled_messages_pack_the_bytes_of_the_encoders():
    """The simulator's run builds ATTITUDE, LOCAL_POSITION_NED and HIL_SENSOR from one compiled
    frame change (``wire_values``) and fills the same objects every sample (``*_of``); the tests
    above check the frame conventions of ``encode_*``.  The two must give the same bytes on the
    wire, also when an object is filled again with another sample's values (yaw at +-pi
    included, where the wrap decides the sign)."""
    rng = np.random.default_rng(11)
    tx_a, tx_b = (common.MAVLink(None, srcSystem=1, srcComponent=200) for _ in range(2))
    kept = [None, None, None]
    for k in range(200):
        m = _random_measurement(rng)
        if k % 50 == 0:
            m = dataclasses.replace(m, euler_rad=np.array([0.1, -0.2, math.pi if k % 100 else -math.pi]))
        extras = codec.SensorExtras(mag_frd_gauss=rng.normal(0.0, 0.3, 3), abs_pressure_hpa=float(rng.uniform(900, 1013)),
                                    diff_pressure_hpa=float(rng.uniform(0, 1)), pressure_alt_m=float(rng.uniform(0, 900)),
                                    temperature_c=float(rng.uniform(-10, 30)), fields_updated=codec.HIL_SENSOR_ALL)
        t = 1 + 1000 * k
        wire = codec.wire_values(m)
        extra_list = [*extras.mag_frd_gauss.tolist(), extras.abs_pressure_hpa, extras.diff_pressure_hpa,
                      extras.pressure_alt_m, extras.temperature_c]
        kept = [codec.attitude_of(t, wire, kept[0]), codec.local_position_ned_of(t, wire, kept[1]),
                codec.hil_sensor_of(t, wire, extra_list, extras.fields_updated, kept[2])]
        encoded = [codec.encode_attitude(t, m), codec.encode_local_position_ned(t, m), codec.encode_hil_sensor(t, m, extras)]
        for filled, built in zip(kept, encoded):
            assert filled.pack(tx_a) == built.pack(tx_b), (k, built.get_type())
