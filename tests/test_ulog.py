"""PX4 ULog (``.ulg``): a flight log written here, read back by pyulog, analysed like a tlog.

pyulog reads ULog but does not write it, so the test writes one itself, by the format's own
definition (docs.px4.io "ULog File Format": a 16-byte header, then messages of uint16 size, uint8
type: 'F' formats, 'P' parameters, 'A' subscriptions, 'D' data).  The flight is a PX4 quad-X that
climbs, hovers and lands while a 20 Hz vertical disturbance acts: a harmonic that 4-50 Hz tlog
telemetry cannot show and the 250 Hz sensor_combined can.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest

import autopilot_synth as S
from mavdob.commands import cli

pytest.importorskip("pyulog")

ULOG_MAGIC = b"ULog\x01\x12\x35"
TOPICS = {
    "vehicle_attitude": ("uint64_t timestamp;float[4] q;", "<Q4f"),
    "sensor_combined": ("uint64_t timestamp;float[3] gyro_rad;float[3] accelerometer_m_s2;", "<Q3f3f"),
    "vehicle_local_position": ("uint64_t timestamp;float x;float y;float z;float vx;float vy;float vz;", "<Q6f"),
    "actuator_outputs": ("uint64_t timestamp;uint32_t noutputs;float[16] output;", "<QI16f"),
    "vehicle_status": ("uint64_t timestamp;uint8_t arming_state;uint8_t system_type;", "<QBB"),
    "actuator_motors": ("uint64_t timestamp;float[12] control;", "<Q12f"),
    "vehicle_land_detected": ("uint64_t timestamp;bool landed;", "<Q?"),
}
DISTURBANCE_HZ = 20.0


class ULogWriter:
    def __init__(self, path: Path, start_usec: int = 1_000_000):
        self.fh = path.open("wb")
        self.fh.write(ULOG_MAGIC + bytes([1]) + struct.pack("<Q", start_usec))
        self.ids: dict[str, int] = {}

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self.fh.write(struct.pack("<HB", len(payload), kind[0]) + payload)

    def definitions(self, params: dict[str, float | int]) -> None:
        for name, (fields, _) in TOPICS.items():
            self._msg(b"F", f"{name}:{fields}".encode())
        for name, value in params.items():
            key = (f"int32_t {name}" if isinstance(value, int) else f"float {name}").encode()
            self._msg(b"P", bytes([len(key)]) + key + struct.pack("<i" if isinstance(value, int) else "<f", value))
        for i, name in enumerate(TOPICS):
            self.ids[name] = i
            self._msg(b"A", struct.pack("<BH", 0, i) + name.encode())

    def data(self, topic: str, *values) -> None:
        self._msg(b"D", struct.pack("<H", self.ids[topic]) + struct.pack(TOPICS[topic][1], *values))

    def close(self) -> None:
        self.fh.close()


def write_px4_flight(path: Path, flight=(5.0, 25.0), duration_s: float = 30.0, hover: float = 0.45,
                     newer: bool = False) -> Path:
    """A PX4 quad-X: armed around the flight, PWM 1000-2000 linear in thrust (THR_MDL_FAC 0); ``newer``:
    as PX4 1.13 on logs it, normalised actuator_motors (NaN when stopped) and vehicle_land_detected."""
    w = ULogWriter(path)
    w.definitions({"MAV_TYPE": 2, "SYS_AUTOSTART": 4001, "MPC_THR_HOVER": hover, "PWM_MIN": 1000, "PWM_MAX": 2000,
                   "THR_MDL_FAC": 0.0})
    t0 = 1_000_000
    for k in range(int(duration_s * 1000)):  # a 1 kHz tick; each topic at its own rate
        t = k / 1000.0
        us = t0 + k * 1000
        armed = flight[0] - 3 <= t <= flight[1] + 3
        flying = flight[0] <= t <= flight[1]
        h, hd, hdd = S._height(t, flight)
        thrust_acc = S.G + hdd if flying else 0.0
        d = 2.0 * math.sin(2 * math.pi * DISTURBANCE_HZ * t) if flying else 0.0
        if k % 4 == 0:  # 250 Hz, FRD: at rest z reads -g
            f_z = thrust_acc + d if flying else S.G
            w.data("sensor_combined", us, 0.0, 0.0, 0.0, 0.0, 0.0, -f_z)
        if k % 10 == 0:  # 100 Hz, level, yaw 0
            w.data("vehicle_attitude", us, 1.0, 0.0, 0.0, 0.0)
        if k % 20 == 0 and newer:  # 50 Hz
            u = hover * thrust_acc / S.G if armed else math.nan
            w.data("actuator_motors", us, *([u] * 4 + [math.nan] * 8))
            w.data("vehicle_land_detected", us, not flying)
        elif k % 20 == 0:
            pwm = 1000.0 + 1000.0 * hover * thrust_acc / S.G if armed else 900.0
            w.data("actuator_outputs", us, 4, *([pwm] * 4 + [900.0] * 12))
        if k % 100 == 0:  # 10 Hz
            w.data("vehicle_local_position", us, 0.0, 0.0, -h, 0.0, 0.0, -hd)
        if k % 500 == 0:  # 2 Hz
            w.data("vehicle_status", us, 2 if armed else 1, 2)
    w.close()
    return path


@pytest.mark.parametrize("newer", [False, True], ids=["actuator_outputs", "actuator_motors"])
def test_a_px4_ulog_flight_shows_its_20_hz_disturbance(tmp_path, capsys, newer):
    path = write_px4_flight(tmp_path / "flight.ulg", newer=newer)
    out_json = tmp_path / "u.json"
    rc = cli.main(["replay", str(path), "--json", str(out_json)])
    out = capsys.readouterr().out
    assert rc == 0, out
    s = json.loads(out_json.read_text())
    assert s["file_format"] == "ulog" and s["kind"] == "autopilot"
    assert s["vehicle"]["mav_type"] == 2 and s["vehicle"]["layout"] == "x"
    assert s["counts"]["sensor_combined"] == 7500
    assert s["streams"]["imu"]["rate_hz"] == pytest.approx(250.0, rel=1e-3)
    assert [(round(f["start_s"]), round(f["end_s"])) for f in s["flights"]] == [(5, 25)]
    assert ("vehicle_land_detected" in s["flights_source"]) is newer
    assert s["thrust_model"]["calibration"].startswith("MPC_THR_HOVER = 0.45")
    z = s["estimates"]["proposed"]["z"]
    assert z["nyquist_hz"] == pytest.approx(125.0, rel=1e-3)
    assert abs(z["dominant_hz"][0] - DISTURBANCE_HZ) <= z["resolution_hz"]
    assert abs(z["mean"]) < 0.05
    # the observer sees the disturbance through its own Q: the same observer fed the bare 2 m/s^2 sine
    # (thrust removed exactly) over the same settled samples gives the same RMS
    from mavdob.captures.analysis import SETTLE_S, observer_spec_below_nyquist
    from mavdob.config import load_scenario
    from mavdob.control.observers import AccelerationDOB

    dt = 0.004
    spec, _ = observer_spec_below_nyquist(load_scenario("px4x").observers, 0.5 / dt)
    dob = AccelerationDOB("proposed", spec, dt)
    t = 5.0 + dt * np.arange(int(20.0 / dt) + 1)
    est = np.array([dob.update(np.array([0.0, 0.0, 2.0 * math.sin(2 * math.pi * DISTURBANCE_HZ * tk)]), np.zeros(3))[2]
                    for tk in t])
    expected = float(np.sqrt(np.mean(est[t >= 5.0 + SETTLE_S] ** 2)))
    assert z["rms"] == pytest.approx(expected, rel=0.05)


def test_a_ulog_that_is_not_a_ulog_is_an_error(tmp_path, capsys):
    bad = tmp_path / "cut.ulg"
    bad.write_bytes(ULOG_MAGIC + b"\x01")
    rc = cli.main(["replay", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot read ULog" in err and "Traceback" not in err


def test_the_ulog_writer_round_trips_through_pyulog(tmp_path):
    from pyulog import ULog

    u = ULog(str(write_px4_flight(tmp_path / "f.ulg", duration_s=2.0)))
    sc = next(d for d in u.data_list if d.name == "sensor_combined")
    assert len(sc.data["timestamp"]) == 500
    assert np.allclose(sc.data["accelerometer_m_s2[2]"], -S.G, atol=1e-5)
    assert u.initial_parameters["MAV_TYPE"] == 2 and u.initial_parameters["MPC_THR_HOVER"] == pytest.approx(0.45)
