"""Several MAVLink frames in one UDP datagram (issue 10): the simulator sends a sample's messages in
one datagram, pymavlink's own parser reads every frame of it, and the guard checks each frame on
its own: a bad frame is counted and dropped, the good frames beside it are kept.

Real sockets and real pymavlink frames, as in tests/test_guard.py (the harnesses of tests/link_harness.py).
"""

from __future__ import annotations

import select
import time

import pytest
from pymavlink.dialects.v20 import common

from mavdob.link import guard as G
from mavdob.link.guard import CONTROLLER, AllowList, InboundGuard
from link_harness import WAIT_S, ControllerHarness, SimHarness, pack, packer, parse_all, parser

KEY = b"d" * 32
SAMPLE_TYPES = ["ATTITUDE", "LOCAL_POSITION_NED", "HIL_SENSOR"]


def _datagrams(h: SimHarness, n: int) -> list[bytes]:
    """The simulator's first n datagrams, raw, answering each sample but the last so that the next one comes."""
    out = []
    deadline = time.monotonic() + WAIT_S * n
    while len(out) < n and time.monotonic() < deadline:
        r, _, _ = select.select([h.sock], [], [], 0.05)
        if not r:
            continue
        data, addr = h.sock.recvfrom(65535)
        h.sim_addr = addr
        out.append(data)
        for m in parse_all(h.rx, data):
            if m.get_type() == "HIL_SENSOR" and len(out) < n:  # the last one unanswered: no sample after it
                h.send(h.answer(m.time_usec))
    assert len(out) == n, f"got {len(out)} datagrams; log: {h.logs[-5:]}"
    return out


@pytest.mark.parametrize("signed", [False, True])
def test_a_sample_travels_in_one_datagram_that_pymavlinks_parser_reads_whole(signed):
    h = SimHarness(key=KEY if signed else None, scenario="realistic")
    try:
        first, second, third = _datagrams(h, 3)
    finally:
        h.close()
    for k, data in enumerate((first, second, third)):
        mav = parser(KEY) if signed else common.MAVLink(None)  # pymavlink's own stream parser, not the guard
        msgs = mav.parse_buffer(data)
        kinds = [m.get_type() for m in msgs]
        assert kinds[-3:] == SAMPLE_TYPES and "BAD_DATA" not in kinds, kinds
        assert sum(len(m.get_msgbuf()) for m in msgs) == len(data)  # nothing but whole frames
        assert all(m.get_signed() == signed for m in msgs)  # signed: pymavlink checked every signature
        t_usec = h.bridge.time_usec(k)
        assert msgs[-1].time_usec == t_usec  # HIL_SENSOR last: the controller's trigger
        assert {m.time_boot_ms for m in msgs[-3:-1]} == {t_usec // 1000}
        seqs = [m.get_seq() for m in msgs]
        assert seqs == [(seqs[0] + i) % 256 for i in range(len(msgs))]  # one sequence number per frame
    assert [m.get_type() for m in common.MAVLink(None).parse_buffer(first)][:2] == ["HEARTBEAT", "HIL_GPS"]
    assert h.bridge.counters.sent["HIL_SENSOR"] == 3 and h.bridge.counters.sent["ATTITUDE"] == 3


def test_one_frame_per_datagram_on_request():
    """--one-frame-per-datagram (for a peer that reads one frame per datagram): each message alone."""
    h = SimHarness(scenario="realistic", one_frame_per_datagram=True)
    try:
        got = _datagrams(h, 8)
    finally:
        h.close()
    kinds = []
    for data in got:
        msgs = common.MAVLink(None).parse_buffer(data)
        assert len(msgs) == 1 and len(msgs[0].get_msgbuf()) == len(data)
        kinds.append(msgs[0].get_type())
    assert kinds[:5] == ["HEARTBEAT", "HIL_GPS", *SAMPLE_TYPES] and kinds[5:8] == SAMPLE_TYPES


def _sample_frames(key: bytes | None, sender=(1, 200)) -> list[bytes]:
    h_tx = packer(*sender, key)
    from mavdob.config import load_scenario
    from sim_bridge.bridge import SimBridge

    bridge = SimBridge(None, load_scenario("realistic"), seed=1)
    return [pack(h_tx, m) for m in bridge.sample_messages(1, bridge.sim.measure())[-3:]]


def _damage_payload(frame: bytes) -> bytes:
    b = bytearray(frame)
    b[12] ^= 0x40
    return bytes(b)


@pytest.mark.parametrize("case", ["bad_crc", "bad_signature", "unsigned", "wrong_sender", "garbage_after",
                                  "truncated_last"])
def test_a_bad_frame_inside_a_datagram_is_counted_and_the_good_ones_kept(case):
    g = InboundGuard(CONTROLLER, AllowList.parse("1:200"), signing_key=KEY, log=lambda text: None)
    att, lpn, hs = _sample_frames(KEY)
    expect_kinds, reason = ["ATTITUDE", "HIL_SENSOR"], case
    if case == "bad_crc":
        data = att + _damage_payload(lpn) + hs
    elif case == "bad_signature":
        lpn_bad = bytearray(lpn)
        lpn_bad[-1] ^= 0x01
        data = att + bytes(lpn_bad) + hs
    elif case == "unsigned":
        data = att + _sample_frames(None)[1] + hs
    elif case == "wrong_sender":
        data = att + _sample_frames(KEY, sender=(66, 6))[1] + hs
    elif case == "garbage_after":
        data = att + lpn + hs + b"\x00garbage"
        expect_kinds, reason = SAMPLE_TYPES, "garbage"
    else:  # the datagram ends inside its last frame
        data = att + lpn + hs[:-5]
        expect_kinds, reason = ["ATTITUDE", "LOCAL_POSITION_NED"], "truncated"
    accepted = g.feed(data, 1.0)
    assert [m.get_type() for m in accepted] == expect_kinds
    dropped = {r: n for r, n in g.counters.dropped.items() if n}
    assert dropped == {reason: 1}
    assert g.counters.datagrams == 1 and g.counters.accepted == len(expect_kinds)
    assert g.counters.dropped_bytes == 0  # something of the datagram was accepted


def test_the_controller_answers_a_one_datagram_sample_with_its_time_and_flies_its_state():
    h = ControllerHarness(key=KEY)
    try:
        for k in range(4):
            h.send(b"".join(h.bundle(k)))  # ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR in one datagram
            reply = h.answer_to(h.t(k))
            assert reply.time_usec == h.t(k)
        # a damaged ATTITUDE inside the datagram: dropped and counted, the sample still answered
        frames = h.bundle(4)
        h.send(_damage_payload(frames[0]) + b"".join(frames[1:]))
        assert h.answer_to(h.t(4)).time_usec == h.t(4)
    finally:
        h.close()
    c = h.node.counters
    assert c.samples == 5 and c.replies == 5
    assert c.core_updates == 5 and c.state_from_attitude == 5  # the state came in the same datagrams
    assert h.dropped(G.BAD_CRC) == 1 and h.guard.counters.datagrams == 5
    assert h.node.counters.received["HIL_SENSOR"] == 5 and h.node.counters.received["ATTITUDE"] == 4


def test_pymavlink_computes_the_crc_with_fastcrc_and_it_agrees_with_the_pure_python_one():
    """fastcrc is a dependency (pyproject.toml): pymavlink picks it up at import, and its CRC is
    MAVLink's CRC-16/MCRF4XX, the same as pymavlink's pure-Python fallback, on every frame of a sample."""
    assert common.x25crc is common._x25crc_fast
    for frame in _sample_frames(None):
        body = bytearray(frame[1:-2])
        assert common._x25crc_fast(body).crc == common._x25crc_slow(body).crc


@pytest.mark.parametrize("one_each", [False, True])
def test_mavdob_sim_sends_a_sample_per_datagram_or_one_frame_each_on_request(tmp_path, one_each):
    """The real ``mavdob-sim`` process, answered from a plain socket: by default every datagram is
    a sample (HIL_SENSOR last); with --one-frame-per-datagram every datagram holds one frame."""
    import socket

    from mavdob.link import codec
    from mavdob.config import load_scenario
    from link_harness import spawn

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(60)
    scen = load_scenario("realistic")
    tx, rx = packer(1, 1), parser()
    args = ["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{sock.getsockname()[1]}", "--scenario", "realistic",
            "--duration", "0.005", "--reply-timeout", "30", "--resend-interval", "0"] + (["--one-frame-per-datagram"] if one_each else [])
    sim = spawn(args, tmp_path / "sim.log")
    frames_per_datagram, samples = [], 0
    try:
        while samples < 5:
            data, addr = sock.recvfrom(65535)
            msgs = parse_all(rx, data)
            assert sum(len(m.get_msgbuf()) for m in msgs) == len(data)
            frames_per_datagram.append(len(msgs))
            if msgs[-1].get_type() == "HIL_SENSOR":
                samples += 1
                answer = codec.encode_actuator_controls(msgs[-1].time_usec, [scen.vehicle.hover_omega_rad_s()] * 4,
                                                        scen.nominal_vehicle())
                sock.sendto(pack(tx, answer), addr)
        assert sim.wait(timeout=60) == 0, (tmp_path / "sim.log").read_text()
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait(5)
        sock.close()
    if one_each:
        assert set(frames_per_datagram) == {1} and len(frames_per_datagram) >= 5 * 3
    else:
        assert len(frames_per_datagram) == 5 and min(frames_per_datagram) >= 3  # ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR
