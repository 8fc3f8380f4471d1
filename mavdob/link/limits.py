"""The per-message sanity limits of the inbound guard, each with its source (``guard.py``, step 6).

A field outside these limits is ``absurd_value``; NaN or Inf is ``not_finite``.  The limits are
wide: they bound what a real sensor or vehicle of this class can report, so that a forged or
damaged value is refused without refusing a genuine flight.  ``VALIDATORS`` maps a message type
to its check ``f(guard, msg) -> reason or None``; the guard passes itself for its profile and its
``reply_expected`` (the simulator's HIL_ACTUATOR_CONTROLS must answer a sample that was sent).
"""

from __future__ import annotations

import math
from typing import Any, Callable

from mavdob.link import codec
from mavdob.link.reasons import ABSURD_VALUE, NOT_FINITE, REFUSED_COMMAND, UNEXPECTED_REPLY

D = codec.DIALECT

# --------------------------------------------------------------------------------------------
# Physical limits (inclusive).  Anything beyond is absurd_value.

G = codec.STANDARD_GRAVITY_M_S2
ACCEL_MAX_M_S2 = 16.0 * G  # per axis: +-16 g, the largest full-scale range of the MPU-6000 / ICM-20689 class of flight-controller IMUs
GYRO_MAX_RAD_S = 35.0  # per axis: +-2000 deg/s = 34.9 rad/s, the largest full-scale range of the same IMUs
MAG_MAX_GAUSS = 16.0  # per axis: +-16 gauss, the LIS3MDL's largest range; Earth's field is below 0.7 gauss
PRESSURE_MIN_HPA, PRESSURE_MAX_HPA = 300.0, 1100.0  # the BMP280 barometer's operating range (MS5611: 10-1200)
DIFF_PRESSURE_MAX_HPA = 100.0  # dynamic pressure at about 130 m/s; an MS4525DO airspeed sensor reads +-69 hPa
PRESSURE_ALT_MIN_M, PRESSURE_ALT_MAX_M = -1000.0, 10000.0  # ISA altitudes of 1100 hPa (-700 m) and 300 hPa (9160 m), with a margin
TEMPERATURE_MIN_C, TEMPERATURE_MAX_C = -40.0, 85.0  # the operating range of MEMS barometers and IMUs
POSITION_MAX_M = 1.0e5  # per axis, local NED: 100 km; float32 still resolves 8 mm there
VELOCITY_MAX_M_S = 150.0  # per axis: above the quadrotor speed record (about 133 m/s, 480 km/h)
ANGLE_TOLERANCE_RAD = 1.0e-3  # float32 rounding of pi, with a margin
QUATERNION_NORM_TOLERANCE = 0.1  # |q| in [0.9, 1.1]: a unit quaternion sent as float32 is within 1e-6 of 1
LAT_MAX_DEGE7, LON_MAX_DEGE7 = 90 * 10**7, 180 * 10**7  # the definition of latitude and longitude
GEO_ALT_MIN_M, GEO_ALT_MAX_M = -1000.0, 1.0e5  # MSL: below the Dead Sea shore (-430 m); above any multicopter ceiling
CONTROL_MAX = 1.0 + 1e-6  # HIL_ACTUATOR_CONTROLS.controls: -1 .. 1 (common.xml)
SET_INTERVAL_MAX_US = 1.0e8  # MAV_CMD_SET_MESSAGE_INTERVAL: -1 (off), 0 (default), up to 100 s


def _finite(*values) -> bool:
    """No NaN and no Inf among ``values``.  A finite sum proves it at once (a NaN or an Inf makes the
    sum NaN or Inf); only a sum that is not finite (or has overflowed) is looked at value by value."""
    if math.isfinite(sum(values)):
        return True
    isfinite = math.isfinite
    for v in values:
        if not isfinite(v):
            return False
    return True


isfinite = math.isfinite


def _max_abs(*values) -> float:
    return max(map(abs, values))


# --------------------------------------------------------------------------------------------
# Field validators: message -> reason or None


# (The three validators of every sample compare with chained bounds, -A <= x <= A: on finite
# values the same test as abs(x) > A, at a fraction of max(map(abs, ...))'s cost.)


def _v_hil_sensor(g: Any, m) -> str | None:
    ax, ay, az, wx, wy, wz, mx, my, mz = m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro, m.xmag, m.ymag, m.zmag
    pa, pd, alt, temp = m.abs_pressure, m.diff_pressure, m.pressure_alt, m.temperature
    # _finite's test, its sum written out (no call, no tuple: every sample): a finite sum proves it
    if not isfinite(ax + ay + az + wx + wy + wz + mx + my + mz + pa + pd + alt + temp) and \
            not _finite(ax, ay, az, wx, wy, wz, mx, my, mz, pa, pd, alt, temp):
        return NOT_FINITE
    if m.time_usec <= 0:  # 0 is MAVLink's "no time stamp": a sample needs one to be answered
        return ABSURD_VALUE
    a, w = ACCEL_MAX_M_S2, GYRO_MAX_RAD_S
    if not (-a <= ax <= a and -a <= ay <= a and -a <= az <= a and -w <= wx <= w and -w <= wy <= w and -w <= wz <= w):
        return ABSURD_VALUE
    bits = m.fields_updated
    if bits & codec.HIL_SENSOR_MAG and _max_abs(mx, my, mz) > MAG_MAX_GAUSS:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_ABS_PRESSURE and not PRESSURE_MIN_HPA <= m.abs_pressure <= PRESSURE_MAX_HPA:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_DIFF_PRESSURE and abs(m.diff_pressure) > DIFF_PRESSURE_MAX_HPA:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_PRESSURE_ALT and not PRESSURE_ALT_MIN_M <= m.pressure_alt <= PRESSURE_ALT_MAX_M:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_TEMPERATURE and not TEMPERATURE_MIN_C <= m.temperature <= TEMPERATURE_MAX_C:
        return ABSURD_VALUE
    return None


_ROLL_MAX, _PITCH_MAX = math.pi + ANGLE_TOLERANCE_RAD, math.pi / 2 + ANGLE_TOLERANCE_RAD


def _v_attitude(g: Any, m) -> str | None:
    roll, pitch, yaw, p, q, r = m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed
    if not isfinite(roll + pitch + yaw + p + q + r) and not _finite(roll, pitch, yaw, p, q, r):  # as in _v_hil_sensor
        return NOT_FINITE
    e, t, w = _ROLL_MAX, _PITCH_MAX, GYRO_MAX_RAD_S
    if not (-e <= roll <= e and -t <= pitch <= t and -e <= yaw <= e):
        return ABSURD_VALUE
    if not (-w <= p <= w and -w <= q <= w and -w <= r <= w):
        return ABSURD_VALUE
    return None


def _v_local_position(g: Any, m) -> str | None:
    x, y, z, vx, vy, vz = m.x, m.y, m.z, m.vx, m.vy, m.vz
    if not isfinite(x + y + z + vx + vy + vz) and not _finite(x, y, z, vx, vy, vz):  # as in _v_hil_sensor
        return NOT_FINITE
    d, v = POSITION_MAX_M, VELOCITY_MAX_M_S
    if not (-d <= x <= d and -d <= y <= d and -d <= z <= d and -v <= vx <= v and -v <= vy <= v and -v <= vz <= v):
        return ABSURD_VALUE
    return None


def _geo_ok(lat: int, lon: int, alt_mm: int) -> bool:
    return abs(lat) <= LAT_MAX_DEGE7 and abs(lon) <= LON_MAX_DEGE7 and GEO_ALT_MIN_M <= alt_mm * 1e-3 <= GEO_ALT_MAX_M


def _v_hil_state(g: Any, m) -> str | None:
    q = m.attitude_quaternion
    if not _finite(*q, m.rollspeed, m.pitchspeed, m.yawspeed):
        return NOT_FINITE
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return ABSURD_VALUE
    if _max_abs(m.rollspeed, m.pitchspeed, m.yawspeed) > GYRO_MAX_RAD_S or not _geo_ok(m.lat, m.lon, m.alt):
        return ABSURD_VALUE
    v_max = VELOCITY_MAX_M_S * 100.0
    if _max_abs(m.vx, m.vy, m.vz) > v_max or max(m.ind_airspeed, m.true_airspeed) > v_max:
        return ABSURD_VALUE
    if _max_abs(m.xacc, m.yacc, m.zacc) > 16000:  # mG: the 16 g of ACCEL_MAX_M_S2
        return ABSURD_VALUE
    return None


def _v_hil_gps(g: Any, m) -> str | None:
    v_max = VELOCITY_MAX_M_S * 100.0
    if not _geo_ok(m.lat, m.lon, m.alt) or _max_abs(m.vn, m.ve, m.vd) > v_max:
        return ABSURD_VALUE
    if m.vel != 65535 and m.vel > v_max:  # UINT16_MAX: unknown
        return ABSURD_VALUE
    return None


def _v_actuators(g: Any, m) -> str | None:
    controls = m.controls
    if not _finite(*controls):
        return NOT_FINITE
    # finite: the largest and the smallest bound |c| (two C loops, not an abs call for each of 16)
    if max(controls) > CONTROL_MAX or min(controls) < -CONTROL_MAX:
        return ABSURD_VALUE
    if g.profile.replies and g.reply_expected is not None and not g.reply_expected(int(m.time_usec)):
        return UNEXPECTED_REPLY
    return None


def _v_command_long(g: Any, m) -> str | None:
    if m.command not in g.profile.commands:
        return REFUSED_COMMAND
    if m.command == D.MAV_CMD_SET_MESSAGE_INTERVAL:
        if not _finite(m.param1, m.param2):
            return NOT_FINITE
        if m.param1 != int(m.param1) or int(m.param1) not in g.profile.interval_msgids:
            return REFUSED_COMMAND
        if not -1.0 <= m.param2 <= SET_INTERVAL_MAX_US:
            return ABSURD_VALUE
    return None


VALIDATORS: dict[str, Callable[[Any, Any], str | None]] = {
    "HIL_SENSOR": _v_hil_sensor,
    "ATTITUDE": _v_attitude,
    "LOCAL_POSITION_NED": _v_local_position,
    "HIL_STATE_QUATERNION": _v_hil_state,
    "HIL_GPS": _v_hil_gps,
    "HIL_ACTUATOR_CONTROLS": _v_actuators,
    "COMMAND_LONG": _v_command_long,
}
