"""mavdob.link.guard, the simulator's side and the real processes: the simulator bridge drops every
kind of bad answer and waits for a good one; the real ``mavdob controller`` and ``mavdob-sim``
count drops in --json and on stderr, and hostile messages open no file.  The harness is in
tests/link_harness.py.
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
from test_guard import CONTROLLER_CASES  # the real controller process gets every case the node gets

# --------------------------------------------------------------------------------------------
# The simulator, over UDP: one test per class of bad answer


@pytest.fixture
def simh():
    h = SimHarness()
    try:
        h.fly(1)  # sample 0 answered: the flight is on
        yield h
    finally:
        h.close()


def _sim_answer(h, t, **fields):
    return [h.answer(t, **fields)]


def _controls(value):
    c = [0.6] * 4 + [0.0] * 12
    c[1] = value
    return c


SIM_CASES = {
    "random_bytes": (lambda h, t: _garbage(None), G.GARBAGE, 1),
    "wrong_crc": (lambda h, t: [_flip(h.answer(t), 20)], G.BAD_CRC, 1),
    "truncated": (lambda h, t: [h.answer(t)[:15]], G.TRUNCATED, 1),
    "mavlink1": (lambda h, t: [pack(h.tx, codec.encode_actuator_controls(t, h.hover, h.vehicle), mavlink1=True)], G.MAVLINK1, 1),
    "unknown_msgid": (lambda h, t: _unknown_msgid(None), G.UNKNOWN_MSGID, 1),
    "wrong_sender": (lambda h, t: [pack(packer(9, 9), codec.encode_actuator_controls(t, h.hover, h.vehicle))], G.WRONG_SENDER, 1),
    "ftp_and_logs": (lambda h, t: [
        pack(h.tx, common.MAVLink_file_transfer_protocol_message(0, 1, 200, [0] * 251)),
        pack(h.tx, common.MAVLink_log_request_list_message(1, 200, 0, 0xFFFF)),
        pack(h.tx, common.MAVLink_log_request_data_message(1, 200, 0, 0, 90)),
    ], G.UNEXPECTED_TYPE, 3),
    "nan_control": (lambda h, t: _sim_answer(h, t, controls=_controls(float("nan"))), G.NOT_FINITE, 1),
    "inf_control": (lambda h, t: _sim_answer(h, t, controls=_controls(float("-inf"))), G.NOT_FINITE, 1),
    "control_1e30": (lambda h, t: _sim_answer(h, t, controls=_controls(1e30)), G.ABSURD_VALUE, 1),
    "control_below_minus_1": (lambda h, t: _sim_answer(h, t, controls=_controls(-1.5)), G.ABSURD_VALUE, 1),
    "reply_to_a_sample_never_sent": (lambda h, t: [h.answer(t + 10 * h.dt_us)], G.UNEXPECTED_REPLY, 1),
    "reply_to_no_sample_time": (lambda h, t: [h.answer(t + 1)], G.UNEXPECTED_REPLY, 1),
}


@pytest.mark.parametrize("case", list(SIM_CASES))
def test_simulator_drops_bad_answers_and_waits_for_a_good_one(simh, case):
    build, reason, n = SIM_CASES[case]
    s = simh.recv()  # sample 1, waiting for its answer
    before = dict(simh.guard.counters.dropped)
    simh.send(*build(simh, s.time_usec))
    time.sleep(0.05)
    assert simh.bridge.counters.steps == 1  # nothing bad advanced the flight (lockstep: sample 1 still open)
    simh.send(simh.answer(s.time_usec))
    nxt = simh.recv()  # the good answer did advance it
    assert nxt.time_usec == s.time_usec + simh.bridge.dt_us
    dropped = {r: simh.guard.counters.dropped[r] - before[r] for r in before}
    assert dropped[reason] == n, (dropped, simh.logs[-5:])
    assert sum(dropped.values()) == n, dropped
    applied = np.array(simh.bridge.rows["omega_applied"])
    assert np.all(np.isfinite(applied))


def test_simulator_refuses_commands_it_does_not_honour_and_says_so(simh):
    s = simh.recv()
    d = common
    simh.send(
        pack(simh.tx, d.MAVLink_command_long_message(1, 200, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 110.0, 0, 0, 0, 0, 0, 0)),
        pack(simh.tx, d.MAVLink_command_long_message(1, 200, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 424242.0, 0, 0, 0, 0, 0, 0)),
        pack(simh.tx, d.MAVLink_command_long_message(1, 200, d.MAV_CMD_REQUEST_MESSAGE, 0, 110.0, 0, 0, 0, 0, 0, 0)),
        pack(simh.tx, d.MAVLink_command_long_message(1, 200, d.MAV_CMD_LOGGING_START, 0, 0, 0, 0, 0, 0, 0, 0)),
        pack(simh.tx, d.MAVLink_command_long_message(1, 200, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(d.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), float("nan"), 0, 0, 0, 0, 0)),
        # an honoured one, for comparison
        pack(simh.tx, d.MAVLink_command_long_message(1, 200, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(d.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), 0, 0, 0, 0, 0, 0)),
    )
    acks = [simh.recv(kind="COMMAND_ACK") for _ in range(5)]
    results = [(a.command, a.result) for a in acks]
    assert results.count((d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAV_RESULT_DENIED)) == 2
    assert (d.MAV_CMD_REQUEST_MESSAGE, d.MAV_RESULT_DENIED) in results
    assert (d.MAV_CMD_LOGGING_START, d.MAV_RESULT_DENIED) in results
    assert (d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAV_RESULT_ACCEPTED) in results
    assert simh.dropped(G.REFUSED_COMMAND) == 4 and simh.dropped(G.NOT_FINITE) == 1
    simh.send(simh.answer(s.time_usec))
    simh.recv()


def test_simulator_takes_answers_only_from_the_address_it_was_told(simh):
    s = simh.recv()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
        intruder.bind(("127.0.0.1", 0))
        intruder.sendto(simh.answer(s.time_usec), simh.sim_addr)  # a perfect answer, from elsewhere
        time.sleep(0.05)
    assert simh.bridge.counters.steps == 1 and simh.dropped(G.WRONG_ADDRESS) == 1
    simh.send(simh.answer(s.time_usec))
    simh.recv()


# --------------------------------------------------------------------------------------------
# The real processes: counters on stderr and in --json, and no file opened by any message


def _fds_settled(pid: int) -> set[str]:
    return {f for f in open_files(pid) if not f.startswith("/proc/")}


def test_controller_process_counts_drops_in_json_and_on_stderr_and_opens_no_file(tmp_path):
    port = free_udp_port()
    log, js = tmp_path / "ctl.log", tmp_path / "ctl.json"
    work = tmp_path / "cwd"
    work.mkdir()
    proc = spawn_ready(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "realistic",
                        "--rate", "1000", "--json", str(js), "--status-every", "0.2", "--max-runtime", "60"], log, cwd=work)
    h = None
    try:
        h = _RemoteController(port)
        h.step(0)
        files_before = _fds_settled(proc.pid)
        sent = {}
        for name, (build, reason, n) in CONTROLLER_CASES.items():
            h.send(*build(h))
            sent[reason] = sent.get(reason, 0) + n
        h.step(2)
        h.send(*h.bundle(1))  # backwards
        h.step(3)
        time.sleep(0.5)  # a status line or two
        assert _fds_settled(proc.pid) == files_before
        assert list(work.iterdir()) == []  # FILE_TRANSFER_PROTOCOL, LOG_REQUEST_*: nothing written
    finally:
        rc = stop(proc)
        if h is not None:
            h.sock.close()
    assert rc == 0, log.read_text()
    summary = json.loads(js.read_text())
    dropped = summary["link"]["dropped"]
    sent[G.TIME_BACKWARDS] = 3
    for reason, n in sent.items():
        assert dropped[reason] == n, (reason, dropped)
    assert summary["link"]["dropped_total"] == sum(sent.values())
    assert summary["counters"]["core_updates"] == 3
    text = log.read_text()
    assert "status:" in text and "dropped (" in text and "bad_crc 1" in text and "Traceback" not in text
    assert text.strip().splitlines()[-1].startswith("mavdob controller: stopped")


class _RemoteController(ControllerHarness):
    """ControllerHarness's sending and receiving, against a controller in another process."""

    def __init__(self, port: int):
        self.port = port
        self.scenario = load_scenario("realistic")
        self.sim = SimBridge(None, self.scenario, seed=1)
        self.tx = packer(1, 200, link_id=SIMULATOR_LINK_ID)
        self.rx = parser()
        self.logs = []
        self.replies = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))


def test_simulator_process_counts_drops_in_json(tmp_path):
    log, js = tmp_path / "sim.log", tmp_path / "sim.json"
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    work = tmp_path / "cwd"
    work.mkdir()
    proc = spawn_ready(["-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "px4x",
                        "--duration", "0.02", "--json", str(js), "--reply-timeout", "10", "--resend-interval", "0",
                        "--status-every", "0.2"], log, cwd=work)
    h = SimHarness.__new__(SimHarness)  # its helpers, on our socket
    h.sock, h.rx, h.received, h.logs, h.sim_addr, h.dt_us = sock, parser(), [], [], None, 4000
    scen = load_scenario("px4x")
    h.vehicle, h.hover = scen.nominal_vehicle(), np.full(4, scen.vehicle.hover_omega_rad_s())
    h.tx = packer(1, 1, link_id=CONTROLLER_LINK_ID)
    try:
        s = h.recv(timeout_s=30)
        sent = {}
        for name, (build, reason, n) in SIM_CASES.items():
            h.send(*build(h, s.time_usec))
            sent[reason] = sent.get(reason, 0) + n
        h.send(pack(h.tx, common.MAVLink_command_long_message(1, 200, common.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 110.0, 0, 0, 0, 0, 0, 0)))
        sent[G.REFUSED_COMMAND] = 1
        assert h.recv(kind="COMMAND_ACK").result == common.MAV_RESULT_DENIED
        for _ in range(5):  # 0.02 s at 250 Hz
            h.send(h.answer(s.time_usec))
            if _ < 4:
                s = h.recv()
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
    assert rc == 0, log.read_text()
    summary = json.loads(js.read_text())
    assert summary["status"] == "completed" and summary["steps"] == 5
    for reason, n in sent.items():
        assert summary["link"]["dropped"][reason] == n, (reason, summary["link"]["dropped"])
    assert summary["link"]["dropped_total"] == sum(sent.values())
    assert list(work.iterdir()) == []
    text = log.read_text()
    assert "dropped (" in text and "Traceback" not in text
    assert f"{sum(sent.values())} dropped" in text.strip().splitlines()[-1]
