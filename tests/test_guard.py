"""mavdob.link.guard: every kind of bad input, sent for real over loopback UDP, is dropped and counted by
reason, and the process keeps answering: --connect validation, the guard's own feed, and the
controller node against a plain UDP socket playing the simulator (frames built by pymavlink's packer
and damaged after packing where the case needs it).  The simulator's side and the real processes
are in tests/test_guard_sim.py; the harness in tests/link_harness.py.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega, common

from mavdob.link import guard as G
from mavdob.link import codec
from mavdob.config import load_scenario
from mavdob.link.connection import ConnectError, link_setup, open_link, parse_connect
from mavdob.link.guard import CONTROLLER, SIMULATOR, AllowList, InboundGuard
from mavdob.link.identity import parse_allow
from mavdob.link.node import ControllerNode, FailsafeParams
from mavdob.link.readiness import wait_ready
from mavdob.link.signing import CONTROLLER_LINK_ID, SIMULATOR_LINK_ID, enable_on_parser
from sim_bridge.bridge import BridgeOptions, SimBridge

from link_harness import *  # noqa: F401,F403  (the harness: sockets, packers, processes)
from link_harness import _flip, _garbage, _unknown_msgid

# --------------------------------------------------------------------------------------------
# --connect validation: no connection string can open a file, a device or a broadcast


@pytest.mark.parametrize("text, expected", [
    ("udpin:127.0.0.1:14560", ("udpin", "127.0.0.1", 14560)),
    ("udpout:localhost:14560", ("udpout", "127.0.0.1", 14560)),
    ("tcpin:0.0.0.0:4560", ("tcpin", "0.0.0.0", 4560)),
    ("tcp:127.0.0.1:4560", ("tcp", "127.0.0.1", 4560)),
])
def test_parse_connect_accepts_host_port_only(text, expected):
    assert parse_connect(text) == expected


@pytest.mark.parametrize("text", [
    "/dev/ttyUSB0", "/dev/ttyACM0,57600", "capture.tlog", "out.log", "csv:x.csv:a=1", "udp:127.0.0.1:14560",
    "udpbcast:255.255.255.255:14550", "udpout:255.255.255.255:14550", "udpout:224.0.0.1:14550",
    "udpout:0.0.0.0:14550", "mcast:", "ws:127.0.0.1:80", "wsserver:127.0.0.1:80", "uds:/tmp/sock", "unix:/tmp/sock",
    "tcp:example.com:80", "udpin:127.0.0.1:0", "udpin:127.0.0.1:70000", "udpin:127.0.0.1:14560:extra",
    "udpin:127.0.0.1", "udpin:[::1]:14560", "udpin:127.0.0.1:14560 ", "tcp:127.0.0.01:80", "/bin/sh",
])
def test_parse_connect_refuses_everything_else(text):
    with pytest.raises(ConnectError):
        parse_connect(text)


@pytest.mark.parametrize("argv_prefix", [["mavdob.commands.cli", "controller"], ["sim_bridge.cli"]])
def test_cli_refuses_a_file_as_connect_and_creates_nothing(argv_prefix, tmp_path, capsys):
    target = tmp_path / "hostile.tlog"
    if argv_prefix[0] == "mavdob.commands.cli":
        from mavdob.commands.cli import main

        argv = argv_prefix[1:]
    else:
        from sim_bridge.cli import main

        argv = []
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--connect", str(target)])
    assert exc.value.code == 2
    assert "--connect" in capsys.readouterr().err
    assert not target.exists()


# --------------------------------------------------------------------------------------------
# The guard's raw entry point (what a fuzzer calls)


def test_feed_never_raises_and_counts_every_drop():
    g = InboundGuard(CONTROLLER, AllowList.parse("1:200"), log=lambda text: None)
    rng = np.random.default_rng(0)
    good = pack(packer(1, 200), codec.encode_attitude(1001, _level_measurement()))
    n = 3000
    empty = 0
    for i in range(n):
        longest = 1600 if i % 7 == 0 else 300  # some longer than the longest datagram taken (1472)
        data = rng.integers(0, 256, size=int(rng.integers(0, longest)), dtype=np.uint8).tobytes()
        if i % 3 == 0:  # start at a frame marker, so the header and CRC paths are exercised too
            data = bytes([0xFD if i % 2 else 0xFE]) + data
        if i % 5 == 0:  # a genuine header with damage after it: decoded, then refused (bad CRC)
            data = good[:12] + data[:len(good) - 12]
        before = g.counters.dropped_total
        assert g.feed(data, float(i)) == []
        # every non-empty datagram is counted under at least one reason (one per frame it held)
        empty += not data
        assert g.counters.dropped_total > before or not data
    c = g.counters
    assert c.accepted == 0 and c.dropped[G.GUARD_ERROR] == 0
    for reason in (G.GARBAGE, G.TRUNCATED, G.BAD_CRC, G.OVERSIZED):
        assert c.dropped[reason] > 0, reason
    assert 0 <= empty < 30 and c.dropped_total >= n - empty
    # a valid message right after all that is accepted: the parser starts clean on each datagram
    assert len(g.feed(good, 1e4)) == 1


def _sensor_bytes(system: int = 1, component: int = 200, key: bytes | None = None) -> bytes:
    from sim_bridge.bridge import SimBridge

    bridge = SimBridge(None, load_scenario("paper"), seed=1)
    return pack(packer(system, component, key), bridge.sample_messages(0, bridge.sim.measure())[-1])


def test_hostile_datagrams_are_dropped_unread_and_their_cost_counted():
    """A 64 KB datagram, a datagram of more frames than MAX_FRAMES_PER_DATAGRAM, and frames from a
    stranger (signed with the right key or not) are dropped from their length and header bytes:
    pymavlink never parses them (``decoded`` stays 0) nor checks a signature; bytes and time are counted."""
    key = b"k" * 32
    g = InboundGuard(CONTROLLER, AllowList.parse("1:200"), signing_key=key, log=lambda text: None)
    signatures = lambda: (g.parser.signing.goodsig_count, g.parser.signing.badsig_count)  # noqa: E731
    genuine = _sensor_bytes(key=key)
    big = genuine * (65_000 // len(genuine))
    stranger = _sensor_bytes(66, 6, key)
    beat = common.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3)
    strangers = packer(66, 6, key)
    many = b"".join(pack(strangers, beat) for _ in range(G.MAX_FRAMES_PER_DATAGRAM + 3))
    assert len(many) <= G.MAX_DATAGRAM_BYTES
    cases = [(big, {G.OVERSIZED: 1}), (many, {G.WRONG_SENDER: G.MAX_FRAMES_PER_DATAGRAM, G.MULTIPLE_FRAMES: 1}),
             (stranger, {G.WRONG_SENDER: 1}), (_sensor_bytes(1, 200), {G.UNSIGNED: 1}), (genuine[:-1], {G.TRUNCATED: 1})]
    for data, reasons in cases:
        before = dict(g.counters.dropped)
        assert g.feed(data, 1.0) == []
        assert {r: g.counters.dropped[r] - before[r] for r in before if g.counters.dropped[r] != before[r]} == reasons
    c = g.counters
    assert c.decoded == 0 and c.unread_drops == sum(sum(r.values()) for _, r in cases) and signatures() == (0, 0)
    assert c.dropped_bytes == sum(len(d) for d, _ in cases) and c.drop_time_s > 0
    link = g.summary()
    assert link["drop_cost"]["dropped_bytes"] == c.dropped_bytes and link["drop_cost"]["unread_drops"] == c.unread_drops
    assert len(g.feed(genuine, 2.0)) == 1 and c.decoded == 1 and signatures() == (1, 0)


def test_check_refuses_a_message_object_built_outside_the_parser():
    g = InboundGuard(CONTROLLER, AllowList.parse("1:200"), log=lambda text: None)
    assert not g.check(codec.encode_attitude(1001, _level_measurement()), 0.0)  # never packed: sender 0:0
    assert g.last_reason == G.WRONG_SENDER
    signed = InboundGuard(CONTROLLER, AllowList.parse("1:200"), signing_key=b"k" * 32, log=lambda text: None)
    assert not signed.check(parse_all(parser(), pack(packer(1, 200), codec.encode_attitude(1001, _level_measurement())))[0], 0.0)
    assert signed.last_reason == G.UNSIGNED


def test_allow_list_syntax():
    a = AllowList.parse("1:200, 2:*")
    assert (1, 200) in a and (2, 5) in a and (1, 1) not in a
    assert str(a) == "1:200,2:*"
    for bad in ("", "1", "0:1", "1:256", "x:1", "1:200,"):
        with pytest.raises(ValueError):
            AllowList.parse(bad)


def _level_measurement():
    from mavdob.signals import Measurement

    return Measurement(0.0, np.array([0.0, 0.0, 9.8]), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 1.0]), np.zeros(3))


# --------------------------------------------------------------------------------------------
# The controller, over UDP: one test per class of bad input


@pytest.fixture
def ctl():
    h = ControllerHarness()
    try:
        h.step(0)  # a first good sample: the node is up and answering
        yield h
    finally:
        h.close()






def _bad_incompat_flags(h) -> list[bytes]:
    b = bytearray(h.bundle(1)[-1])
    b[2] |= 0x02  # an incompatibility flag MAVLink 2 does not define
    return [bytes(b)]




def _quaternion(h, q) -> list[bytes]:
    msg = codec.encode_hil_state_quaternion(h.t(1), _level_measurement())
    msg.attitude_quaternion = q
    return [pack(h.tx, msg)]


def _position(h, **fields) -> list[bytes]:
    msg = codec.encode_local_position_ned(h.t(1), _level_measurement())
    for k, v in fields.items():
        setattr(msg, k, v)
    return [pack(h.tx, msg)]


def _attitude(h, **fields) -> list[bytes]:
    msg = codec.encode_attitude(h.t(1), _level_measurement())
    for k, v in fields.items():
        setattr(msg, k, v)
    return [pack(h.tx, msg)]


def _mavlink1(h) -> list[bytes]:
    return [pack(h.tx, h.bundle_msgs(1)[-1], mavlink1=True)]


def _ftp_and_logs(h) -> list[bytes]:
    return [
        pack(h.tx, common.MAVLink_file_transfer_protocol_message(0, 1, 1, [0] * 251)),
        pack(h.tx, common.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF)),
        pack(h.tx, common.MAVLink_log_request_data_message(1, 1, 0, 0, 90)),
        pack(h.tx, common.MAVLink_param_set_message(1, 1, b"SYSID_THISMAV", 5.0, 9)),
        pack(h.tx, common.MAVLink_command_long_message(1, 1, common.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 110.0, 0, 0, 0, 0, 0, 0)),
    ]


CONTROLLER_CASES = {
    # name: (datagrams to send, reason, how many drops)
    "random_bytes": (_garbage, G.GARBAGE, 1),
    "wrong_crc": (lambda h: [_flip(h.bundle(1)[-1], 12)], G.BAD_CRC, 1),
    "truncated": (lambda h: [h.bundle(1)[-1][:-7]], G.TRUNCATED, 1),
    "bad_framing": (_bad_incompat_flags, G.BAD_FRAMING, 1),
    "unknown_msgid": (_unknown_msgid, G.UNKNOWN_MSGID, 1),
    "mavlink1": (_mavlink1, G.MAVLINK1, 1),
    "wrong_sender": (lambda h: h.bundle(1, packer(42, 1)), G.WRONG_SENDER, 3),
    "wrong_component": (lambda h: h.bundle(1, packer(1, 1)), G.WRONG_SENDER, 3),
    "unexpected_types": (_ftp_and_logs, G.UNEXPECTED_TYPE, 5),
    "nan_accel": (lambda h: [h.sensor(1, xacc=float("nan"))], G.NOT_FINITE, 1),
    "inf_attitude": (lambda h: _attitude(h, roll=float("inf")), G.NOT_FINITE, 1),
    "accel_1e30": (lambda h: [h.sensor(1, zacc=1e30)], G.ABSURD_VALUE, 1),
    "gyro_100_rad_s": (lambda h: [h.sensor(1, xgyro=100.0)], G.ABSURD_VALUE, 1),
    "pressure_50_hpa": (lambda h: [h.sensor(1, abs_pressure=50.0)], G.ABSURD_VALUE, 1),
    "quaternion_norm_0": (lambda h: _quaternion(h, [0.0, 0.0, 0.0, 0.0]), G.ABSURD_VALUE, 1),
    "quaternion_norm_2": (lambda h: _quaternion(h, [2.0, 0.0, 0.0, 0.0]), G.ABSURD_VALUE, 1),
    "position_1e7_m": (lambda h: _position(h, x=1e7), G.ABSURD_VALUE, 1),
    "pitch_3_rad": (lambda h: _attitude(h, pitch=3.0), G.ABSURD_VALUE, 1),
    "sensor_time_zero": (lambda h: [h.sensor(1, time_usec=0)], G.ABSURD_VALUE, 1),
}


@pytest.mark.parametrize("case", list(CONTROLLER_CASES))
def test_controller_drops_bad_input_and_keeps_answering(ctl, case):
    build, reason, n = CONTROLLER_CASES[case]
    before = dict(ctl.guard.counters.dropped)
    ctl.send(*build(ctl))
    reply = ctl.step(2)  # the next good sample is answered: nothing crashed or stalled
    assert reply.time_usec == ctl.t(2)
    dropped = {r: ctl.guard.counters.dropped[r] - before[r] for r in before}
    assert dropped[reason] == n, (dropped, ctl.logs[-5:])
    assert sum(dropped.values()) == n, dropped  # and under that reason only
    assert ctl.node.counters.core_updates == 2  # the bad input reached no handler
    assert ctl.replies and all(m.time_usec in (ctl.t(0), ctl.t(2)) for m in ctl.replies)


def test_controller_sensor_time_backwards_is_dropped_repeat_answered_again_jump_dropped(ctl):
    a5 = ctl.step(5)
    ctl.send(*ctl.bundle(3))  # older than sample 5: dropped (ATTITUDE, LOCAL_POSITION_NED and HIL_SENSOR)
    ctl.send(*ctl.bundle(5))  # the same sample again: answered again with the same answer, core not run
    again = ctl.answer_to(ctl.t(5))
    assert list(again.controls) == list(a5.controls)
    ctl.send(ctl.sensor(5 + 61_000))  # 61 s ahead: would make every later sample look old
    ctl.step(6)
    c = ctl.guard.counters
    assert c.dropped[G.TIME_BACKWARDS] == 3 and c.dropped[G.TIME_JUMP] == 1
    assert c.notes[G.TIME_REPEATED] == 1
    assert ctl.node.counters.duplicates == 1 and ctl.node.counters.core_updates == 3  # samples 0, 5, 6
    assert not any(m.time_usec == ctl.t(3) for m in ctl.replies)


def test_controller_garbage_flood_does_not_stall_it(ctl):
    rng = np.random.default_rng(2)
    blobs = [rng.integers(0, 256, size=int(rng.integers(1, 600)), dtype=np.uint8).tobytes() for _ in range(2000)]
    t0 = time.monotonic()
    for k in range(40):  # in bursts, so that the kernel's socket buffer (about 200 KB) does not overflow
        ctl.send(*blobs[50 * k:50 * (k + 1)])
        ctl.step(k + 1)
    assert time.monotonic() - t0 < 20.0
    c = ctl.guard.counters
    assert c.dropped[G.GUARD_ERROR] == 0 and c.dropped_total >= 2000  # every blob is at least one drop
    assert ctl.node.counters.core_updates == 41


def test_listening_controller_answers_only_an_accepted_sender(ctl):
    """udpin: a datagram from a stranger neither gets answers nor becomes the peer."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(0.3)
        for d in ctl.bundle(1, packer(66, 6)):
            stranger.sendto(d, ("127.0.0.1", ctl.port))
        with pytest.raises(socket.timeout):
            stranger.recvfrom(65535)
    assert ctl.conn.clients == {ctl.sock.getsockname()}
    ctl.step(1)


def test_an_accepted_heartbeat_from_elsewhere_does_not_redirect_the_answers():
    """Unsigned, a HEARTBEAT or COMMAND_ACK with the simulator's ids from another address is
    accepted (the allow-list is not authentication), but a listening controller keeps answering
    the address the accepted HIL_SENSOR came from.  Both forgeries arrive right after the genuine
    sample, before the controller reads, as they would under a steady stream of them."""
    from mavdob.link.connection import Receiver

    port = free_udp_port()
    conn = open_link(f"udpin:127.0.0.1:{port}", 1, 1)
    guard = InboundGuard(CONTROLLER, AllowList.parse("1:200"), log=lambda text: None)
    receiver = Receiver(conn, guard)
    tx = packer(1, 200)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sim, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger:
        sim.bind(("127.0.0.1", 0))
        forger.bind(("127.0.0.1", 0))
        sim.sendto(_sensor_bytes(), ("127.0.0.1", port))
        forger.sendto(pack(tx, common.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)), ("127.0.0.1", port))
        forger.sendto(pack(tx, common.MAVLink_command_ack_message(511, 0, 0, 0, 1, 1)), ("127.0.0.1", port))
        got = []
        wait_until(lambda: got.extend(receiver.poll(0.1)) or len(got) == 3, what="three messages accepted")
        assert [m.get_type() for m in got] == ["HIL_SENSOR", "HEARTBEAT", "COMMAND_ACK"]
        assert receiver.peer_address == sim.getsockname() and conn.clients == {sim.getsockname()}
        forger.sendto(_sensor_bytes(), ("127.0.0.1", port))  # an accepted HIL_SENSOR does steer (unsigned)
        wait_until(lambda: got.extend(receiver.poll(0.1)) or len(got) == 4, what="the fourth message")
        assert receiver.peer_address == forger.getsockname()
    conn.close()


def test_one_forged_sensor_59_s_ahead_does_not_lock_the_controller_out(ctl):
    """Unsigned, one HIL_SENSOR 59 s ahead (inside the 60 s jump window) is accepted; the genuine
    stream behind it is then time_backwards, until RESYNC_SAMPLES of it in a row take it back."""
    from mavdob.link.sessions import RESYNC_SAMPLES

    ctl.step(1)
    ctl.send(ctl.sensor(1 + 59_000))
    ctl.answer_to(ctl.t(1 + 59_000))
    before = ctl.node.counters.core_updates
    for k in range(2, 2 + RESYNC_SAMPLES - 1):
        ctl.send(*ctl.bundle(k))
    wait_until(lambda: ctl.dropped(G.TIME_BACKWARDS) >= RESYNC_SAMPLES - 1, what="the genuine stream dropped")
    for k in range(2 + RESYNC_SAMPLES - 1, 2 + RESYNC_SAMPLES + 20):
        assert ctl.step(k).time_usec == ctl.t(k)
    assert ctl.guard.counters.notes[G.TIME_RESYNC] == 1
    assert ctl.node.counters.core_updates - before >= 20  # flown again, not just answered
