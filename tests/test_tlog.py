"""TlogWriter and record_connection, checked against pymavlink's own tlog reader (mavutil)."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common

from mavdob.captures.reader import read_tlog
from mavdob.captures.tlog import TlogWriter, record_connection

T0_USEC = 1_700_000_000_000_000
FLOAT32_REL = 2.0**-23


def _messages(mav):
    """Three real messages built with the v2.0 common encoder, not yet packed."""
    hb = mav.heartbeat_encode(
        common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_GENERIC, common.MAV_MODE_FLAG_HIL_ENABLED, 0, common.MAV_STATE_ACTIVE
    )
    hs = mav.hil_sensor_encode(
        time_usec=123_456_789,
        xacc=0.1234567,
        yacc=-0.9876543,
        zacc=-9.80665,
        xgyro=0.01,
        ygyro=-0.02,
        zgyro=0.0333333,
        xmag=0.21,
        ymag=0.0,
        zmag=-0.43,
        abs_pressure=1013.25,
        diff_pressure=0.5,
        pressure_alt=12.345,
        temperature=21.5,
        fields_updated=0x1FFF,
        id=0,
    )
    controls = [0.1 * k + 0.0123 for k in range(4)] + [0.0] * 12
    hac = mav.hil_actuator_controls_encode(time_usec=123_460_000, controls=controls, mode=common.MAV_MODE_FLAG_HIL_ENABLED, flags=1)
    return [hb, hs, hac]


def _assert_same_fields(got, want) -> None:
    assert got.get_type() == want.get_type()
    for name in want.get_fieldnames():
        a, b = getattr(got, name), getattr(want, name)
        if isinstance(b, float):
            assert math.isclose(a, b, rel_tol=FLOAT32_REL, abs_tol=1e-30), (want.get_type(), name, a, b)
            assert a == float(np.float32(b)), (name, a, b)
        elif isinstance(b, list):
            assert len(a) == len(b)
            for x, y in zip(a, b):
                assert math.isclose(x, y, rel_tol=FLOAT32_REL, abs_tol=1e-30), (name, x, y)
        else:
            assert a == b, (want.get_type(), name, a, b)


def _read_all_with_mavutil(path, dialect: str):
    conn = mavutil.mavlink_connection(str(path), dialect=dialect)
    try:
        out = []
        while True:
            m = conn.recv_match()
            if m is None:
                return out
            out.append(m)
    finally:
        conn.close()


def test_round_trip_through_mavutil(tmp_path, monkeypatch):
    # mavutil only loads the v2.0 dialect modules when MAVLINK20 is set (or once it sees a v2 frame)
    monkeypatch.setenv("MAVLINK20", "1")
    mav = common.MAVLink(None, srcSystem=42, srcComponent=common.MAV_COMP_ID_AUTOPILOT1)
    msgs = _messages(mav)
    times = [T0_USEC, T0_USEC + 4_000, T0_USEC + 8_123]
    path = tmp_path / "rt.tlog"
    with TlogWriter(path, src_system=42, src_component=1) as w:
        for msg, t in zip(msgs, times):
            assert w.write(msg, time_usec=t) == t

    got = _read_all_with_mavutil(path, "common")
    assert [m.get_type() for m in got] == ["HEARTBEAT", "HIL_SENSOR", "HIL_ACTUATOR_CONTROLS"]
    for g, want, t in zip(got, msgs, times):
        _assert_same_fields(g, want)
        assert g.get_srcSystem() == 42
        assert round(g._timestamp * 1e6) == t
    # the writer numbers the packets it packs itself
    assert [g.get_seq() for g in got] == [0, 1, 2]

    # and our own reader agrees
    cap = read_tlog(path, dialect="common")
    assert [t for t, _ in cap.records] == times
    assert cap.skipped == {} and cap.versions == {2}
    for (_, g), want in zip(cap.records, msgs):
        _assert_same_fields(g, want)


def test_packed_messages_and_raw_bytes_are_written_verbatim(tmp_path):
    mav = common.MAVLink(None, srcSystem=3, srcComponent=1)
    hb, hs, _ = _messages(mav)
    mav.seq = 77
    packed_v1 = hb.pack(mav, force_mavlink1=True)
    mav.seq = 78
    raw_v2 = hs.pack(mav)
    path = tmp_path / "verbatim.tlog"
    with TlogWriter(path, clock=lambda: 5_000_000) as w:
        w.write(hb)  # keeps the v1 packet it was packed into, seq 77
        w.write(raw_v2, time_usec=6_000_000)
    data = path.read_bytes()
    assert data == struct.pack(">Q", 5_000_000) + packed_v1 + struct.pack(">Q", 6_000_000) + raw_v2

    cap = read_tlog(path, dialect="common")
    assert cap.versions == {1, 2}
    assert [(t, m.get_type(), m.get_seq()) for t, m in cap.records] == [(5_000_000, "HEARTBEAT", 77), (6_000_000, "HIL_SENSOR", 78)]


def test_default_clock_is_wall_time_and_close_flushes(tmp_path):
    path = tmp_path / "wall.tlog"
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    w = TlogWriter(path)
    before = time.time() * 1e6
    t = w.write(_messages(mav)[0])
    after = time.time() * 1e6
    w.close()
    w.close()
    assert before - 1 <= t <= after + 1
    assert struct.unpack(">Q", path.read_bytes()[:8])[0] == t
    with pytest.raises(ValueError):
        w.write(b"\xfe")


def test_writer_rejects_what_is_not_a_packet(tmp_path):
    with TlogWriter(tmp_path / "x.tlog") as w:
        with pytest.raises(TypeError):
            w.write(12345)
        with pytest.raises(ValueError):
            w.write(b"\xfd", time_usec=-1)
        with pytest.raises(ValueError):
            w.write(common.MAVLink_bad_data(b"\x00\x01", "test"))
        assert w.records_written == 0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_record_connection_logs_sent_and_received(tmp_path, monkeypatch):
    monkeypatch.setenv("MAVLINK20", "1")
    port = _free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common", source_system=200)
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", dialect="common", source_system=9, source_component=1)
    chained = []
    tx.mav.set_send_callback(lambda msg, tag: chained.append((tag, msg.get_type())), "prev")
    clock_usec = iter(range(1_000_000, 2_000_000, 1_000))
    tx_log, rx_log = tmp_path / "tx.tlog", tmp_path / "rx.tlog"
    try:
        with TlogWriter(tx_log) as wtx, TlogWriter(rx_log) as wrx:
            rec_tx = record_connection(tx, wtx, clock=lambda: next(clock_usec))
            rec_rx = record_connection(rx, wrx)
            tx.mav.heartbeat_send(common.MAV_TYPE_QUADROTOR, common.MAV_AUTOPILOT_GENERIC, 0, 0, common.MAV_STATE_ACTIVE)
            tx.mav.hil_actuator_controls_send(55, [0.5] * 16, 0, 0)
            got = []
            deadline = time.time() + 5
            while len(got) < 2 and time.time() < deadline:
                m = rx.recv_match(blocking=True, timeout=0.5)
                if m is not None:
                    got.append(m)
            rec_tx.detach()
            rec_rx.detach()
            tx.mav.heartbeat_send(0, 0, 0, 0, 0)  # after detach: not logged
            assert rec_tx.sent == 2 and rec_rx.received == 2
    finally:
        tx.close()
        rx.close()

    assert [m.get_type() for m in got] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS"]
    # the previous send callback kept running while recording, and is back after detach
    assert chained == [("prev", "HEARTBEAT"), ("prev", "HIL_ACTUATOR_CONTROLS"), ("prev", "HEARTBEAT")]
    sent, received = read_tlog(tx_log, dialect="common"), read_tlog(rx_log, dialect="common")
    assert [t for t, _ in sent.records] == [1_000_000, 1_001_000]
    assert [m.get_type() for _, m in received.records] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS"]
    # both ends logged the very same packets
    assert [bytes(m.get_msgbuf()) for _, m in sent.records] == [bytes(m.get_msgbuf()) for _, m in received.records]
    assert received.records[1][1].controls[0] == 0.5
