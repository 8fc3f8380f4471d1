"""PX4 on-board flight logs (ULog, ``.ulg``), read with pyulog, as the same signals a tlog gives.

The on-board log is where the high-rate signals live: ``sensor_combined`` (gyro and
accelerometer, FRD, about 250 Hz), ``vehicle_attitude`` (quaternion FRD -> NED, about 100 Hz),
``vehicle_local_position`` (NED), ``actuator_motors`` (normalised thrust, newer PX4) or
``actuator_outputs`` (PWM, instance 0), ``vehicle_status`` (armed, vehicle type) and
``vehicle_land_detected``.  They are converted to the paper's frames into an
:class:`~mavdob.captures.telemetry.AutopilotSignals`, so the analysis of
:mod:`mavdob.captures.analysis` runs on it unchanged.  The one clock of a ULog is the vehicle's
(``timestamp``, µs since boot); lone outliers are dropped from it as from a tlog's.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from mavdob.captures import clocks
from mavdob.captures.analysis import FlightLog
from mavdob.captures.telemetry import MAV_AUTOPILOT_PX4, AutopilotSignals, stream_report
from mavdob.captures.vehicle import identify
from mavdob.frames import euler_from_quaternion, flip_yz, wrap_pi

ARMING_STATE_ARMED = 2  # vehicle_status.arming_state (PX4 uORB, all versions)


@dataclass
class ULogCapture:
    """A read ULog: pyulog's object, plus what the overview prints."""

    path: Path
    ulog: Any
    size_bytes: int

    @property
    def duration_s(self) -> float:
        return (self.ulog.last_timestamp - self.ulog.start_timestamp) * 1e-6

    def topics(self) -> dict[str, int]:
        """"name" (or "name/instance") -> number of samples."""
        out = {}
        for d in self.ulog.data_list:
            key = d.name if d.multi_id == 0 else f"{d.name}/{d.multi_id}"
            out[key] = len(d.data["timestamp"])
        return out

    def topic(self, name: str, instance: int = 0) -> Optional[dict[str, np.ndarray]]:
        for d in self.ulog.data_list:
            if d.name == name and d.multi_id == instance:
                return d.data
        return None

    @property
    def params(self) -> dict[str, float]:
        """The initial parameters, updated by the changes logged during the flight (last value wins)."""
        out = {k: float(v) for k, v in self.ulog.initial_parameters.items()}
        for _, name, value in getattr(self.ulog, "changed_parameters", []):
            out[name] = float(value)
        return out


def read_ulog(path: Union[str, os.PathLike]) -> ULogCapture:
    """Read a ULog.  Raises FileNotFoundError if missing, ValueError if it is not a readable ULog."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"ULog not found: {p}")
    if not p.is_file():
        raise ValueError(f"ULog path is not a regular file: {p}")
    try:
        from pyulog import ULog
    except ImportError as exc:  # a declared dependency; say so rather than fail obscurely
        raise ValueError(f"reading {p} needs pyulog (pip install pyulog): {exc}") from exc
    try:
        ulog = ULog(str(p))
    except Exception as exc:  # pyulog raises bare Exceptions on a bad header or a cut file
        raise ValueError(f"cannot read ULog {p}: {type(exc).__name__}: {exc}") from exc
    return ULogCapture(p, ulog, p.stat().st_size)


def overview(cap: ULogCapture) -> dict:
    """Counts, duration and the logger's dropouts: JSON-ready, as the tlog overview."""
    topics = cap.topics()
    dropouts = getattr(cap.ulog, "dropouts", [])
    return {
        "file": str(cap.path), "file_format": "ulog", "size_bytes": cap.size_bytes,
        "records": int(sum(topics.values())), "duration_s": cap.duration_s,
        "counts": dict(sorted(topics.items(), key=lambda kv: (-kv[1], kv[0]))),
        "dropouts": len(dropouts), "dropout_ms": int(sum(getattr(d, "duration", 0) for d in dropouts)),
        "skipped": {}, "skipped_bytes": {},
    }


def format_overview(ov: dict) -> list[str]:
    items = ", ".join(f"{k} {v}" for k, v in ov["counts"].items())
    return [f"capture: {ov['file']} (PX4 ULog)",
            f"  {ov['size_bytes']} bytes, {ov['records']} samples over {ov['duration_s']:.2f} s",
            f"  topics: {items}",
            f"  logger dropouts: {ov['dropouts']} ({ov['dropout_ms']} ms lost)" if ov["dropouts"] else "  logger dropouts: none"]


def _cols(data: dict, names) -> np.ndarray:
    return np.column_stack([np.asarray(data[n], dtype=float) for n in names])


def _place(name: str, data: Optional[dict], t0_us: int, values: np.ndarray, streams: dict, key: str):
    """Times on the axis and the kept values of one topic; its report goes into ``streams``."""
    if data is None or not len(values):
        return np.empty(0), values[:0] if len(values) else np.empty((0, values.shape[1] if values.ndim == 2 else 0))
    t = (np.asarray(data["timestamp"], dtype=float) - t0_us) * 1e-6
    finite = np.all(np.isfinite(values), axis=1)
    clock = clocks.stream_clock(t[finite], t[finite], clocks.VehicleClock(1.0, 0.0), "timestamp")
    streams[key] = stream_report(name, int(finite.sum()), clock, int((~finite).sum()))
    return clock.times_s, values[finite][clock.keep]


def ulog_flight_log(cap: ULogCapture, frame: str = "auto") -> FlightLog:
    """The ULog's signals, parameters and vehicle, in the paper's frames (see the module docstring)."""
    t0 = cap.ulog.start_timestamp
    streams: dict[str, dict] = {}
    missing: list[str] = []
    params = cap.params

    att = cap.topic("vehicle_attitude")
    if att is not None:
        q = _cols(att, ("q[0]", "q[1]", "q[2]", "q[3]"))
        ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        eul = np.full((len(q), 3), np.nan)
        eul[ok] = np.array([euler_from_quaternion(row) for row in q[ok]])
        rate_names = ("rollspeed", "pitchspeed", "yawspeed")
        rates = _cols(att, rate_names) if all(n in att for n in rate_names) else np.zeros((len(q), 3))
        # FRD in NED -> FLU in NWU (frames.py): (phi, -theta, -psi) and (p, -q, -r)
        vals = np.column_stack([eul[:, 0], -eul[:, 1], -eul[:, 2], flip_yz(rates)])
    else:
        vals = np.empty((0, 6))
        missing.append("no vehicle_attitude")
    att_t, att_v = _place("vehicle_attitude", att, t0, vals, streams, "attitude")

    sc = cap.topic("sensor_combined")
    vals = np.column_stack([flip_yz(_cols(sc, [f"accelerometer_m_s2[{i}]" for i in range(3)])),
                            flip_yz(_cols(sc, [f"gyro_rad[{i}]" for i in range(3)]))]) if sc is not None else np.empty((0, 6))
    if sc is None:
        missing.append("no sensor_combined")
    imu_t, imu_v = _place("sensor_combined", sc, t0, vals, streams, "imu")

    lp = cap.topic("vehicle_local_position")
    vals = flip_yz(_cols(lp, "x y z".split())) if lp is not None else np.empty((0, 3))
    vel = flip_yz(_cols(lp, "vx vy vz".split())) if lp is not None else np.empty((0, 3))
    if lp is None:
        missing.append("no vehicle_local_position")
    pos_t, pos_v = _place("vehicle_local_position", lp, t0, np.column_stack([vals, vel]) if len(vals) else np.empty((0, 6)),
                          streams, "position")

    motors, units, msource = cap.topic("actuator_motors"), "normalised", "actuator_motors control[0..3]"
    if motors is not None:
        raw = np.nan_to_num(_cols(motors, [f"control[{i}]" for i in range(4)]), nan=0.0)  # NaN: stopped (disarmed)
    else:
        motors, units, msource = cap.topic("actuator_outputs"), "pwm_us", "actuator_outputs output[0..3]"
        raw = _cols(motors, [f"output[{i}]" for i in range(4)]) if motors is not None else np.empty((0, 4))
    if motors is None:
        missing.append("no actuator_motors or actuator_outputs")
        msource = None
    mot_t, mot_v = _place(msource.split()[0] if msource else "motors", motors, t0, raw, streams, "servo")

    status = cap.topic("vehicle_status")
    armed_t, armed = np.empty(0), np.empty(0, dtype=bool)
    mav_type = None
    if status is not None:
        armed_t = (np.asarray(status["timestamp"], dtype=float) - t0) * 1e-6
        armed = np.asarray(status["arming_state"]) == ARMING_STATE_ARMED
        if "system_type" in status:  # MAV_TYPE, as the HEARTBEAT sends it
            mav_type = int(np.bincount(np.asarray(status["system_type"], dtype=int)).argmax())
    land = cap.topic("vehicle_land_detected")
    air_t, air = np.empty(0), np.empty(0, dtype=bool)
    if land is not None and "landed" in land:
        air_t = (np.asarray(land["timestamp"], dtype=float) - t0) * 1e-6
        air = np.asarray(land["landed"]) == 0

    sysid = int(params["MAV_SYS_ID"]) if "MAV_SYS_ID" in params else None
    vid = identify(sysid, mav_type, MAV_AUTOPILOT_PX4, params, "vehicle_status.system_type", frame)
    sig = AutopilotSignals(
        system_id=sysid, component_id=1, vehicle_clock_rate=1.0,
        attitude_time_s=att_t, euler_rad=np.column_stack([att_v[:, 0], att_v[:, 1], wrap_pi(att_v[:, 2])]) if len(att_v) else np.empty((0, 3)),
        omega_body_rad_s=att_v[:, 3:6] if len(att_v) else np.empty((0, 3)),
        position_time_s=pos_t, pos_world_m=pos_v[:, :3] if len(pos_v) else np.empty((0, 3)),
        vel_world_m_s=pos_v[:, 3:6] if len(pos_v) else np.empty((0, 3)),
        imu_time_s=imu_t, specific_force_body_m_s2=imu_v[:, :3] if len(imu_v) else np.empty((0, 3)),
        imu_omega_body_rad_s=imu_v[:, 3:6] if len(imu_v) else np.empty((0, 3)), imu_source="sensor_combined",
        motor_time_s=mot_t, motor_raw=mot_v, motor_source=msource, motor_units=units,
        armed_time_s=armed_t, armed=armed, in_air_time_s=air_t, in_air=air,
        in_air_source="vehicle_land_detected landed" if len(air_t) else None,
        streams=streams, missing=missing,
    )
    return FlightLog(sig, params, vid, "ulog")
