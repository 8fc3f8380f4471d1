"""Autopilot captures made here with pymavlink: an ArduCopter-like quad with known flights and disturbance.

The vehicle is level; on each flight it climbs to 5 m, hovers and lands.  The autopilot's thrust is
the feed-forward g + h'' (normalised thrust through ArduCopter's own thrust curve, MOT_THST_HOVER of
hover), and a vertical disturbance d(t) acts on top: the accelerometer reads g + h'' + d.  An
observer fed the accelerometer and the thrust therefore must estimate F_Z = d, over the flights only:
on the ground, armed at MOT_SPIN_ARM, the thrust is 0 and the accelerometer reads g.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from mavdob.captures.tlog import TlogWriter

T0_USEC = 1_700_000_000_000_000
G = 9.80665
ARDUCOPTER_PARAMS = {"FRAME_CLASS": 1.0, "FRAME_TYPE": 1.0, "MOT_THST_HOVER": 0.25, "MOT_SPIN_MIN": 0.15,
                     "MOT_SPIN_MAX": 0.95, "MOT_THST_EXPO": 0.65, "MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0,
                     "MOT_SPIN_ARM": 0.10}
CLIMB_S = 3.0
HEIGHT_M = 5.0


def disturbance_1p5hz(t: float) -> float:
    """The vertical disturbance the synthetic flights carry: 1 m/s^2 at 1.5 Hz."""
    return math.sin(2 * math.pi * 1.5 * t)


@dataclass
class Synth:
    flights: list[tuple[float, float]]
    duration_s: float
    rate_hz: float = 10.0
    system_id: int = 1
    mav_type: int = 2
    autopilot: int = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
    params: dict = field(default_factory=lambda: dict(ARDUCOPTER_PARAMS))
    disturbance: Callable[[float], float] = disturbance_1p5hz
    # thrust of a vehicle that never lifts off: this fraction of hover while "flying", height stays 0
    grounded_thrust: Optional[float] = None
    landed_state: bool = False
    start_s: float = 0.0  # vehicle time at the first sample


def _height(t: float, fl: tuple[float, float]) -> tuple[float, float, float]:
    """(h, h', h'') of a flight: a (1 - cos) climb over CLIMB_S, hover, the mirror descent."""
    a, b = fl
    w = math.pi / CLIMB_S
    if t < a or t > b:
        return 0.0, 0.0, 0.0
    if t < a + CLIMB_S:
        x = t - a
        return 0.5 * HEIGHT_M * (1 - math.cos(w * x)), 0.5 * HEIGHT_M * w * math.sin(w * x), 0.5 * HEIGHT_M * w * w * math.cos(w * x)
    if t > b - CLIMB_S:
        x = b - t
        return 0.5 * HEIGHT_M * (1 - math.cos(w * x)), -0.5 * HEIGHT_M * w * math.sin(w * x), 0.5 * HEIGHT_M * w * w * math.cos(w * x)
    return HEIGHT_M, 0.0, 0.0


def pwm_for_thrust(t_frac: float, p: dict) -> float:
    """Invert ArduCopter's curve t = (1-e) a + e a^2, c = spin_min + (spin_max - spin_min) a."""
    e = p["MOT_THST_EXPO"]
    a = ((e - 1) + math.sqrt((1 - e) ** 2 + 4 * e * t_frac)) / (2 * e)
    c = p["MOT_SPIN_MIN"] + (p["MOT_SPIN_MAX"] - p["MOT_SPIN_MIN"]) * a
    return p["MOT_PWM_MIN"] + (p["MOT_PWM_MAX"] - p["MOT_PWM_MIN"]) * c


def records(s: Synth) -> list[tuple[int, bytes, str]]:
    """(tlog time_usec, packed bytes, type) of the whole capture, in order."""
    mav = apm.MAVLink(None, srcSystem=s.system_id, srcComponent=1)
    gcs = apm.MAVLink(None, srcSystem=255, srcComponent=190)
    out: list[tuple[int, bytes, str]] = []
    p = {**ARDUCOPTER_PARAMS, **s.params}
    hover = p.get("MOT_THST_HOVER", 0.25)

    def put(t: float, msg, m=mav):
        out.append((T0_USEC + int(round(t * 1e6)), msg.pack(m), msg.get_type()))
        m.seq = (m.seq + 1) % 256

    for i, (name, value) in enumerate(sorted(s.params.items())):
        put(0.0, mav.param_value_encode(name.encode(), float(value), apm.MAV_PARAM_TYPE_REAL32, len(s.params), i))
    n = int(s.duration_s * s.rate_hz)
    for k in range(n):
        t = k / s.rate_hz
        tv = t + s.start_s
        fl = next((f for f in s.flights if f[0] - 3 <= t <= f[1] + 3), None)
        armed = fl is not None
        flying = fl is not None and fl[0] <= t <= fl[1]
        if k % int(s.rate_hz) == 0:
            put(t, mav.heartbeat_encode(s.mav_type, s.autopilot, 128 if armed else 0, 0, 4))
            put(t, gcs.heartbeat_encode(6, 8, 0, 0, 4), gcs)
            if s.landed_state:
                put(t, mav.extended_sys_state_encode(0, 2 if flying else 1))
        if flying and s.grounded_thrust is None:
            h, hd, hdd = _height(t, fl)
            d = s.disturbance(t)
            thrust_acc = G + hdd
            pwm = pwm_for_thrust(hover * thrust_acc / G, p)
        elif flying:
            h = hd = 0.0
            d = 0.0
            thrust_acc = s.grounded_thrust * G
            pwm = pwm_for_thrust(s.grounded_thrust * hover, p)
        else:
            h = hd = 0.0
            d = 0.0
            thrust_acc = 0.0
            pwm = p["MOT_PWM_MIN"] + (p["MOT_PWM_MAX"] - p["MOT_PWM_MIN"]) * (p["MOT_SPIN_ARM"] if armed else 0.0)
        # standing on the ground the reaction of the ground makes up the difference: f_z = g
        f_z = thrust_acc + d if flying and s.grounded_thrust is None else G
        ms = int(round(tv * 1000))
        put(t, mav.attitude_encode(ms, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0))
        put(t, mav.local_position_ned_encode(ms, 0.0, 0.0, -h, 0.0, 0.0, -hd))
        put(t, mav.raw_imu_encode(int(round(tv * 1e6)), 0, 0, int(round(-f_z / G * 1000)), 0, 0, 0, 0, 0, 0))
        q = int(round(pwm))
        put(t, mav.servo_output_raw_encode(int(round(tv * 1e6)) & 0xFFFFFFFF, 0, q, q, q, q, 1000, 1000, 1000, 1000))
    return out


def write(path: Path, recs) -> Path:
    with TlogWriter(path) as w:
        for t_usec, buf, _ in recs:
            w.write(buf, t_usec)
    return path


def capture(path: Path, s: Synth) -> Path:
    return write(path, records(s))


def six_flights() -> Synth:
    """Six flights of 20 s with 15 s on the ground between them, as the shared real capture has."""
    flights = [(10.0 + 35.0 * i, 30.0 + 35.0 * i) for i in range(6)]
    return Synth(flights=flights, duration_s=220.0)


def set_timestamp(recs, index: int, t_usec: int):
    t, buf, kind = recs[index]
    recs = list(recs)
    recs[index] = (t_usec, buf, kind)
    return recs


def repack(recs, index: int, **fields):
    """The record at ``index`` with some fields changed (same sender, seq and tlog time)."""
    t, buf, kind = recs[index]
    msg = apm.MAVLink(None).decode(bytearray(buf))
    for k, v in fields.items():
        setattr(msg, k, v)
    m = apm.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())
    m.seq = msg.get_seq()
    recs = list(recs)
    recs[index] = (t, msg.pack(m, force_mavlink1=False), kind)
    return recs


def first_index(recs, kind: str, after_s: float = 0.0) -> int:
    return next(i for i, (t, _, k) in enumerate(recs) if k == kind and t - T0_USEC >= after_s * 1e6)
