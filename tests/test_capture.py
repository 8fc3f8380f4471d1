"""read_tlog on real and deliberately damaged captures, and autopilot_signals in the paper's frames."""

from __future__ import annotations

import math
import random
import struct
from collections import Counter

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from mavdob.captures.reader import Capture, read_tlog
from mavdob.captures.telemetry import autopilot_signals
from mavdob.frames import rotation_zyx, wrap_pi

PUNIT = "Punit-154_BlackBox-Parser_mav.tlog"
AHMAD = "ahmadkhanfar_TLOG_test.tlog"
IAN = "Ian-McConachie-CU_drone_position_hold_ros2_ws_mav.tlog"
CHECKED_TYPES = ["ATTITUDE", "LOCAL_POSITION_NED", "RAW_IMU", "SERVO_OUTPUT_RAW", "HEARTBEAT", "PARAM_VALUE"]
# sanity floors, far below what the files hold, so a reader that silently loses data fails
LOWER_BOUNDS = {
    PUNIT: {"ATTITUDE": 700, "RAW_IMU": 700, "SERVO_OUTPUT_RAW": 700, "LOCAL_POSITION_NED": 600},
    AHMAD: {"ATTITUDE": 500, "RAW_IMU": 250, "SERVO_OUTPUT_RAW": 250, "LOCAL_POSITION_NED": 150},
    IAN: {"ATTITUDE": 150, "RAW_IMU": 150, "SERVO_OUTPUT_RAW": 150, "LOCAL_POSITION_NED": 150},
}
T0_USEC = 1_718_000_000_000_000


_captures: dict[str, Capture] = {}


def _capture(shared_tlogs_dir, name: str) -> Capture:
    """read_tlog of a shared file, once per test session (the files are read-only)."""
    if name not in _captures:
        _captures[name] = read_tlog(shared_tlogs_dir / name)
    return _captures[name]


def _mavutil_counts(path, types) -> Counter:
    """Independent count: pymavlink's own tlog reader, with its CRC-checked recv_match."""
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    try:
        counts: Counter = Counter()
        while True:
            m = conn.recv_match(type=types)
            if m is None:
                return counts
            counts[m.get_type()] += 1
    finally:
        conn.close()


# --------------------------------------------------------------------------------------------
# the shared captures


@pytest.mark.parametrize("name", [PUNIT, AHMAD, IAN])
def test_shared_capture_counts_match_mavutil(shared_tlogs_dir, monkeypatch, name):
    # without MAVLINK20 mavutil stays on the v1.0 dialect when a file starts with a v1 packet,
    # and then reports every message id above 255 as UNKNOWN
    monkeypatch.setenv("MAVLINK20", "1")
    cap = _capture(shared_tlogs_dir, name)
    expected = _mavutil_counts(shared_tlogs_dir / name, CHECKED_TYPES)
    for t in CHECKED_TYPES:
        assert cap.counts.get(t, 0) == expected[t], t
    for t, floor in LOWER_BOUNDS[name].items():
        assert cap.counts[t] > floor, t
    assert len(cap.messages("ATTITUDE")) == cap.counts["ATTITUDE"]
    assert sum(cap.counts.values()) == len(cap.records)
    times = [t for t, _ in cap.records]
    assert all(b >= a - 1_000_000 for a, b in zip(times, times[1:])), "tlog time runs backwards"


def test_punit_is_clean_mavlink2(shared_tlogs_dir):
    cap = _capture(shared_tlogs_dir, PUNIT)
    assert cap.skipped == {}
    assert cap.versions == {2}
    assert 60 < cap.duration_s < 75


def test_ian_reports_its_zero_filled_tail(shared_tlogs_dir):
    cap = _capture(shared_tlogs_dir, IAN)
    assert cap.skipped.get("zero_fill", 0) + cap.skipped.get("truncated_tail", 0) >= 1
    assert cap.skipped_bytes.get("zero_fill", 0) + cap.skipped_bytes.get("truncated_tail", 0) == 3794
    # the tail is the only damage: every byte before it is a good record
    good_bytes = sum(8 + len(m.get_msgbuf()) for _, m in cap.records)
    assert good_bytes + 3794 == cap.size_bytes
    assert 55 < cap.duration_s < 70


def test_ahmadkhanfar_mixes_mavlink_1_and_2(shared_tlogs_dir):
    cap = _capture(shared_tlogs_dir, AHMAD)
    assert cap.versions == {1, 2}
    assert cap.skipped == {}
    v1 = Counter(m.get_type() for _, m in cap.records if m.get_msgbuf()[0] == 0xFE)
    assert v1["PARAM_VALUE"] > 1000
    # message ids above 255 only exist in MAVLink 2; they must be decoded, not reported unknown
    assert cap.counts["ESC_TELEMETRY_1_TO_4"] > 200


def test_arrays_of_a_message_type(shared_tlogs_dir):
    cap = _capture(shared_tlogs_dir, PUNIT)
    a = cap.arrays("ATTITUDE")
    n = cap.counts["ATTITUDE"]
    assert set(a) >= {"tlog_time_s", "time_boot_ms", "roll", "pitch", "yaw"}
    assert all(v.shape == (n,) for v in a.values())
    assert np.all(np.diff(a["tlog_time_s"]) >= 0) and 0 <= a["tlog_time_s"][0] < cap.duration_s
    esc = cap.arrays("ESC_TELEMETRY_1_TO_4", ["rpm"])
    assert esc["rpm"].shape == (cap.counts["ESC_TELEMETRY_1_TO_4"], 4)
    assert cap.arrays("HIL_SENSOR")["tlog_time_s"].shape == (0,)


# --------------------------------------------------------------------------------------------
# synthetic damage


def _good_records(n: int = 40) -> list[tuple[int, bytes]]:
    """(time_usec, packet) for a valid stream of mixed types, mostly MAVLink 2, some MAVLink 1."""
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for i in range(n):
        k = i % 4
        if k == 0:
            msg = mav.heartbeat_encode(apm.MAV_TYPE_QUADROTOR, apm.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, apm.MAV_STATE_ACTIVE)
        elif k == 1:
            msg = mav.attitude_encode(10 * i, 0.01 * i, -0.02 * i, 0.1 * i, 0.1, 0.2, 0.3)
        elif k == 2:
            msg = mav.raw_imu_encode(1000 * i, 1, -2, -1000, 3, 4, 5, 100, 200, 300)
        else:
            msg = mav.servo_output_raw_encode(1000 * i, 0, 1100 + i, 1200, 1300, 1400, 0, 0, 0, 0)
        out.append((T0_USEC + 25_000 * i, msg.pack(mav, force_mavlink1=(i % 5 == 0))))
        mav.seq = (mav.seq + 1) % 256
    return out


def _rec(t: int, pkt: bytes) -> bytes:
    return struct.pack(">Q", t) + pkt


def _unknown_id_packet(msgid: int = 60_000) -> bytes:
    """A well-formed MAVLink 2 packet for a message id no dialect defines, framed by pymavlink."""
    assert msgid not in apm.mavlink_map
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    return apm.MAVLink_message(msgid, "TEST_UNDEFINED")._pack(mav, crc_extra=0x5A, payload=bytes(range(1, 21)))


def _seq_and_types(cap: Capture) -> list[tuple[int, str, int]]:
    return [(t, m.get_type(), m.get_seq()) for t, m in cap.records]


def _expected(records, keep) -> list[tuple[int, str, int]]:
    mav = apm.MAVLink(None)
    out = []
    for i, (t, pkt) in enumerate(records):
        if i in keep:
            m = mav.decode(bytearray(pkt))
            out.append((t, m.get_type(), m.get_seq()))
    return out


def _write(tmp_path, chunks, name="damaged.tlog"):
    path = tmp_path / name
    path.write_bytes(b"".join(chunks))
    return path


def test_clean_synthetic_stream(tmp_path):
    recs = _good_records()
    cap = read_tlog(_write(tmp_path, [_rec(*r) for r in recs]))
    assert _seq_and_types(cap) == _expected(recs, range(len(recs)))
    assert cap.skipped == {} and cap.versions == {1, 2}


def test_garbage_bytes_between_records(tmp_path):
    recs = _good_records()
    rng = random.Random(7)
    garbage = bytes(rng.randrange(256) for _ in range(97))
    chunks = [_rec(*r) for r in recs]
    chunks.insert(10, garbage)
    chunks.insert(25, b"\x01\x02\x03")
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, range(len(recs)))
    assert cap.skipped == {"garbage_bytes": 2}
    assert cap.skipped_bytes == {"garbage_bytes": 100}


def test_garbage_at_start(tmp_path):
    recs = _good_records(8)
    cap = read_tlog(_write(tmp_path, [b"\xfe\x09garbage!!\xfd\x00\x00"] + [_rec(*r) for r in recs]))
    assert _seq_and_types(cap) == _expected(recs, range(8))
    assert cap.skipped == {"garbage_bytes": 1}


def test_flipped_crc_byte(tmp_path):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    bad = bytearray(chunks[13])
    bad[-1] ^= 0xFF
    chunks[13] = bytes(bad)
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, set(range(len(recs))) - {13})
    assert cap.skipped == {"bad_crc": 1}
    assert cap.skipped_bytes == {"bad_crc": len(chunks[13])}


def test_unknown_message_id(tmp_path):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    chunks.insert(17, _rec(T0_USEC + 25_000 * 17 - 1, _unknown_id_packet()))
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, range(len(recs)))
    assert cap.skipped == {"unknown_msgid": 1}
    assert cap.unknown_ids == {60_000: 1}


@pytest.mark.parametrize(
    "byte_index, value, reason",
    [
        (9, 0x7F, "unknown_msgid"),  # ATTITUDE 30 -> id 0x7F001E: not in the dialect, so no CRC check
        (7, 31, "bad_crc"),  # ATTITUDE 30 -> ATTITUDE_QUATERNION 31: known id, CRC_EXTRA differs
    ],
)
def test_corrupted_msgid_byte(tmp_path, byte_index, value, reason):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    i = 21  # an ATTITUDE sent as MAVLink 2
    pkt = bytearray(recs[i][1])
    assert pkt[0] == 0xFD and pkt[7] == 30
    pkt[byte_index] = value
    chunks[i] = _rec(recs[i][0], bytes(pkt))
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, set(range(len(recs))) - {i})
    assert cap.skipped == {reason: 1}


def test_bad_timestamp(tmp_path):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    chunks[5] = _rec(0, recs[5][1])
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, set(range(len(recs))) - {5})
    assert cap.skipped == {"bad_timestamp": 1}


def test_bad_first_timestamp(tmp_path):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    chunks[0] = _rec(2**63 + 12345, recs[0][1])
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, range(1, len(recs)))
    assert cap.skipped == {"bad_timestamp": 1}


@pytest.mark.parametrize("shift_s", [2 * 86400.0, -86400.0, 30.0, -5.0])
def test_a_lone_record_time_off_the_clock_is_repaired_not_dropped(tmp_path, shift_s):
    """Within the 3-day window, one record moved (ahead or back) keeps its packet; its time becomes the previous one's."""
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    chunks[9] = _rec(recs[9][0] + int(shift_s * 1e6), recs[9][1])
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap)[:9] == _expected(recs, range(9)) and len(cap.records) == len(recs)
    assert cap.skipped == {} and cap.repaired_timestamps == 1
    assert cap.records[9][0] == recs[8][0] and cap.records[9][1]._timestamp == pytest.approx(recs[8][0] * 1e-6)
    assert cap.duration_s == pytest.approx((recs[-1][0] - recs[0][0]) * 1e-6)


def test_jitter_and_a_lasting_step_are_not_outliers(tmp_path):
    recs = _good_records()
    # two records logged 5 ms out of order (two writer threads), and a clock step of +1 h that lasts
    recs[6], recs[7] = (recs[7][0] + 5000, recs[6][1]), (recs[6][0], recs[7][1])
    recs = [(t + (3600 * 10**6 if i >= 20 else 0), p) for i, (t, p) in enumerate(recs)]
    cap = read_tlog(_write(tmp_path, [_rec(*r) for r in recs]))
    assert cap.repaired_timestamps == 0 and [t for t, _ in cap.records] == [t for t, _ in recs]


@pytest.mark.parametrize("keep", [1, 5, 8, 12])
def test_truncated_last_packet(tmp_path, keep):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    chunks[-1] = chunks[-1][: 8 + keep]
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, range(len(recs) - 1))
    assert cap.skipped == {"truncated_tail": 1}
    assert cap.skipped_bytes == {"truncated_tail": 8 + keep}


def test_truncated_timestamp(tmp_path):
    recs = _good_records()
    path = _write(tmp_path, [_rec(*r) for r in recs] + [struct.pack(">Q", recs[-1][0] + 1)[:5]])
    cap = read_tlog(path)
    assert len(cap.records) == len(recs)
    assert cap.skipped == {"truncated_tail": 1}


def test_zero_filled_tail(tmp_path):
    recs = _good_records()
    cap = read_tlog(_write(tmp_path, [_rec(*r) for r in recs] + [bytes(4096)]))
    assert _seq_and_types(cap) == _expected(recs, range(len(recs)))
    assert cap.skipped == {"zero_fill": 1}
    assert cap.skipped_bytes == {"zero_fill": 4096}


def test_zero_run_in_the_middle(tmp_path):
    recs = _good_records()
    chunks = [_rec(*r) for r in recs]
    chunks.insert(20, bytes(512))
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, range(len(recs)))
    assert cap.skipped == {"zero_fill": 1}
    assert cap.skipped_bytes == {"zero_fill": 512}


def test_all_damage_at_once(tmp_path):
    recs = _good_records(60)
    chunks = [_rec(*r) for r in recs]
    rng = random.Random(11)
    bad = bytearray(chunks[30])
    bad[-2] ^= 0x55
    chunks[30] = bytes(bad)  # (b) bad CRC
    chunks[-1] = chunks[-1][:20]  # (d) truncated last packet
    chunks.insert(40, _rec(recs[39][0] + 1, _unknown_id_packet(61_234)))  # (c) unknown id
    chunks.insert(15, bytes(rng.randrange(256) for _ in range(333)))  # (a) garbage
    chunks.append(bytes(4096))  # (e) zero-filled tail
    cap = read_tlog(_write(tmp_path, chunks))
    assert _seq_and_types(cap) == _expected(recs, set(range(len(recs) - 1)) - {30})
    assert set(cap.skipped) == {"garbage_bytes", "bad_crc", "unknown_msgid", "truncated_tail", "zero_fill"}
    assert cap.skipped["bad_crc"] == cap.skipped["unknown_msgid"] == cap.skipped["garbage_bytes"] == 1
    assert cap.skipped_bytes["garbage_bytes"] == 333
    # the cut record (timestamp and 12 bytes of packet) and the zeros after it share the tail
    assert cap.skipped_bytes["truncated_tail"] + cap.skipped_bytes["zero_fill"] == 20 + 4096
    assert cap.skipped_bytes["zero_fill"] >= 4096
    assert cap.unknown_ids == {61_234: 1}
    assert cap.versions == {1, 2}


def test_random_corruption_never_raises(tmp_path):
    recs = _good_records(30)
    clean = b"".join(_rec(*r) for r in recs)
    rng = random.Random(2024)
    for trial in range(25):
        data = bytearray(clean)
        for _ in range(rng.randrange(1, 12)):
            op = rng.randrange(3)
            pos = rng.randrange(len(data))
            if op == 0:
                data[pos] = rng.randrange(256)
            elif op == 1:
                data[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            else:
                del data[pos : pos + rng.randrange(1, 40)]
        cap = read_tlog(_write(tmp_path, [bytes(data)], f"fuzz{trial}.tlog"))
        good = {(typ, seq) for _, typ, seq in _expected(recs, range(len(recs)))}
        # whatever survived is a genuine packet (a hit on a timestamp may leave it with a wrong
        # one), and most of the stream survives a handful of hits
        assert {(typ, seq) for _, typ, seq in _seq_and_types(cap)} <= good
        assert len(cap.records) >= len(recs) - 2 * 12
        # every byte is accounted for: in a good record or under a skip reason
        good_bytes = sum(8 + len(m.get_msgbuf()) for _, m in cap.records)
        assert good_bytes + sum(cap.skipped_bytes.values()) == len(data)


def test_empty_and_garbage_only_files(tmp_path):
    empty = read_tlog(_write(tmp_path, [b""], "empty.tlog"))
    assert empty.records == [] and empty.skipped == {} and empty.duration_s == 0.0
    rng = random.Random(3)
    junk = read_tlog(_write(tmp_path, [bytes(rng.randrange(256) for _ in range(5000))], "junk.tlog"))
    assert junk.records == []
    assert sum(junk.skipped_bytes.values()) == 5000


def test_unreadable_inputs_raise_clearly(tmp_path):
    missing = tmp_path / "nope.tlog"
    with pytest.raises(FileNotFoundError, match="nope.tlog"):
        read_tlog(missing)
    with pytest.raises(ValueError, match=str(tmp_path)):
        read_tlog(tmp_path)
    ok = _write(tmp_path, [_rec(*r) for r in _good_records(4)])
    with pytest.raises(ValueError, match="dialect"):
        read_tlog(ok, dialect="no_such_dialect")


# --------------------------------------------------------------------------------------------
# signals in NWU / FLU


def test_autopilot_signals_punit(shared_tlogs_dir):
    cap = _capture(shared_tlogs_dir, PUNIT)
    sig = autopilot_signals(cap)
    n_att = cap.counts["ATTITUDE"]
    assert sig.euler_rad.shape == (n_att, 3) and sig.omega_body_rad_s.shape == (n_att, 3)
    assert np.all(np.isfinite(sig.euler_rad)) and np.all(np.isfinite(sig.omega_body_rad_s))
    assert np.all(np.abs(sig.euler_rad[:, 0]) < math.pi)
    assert np.all(np.abs(sig.euler_rad[:, 1]) <= math.pi / 2)
    assert np.all((sig.euler_rad[:, 2] >= -math.pi) & (sig.euler_rad[:, 2] < math.pi))
    assert sig.imu_source == "RAW_IMU"
    assert sig.system_id == 1
    assert sig.time_base == {"attitude": "time_boot_ms", "position": "time_boot_ms", "imu": "time_usec", "servo": "time_usec"}
    assert "no HIL_SENSOR" in sig.missing and "no thrust command" in sig.missing
    assert "no LOCAL_POSITION_NED" not in sig.missing
    assert all(st["dropped"] == {} and st["used"] == st["samples"] for st in sig.streams.values())

    # NED/FRD -> NWU/FLU, against the raw messages
    raw = cap.messages("ATTITUDE")
    roll = np.array([m.roll for m in raw])
    pitch = np.array([m.pitch for m in raw])
    yaw = np.array([m.yaw for m in raw])
    assert np.allclose(sig.euler_rad[:, 0], roll)
    assert np.allclose(sig.euler_rad[:, 1], -pitch)
    assert np.allclose(np.vectorize(wrap_pi)(sig.euler_rad[:, 2] + yaw), 0.0, atol=1e-9)
    assert np.allclose(sig.omega_body_rad_s[:, 2], -np.array([m.yawspeed for m in raw]))
    lpn = cap.messages("LOCAL_POSITION_NED")
    assert np.allclose(sig.pos_world_m[:, 2], -np.array([m.z for m in lpn]))
    assert np.allclose(sig.vel_world_m_s[:, 1], -np.array([m.vy for m in lpn]))

    # the converted signals are physically consistent in NWU/FLU: yaw angle and yaw rate agree
    # in sign, and the altitude rises while the up-velocity is positive
    t = sig.attitude_time_s
    dpsi = np.gradient(np.unwrap(sig.euler_rad[:, 2]), t)
    assert np.corrcoef(dpsi, sig.omega_body_rad_s[:, 2])[0, 1] > 0.5
    dz = np.gradient(sig.pos_world_m[:, 2], sig.position_time_s)
    assert np.corrcoef(dz, sig.vel_world_m_s[:, 2])[0, 1] > 0.5
    assert sig.pos_world_m[:, 2].max() > 10.0  # it flew up, and up is +z

    # at rest (before the motors spin up) the FLU accelerometer reads +g on z
    takeoff = sig.motor_time_s[np.argmax(sig.motor_raw.max(axis=1) > 1100)]
    rest = sig.imu_time_s < takeoff
    assert rest.sum() > 20
    f_rest = sig.specific_force_body_m_s2[rest]
    assert 9.3 < f_rest[:, 2].mean() < 10.3
    assert 8.0 < np.linalg.norm(f_rest, axis=1).mean() < 11.5
    # and agrees with the attitude: specific force at rest is R^T (0, 0, g)
    phi, theta, psi = sig.euler_rad[np.argmin(np.abs(sig.attitude_time_s - sig.imu_time_s[rest][-1]))]
    g_body = rotation_zyx(phi, theta, psi).T @ np.array([0.0, 0.0, 9.80665])
    assert np.allclose(f_rest[-1], g_body, atol=0.3)

    # sample spacing comes from the vehicle clock: ArduPilot streams at 4 Hz of vehicle time;
    # this SITL ran faster than real time, which the tlog's wall clock would have hidden
    assert np.allclose(np.diff(sig.attitude_time_s), 0.25, atol=0.005)
    assert sig.vehicle_clock_rate > 2.0
    assert sig.motor_raw.shape[1] == 4 and 900 <= sig.motor_raw.min() and sig.motor_raw.max() <= 2100


def test_autopilot_signals_drop_nan_and_report_missing(tmp_path):
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    chunks = []
    for i in range(10):
        roll = float("nan") if i == 4 else 0.1
        msg = mav.attitude_encode(100 * i, roll, 0.2, 0.3, 0.0, 0.0, 1.0)
        chunks.append(_rec(T0_USEC + 100_000 * i, msg.pack(mav)))
        imu = mav.scaled_imu2_encode(100 * i, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
        chunks.append(_rec(T0_USEC + 100_000 * i + 10, imu.pack(mav)))
    cap = read_tlog(_write(tmp_path, chunks))
    sig = autopilot_signals(cap)
    assert sig.streams["attitude"]["dropped"] == {"not_finite": 1}
    assert sig.streams["attitude"]["samples"] == 10 and sig.streams["attitude"]["used"] == 9
    assert sig.euler_rad.shape == (9, 3)
    assert np.allclose(sig.euler_rad[0], [0.1, -0.2, -0.3])
    assert np.allclose(sig.omega_body_rad_s[0], [0.0, 0.0, -1.0])
    assert sig.imu_source == "SCALED_IMU2"
    assert np.allclose(sig.specific_force_body_m_s2, [0.0, 0.0, 9.80665])
    assert np.allclose(np.diff(sig.attitude_time_s[:4]), 0.1)
    assert "no LOCAL_POSITION_NED" in sig.missing and "no SERVO_OUTPUT_RAW" in sig.missing
    assert sig.pos_world_m.shape == (0, 3) and sig.motor_raw.shape == (0, 4)
