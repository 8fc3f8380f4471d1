"""The link test harness: the controller node and the simulator bridge in a thread, each on its own
real pymavlink socket (``connection.open_link``) with its own ``Receiver`` + ``InboundGuard`` (exactly
the code the two processes run); a fault relay; frames built by pymavlink's packer; spawning the real
processes and waiting for their readiness.  Used by tests/test_guard*.py, test_signing.py,
test_failsafe.py, test_datagrams.py and the other link tests."""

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

REPO = Path(__file__).resolve().parents[1]
WAIT_S = 5.0  # any single expected answer; loopback takes microseconds, a loaded machine a little more


# --------------------------------------------------------------------------------------------
# Helpers (shared with test_signing.py and test_failsafe.py)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def packer(system: int, component: int, key: bytes | None = None, link_id: int = 7):
    """A pymavlink MAVLink 2 packer with the given ids, signing with ``key`` if given."""
    mav = common.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        enable_on_parser(mav, key, link_id, sign_outgoing=True)
    return mav


def pack(mav, msg, mavlink1: bool = False) -> bytes:
    data = msg.pack(mav, force_mavlink1=mavlink1)
    mav.seq = (mav.seq + 1) % 256
    return bytes(data)


def parser(key: bytes | None = None):
    mav = common.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:
        enable_on_parser(mav, key)
    return mav


def parse_all(mav, data: bytes) -> list:
    out = []
    m = mav.parse_char(data)
    while m is not None:
        out.append(m)
        m = mav.parse_char(b"")
    return out


def wait_until(predicate, timeout_s: float = WAIT_S, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


class ControllerHarness:
    """A ControllerNode running in a thread on a real udpin socket; the test is its simulator."""

    def __init__(self, key: bytes | None = None, allow: str = "1:200", scenario: str = "realistic",
                 rate_hz: float | None = 1000.0, failsafe: FailsafeParams = FailsafeParams(), sender_key: bytes | None = "same",
                 **node_options):
        self.port = free_udp_port()
        self.logs: list[str] = []
        self.scenario = load_scenario(scenario)
        self.conn = open_link(f"udpin:127.0.0.1:{self.port}", 1, 1)
        guard = link_setup(key, self.conn, parse_allow(allow), CONTROLLER, CONTROLLER_LINK_ID, self.logs.append)
        self.node = ControllerNode(self.conn, self.scenario, "proposed", rate_hz=rate_hz, log=self.logs.append,
                                   guard=guard, failsafe=failsafe, **node_options)
        self.guard = guard
        self.sim = SimBridge(None, self.scenario, seed=1)  # only to build genuine sample bundles
        self.tx = packer(1, 200, key if sender_key == "same" else sender_key, link_id=SIMULATOR_LINK_ID)
        self.rx = parser(key)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.replies: list = []
        self.thread = threading.Thread(target=self.node.run, kwargs={"max_runtime_s": 120, "link_timeout_s": 120},
                                       daemon=True)
        self.thread.start()

    # -- sending
    def send(self, *datagrams: bytes) -> None:
        for d in datagrams:
            self.sock.sendto(d, ("127.0.0.1", self.port))

    def t(self, k: int) -> int:
        return self.sim.time_usec(k)

    def bundle_msgs(self, k: int) -> list:
        return self.sim.sample_messages(k, self.sim.sim.measure())

    def bundle(self, k: int, mav=None) -> list[bytes]:
        return [pack(mav or self.tx, m) for m in self.bundle_msgs(k)]

    def sensor(self, k: int, **fields) -> bytes:
        """The HIL_SENSOR of sample k, with ``fields`` replaced."""
        msg = self.bundle_msgs(k)[-1]
        for name, value in fields.items():
            setattr(msg, name, value)
        return pack(self.tx, msg)

    # -- receiving
    def collect(self, timeout_s: float = 0.05) -> list:
        """Replies (HIL_ACTUATOR_CONTROLS) that arrive within timeout_s."""
        got = []
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            r, _, _ = select.select([self.sock], [], [], left)
            if not r:
                break
            data, _ = self.sock.recvfrom(65535)
            for m in parse_all(self.rx, data):
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    got.append(m)
        self.replies += got
        return got

    def answer_to(self, t_usec: int, timeout_s: float = WAIT_S):
        """Wait for the reply echoing t_usec (returns as soon as it is there)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no HIL_ACTUATOR_CONTROLS for time_usec={t_usec}; log: {self.logs[-5:]}")
            r, _, _ = select.select([self.sock], [], [], left)
            if not r:
                continue
            data, _ = self.sock.recvfrom(65535)
            found = None
            for m in parse_all(self.rx, data):
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    self.replies.append(m)
                    if m.time_usec == t_usec:
                        found = m
            if found is not None:
                return found

    def step(self, k: int):
        """Send sample k's bundle and wait for its reply."""
        self.send(*self.bundle(k))
        return self.answer_to(self.t(k))

    def close(self) -> None:
        self.node.stop_requested = True
        self.thread.join(10)
        self.conn.close()
        self.sock.close()

    def dropped(self, reason: str) -> int:
        return self.guard.counters.dropped[reason]


class SimHarness:
    """A SimBridge running in a thread on a real udpout socket; the test is its controller."""

    def __init__(self, key: bytes | None = None, allow: str = "1:1", scenario: str = "px4x", duration_s: float = 0.2,
                 sender: tuple[int, int] = (1, 1), sender_key: bytes | None = "same", **options):
        import dataclasses

        self.logs: list[str] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        port = self.sock.getsockname()[1]
        self.conn = open_link(f"udpout:127.0.0.1:{port}", 1, 200)
        guard = link_setup(key, self.conn, AllowList.parse(allow), SIMULATOR, SIMULATOR_LINK_ID, self.logs.append)
        self.guard = guard
        scen = dataclasses.replace(load_scenario(scenario), duration_s=duration_s)
        opts = dict(reply_timeout_s=10.0, resend_interval_s=0.0, start_timeout_s=20.0)
        opts.update(options)
        self.bridge = SimBridge(self.conn, scen, seed=1, options=BridgeOptions(**opts), log=self.logs.append, guard=guard)
        self.dt_us = self.bridge.dt_us
        self.vehicle = scen.nominal_vehicle()
        self.hover = np.full(4, scen.vehicle.hover_omega_rad_s())
        self.tx = packer(*sender, key if sender_key == "same" else sender_key, link_id=CONTROLLER_LINK_ID)
        self.rx = parser(key)
        self.sim_addr = None
        self.received: list = []
        self.code = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        self.code = self.bridge.run()

    def recv(self, timeout_s: float = WAIT_S, kind: str = "HIL_SENSOR"):
        """The next message of ``kind`` from the simulator."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if not r:
                continue
            data, addr = self.sock.recvfrom(65535)
            self.sim_addr = addr
            for m in parse_all(self.rx, data):
                self.received.append(m)
                if m.get_type() == kind:
                    return m
        raise AssertionError(f"no {kind} from the simulator; log: {self.logs[-5:]}")

    def send(self, *datagrams: bytes) -> None:
        for d in datagrams:
            self.sock.sendto(d, self.sim_addr)

    def answer(self, t_usec: int, omega=None, **fields) -> bytes:
        msg = codec.encode_actuator_controls(t_usec, self.hover if omega is None else omega, self.vehicle)
        for name, value in fields.items():
            setattr(msg, name, value)
        return pack(self.tx, msg)

    def fly(self, n: int) -> None:
        """Answer the next n samples correctly."""
        for _ in range(n):
            s = self.recv()
            self.send(self.answer(s.time_usec))

    def close(self) -> None:
        self.bridge.stop_requested = True
        self.thread.join(10)
        self.conn.close()
        self.sock.close()

    def dropped(self, reason: str) -> int:
        return self.guard.counters.dropped[reason]


class Relay:
    """A UDP relay in a thread: A (udpout side) -> listen port -> target port (udpin side) and back.
    ``hook(direction, data, relay)`` returns the datagrams to pass on ("forward" = to the target)."""

    def __init__(self, target_port: int, hook=None):
        self.listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.listen.bind(("127.0.0.1", 0))
        self.port = self.listen.getsockname()[1]
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.out.bind(("127.0.0.1", 0))
        self.target = ("127.0.0.1", target_port)
        self.hook = hook or (lambda direction, data, relay: [data])
        self.peer = None
        self.stop = False
        self.counts = {"forward": 0, "back": 0}
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop:
            r, _, _ = select.select([self.listen, self.out], [], [], 0.05)
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.listen:
                    self.peer = addr
                    direction = "forward"
                else:
                    direction = "back"
                self.counts[direction] += 1
                for d in self.hook(direction, data, self):
                    self.send(direction, d)

    def send(self, direction: str, data: bytes) -> None:
        if direction == "forward":
            self.out.sendto(data, self.target)
        elif self.peer is not None:
            self.listen.sendto(data, self.peer)

    def close(self):
        self.stop = True
        self.thread.join(5)
        self.listen.close()
        self.out.close()


def spawn(args: list[str], log: Path, cwd: Path | None = None) -> subprocess.Popen:
    fh = open(log, "wb")
    try:
        # PYTHONPATH: this tree's code also when the process runs in another directory (cwd)
        path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
        return subprocess.Popen([sys.executable, *args], stdout=fh, stderr=subprocess.STDOUT, cwd=cwd or REPO,
                                env=dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=path))
    finally:
        fh.close()


def spawn_ready(args: list[str], log: Path, cwd: Path | None = None) -> subprocess.Popen:
    """``spawn`` with ``--ready-file`` (beside the log), returning once the process says it is ready:
    its kernels loaded and its socket open.  No fixed wait: only a hang reaches readiness's overall
    timeout (mavdob.link.readiness.READY_TIMEOUT_S), and then the process is killed."""
    ready = log.with_name(log.name + ".ready")
    ready.unlink(missing_ok=True)
    proc = spawn([*args, "--ready-file", str(ready)], log, cwd=cwd)
    try:
        wait_ready(ready, proc, log=log)
    except RuntimeError as exc:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        raise AssertionError(str(exc)) from None
    return proc


def stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
        raise


def open_files(pid: int) -> set[str]:
    """What the process's descriptors point at, sockets and pipes by kind only."""
    out = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        out.add(target.split(":")[0] if target.startswith(("socket:", "pipe:", "anon_inode:")) else target)
    return out


# Frames damaged on purpose (the guard tests of both processes)


def _flip(data: bytes, index: int) -> bytes:
    b = bytearray(data)
    b[index] ^= 0x55
    return bytes(b)


def _unknown_msgid(h) -> list[bytes]:
    # SENSOR_OFFSETS (150) is ardupilotmega's, not common's: a well-formed MAVLink 2 frame of an id we do not know
    m = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=200)
    return [bytes(ardupilotmega.MAVLink_sensor_offsets_message(1, 2, 3, 0.1, 5, 6, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0).pack(m))]


def _garbage(h) -> list[bytes]:
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, size=200, dtype=np.uint8)
    data[(data == 0xFD) | (data == 0xFE)] = 0x00  # no frame marker anywhere: pure garbage
    return [data.tobytes()]
