"""MAVLink 2 signing on both processes (mavdob/link/signing.py, through pymavlink): the key file, and over
real UDP: unsigned, wrongly signed and replayed messages are dropped and counted, correctly signed
ones fly.  pymavlink does every signature; the test's frames come from pymavlink's packer."""

from __future__ import annotations

import hashlib
import json
import os
import socket

import numpy as np
import pytest

from mavdob.link import guard as G
from mavdob.link import signing
from link_harness import (ControllerHarness, Relay, SimHarness, free_udp_port, pack, packer, parse_all, parser, spawn,
                        spawn_ready, stop, wait_until)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


# --------------------------------------------------------------------------------------------
# The key file


def test_key_file_formats(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex().upper() + "\n")
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    for p in (raw, hexf, phrase):
        p.chmod(0o600)
    assert signing.load_key(raw) == KEY
    assert signing.load_key(hexf) == KEY
    # a passphrase: sha256 of its text, as MAVProxy's "signing setup" derives the key
    assert signing.load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    assert signing.passphrase_key("correct horse battery staple") == signing.load_key(phrase)


def test_key_file_errors_and_warning(tmp_path):
    empty = tmp_path / "empty.key"
    empty.write_bytes(b"  \n")
    empty.chmod(0o600)
    with pytest.raises(signing.KeyFileError, match="empty"):
        signing.load_key(empty)
    with pytest.raises(signing.KeyFileError, match="cannot read"):
        signing.load_key(tmp_path / "missing.key")
    for not_a_file in (tmp_path, "/dev/null"):
        with pytest.raises(signing.KeyFileError, match="not a regular file"):
            signing.load_key(not_a_file)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(signing.KeyFileError, match="not a regular file"):  # and without waiting for a writer
        signing.load_key(fifo)
    loose = tmp_path / "loose.key"
    loose.write_bytes(KEY)
    loose.chmod(0o644)
    warnings = []
    assert signing.load_key(loose, warn=warnings.append) == KEY
    assert warnings and "other users" in warnings[0]


@pytest.mark.parametrize("command", [["controller"], None])
def test_bad_key_file_exits_2_before_opening_a_socket(command, tmp_path, capsys):
    port = free_udp_port()
    argv = ["--connect", f"udpin:127.0.0.1:{port}", "--signing-key", str(tmp_path / "missing.key")]
    if command:
        from mavdob.commands.cli import main

        rc = main([*command, *argv])
    else:
        from sim_bridge.cli import main

        rc = main(argv)
    assert rc == 2
    assert "signing key" in capsys.readouterr().err
    with open("/proc/net/udp") as fh:  # nothing was bound on the port
        assert not any(int(line.split()[1].split(":")[1], 16) == port for line in list(fh)[1:])


# --------------------------------------------------------------------------------------------
# The controller side, over UDP


@pytest.fixture
def signed_ctl():
    h = ControllerHarness(key=KEY)
    try:
        yield h
    finally:
        h.close()


def test_controller_accepts_only_messages_signed_with_its_key(signed_ctl):
    h = signed_ctl
    reply = h.step(0)
    assert reply.get_signed()  # and it signs what it sends (checked by the test's parser with KEY)
    h.send(*h.bundle(1, packer(1, 200)))  # unsigned
    h.send(*h.bundle(1, packer(1, 200, OTHER_KEY, link_id=2)))  # signed with another key
    h.send(pack(packer(1, 200), h.bundle_msgs(1)[-1], mavlink1=True))  # MAVLink 1 cannot be signed at all
    assert h.collect(0.2) == []  # none is answered
    assert h.dropped(G.UNSIGNED) == 3 and h.dropped(G.BAD_SIGNATURE) == 3 and h.dropped(G.MAVLINK1) == 1
    assert h.step(1).time_usec == h.t(1)
    assert h.node.counters.core_updates == 2
    s = h.guard.summary()["signing"]
    assert s["enabled"] and s["good_signatures"] >= 6


def test_controller_rejects_replayed_signed_messages(signed_ctl):
    h = signed_ctl
    captured = h.bundle(0)
    h.send(*captured)
    h.answer_to(h.t(0))
    h.step(1)
    h.send(*captured)  # exactly the bytes accepted earlier: their signing timestamps are old
    assert h.collect(0.2) == []
    assert h.dropped(G.REPLAYED_SIGNATURE) == len(captured)
    assert h.dropped(G.TIME_BACKWARDS) == 0  # stopped by the signature's timestamp, before any time check
    h.step(2)


def test_forged_future_timestamp_does_not_lock_out_the_real_sender(signed_ctl):
    """pymavlink records a stream's timestamp before it checks the signature; the guard undoes that
    for a failed check, so a forgery with a far-future timestamp cannot make genuine messages look old."""
    h = signed_ctl
    h.step(0)
    forger = packer(1, 200, OTHER_KEY, link_id=signing.SIMULATOR_LINK_ID)  # the real stream's link id
    forger.signing.timestamp = 2**47
    h.send(*h.bundle(1, forger))
    h.step(1)  # the genuine sample 1, right after the forgery, is accepted and answered
    assert h.dropped(G.BAD_SIGNATURE) == 3
    assert h.dropped(G.REPLAYED_SIGNATURE) == 0


def test_new_stream_a_minute_behind_is_refused(signed_ctl):
    h = signed_ctl
    h.step(0)
    stale = packer(1, 200, KEY, link_id=9)  # right key, a stream never seen, stamped 2 minutes ago
    stale.signing.timestamp -= 2 * 60 * 100_000
    h.send(*h.bundle(1, stale))
    h.step(1)
    assert h.dropped(G.REPLAYED_SIGNATURE) == 3


# --------------------------------------------------------------------------------------------
# The simulator side, over UDP


def test_simulator_takes_rotor_commands_only_signed_with_its_key():
    h = SimHarness(key=KEY)
    try:
        s0 = h.recv()
        assert s0.get_signed()
        h.send(pack(packer(1, 1), _answer(h, s0)))  # unsigned
        h.send(pack(packer(1, 1, OTHER_KEY, link_id=1), _answer(h, s0)))  # another key
        good = h.answer(s0.time_usec)
        h.send(good)
        s1 = h.recv()
        assert s1.time_usec == s0.time_usec + h.dt_us
        h.send(good)  # replayed: the answer to sample 0, signed, sent again
        h.send(h.answer(s1.time_usec))
        h.recv()
        assert h.dropped(G.UNSIGNED) == 1 and h.dropped(G.BAD_SIGNATURE) == 1 and h.dropped(G.REPLAYED_SIGNATURE) == 1
        assert h.bridge.counters.stale_replies == 0  # the replay never reached the bridge
    finally:
        h.close()


def _answer(h, sample):
    from mavdob.link import codec
    return codec.encode_actuator_controls(sample.time_usec, h.hover, h.vehicle)


# --------------------------------------------------------------------------------------------
# Both processes, signed, with a replay attack in the middle


def test_signed_flight_between_the_two_processes_survives_a_replay_attack(tmp_path):
    """mavdob-sim -> relay -> mavdob controller, both with the same key file.  The relay passes
    everything, and also re-injects a sensor datagram captured early in the flight to the
    controller, and an early answer to the simulator.  Both are refused as replays, and the flight
    completes."""
    key_file = tmp_path / "codec.key"
    key_file.write_bytes(os.urandom(32))
    key_file.chmod(0o600)
    ctl_port = free_udp_port()
    captured = {"forward": [], "back": []}

    def hook(direction, data, relay):
        n = relay.counts[direction]
        if n <= 5:
            captured[direction].append(data)
        out = [data]
        if n in (300, 700):  # mid-flight: send an old datagram again, just before the current one
            out = [captured[direction][1 if n == 300 else 2], data]
        return out

    relay = Relay(ctl_port, hook)
    files = {k: tmp_path / k for k in ("ctl.json", "sim.json", "ctl.log", "sim.log", "sim.npz")}
    ctl = sim = None
    try:
        ctl = spawn_ready(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{ctl_port}", "--scenario",
                           "realistic", "--rate", "1000", "--signing-key", str(key_file), "--json", str(files["ctl.json"]),
                           "--max-runtime", "90"], files["ctl.log"])
        sim = spawn(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{relay.port}", "--scenario", "realistic",
                     "--duration", "1.0", "--signing-key", str(key_file), "--json", str(files["sim.json"]),
                     "--record", str(files["sim.npz"]), "--reply-timeout", "10"], files["sim.log"])
        sim_rc = sim.wait(timeout=90)
        ctl_rc = stop(ctl)
    finally:
        for p in (ctl, sim):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(5)
        relay.close()
    assert sim_rc == 0, files["sim.log"].read_text()
    assert ctl_rc == 0, files["ctl.log"].read_text()
    s, c = json.loads(files["sim.json"].read_text()), json.loads(files["ctl.json"].read_text())
    assert s["status"] == "completed" and s["steps"] == 1000
    # Each replayed datagram is refused frame by frame: the simulator sends a sample's messages
    # (ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR) in one datagram, the controller one answer.
    frames = {d: sum(len(parse_all(parser(), captured[d][i])) for i in (1, 2)) for d in captured}
    assert frames["back"] == 2 and frames["forward"] >= 6
    for side, direction in ((s["link"], "back"), (c["link"], "forward")):
        assert side["signing"]["enabled"]
        assert side["dropped"]["replayed_signature"] == frames[direction], side["dropped"]
        assert side["dropped_total"] == frames[direction]
    assert c["counters"]["core_updates"] >= 999
    rec = np.load(files["sim.npz"])
    assert np.abs(rec["pos_nwu"] - rec["setpoint_nwu"]).max() < 0.1
    np.testing.assert_array_equal(rec["cmd_t_usec"], rec["t_usec"])  # every step flew its own answer


# --------------------------------------------------------------------------------------------
# Late joiners and restarts (issue 12, items 3 and 4), with the real processes


def _key_file(tmp_path):
    key_file = tmp_path / "link.key"
    key_file.write_bytes(os.urandom(32))
    key_file.chmod(0o600)
    return key_file


def _kill_all(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(5)


def test_wall_clock_signing_signs_at_or_after_the_wall_clock_and_always_increases():
    """pymavlink signs with signing.timestamp and adds one; ours reads max(that, the wall clock)."""
    from pymavlink.dialects.v20 import common

    import time

    base = float(int(time.time()) + 3600)  # an hour ahead of the tick counter
    clock = [base]
    mav = common.MAVLink(None, srcSystem=1, srcComponent=200)
    signing.enable_on_parser(mav, KEY, 1, sign_outgoing=True)
    mav.signing.timestamp -= 120 * signing.TICKS_PER_S  # a stock tick counter, 2 minutes behind
    mav.signing = signing.WallClockSigning(mav.signing, clock=lambda: clock[0])
    stamps = []
    for i in range(5):
        frame = pack(mav, common.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
        clock[0] += 0.0 if i < 2 else 1.0
    wall = signing.wall_ticks(base)
    assert stamps[:3] == [wall, wall + 1, wall + 2]  # never behind the wall clock, +1 per message
    assert stamps[3] == wall + signing.TICKS_PER_S and stamps[4] == wall + 2 * signing.TICKS_PER_S


def test_the_guard_reads_the_signing_clock_once_per_datagram_and_still_checks_every_frame():
    """A sample's three signed frames in one datagram: the guard reads its WallClockSigning clock
    once (begin_batch) instead of twice per frame in pymavlink's check_signature; all three are
    accepted, a frame with a damaged signature among them is still refused, and a replay of the
    datagram is refused frame by frame."""
    from pymavlink.dialects.v20 import common

    g = G.InboundGuard(G.CONTROLLER, G.AllowList.parse("1:200"), signing_key=KEY, log=lambda text: None)
    ws = g.parser.signing
    assert isinstance(ws, signing.WallClockSigning)
    reads = []
    real = ws._clock
    ws._clock = lambda: reads.append(1) or real()
    tx = packer(1, 200, KEY)
    frames = [pack(tx, common.MAVLink_attitude_message(5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
              pack(tx, common.MAVLink_local_position_ned_message(5, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)),
              pack(tx, common.MAVLink_hil_sensor_message(5000, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 1000, 0, 0, 20, 7, 0))]
    datagram = b"".join(frames)
    assert [m.get_type() for m in g.feed(datagram, 1.0)] == ["ATTITUDE", "LOCAL_POSITION_NED", "HIL_SENSOR"]
    assert len(reads) == 1 and not ws._batch
    assert ws.goodsig_count == 3
    assert g.feed(datagram, 1.0) == [] and g.counters.dropped[G.REPLAYED_SIGNATURE] == 3
    later = [pack(tx, common.MAVLink_attitude_message(6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
             bytearray(pack(tx, common.MAVLink_local_position_ned_message(6, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)))]
    later[1][-1] ^= 0xFF  # its signature damaged
    reads.clear()
    assert [m.get_type() for m in g.feed(bytes(later[0]) + bytes(later[1]), 2.0)] == ["ATTITUDE"]
    assert g.counters.dropped[G.BAD_SIGNATURE] == 1 and len(reads) == 1


def test_a_controller_joining_2_minutes_after_its_simulator_flies(tmp_path, monkeypatch):
    """The simulator (udpout) sends sample 0 towards a port where no controller listens yet; its
    signing tick counter starts 120 s behind the wall clock, as stock pymavlink's is after two
    minutes at 5 000 messages/s (it falls 0.95 s behind every second).  Then the controller starts.
    Stock, it refuses that stream as more than a minute old, never answers, and the simulator
    gives up (exit 3); with signing at max(next tick, wall clock) the late controller flies."""
    key_file = _key_file(tmp_path)
    port = free_udp_port()
    files = {k: tmp_path / k for k in ("sim.json", "ctl.json", "sim.log", "ctl.log")}
    monkeypatch.setenv(signing.START_BEHIND_ENV, "120")  # the simulator only
    sim = spawn(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "realistic",
                 "--duration", "0.5", "--signing-key", str(key_file), "--json", str(files["sim.json"]),
                 "--start-timeout", "60"], files["sim.log"])
    monkeypatch.delenv(signing.START_BEHIND_ENV)
    ctl = None
    try:
        wait_until(lambda: "signing on" in files["sim.log"].read_text(), 60, "the simulator signing and sending")
        ctl = spawn(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "realistic",
                     "--rate", "1000", "--signing-key", str(key_file), "--json", str(files["ctl.json"]),
                     "--max-runtime", "90"], files["ctl.log"])
        sim_rc = sim.wait(timeout=120)
        ctl_rc = stop(ctl)
    finally:
        _kill_all(sim, ctl)
    assert sim_rc == 0, files["sim.log"].read_text()
    assert ctl_rc == 0, files["ctl.log"].read_text()
    s, c = json.loads(files["sim.json"].read_text()), json.loads(files["ctl.json"].read_text())
    assert s["status"] == "completed" and s["steps"] == 500
    assert c["link"]["signing"]["good_signatures"] >= 500 * 3
    # only sample-0 datagrams that reached the port before the controller's signing was set up may be refused
    assert c["link"]["dropped_total"] == c["link"]["dropped"]["replayed_signature"] <= 10


def test_a_replay_of_300_captured_datagrams_into_a_restarted_controller_is_refused(tmp_path):
    """Fly signed through a relay that captures the simulator's first 300 datagrams; restart the
    controller (a new process: an empty stream table) and replay those 300 into it.  Every frame
    of them is replayed_signature (signed before the process started), while freshly signed samples between
    the bursts are answered."""
    from pymavlink.dialects.v20 import common

    key_file = _key_file(tmp_path)
    key = signing.load_key(key_file)
    port = free_udp_port()
    captured: list[bytes] = []

    def hook(direction, data, relay):
        if direction == "forward" and len(captured) < 300:
            captured.append(data)
        return [data]

    relay = Relay(port, hook)
    files = {k: tmp_path / k for k in ("ctl1.json", "ctl2.json", "sim.log", "ctl1.log", "ctl2.log")}
    controller = ["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "realistic",
                  "--rate", "1000", "--signing-key", str(key_file), "--max-runtime", "90"]
    ctl1 = spawn_ready([*controller, "--json", str(files["ctl1.json"])], files["ctl1.log"])
    sim = ctl2 = None
    try:
        sim = spawn(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{relay.port}", "--scenario", "realistic",
                     "--duration", "0.3", "--signing-key", str(key_file), "--reply-timeout", "10"], files["sim.log"])
        assert sim.wait(timeout=120) == 0, files["sim.log"].read_text()
        assert stop(ctl1) == 0
        relay.close()
        assert len(captured) == 300
        first = json.loads(files["ctl1.json"].read_text())["link"]
        assert first["dropped_total"] == 0 and first["accepted"] >= 300  # they were genuine the first time

        ctl2 = spawn_ready([*controller, "--json", str(files["ctl2.json"])], files["ctl2.log"])
        from mavdob.config import load_scenario
        from sim_bridge.bridge import SimBridge

        bridge = SimBridge(None, load_scenario("realistic"), seed=1)
        tx = packer(1, 200, key, link_id=signing.SIMULATOR_LINK_ID)  # a restarted simulator, signing afresh
        tx.signing = signing.WallClockSigning(tx.signing)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", 0))
            attacker.settimeout(60)

            rx = parser(key)

            def fresh_sample_answered(k: int) -> None:
                attacker.sendto(pack(tx, bridge.sample_messages(k, bridge.sim.measure())[-1]), ("127.0.0.1", port))
                while True:  # its answer (not the HEARTBEAT beside it): everything sent before it has been read
                    data, _ = attacker.recvfrom(65535)
                    if any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == bridge.time_usec(k)
                           for m in parse_all(rx, data)):
                        return

            fresh_sample_answered(0)  # the controller is up and reading
            for burst in range(6):  # in bursts, within the socket's receive buffer
                for data in captured[50 * burst:50 * (burst + 1)]:
                    attacker.sendto(data, ("127.0.0.1", port))
                fresh_sample_answered(burst + 1)
        assert stop(ctl2) == 0
    finally:
        _kill_all(ctl1, sim, ctl2)
        relay.close()
    second = json.loads(files["ctl2.json"].read_text())["link"]
    # every frame of the 300 datagrams (a sample's messages travel in one datagram) is refused
    frames = sum(len(parse_all(parser(), data)) for data in captured)
    assert frames >= 3 * 300
    assert second["dropped"]["replayed_signature"] == frames, second["dropped"]
    assert second["dropped_total"] == frames and second["accepted"] == 7  # the 7 fresh samples
