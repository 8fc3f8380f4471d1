"""Fuzzing the receiving code of both processes: generated and mutated MAVLink frames.

Each input goes where a datagram goes in the process: ``InboundGuard.feed`` (pymavlink parses,
the guard checks) and then the process's own ``handle`` for every message the guard accepts:
``ControllerNode.handle`` for the controller, ``SimBridge.handle`` for the simulator.  A crash is
an exception out of either, or a ``guard_error`` count (an exception the guard caught inside).

Inputs, each drawn from the seeded Generator passed in:
  random     random bytes of random length;
  mutated    a genuine frame of the peer (packed by pymavlink with the peer's ids) with bytes
             flipped, replaced, inserted, deleted, truncated or spliced with another frame;
  fields     a message of a type the process takes, with every field drawn from edge values
             (NaN, +-Inf, 1e30, 0, the type's limits) or random ones, packed by pymavlink with a
             valid CRC: what reaches the value and time checks;
  sequences  one sample as the peer sends it (controller: ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR;
             simulator: an HIL_ACTUATOR_CONTROLS answering the latest sample), each frame left
             intact, field-fuzzed or mutated at random: what reaches the control step itself.
"""

from __future__ import annotations

import math
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
import numpy as np

from mavdob.link import codec
D = codec.DIALECT
EDGE_FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, -0.0, 1e-30, 3.4e38)
KINDS = ("random", "mutated", "fields", "sequences")
# What each process takes from its peer (the frames worth mutating).
PEER_TYPES = {
    "controller": ("HIL_SENSOR", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "HEARTBEAT", "COMMAND_ACK", "HIL_GPS"),
    "simulator": ("HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "COMMAND_LONG"),
}
TARGETS = tuple(PEER_TYPES)


@dataclass
class FuzzReport:
    """What one fuzz run tried and what happened to it."""

    target: str
    inputs: int = 0
    by_kind: Counter = field(default_factory=Counter)
    accepted_messages: int = 0
    dropped: Counter = field(default_factory=Counter)
    crashes: list[tuple[str, str]] = field(default_factory=list)  # (hex of the input, the exception)
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return {
            "target": self.target, "inputs": self.inputs, "by_kind": dict(self.by_kind),
            "accepted_messages": self.accepted_messages, "dropped": dict(sorted(self.dropped.items())),
            "crashes": len(self.crashes), "crash_inputs": self.crashes[:10], "seconds": self.seconds,
        }


def _random_value(ftype: str, rng: np.random.Generator):
    if ftype in ("float", "double"):
        if rng.random() < 0.5:
            return float(EDGE_FLOATS[rng.integers(len(EDGE_FLOATS))])
        return float(rng.normal(0.0, 10.0 ** rng.integers(-3, 6)))
    if ftype == "char":
        return bytes(rng.integers(0, 256, size=1, dtype=np.uint8))
    bits = {"int8_t": 8, "uint8_t": 8, "int16_t": 16, "uint16_t": 16, "int32_t": 32, "uint32_t": 32,
            "int64_t": 64, "uint64_t": 64}[ftype]
    signed = not ftype.startswith("u")
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    choice = rng.random()
    if choice < 0.3:
        return int(lo if choice < 0.15 else hi)
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if bits < 64 or signed else np.uint64))


def random_message(msg_type: str, rng: np.random.Generator):
    """A message of ``msg_type`` with every field drawn by ``_random_value``."""
    cls = getattr(D, f"MAVLink_{msg_type.lower()}_message")
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths is in wire order
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        length = lengths[name]
        if length and ftype == "char":
            args.append(bytes(rng.integers(32, 127, size=int(rng.integers(0, length + 1)), dtype=np.uint8)))
        elif length:
            args.append([_random_value(ftype, rng) for _ in range(length)])
        else:
            args.append(_random_value(ftype, rng))
    return cls(*args)


class FrameFactory:
    """Packs frames as the peer would: pymavlink MAVLink 2 with the peer's system/component ids."""

    def __init__(self, target: str):
        from sim_bridge.bridge import SIM_COMPONENT_ID, SIM_SYSTEM_ID

        from mavdob.link.node import CONTROLLER_COMPONENT_ID, CONTROLLER_SYSTEM_ID

        ids = (SIM_SYSTEM_ID, SIM_COMPONENT_ID) if target == "controller" else (CONTROLLER_SYSTEM_ID, CONTROLLER_COMPONENT_ID)
        self.mav = D.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        self.stranger = D.MAVLink(None, srcSystem=42, srcComponent=ids[1])  # not on the allow-list
        self.types = PEER_TYPES[target]
        self.time_usec = 1

    def pack(self, msg, rng: np.random.Generator | None = None) -> bytes:
        """Packed as the peer would; with ``rng``, one in ten as MAVLink 1 and one in ten from a stranger."""
        u = 1.0 if rng is None else rng.random()
        mav = self.stranger if u < 0.1 else self.mav
        try:
            data = bytes(msg.pack(mav, force_mavlink1=0.1 <= u < 0.2))
        except (struct.error, OverflowError, ValueError, TypeError):
            return b""  # a field value pymavlink itself cannot pack: not an input a peer can send
        mav.seq = (mav.seq + 1) % 256
        return data

    def genuine(self, rng: np.random.Generator) -> bytes:
        """A plausible frame of the peer, with a time stamp that moves on like a live link's."""
        self.time_usec += 1000
        kind = self.types[rng.integers(len(self.types))]
        t = self.time_usec
        if kind == "HIL_SENSOR":
            msg = D.MAVLink_hil_sensor_message(t, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 15.0, 0x1FFF, 0)
        elif kind == "ATTITUDE":
            msg = D.MAVLink_attitude_message(t // 1000, 0.01, -0.02, 0.1, 0.0, 0.0, 0.0)
        elif kind == "LOCAL_POSITION_NED":
            msg = D.MAVLink_local_position_ned_message(t // 1000, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
        elif kind == "HIL_ACTUATOR_CONTROLS":
            msg = D.MAVLink_hil_actuator_controls_message(t, [0.03] * 4 + [0.0] * 12, 128, 1)
        elif kind == "COMMAND_LONG":
            msg = D.MAVLink_command_long_message(1, 200, D.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 4000, 0, 0, 0, 0, 0)
        else:
            msg = random_message(kind, rng)
        return self.pack(msg)

    def field_fuzzed(self, rng: np.random.Generator) -> bytes:
        return self.pack(random_message(self.types[rng.integers(len(self.types))], rng), rng)

    def sample(self, rng: np.random.Generator) -> list[bytes]:
        """The frames of one sample, in the order the peer sends them."""
        self.time_usec += 1000
        t = self.time_usec
        if "HIL_SENSOR" in self.types:
            msgs = [
                D.MAVLink_attitude_message(t // 1000, *rng.normal(0.0, 0.05, 6)),
                D.MAVLink_local_position_ned_message(t // 1000, *rng.normal(0.0, 0.05, 2), -1.0, *rng.normal(0.0, 0.05, 3)),
                D.MAVLink_hil_sensor_message(t, *rng.normal(0.0, 0.3, 2), -9.8, *rng.normal(0.0, 0.05, 3),
                                             0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 15.0, 0x1FFF, 0),
            ]
        else:
            msgs = [D.MAVLink_hil_actuator_controls_message(t, list(rng.uniform(0.0, 0.1, 4)) + [0.0] * 12, 128, 1)]
        return [self.pack(m) for m in msgs]


def mutate(data: bytes, other: bytes, rng: np.random.Generator) -> bytes:
    """One to four random edits of a frame."""
    buf = bytearray(data)
    for _ in range(int(rng.integers(1, 5))):
        op = int(rng.integers(6))
        i = int(rng.integers(0, len(buf) + 1)) if buf else 0
        if op == 0 and buf:  # flip a bit
            j = min(i, len(buf) - 1)
            buf[j] ^= 1 << int(rng.integers(8))
        elif op == 1 and buf:  # replace a byte
            buf[min(i, len(buf) - 1)] = int(rng.integers(256))
        elif op == 2:  # insert bytes
            buf[i:i] = bytes(rng.integers(0, 256, size=int(rng.integers(1, 8)), dtype=np.uint8))
        elif op == 3 and buf:  # delete bytes
            del buf[i : i + int(rng.integers(1, 8))]
        elif op == 4:  # truncate
            del buf[i:]
        else:  # splice with another frame
            buf = buf[:i] + bytearray(other[int(rng.integers(0, len(other) + 1)) :])
    return bytes(buf)


def generate(factory: FrameFactory, kind: str, rng: np.random.Generator) -> bytes | list[bytes]:
    """One input: a datagram, or for ``sequences`` the list of a sample's datagrams."""
    if kind == "random":
        return bytes(rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8))
    if kind == "mutated":
        return mutate(factory.genuine(rng), factory.genuine(rng), rng)
    if kind == "fields":
        return factory.field_fuzzed(rng)
    parts = []
    for frame in factory.sample(rng):
        u = rng.random()
        parts.append(frame if u < 0.8 else factory.field_fuzzed(rng) if u < 0.9 else mutate(frame, frame, rng))
    return parts  # one datagram per frame, as the peer sends a sample (the guard drops multi-frame datagrams)


class Harness:
    """The receiving code of one process without a socket: guard + handler, as the process runs them."""

    def __init__(self, target: str, scenario=None, observer: str = "proposed"):
        from mavdob.config import load_scenario

        if target not in TARGETS:
            raise ValueError(f"unknown fuzz target {target!r} (allowed: {', '.join(TARGETS)})")
        scenario = scenario or load_scenario("paper")
        self.target = target
        quiet = lambda text: None  # noqa: E731
        if target == "controller":
            from mavdob.link.node import ControllerNode
            from mavdob.captures.replay import CapturedLink

            self.process = ControllerNode(CapturedLink(), scenario, observer, rate_hz=scenario.control_rate_hz, log=quiet)
        else:
            from sim_bridge.bridge import SIM_COMPONENT_ID, SIM_SYSTEM_ID, SimBridge

            from mavdob.captures.replay import CapturedLink

            self.process = SimBridge(CapturedLink(SIM_SYSTEM_ID, SIM_COMPONENT_ID), scenario, seed=1, log=quiet)
            # No sample is ever sent here, so every reply would stop at unexpected_reply: treat every
            # time as sent, so that actuator replies reach the handler and get fuzzed too.
            self.process.guard.reply_expected = lambda time_usec: True
        self.guard = self.process.guard
        self.guard.log = quiet

    def feed(self, data: bytes | list[bytes], now_s: float | None = None) -> int:
        """One datagram (or a list of them, in order) through the guard and the handler; returns how
        many messages were accepted.  Raises whatever the handler raises (a crash)."""
        accepted = 0
        for datagram in [data] if isinstance(data, (bytes, bytearray)) else data:
            msgs = self.guard.feed(datagram, time.monotonic() if now_s is None else now_s, datagram=True)
            for msg in msgs:
                self.process.handle(msg)
            accepted += len(msgs)
        return accepted


def run_fuzz(target: str, count: int, rng: np.random.Generator, kinds=KINDS) -> FuzzReport:
    """Feed ``count`` generated inputs to one process's receiving code."""
    harness = Harness(target)
    factory = FrameFactory(target)
    report = FuzzReport(target)
    start = time.perf_counter()
    for _ in range(count):
        kind = kinds[int(rng.integers(len(kinds)))]
        data = generate(factory, kind, rng)
        report.inputs += 1
        report.by_kind[kind] += 1
        try:
            report.accepted_messages += harness.feed(data)
        except Exception as exc:  # noqa: BLE001 - a crash is what we are looking for
            raw = data if isinstance(data, (bytes, bytearray)) else b"".join(data)
            report.crashes.append((raw.hex(), f"{type(exc).__name__}: {exc}"))
    report.dropped = Counter(harness.guard.counters.dropped)
    if report.dropped.get("guard_error"):
        report.crashes.append(("", f"guard_error x{report.dropped['guard_error']} (caught inside the guard)"))
    report.seconds = time.perf_counter() - start
    return report


def format_report(report: FuzzReport) -> str:
    lines = [
        f"fuzz {report.target}: {report.inputs} inputs ({', '.join(f'{k} {v}' for k, v in sorted(report.by_kind.items()))})"
        f" in {report.seconds:.1f} s; {report.accepted_messages} messages accepted; crashes: {len(report.crashes)}",
        "  dropped by reason: " + (", ".join(f"{k} {v}" for k, v in sorted(report.dropped.items())) or "none"),
    ]
    for data, err in report.crashes[:5]:
        lines.append(f"  CRASH {err}  input {data[:120]}{'...' if len(data) > 120 else ''}")
    return "\n".join(lines)


__all__ = ["FuzzReport", "FrameFactory", "Harness", "KINDS", "TARGETS", "format_report", "generate", "mutate",
           "random_message", "run_fuzz"]
