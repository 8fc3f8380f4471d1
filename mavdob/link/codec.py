"""The MAVLink codec: Measurement <-> MAVLink messages, rotor speeds <-> HIL_ACTUATOR_CONTROLS.

Pure functions, no sockets.  Messages are built as pymavlink message objects of the MAVLink 2
``common`` dialect (``pymavlink.dialects.v20.common``); packing, framing and CRC stay pymavlink's
(``conn.mav.send(msg)``, or ``msg.pack(mav)``).  The physics and the controller core never import
pymavlink: only this module, ``mavdob/link/node.py`` and ``sim_bridge/bridge.py`` do.

Frames.  The paper's quantities (``signals.Measurement``) are in the North-West-Up world and the
Forward-Left-Up body; MAVLink's are in the North-East-Down world and the Forward-Right-Down body.
Every change of frame here goes through ``mavdob/frames.py``:

  vectors         flip_yz: (x, y, z) -> (x, -y, -z), both ways (NWU <-> NED, FLU <-> FRD)
  Euler angles    euler_nwu_to_ned / euler_ned_to_nwu: (phi, theta, psi) -> (phi, -theta, -psi)
  quaternions     quaternion_from_euler / euler_from_quaternion of the NED/FRD Euler angles

Units on the wire (MAVLink common.xml, and PX4's reading of it in simulator_mavlink):

  HIL_SENSOR            m/s^2 (specific force, FRD: about -9.8 on z at rest), rad/s, gauss, hPa,
                        m, degC; float32
  ATTITUDE              rad, rad/s (FRD in NED); time_boot_ms
  LOCAL_POSITION_NED    m, m/s (NED); time_boot_ms
  HIL_STATE_QUATERNION  quaternion w,x,y,z (FRD in NED), rad/s, lat/lon degE7, alt mm,
                        vx/vy/vz cm/s (NED), xacc/yacc/zacc mG (1 mG = 9.80665e-3 m/s^2)
  HIL_GPS               lat/lon degE7, alt mm (MSL, up), vn/ve/vd cm/s, vel cm/s, cog cdeg,
                        eph/epv in cm (PX4 reads them as cm: ``eph * 1e-2`` m)
  HIL_ACTUATOR_CONTROLS controls[i] = c_i of the vehicle's actuator map, by default omega_i / omega_max (see ``omega_to_control``)

Geodetic position is flat-earth (equirectangular) about a home point: north = R dlat,
east = R cos(lat0) dlon, with R = 6 371 000 m (PX4's CONSTANTS_RADIUS_OF_EARTH).  Over the
metres a hover covers this differs from PX4's azimuthal projection by far less than the
degE7 quantum (1.1 cm north, 0.75 cm east at 47 deg N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavdob import airframe
from mavdob.frames import (
    euler_from_quaternion,
    euler_ned_to_nwu,
    euler_nwu_to_ned,
    euler_nwu_to_ned_floats,
    flip_yz,
    flip_yz_floats,
    flip_yz_pair,
    measurement_nwu_to_ned,
    ned_state_to_nwu,
    quaternion_from_euler,
    rotation_zyx,
)
from mavdob.link.geodetic import DEFAULT_HOME, EARTH_RADIUS_M, GeoPoint, geodetic_to_ned, ned_to_geodetic  # noqa: F401
from mavdob.params import VehicleParams
from mavdob.signals import Measurement

DIALECT = mavlink2
"""The pymavlink dialect module every message here belongs to (MAVLink 2, common.xml)."""
DIALECT_NAME = "common"

STANDARD_GRAVITY_M_S2 = 9.80665  # the "G" of MAVLink's mG

MAV_MODE_FLAG_SAFETY_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED  # 128
MAV_MODE_FLAG_HIL_ENABLED = mavlink2.MAV_MODE_FLAG_HIL_ENABLED  # 32
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1
N_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls is float[16]; 0..3 are the rotors

# HIL_SENSOR.fields_updated bits (HIL_SENSOR_UPDATED_FLAGS)
HIL_SENSOR_ACCEL = (
    mavlink2.HIL_SENSOR_UPDATED_XACC | mavlink2.HIL_SENSOR_UPDATED_YACC | mavlink2.HIL_SENSOR_UPDATED_ZACC
)
HIL_SENSOR_GYRO = (
    mavlink2.HIL_SENSOR_UPDATED_XGYRO | mavlink2.HIL_SENSOR_UPDATED_YGYRO | mavlink2.HIL_SENSOR_UPDATED_ZGYRO
)
HIL_SENSOR_MAG = (
    mavlink2.HIL_SENSOR_UPDATED_XMAG | mavlink2.HIL_SENSOR_UPDATED_YMAG | mavlink2.HIL_SENSOR_UPDATED_ZMAG
)
HIL_SENSOR_BARO = (
    mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE
    | mavlink2.HIL_SENSOR_UPDATED_PRESSURE_ALT
    | mavlink2.HIL_SENSOR_UPDATED_TEMPERATURE
)
HIL_SENSOR_DIFF_PRESSURE = mavlink2.HIL_SENSOR_UPDATED_DIFF_PRESSURE
HIL_SENSOR_ALL = HIL_SENSOR_ACCEL | HIL_SENSOR_GYRO | HIL_SENSOR_MAG | HIL_SENSOR_BARO | HIL_SENSOR_DIFF_PRESSURE  # bits 0-12

_INT16 = (-32768, 32767)
_UINT16_MAX = 65535




def _clip_int(value: float, lo: int, hi: int) -> int:
    """Round to the nearest integer and clip into a wire integer's range (no struct errors on divergence)."""
    if not math.isfinite(value):
        return 0
    return int(min(max(round(value), lo), hi))


# --------------------------------------------------------------------------------------------
# Rotor commands: HIL_ACTUATOR_CONTROLS


def control_range(vehicle: VehicleParams) -> tuple[float, float]:
    """[c_min, 1]: the commands of omega_min and omega_max through the vehicle's actuator map
    (``airframe.control_range``): [-1, 1] for reversible rotors (the paper scenario), inside [0, 1]
    for ordinary ones."""
    return airframe.control_range(vehicle)


def omega_to_control(omega_rad_s, vehicle: VehicleParams) -> np.ndarray:
    """Rotor speeds (rad/s, airframe motor order) -> HIL_ACTUATOR_CONTROLS values, through the
    vehicle's actuator map (``airframe.control_from_omega``; by default c = omega / omega_max).

    (signals.omega_to_unit_command is the default map for ordinary rotors, which clips to [0, 1];
    this one also carries the negative speeds of reversible rotors, so that the paper's
    limit-free vehicle can fly over MAVLink, and the peers' maps of ``params.ACTUATOR_MAPS``.)
    """
    return airframe.control_from_omega(omega_rad_s, vehicle)


def control_to_omega(control, vehicle: VehicleParams) -> np.ndarray:
    """Inverse of ``omega_to_control``: c clipped to ``control_range``, then the actuator map (rad/s)."""
    return airframe.omega_from_control(control, vehicle)


@dataclass
class ActuatorCommand:
    """A decoded HIL_ACTUATOR_CONTROLS: which sample it answers, the rotor speeds, arming and lockstep."""

    time_usec: int
    omega_rad_s: np.ndarray
    armed: bool
    lockstep: bool
    controls: Sequence[float] = (0.0,) * N_CONTROLS  # the 16 controls as received (float32 values)


def encode_actuator_controls(
    time_usec: int, omega_rad_s, vehicle: VehicleParams, armed: bool = True, lockstep: bool = True
) -> mavlink2.MAVLink_hil_actuator_controls_message:
    """HIL_ACTUATOR_CONTROLS answering the sample ``time_usec``: controls[0..3] = rotors 1..4."""
    controls = airframe.control_list_from_omega(omega_rad_s, vehicle) + _UNUSED_CONTROLS
    mode = MAV_MODE_FLAG_HIL_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    flags = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
    return mavlink2.MAVLink_hil_actuator_controls_message(int(time_usec), controls, mode, flags)


_UNUSED_CONTROLS = [0.0] * (N_CONTROLS - 4)  # controls[4:16]: no actuator of ours


def decode_actuator_controls(msg, vehicle: VehicleParams) -> ActuatorCommand:
    """HIL_ACTUATOR_CONTROLS -> rotor speeds (rad/s).  A message without MAV_MODE_FLAG_SAFETY_ARMED
    is decoded with ``armed = False``; what that does to the rotors is the simulator's business."""
    controls = msg.controls  # Python floats, as pymavlink unpacked them: read without an array
    return ActuatorCommand(int(msg.time_usec), control_to_omega(list(controls[0:4]), vehicle),
                           bool(msg.mode & MAV_MODE_FLAG_SAFETY_ARMED),
                           bool(msg.flags & HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP), controls)


# --------------------------------------------------------------------------------------------
# HIL_SENSOR


@dataclass
class SensorExtras:
    """The HIL_SENSOR fields the controller does not use, in their wire units and frames.

    mag_frd_gauss: magnetic field in the FRD body (gauss); abs_pressure_hpa, diff_pressure_hpa (hPa);
    pressure_alt_m (m); temperature_c (degC); fields_updated: HIL_SENSOR_UPDATED_FLAGS of the fields
    that are fresh in this sample.
    """

    mag_frd_gauss: np.ndarray = field(default_factory=lambda: np.zeros(3))
    abs_pressure_hpa: float = 0.0
    diff_pressure_hpa: float = 0.0
    pressure_alt_m: float = 0.0
    temperature_c: float = 0.0
    fields_updated: int = HIL_SENSOR_ACCEL | HIL_SENSOR_GYRO


def wire_values(m: Measurement) -> list[float]:
    """``m``'s 15 values in MAVLink's frames (``frames.measurement_nwu_to_ned``, one compiled call),
    as Python floats, the layout ``hil_sensor_of``, ``attitude_of`` and ``local_position_ned_of``
    read: specific force FRD m/s^2 [0:3], body rates FRD rad/s [3:6], Euler angles of FRD in NED
    rad [6:9], position NED m [9:12], velocity NED m/s [12:15]."""
    out = np.empty(15)
    measurement_nwu_to_ned(_f64(m.specific_force_body_m_s2), _f64(m.omega_body_rad_s), _f64(m.euler_rad),
                           _f64(m.pos_world_m), _f64(m.vel_world_m_s), out)
    return out.tolist()


def _f64(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64)


def hil_sensor_of(time_usec: int, wire: list, extras: list, fields_updated: int,
                  msg: mavlink2.MAVLink_hil_sensor_message | None = None) -> mavlink2.MAVLink_hil_sensor_message:
    """HIL_SENSOR of ``wire_values``' accelerometer and gyro and ``extras`` = [xmag, ymag, zmag (FRD,
    gauss), abs_pressure, diff_pressure (hPa), pressure_alt (m), temperature (degC)].  ``msg``: a
    HIL_SENSOR to fill instead of a new one (see ``attitude_of``)."""
    if msg is None:
        msg = mavlink2.MAVLink_hil_sensor_message(0, *(0.0,) * 13, 0, 0)  # id 0: the primary IMU, PX4's lockstep one
    msg.time_usec = time_usec
    msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro = wire[0], wire[1], wire[2], wire[3], wire[4], wire[5]
    msg.xmag, msg.ymag, msg.zmag, msg.abs_pressure, msg.diff_pressure, msg.pressure_alt, msg.temperature = extras
    msg.fields_updated = fields_updated
    return msg


def encode_hil_sensor(time_usec: int, m: Measurement, extras: SensorExtras) -> mavlink2.MAVLink_hil_sensor_message:
    """HIL_SENSOR: accelerometer (specific force) and gyro of ``m`` turned FLU -> FRD, plus ``extras``."""
    # one message of a Measurement, on Python floats (frames.*_floats): a kernel call and a list per
    # message would cost more; the simulator's run fills its own from one call (hil_sensor_of)
    fx, fy, fz = flip_yz_floats(m.specific_force_body_m_s2)
    wx, wy, wz = flip_yz_floats(m.omega_body_rad_s)
    mx, my, mz = np.asarray(extras.mag_frd_gauss, dtype=float).tolist()
    return mavlink2.MAVLink_hil_sensor_message(
        int(time_usec),
        fx, fy, fz,
        wx, wy, wz,
        mx, my, mz,
        float(extras.abs_pressure_hpa), float(extras.diff_pressure_hpa),
        float(extras.pressure_alt_m), float(extras.temperature_c),
        int(extras.fields_updated),
        0,  # id 0: the primary IMU, the one PX4 runs its lockstep on
    )


@dataclass
class ImuSample:
    """A decoded HIL_SENSOR in the paper's frames: FLU specific force (m/s^2) and body rates (rad/s).
    ``extras``, the other fields as sent, are read from ``msg`` when asked for: the controller
    never needs them on its way to the answer."""

    time_usec: int
    specific_force_flu_m_s2: np.ndarray
    omega_flu_rad_s: np.ndarray
    msg: Any = field(default=None, repr=False)

    @property
    def extras(self) -> SensorExtras:
        msg = self.msg
        return SensorExtras(
            mag_frd_gauss=np.array([msg.xmag, msg.ymag, msg.zmag], dtype=float),
            abs_pressure_hpa=float(msg.abs_pressure),
            diff_pressure_hpa=float(msg.diff_pressure),
            pressure_alt_m=float(msg.pressure_alt),
            temperature_c=float(msg.temperature),
            fields_updated=int(msg.fields_updated),
        )


def decode_hil_sensor(msg) -> ImuSample:
    """HIL_SENSOR -> FLU accelerometer and gyro (frames.flip_yz, both in one operation: this runs
    on the controller's way to every answer), and the other fields as sent."""
    v = flip_yz_pair(msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro)
    return ImuSample(int(msg.time_usec), v[0:3], v[3:6], msg)


# --------------------------------------------------------------------------------------------
# State: ATTITUDE + LOCAL_POSITION_NED, or HIL_STATE_QUATERNION


@dataclass
class StateSample:
    """Attitude, body rates, position and velocity in the paper's frames (rad, rad/s, m, m/s; NWU/FLU),
    and the time stamp (µs) of the message(s) they came from."""

    time_usec: int
    euler_nwu_rad: np.ndarray
    omega_flu_rad_s: np.ndarray
    pos_nwu_m: np.ndarray
    vel_nwu_m_s: np.ndarray
    specific_force_flu_m_s2: np.ndarray | None = None


def attitude_of(time_usec: int, wire: list, msg: mavlink2.MAVLink_attitude_message | None = None
                ) -> mavlink2.MAVLink_attitude_message:
    """ATTITUDE of ``wire_values``: ZYX Euler angles of FRD in NED and FRD body rates;
    time_boot_ms = time_usec // 1000.  ``msg``: an ATTITUDE to fill instead of a new one: pymavlink's
    pack reads the fields each time (and takes seq and signature from the MAVLink object), so the
    simulator fills the same message every sample rather than construct one."""
    if msg is None:
        msg = mavlink2.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    msg.time_boot_ms = (time_usec // 1000) & 0xFFFFFFFF
    msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed = wire[6], wire[7], wire[8], wire[3], wire[4], wire[5]
    return msg


def encode_attitude(time_usec: int, m: Measurement) -> mavlink2.MAVLink_attitude_message:
    """ATTITUDE: ZYX Euler angles of FRD in NED and FRD body rates; time_boot_ms = time_usec // 1000."""
    e = euler_nwu_to_ned_floats(m.euler_rad)
    w = flip_yz_floats(m.omega_body_rad_s)
    return mavlink2.MAVLink_attitude_message((int(time_usec) // 1000) & 0xFFFFFFFF, *e, *w)


def decode_attitude(msg) -> tuple[np.ndarray, np.ndarray]:
    """ATTITUDE -> (euler NWU/FLU rad, body rates FLU rad/s)."""
    return euler_ned_to_nwu((msg.roll, msg.pitch, msg.yaw)), flip_yz((msg.rollspeed, msg.pitchspeed, msg.yawspeed))


def local_position_ned_of(time_usec: int, wire: list, msg: mavlink2.MAVLink_local_position_ned_message | None = None
                          ) -> mavlink2.MAVLink_local_position_ned_message:
    """LOCAL_POSITION_NED of ``wire_values``: NED position and velocity (origin = the NWU origin).
    ``msg``: a LOCAL_POSITION_NED to fill instead of a new one (see ``attitude_of``)."""
    if msg is None:
        msg = mavlink2.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    msg.time_boot_ms = (time_usec // 1000) & 0xFFFFFFFF
    msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz = wire[9], wire[10], wire[11], wire[12], wire[13], wire[14]
    return msg


def encode_local_position_ned(time_usec: int, m: Measurement) -> mavlink2.MAVLink_local_position_ned_message:
    """LOCAL_POSITION_NED: position and velocity of ``m`` turned NWU -> NED (origin = the NWU origin)."""
    p = flip_yz_floats(m.pos_world_m)
    v = flip_yz_floats(m.vel_world_m_s)
    return mavlink2.MAVLink_local_position_ned_message((int(time_usec) // 1000) & 0xFFFFFFFF, *p, *v)


def decode_local_position_ned(msg) -> tuple[np.ndarray, np.ndarray]:
    """LOCAL_POSITION_NED -> (position NWU m, velocity NWU m/s)."""
    return flip_yz((msg.x, msg.y, msg.z)), flip_yz((msg.vx, msg.vy, msg.vz))


def encode_hil_state_quaternion(
    time_usec: int, m: Measurement, home: GeoPoint = DEFAULT_HOME
) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION in PX4 units from a Measurement.

    xacc/yacc/zacc carry the accelerometer's specific force in the FRD body, in mG (at rest
    zacc = -1000 mG).  common.xml says only "X acceleration [mG]", and simulators differ on the
    frame; ours is the body frame and the controller reads its accelerometer from HIL_SENSOR anyway.
    Airspeeds: the forward body velocity (no wind), cm/s.
    """
    e_ned = euler_nwu_to_ned(m.euler_rad)
    q = quaternion_from_euler(*e_ned)
    w = flip_yz(m.omega_body_rad_s)
    p_ned = flip_yz(m.pos_world_m)
    v_ned = flip_yz(m.vel_world_m_s)
    lat, lon, alt = ned_to_geodetic(p_ned, home)
    f_frd_mg = flip_yz(m.specific_force_body_m_s2) / STANDARD_GRAVITY_M_S2 * 1000.0
    # forward airspeed (no wind): the x component of the velocity seen in the body; R is body -> world
    airspeed_cm_s = abs(float((rotation_zyx(*m.euler_rad).T @ np.asarray(m.vel_world_m_s, dtype=float))[0])) * 100.0
    return mavlink2.MAVLink_hil_state_quaternion_message(
        int(time_usec),
        [float(c) for c in q],
        float(w[0]), float(w[1]), float(w[2]),
        _clip_int(lat * 1e7, -(2**31), 2**31 - 1),
        _clip_int(lon * 1e7, -(2**31), 2**31 - 1),
        _clip_int(alt * 1000.0, -(2**31), 2**31 - 1),
        *(_clip_int(c * 100.0, *_INT16) for c in v_ned),
        _clip_int(airspeed_cm_s, 0, _UINT16_MAX),
        _clip_int(airspeed_cm_s, 0, _UINT16_MAX),
        *(_clip_int(c, *_INT16) for c in f_frd_mg),
    )


def decode_hil_state_quaternion(msg, home: GeoPoint = DEFAULT_HOME) -> StateSample:
    """HIL_STATE_QUATERNION -> paper frames: quaternion -> NED Euler -> NWU Euler; degE7/mm -> NED m
    about ``home`` -> NWU; cm/s -> m/s; mG -> m/s^2 (FRD -> FLU)."""
    e_nwu = euler_ned_to_nwu(euler_from_quaternion(msg.attitude_quaternion))
    p_ned = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, home)
    v_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float) * 0.01
    f_frd = np.array([msg.xacc, msg.yacc, msg.zacc], dtype=float) * 1e-3 * STANDARD_GRAVITY_M_S2
    return StateSample(
        time_usec=int(msg.time_usec),
        euler_nwu_rad=e_nwu,
        omega_flu_rad_s=flip_yz((msg.rollspeed, msg.pitchspeed, msg.yawspeed)),
        pos_nwu_m=flip_yz(p_ned),
        vel_nwu_m_s=flip_yz(v_ned),
        specific_force_flu_m_s2=flip_yz(f_frd),
    )


def home_from_hil_state(msg, pos_nwu_m, home_guess: GeoPoint = DEFAULT_HOME) -> GeoPoint:
    """The home (NWU origin) that puts the vehicle of this HIL_STATE_QUATERNION at ``pos_nwu_m``:
    for a controller told "the first sample is at the scenario's initial position"."""
    lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
    p_ned = flip_yz(pos_nwu_m)
    # Flat earth about a home that is metres from the fix: the cos(lat0) of the fix is exact enough.
    lat0 = lat - math.degrees(p_ned[0] / EARTH_RADIUS_M)
    lon0 = lon - math.degrees(p_ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return GeoPoint(lat0, lon0, alt + p_ned[2])


# --------------------------------------------------------------------------------------------
# HIL_GPS


def encode_hil_gps(
    time_usec: int, pos_nwu_m, vel_nwu_m_s, home: GeoPoint = DEFAULT_HOME, eph_m: float = 0.01, epv_m: float = 0.01,
    satellites: int = 12,
) -> mavlink2.MAVLink_hil_gps_message:
    """HIL_GPS, PX4 units: 3-D fix, lat/lon degE7, alt mm MSL, NED velocity cm/s, ground speed cm/s,
    course over ground cdeg (UINT16_MAX when not moving), eph/epv in cm (at least 1)."""
    p_ned = flip_yz(pos_nwu_m)
    v_ned = flip_yz(vel_nwu_m_s)
    lat, lon, alt = ned_to_geodetic(p_ned, home)
    ground_speed = math.hypot(v_ned[0], v_ned[1])
    cog = _UINT16_MAX if ground_speed < 0.01 else _clip_int(math.degrees(math.atan2(v_ned[1], v_ned[0])) % 360.0 * 100.0, 0, 35999)
    return mavlink2.MAVLink_hil_gps_message(
        int(time_usec),
        3,  # 3-D fix
        _clip_int(lat * 1e7, -(2**31), 2**31 - 1),
        _clip_int(lon * 1e7, -(2**31), 2**31 - 1),
        _clip_int(alt * 1000.0, -(2**31), 2**31 - 1),
        max(1, _clip_int(eph_m * 100.0, 0, _UINT16_MAX - 1)),
        max(1, _clip_int(epv_m * 100.0, 0, _UINT16_MAX - 1)),
        _clip_int(ground_speed * 100.0, 0, _UINT16_MAX - 1),
        *(_clip_int(c * 100.0, *_INT16) for c in v_ned),
        cog,
        satellites,
        0,  # id
        0,  # yaw: 0 = not available
    )


def decode_hil_gps(msg, home: GeoPoint = DEFAULT_HOME) -> tuple[np.ndarray, np.ndarray]:
    """HIL_GPS -> (position NWU m about ``home``, velocity NWU m/s)."""
    p_ned = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, home)
    v_ned = np.array([msg.vn, msg.ve, msg.vd], dtype=float) * 0.01
    return flip_yz(p_ned), flip_yz(v_ned)


# --------------------------------------------------------------------------------------------
# Measurement assembly


def measurement_from(imu: ImuSample, state: StateSample) -> Measurement:
    """The controller's Measurement: accelerometer and gyro from HIL_SENSOR (the trigger of this
    sample), attitude, position and velocity from the latest state message.  time_s = time_usec / 1e6."""
    return Measurement(
        time_s=imu.time_usec * 1e-6,
        specific_force_body_m_s2=imu.specific_force_flu_m_s2,
        omega_body_rad_s=imu.omega_flu_rad_s,
        euler_rad=state.euler_nwu_rad,
        pos_world_m=state.pos_nwu_m,
        vel_world_m_s=state.vel_nwu_m_s,
    )


def state_from_attitude_position(attitude_msg, position_msg) -> StateSample:
    """ATTITUDE + LOCAL_POSITION_NED -> StateSample, stamped with the older of the two (ms -> µs).
    The same numbers as decode_attitude and decode_local_position_ned, in one frame operation
    (frames.ned_state_to_nwu): this runs on the controller's way to every answer."""
    a, p = attitude_msg, position_msg
    v = ned_state_to_nwu(a.roll, a.pitch, a.yaw, a.rollspeed, a.pitchspeed, a.yawspeed, p.x, p.y, p.z, p.vx, p.vy, p.vz)
    t_ms = min(int(a.time_boot_ms), int(p.time_boot_ms))
    return StateSample(t_ms * 1000, v[0:3], v[3:6], v[6:9], v[9:12])


__all__ = [
    "DEFAULT_HOME",
    "DIALECT",
    "DIALECT_NAME",
    "HIL_SENSOR_ALL",
    "ActuatorCommand",
    "GeoPoint",
    "ImuSample",
    "SensorExtras",
    "StateSample",
    "control_range",
    "control_to_omega",
    "decode_actuator_controls",
    "decode_attitude",
    "decode_hil_gps",
    "decode_hil_sensor",
    "decode_hil_state_quaternion",
    "decode_local_position_ned",
    "encode_actuator_controls",
    "encode_attitude",
    "encode_hil_gps",
    "encode_hil_sensor",
    "encode_hil_state_quaternion",
    "encode_local_position_ned",
    "attitude_of",
    "hil_sensor_of",
    "local_position_ned_of",
    "wire_values",
    "geodetic_to_ned",
    "home_from_hil_state",
    "measurement_from",
    "ned_to_geodetic",
    "omega_to_control",
    "state_from_attitude_position",
]
