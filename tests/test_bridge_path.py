"""The simulator's lockstep step with its bookkeeping after the send (sim_bridge/bridge.py).

The bridge sends sample k before it records the step that led to it, records sample k's state,
and draws sample k + 1's noise (``Simulator.draw_noise``), all while the controller works.  These
tests fly a SimBridge on a real udpout socket, signed, with this test as its controller, and check
that nothing moved after the send was lost or changed: every sensor sample equals the one a
Simulator stepped in process with the same commands (same noise draws, in the same order), every
record row is there and right, the counters count every message, and the tlog holds the bytes of
every message sent and received.
"""

from __future__ import annotations

import dataclasses
import os
import select
import socket
import threading
import time

import numpy as np

from mavdob.captures.tlog import TlogWriter, record_connection
from mavdob.config import load_scenario
from mavdob.link import codec
from mavdob.link.connection import link_setup, open_link
from mavdob.link.guard import SIMULATOR, AllowList
from mavdob.link.signing import CONTROLLER_LINK_ID, SIMULATOR_LINK_ID, wall_ticks
from sim_bridge.bridge import BridgeOptions, SimBridge
from tests.link_harness import WAIT_S, pack, packer, parse_all, parser

SEED = 3
STEPS = 120


def _command(k: int, hover: float) -> np.ndarray:
    """A command that differs at every step and between rotors, so that a row recorded for the
    wrong step, or not at all, shows."""
    return hover * (1.0 + 0.02 * np.sin(0.3 * k + np.arange(4)))


def _fly(tmp_path, key: bytes):
    """A signed lockstep flight of STEPS samples; returns (bridge, the HIL_SENSORs received by
    sample, the answers sent by sample as bytes, every frame received, the tlog path)."""
    logs: list[str] = []
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    conn = open_link(f"udpout:127.0.0.1:{sock.getsockname()[1]}", 1, 200)
    guard = link_setup(key, conn, AllowList.parse("1:1"), SIMULATOR, SIMULATOR_LINK_ID, logs.append)
    scen = dataclasses.replace(load_scenario("paper"), duration_s=STEPS * 1e-3)
    bridge = SimBridge(conn, scen, seed=SEED, options=BridgeOptions(reply_timeout_s=10.0, resend_interval_s=0.0,
                                                                     start_timeout_s=20.0), log=logs.append, guard=guard)
    tlog = tmp_path / "sim.tlog"
    writer = TlogWriter(tlog)
    record_connection(conn, writer)
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", bridge.run()), daemon=True)
    tx, rx = packer(1, 1, key, link_id=CONTROLLER_LINK_ID), parser(key)
    hover = scen.vehicle.hover_omega_rad_s()
    sensors, answers, frames, datagrams, state_msgs = {}, {}, [], [], {}
    bridge.state_msgs = state_msgs  # ATTITUDE and LOCAL_POSITION_NED by (type, time_boot_ms), for the test
    thread.start()
    try:
        deadline = time.monotonic() + 60.0
        while len(answers) < STEPS and time.monotonic() < deadline:
            if not select.select([sock], [], [], WAIT_S)[0]:
                continue
            data, addr = sock.recvfrom(65535)
            datagrams.append((time.time(), [_signed_at(m) for m in parse_all(parser(key), data)]))
            for m in parse_all(rx, data):
                frames.append(bytes(m.get_msgbuf()))
                if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                    state_msgs[(m.get_type(), m.time_boot_ms)] = m
                if m.get_type() != "HIL_SENSOR":
                    continue
                k = (m.time_usec - 1) // bridge.dt_us
                sensors[k] = m
                answers[k] = pack(tx, codec.encode_actuator_controls(m.time_usec, _command(k, hover), scen.vehicle))
                sock.sendto(answers[k], addr)
        thread.join(30)
    finally:
        bridge.stop_requested = True
        thread.join(10)
        writer.close()
        conn.close()
        sock.close()
    assert result.get("code") == 0, logs[-5:]
    return bridge, sensors, answers, frames, tlog, datagrams


def _signed_at(msg) -> int:
    """A signed frame's timestamp (10 µs units since 2015): the 6 bytes after its link id."""
    return int.from_bytes(bytes(msg.get_msgbuf())[-12:-6], "little")


def test_samples_records_counters_and_tlog_survive_the_work_moved_after_the_send(tmp_path):
    key = os.urandom(32)
    bridge, sensors, answers, frames, tlog, _ = _fly(tmp_path, key)
    assert sorted(sensors) == list(range(STEPS))

    # The reference: the same simulator stepped in process, never drawing ahead, fed the
    # commands as the bridge decoded them off the wire (float32 controls).
    ref = SimBridge(None, bridge.scenario, seed=SEED)
    decoder = parser(key)
    rec = bridge.record_arrays()
    assert all(len(v) == STEPS for k, v in rec.items() if k not in ("dt_us", "seed", "setpoint_nwu"))
    for k in range(STEPS):
        state = ref.sim.state.copy()
        ref_msgs = ref.sample_messages(k, ref.sim.measure())
        want = ref_msgs[-1]
        got = sensors[k]
        for name in ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "abs_pressure"):
            assert np.float32(getattr(got, name)) == np.float32(getattr(want, name)), (k, name)
        # the ATTITUDE and LOCAL_POSITION_NED objects run fills again every sample carry this sample's values
        for want in ref_msgs[:-1]:
            if want.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                got = bridge.state_msgs[(want.get_type(), want.time_boot_ms)]
                assert [np.float32(getattr(got, f)) for f in want.get_fieldnames()] == \
                    [np.float32(getattr(want, f)) for f in want.get_fieldnames()], (k, want.get_type())
        np.testing.assert_array_equal(rec["pos_nwu"][k], state[0:3])
        np.testing.assert_array_equal(rec["euler_nwu"][k], state[6:9])
        (answer,) = parse_all(decoder, answers[k])
        ref.sim.step(codec.decode_actuator_controls(answer, ref.vehicle).omega_rad_s)
        np.testing.assert_array_equal(rec["omega_applied"][k], ref.sim.omega_cmd)  # the row of its own step
    np.testing.assert_array_equal(rec["cmd_t_usec"], rec["t_usec"])  # each step flew its own answer
    assert rec["armed"].all() and not rec["idle"].any()

    c = bridge.counters
    assert c.steps == STEPS and c.replies == STEPS and c.stale_replies == 0 and c.timeouts == 0
    assert c.sent["HIL_SENSOR"] == STEPS and c.received["HIL_ACTUATOR_CONTROLS"] == STEPS
    assert sum(c.sent.values()) == len(frames)  # every message counted once, as it went out
    data = tlog.read_bytes()
    assert all(f in data for f in frames), "a message sent is missing from the tlog"
    assert all(a in data for a in answers.values()), "an answer received is missing from the tlog"


def test_a_samples_frames_are_signed_with_one_clock_reading_and_never_behind_the_wall_clock(tmp_path):
    """The frames of one datagram take the wall clock once (signing.WallClockSigning.begin_batch):
    consecutive ticks.  Each datagram is signed after the test received the one before (lockstep),
    so its first tick is no older than the wall clock then, and no later than its own arrival."""
    _, _, _, _, _, datagrams = _fly(tmp_path, os.urandom(32))
    assert len(datagrams) >= STEPS
    previous_arrival = None
    for arrival, stamps in datagrams:
        assert len(stamps) >= 3 and stamps == list(range(stamps[0], stamps[0] + len(stamps)))
        assert stamps[0] <= wall_ticks(arrival)
        if previous_arrival is not None:
            assert stamps[0] >= wall_ticks(previous_arrival)
        previous_arrival = arrival
