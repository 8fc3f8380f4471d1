"""Autopilot telemetry in the paper's frames: the signals of one vehicle of a tlog, on one time axis.

:func:`autopilot_signals` turns ArduPilot/PX4 telemetry (NED world, FRD body) into arrays in the
paper's frames (NWU world, FLU body, see :mod:`mavdob.frames`) for one system id, and
:func:`autopilot_params` gives that vehicle's parameters.  :class:`AutopilotSignals` is also what
:mod:`mavdob.captures.ulog` fills from a PX4 on-board log, so one analysis serves both.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from mavdob.captures import clocks
from mavdob.captures.reader import Capture
from mavdob.frames import flip_yz, wrap_pi

STANDARD_GRAVITY_M_S2 = 9.80665
MAV_MODE_FLAG_SAFETY_ARMED = 128  # HEARTBEAT.base_mode bit (MAVLink common)
MAV_AUTOPILOT_INVALID = 8  # HEARTBEAT.autopilot of a station or companion, not a flight controller
MAV_AUTOPILOT_PX4 = 12
MAV_LANDED_STATE_IN_AIR = 2  # EXTENDED_SYS_STATE.landed_state


@dataclass
class AutopilotSignals:
    """Telemetry from one vehicle, converted to the paper's frames (world NWU, body FLU).

    Time bases (``*_time_s``) are the common axis of :mod:`mavdob.captures.clocks`: seconds from the
    capture start on the vehicle's own clock, every stream cleaned of lone outliers and clock resets.

    vehicle_clock_rate: vehicle seconds per tlog (wall) second, e.g. the SITL speed-up; NaN if unknown.
    attitude: euler_rad (N, 3) ZYX (phi, theta, psi) of FLU in NWU; omega_body_rad_s (N, 3) FLU.
    position: pos_world_m, vel_world_m_s (N, 3) NWU, relative to the EKF origin.
    imu: specific_force_body_m_s2 (N, 3) FLU (reads +g on z at rest); imu_omega_body_rad_s (N, 3) FLU.
    motors: motor_raw (N, 4) outputs 1-4 as sent (PWM in µs, or normalised 0..1: motor_units).
    armed: (time, bool) from the autopilot's HEARTBEAT / vehicle_status; in_air: (time, bool) from
        EXTENDED_SYS_STATE landed_state / vehicle_land_detected, empty when the capture lacks it.
    streams: per stream, {"message", "samples", "used", "dropped": {reason: n}, "time_base", ...}.
    missing: what the capture lacks for replay, e.g. "no HIL_SENSOR", "no thrust command".
    """

    system_id: Optional[int]
    component_id: Optional[int]
    vehicle_clock_rate: float
    attitude_time_s: np.ndarray
    euler_rad: np.ndarray
    omega_body_rad_s: np.ndarray
    position_time_s: np.ndarray
    pos_world_m: np.ndarray
    vel_world_m_s: np.ndarray
    imu_time_s: np.ndarray
    specific_force_body_m_s2: np.ndarray
    imu_omega_body_rad_s: np.ndarray
    imu_source: Optional[str]
    motor_time_s: np.ndarray
    motor_raw: np.ndarray
    motor_source: Optional[str] = None
    motor_units: str = "pwm_us"
    armed_time_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    armed: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))
    in_air_time_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    in_air: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))
    in_air_source: Optional[str] = None
    streams: dict[str, dict] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)

    @property
    def time_base(self) -> dict[str, str]:
        return {k: s.get("time_base", "") for k, s in self.streams.items()}

    @property
    def altitude_m(self) -> np.ndarray:
        """Height (NWU z, m, relative to the EKF origin) at position_time_s."""
        return self.pos_world_m[:, 2] if len(self.pos_world_m) else np.empty(0)


IMU_SOURCES = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
_IMU_FIELDS = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro")
_THRUST_SOURCES = ("HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET", "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS")
# plausible accelerometer magnitude in mG: outside it the "RAW_IMU" holds ADC counts, not mG
_ACC_PLAUSIBLE_MG = (200.0, 5000.0)
TELEMETRY = ("ATTITUDE", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", *IMU_SOURCES)
_INT_PARAM_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}  # MAV_PARAM_TYPE -> struct code


@dataclass
class _Stream:
    """Samples of one message type before frame conversion (MAVLink units, NED/FRD)."""

    values: np.ndarray  # (N, len(fields))
    tlog_s: np.ndarray  # s from capture start
    vehicle_s: np.ndarray  # the message's own clock, s
    clock_field: str
    message: str
    dropped_nan: int = 0

    def __len__(self) -> int:
        return len(self.values)


def vehicle_ids(cap: Capture) -> dict[int, int]:
    """System id -> number of autopilot telemetry messages it sent (ATTITUDE, IMU, outputs ...)."""
    return dict(Counter(m.get_srcSystem() for _, m in cap.records if m.get_type() in TELEMETRY))


def choose_vehicle(cap: Capture, system_id: Optional[int] = None) -> Optional[tuple[int, int]]:
    """(system, component) of the vehicle to analyse: ``system_id`` if given, else the system sending
    most telemetry; the component is the one of that system sending most of it.

    Raises ValueError when ``system_id`` sent no telemetry (the message names the ids that did).
    """
    ids = vehicle_ids(cap)
    if system_id is not None and system_id not in ids:
        seen = ", ".join(f"{k} ({v} messages)" for k, v in sorted(ids.items())) or "none"
        raise ValueError(f"system id {system_id} sent no autopilot telemetry; ids that did: {seen}")
    if not ids:
        return None
    sysid = system_id if system_id is not None else max(ids, key=ids.get)
    comps = Counter(m.get_srcComponent() for _, m in cap.records
                    if m.get_type() in TELEMETRY and m.get_srcSystem() == sysid)
    return sysid, comps.most_common(1)[0][0]


def _param_value(m, bytewise: bool) -> float:
    """PARAM_VALUE as a number.  PX4 sends integers bit-for-bit in the float field (MAVLink's
    "bytewise" parameter encoding), ArduPilot as a cast: ``bytewise`` says which."""
    v = float(m.param_value)
    code = _INT_PARAM_TYPES.get(int(getattr(m, "param_type", 0)))
    if bytewise and code is not None:
        raw = struct.pack("<f", v)
        size = struct.calcsize(code)
        return float(struct.unpack(code, raw[:size])[0])
    return v


def autopilot_params(cap: Capture, system_id: Optional[int] = None) -> dict[str, float]:
    """The last value of each PARAM_VALUE the vehicle ``system_id`` sent (every sender if None)."""
    px4 = {m.get_srcSystem() for m in cap.messages("HEARTBEAT") if m.autopilot == MAV_AUTOPILOT_PX4}
    out: dict[str, float] = {}
    for m in cap.messages("PARAM_VALUE"):
        if system_id is not None and m.get_srcSystem() != system_id:
            continue
        name = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else str(m.param_id)
        value = _param_value(m, m.get_srcSystem() in px4)
        if math.isfinite(value):
            out[name.rstrip("\x00")] = value
    return out


def autopilot_signals(capture: Capture, system_id: Optional[int] = None) -> AutopilotSignals:
    """Extract ATTITUDE, LOCAL_POSITION_NED, an IMU stream, SERVO_OUTPUT_RAW and the armed and
    landed states of one vehicle, in NWU/FLU on the common time axis.

    system_id: the vehicle (default: the one sending most telemetry, see :func:`choose_vehicle`).
    Units on the way in are ArduPilot's: accelerations in mG, rates in mrad/s (RAW_IMU and
    SCALED_IMU*), angles in rad, positions in m, PWM in µs.  Messages with a NaN or infinite field
    are dropped and counted.
    """
    source = choose_vehicle(capture, system_id)
    t0 = capture.start_usec or 0

    def stream(msg_type: str, fields: Sequence[str], clock_field: str, where=None) -> _Stream:
        scale = 1e-6 if clock_field == "time_usec" else 1e-3
        rows, tlog_s, vehicle_s, nan = [], [], [], 0
        for t, m in capture.timed_messages(msg_type):
            if source is not None and (m.get_srcSystem(), m.get_srcComponent()) != source:
                continue
            if where is not None and not where(m):
                continue
            vals = [float(getattr(m, f)) for f in fields]
            if not all(math.isfinite(v) for v in vals):
                nan += 1
                continue
            rows.append(vals)
            tlog_s.append((t - t0) * 1e-6)
            vehicle_s.append(float(getattr(m, clock_field)) * scale)
        return _Stream(np.array(rows, dtype=float).reshape(-1, len(fields)), np.array(tlog_s), np.array(vehicle_s),
                       clock_field, msg_type, nan)

    streams: dict[str, _Stream] = {
        "attitude": stream("ATTITUDE", ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"), "time_boot_ms"),
        "position": stream("LOCAL_POSITION_NED", ("x", "y", "z", "vx", "vy", "vz"), "time_boot_ms"),
        "servo": stream("SERVO_OUTPUT_RAW", ("servo1_raw", "servo2_raw", "servo3_raw", "servo4_raw"), "time_usec",
                        where=lambda m: getattr(m, "port", 0) == 0),
    }
    imu_source = None
    for name in IMU_SOURCES:
        if not capture.counts.get(name):
            continue
        where = _primary_instance(capture, name) if name == "RAW_IMU" else None
        cand = stream(name, _IMU_FIELDS, "time_usec" if name == "RAW_IMU" else "time_boot_ms", where)
        if not len(cand):
            continue
        acc_mg = float(np.median(np.linalg.norm(cand.values[:, :3], axis=1)))
        plausible = _ACC_PLAUSIBLE_MG[0] <= acc_mg <= _ACC_PLAUSIBLE_MG[1]
        if imu_source is None or plausible:
            streams["imu"], imu_source = cand, name
        if plausible:
            break
    streams.setdefault("imu", _Stream(np.empty((0, 6)), np.empty(0), np.empty(0), "time_usec", "IMU"))

    ref = reference_clock(streams.values())
    placed = {k: clocks.stream_clock(s.vehicle_s, s.tlog_s, ref, s.clock_field) for k, s in streams.items()}
    vals = {k: streams[k].values[placed[k].keep] for k in streams}
    times = {k: placed[k].times_s for k in streams}
    att, lpn, imu, servo = (vals[k] for k in ("attitude", "position", "imu", "servo"))

    missing: list[str] = []
    for key, label in (("attitude", "ATTITUDE"), ("position", "LOCAL_POSITION_NED"),
                       ("imu", "IMU (RAW_IMU / SCALED_IMU*)"), ("servo", "SERVO_OUTPUT_RAW")):
        if not len(streams[key]):
            missing.append(f"no {label}")
    for name in ("HIL_SENSOR", "HIL_STATE_QUATERNION", "HIL_ACTUATOR_CONTROLS"):
        if not capture.counts.get(name):
            missing.append(f"no {name}")
    if not any(capture.counts.get(name) for name in _THRUST_SOURCES):
        missing.append("no thrust command")

    rate = ref.rate if ref is not None else float("nan")
    to_axis = ref.from_tlog if ref is not None else (lambda w: np.asarray(w, dtype=float))
    armed_t, armed = _armed(capture, source, t0)
    air_t, air_state = _landed_state(capture, source, t0)
    return AutopilotSignals(
        system_id=source[0] if source else None,
        component_id=source[1] if source else None,
        vehicle_clock_rate=rate,
        attitude_time_s=times["attitude"],
        # FRD in NED -> FLU in NWU: (phi, theta, psi) -> (phi, -theta, -psi), see frames.py
        euler_rad=np.column_stack([att[:, 0], -att[:, 1], wrap_pi(-att[:, 2])]),
        omega_body_rad_s=flip_yz(att[:, 3:6]),
        position_time_s=times["position"],
        pos_world_m=flip_yz(lpn[:, :3]),
        vel_world_m_s=flip_yz(lpn[:, 3:6]),
        imu_time_s=times["imu"],
        # an FRD accelerometer at rest reads (0, 0, -1000) mG: +g on z once flipped to FLU
        specific_force_body_m_s2=flip_yz(imu[:, :3] * 1e-3 * STANDARD_GRAVITY_M_S2),
        imu_omega_body_rad_s=flip_yz(imu[:, 3:6] * 1e-3),
        imu_source=imu_source,
        motor_time_s=times["servo"],
        motor_raw=servo,
        motor_source="SERVO_OUTPUT_RAW servo1-4" if len(servo) else None,
        armed_time_s=to_axis(armed_t),
        armed=armed,
        in_air_time_s=to_axis(air_t),
        in_air=air_state == MAV_LANDED_STATE_IN_AIR,
        in_air_source="EXTENDED_SYS_STATE landed_state" if len(air_t) and np.any(air_state > 0) else None,
        streams={k: stream_report(streams[k].message if k != "imu" or imu_source else "IMU", len(streams[k]),
                                  placed[k], streams[k].dropped_nan) for k in streams if len(streams[k])},
        missing=missing,
    )


def reference_clock(streams) -> Optional[clocks.VehicleClock]:
    """The vehicle clock fitted on the stream with the most samples that has a usable clock."""
    for s in sorted(streams, key=len, reverse=True):
        fit = clocks.fit_vehicle_clock(s.vehicle_s, s.tlog_s)
        if fit is not None:
            return fit
    return None


def stream_report(message: str, samples: int, clock: clocks.StreamClock, dropped_nan: int = 0) -> dict:
    """What one stream contributed: samples received, used, dropped by reason, and its clock."""
    dropped = dict(clock.dropped)
    if dropped_nan:
        dropped["not_finite"] = dropped_nan
    return {"message": message, "samples": samples + dropped_nan, "used": clock.used, "dropped": dropped,
            "re_anchored": clock.re_anchored, "time_base": clock.time_base}


def _armed(cap: Capture, source: Optional[tuple[int, int]], t0: int) -> tuple[np.ndarray, np.ndarray]:
    """tlog times (s) and armed flags of the vehicle's own HEARTBEAT (its flight controller's)."""
    if source is None:
        return np.empty(0), np.empty(0, dtype=bool)
    beats = [(t, m) for t, m in cap.timed_messages("HEARTBEAT")
             if m.get_srcSystem() == source[0] and m.autopilot != MAV_AUTOPILOT_INVALID]
    own = [(t, m) for t, m in beats if m.get_srcComponent() == source[1]] or beats
    t = np.array([(u - t0) * 1e-6 for u, _ in own])
    return t, np.array([bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) for _, m in own], dtype=bool)


def _landed_state(cap: Capture, source: Optional[tuple[int, int]], t0: int) -> tuple[np.ndarray, np.ndarray]:
    msgs = [(t, m) for t, m in cap.timed_messages("EXTENDED_SYS_STATE") if source is None or m.get_srcSystem() == source[0]]
    return np.array([(u - t0) * 1e-6 for u, _ in msgs]), np.array([int(m.landed_state) for _, m in msgs], dtype=int)


def _primary_instance(capture: Capture, msg_type: str):
    """Filter keeping the most common ``id`` (IMU instance) of a multi-instance message."""
    ids = Counter(getattr(m, "id", 0) for m in capture.messages(msg_type))
    primary = ids.most_common(1)[0][0] if ids else 0
    return lambda m: getattr(m, "id", 0) == primary
