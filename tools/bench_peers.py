#!/usr/bin/env python
"""The other end of the link benchmarks, in a process of its own: ``python tools/bench_peers.py --peer ...``.

floor: the controller's role without a controller (pymavlink decode + one HIL_ACTUATOR_CONTROLS
per HIL_SENSOR); echo: a raw UDP echo (marker, or prebuilt MAVLink answers for the relay
calibration); probe: the relay calibration's paced client.  Also the messages of one step
(``StepMessages``), as the simulator and the controller build them.
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import sys
import time

import numpy as np

from benchlib import CTL_IDS, HOST, MSG_HIL_SENSOR, SIM_IDS, WARMUP_STEPS, D, codec, scenario_for, stats

# =============================================================================================
# the messages of one step, as the simulator and the controller build them


def fixed_sample(scenario_name: str):
    """A fixed Measurement (the scenario's first sample, with its noise), HIL_SENSOR extras with the
    values the bridge computes at the start altitude, the vehicle and its hover speeds."""
    from sim_bridge.simulator import Simulator

    sc = scenario_for(scenario_name, 1000.0)
    sim = Simulator(sc, np.random.default_rng(sc.seed))
    m = sim.measure()
    alt = codec.DEFAULT_HOME.alt_m + float(sim.state[2])
    p_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588  # ISA troposphere, as the bridge's
    extras = codec.SensorExtras(
        mag_frd_gauss=np.array([0.21, 0.016, 0.43]), abs_pressure_hpa=p_hpa, diff_pressure_hpa=0.0,
        pressure_alt_m=alt, temperature_c=15.0 - 6.5e-3 * alt, fields_updated=codec.HIL_SENSOR_ALL,
    )
    return m, extras, sc.vehicle, np.asarray(sim.omega_cmd, dtype=float).copy()


class StepMessages:
    """Builders of one step's messages: ``sensor(t)`` -> [ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR],
    ``answer(t)`` -> HIL_ACTUATOR_CONTROLS.  variant 'link': codec.encode_* per step, from the fixed
    Measurement; 'pymavlink': the pymavlink constructors from field values computed once by codec.encode_*."""

    def __init__(self, scenario_name: str, variant: str = "link"):
        self.variant = variant
        m, extras, vehicle, omega = fixed_sample(scenario_name)
        self.m, self.extras, self.vehicle, self.omega = m, extras, vehicle, omega
        att = codec.encode_attitude(1, m)
        lpn = codec.encode_local_position_ned(1, m)
        hs = codec.encode_hil_sensor(1, m, extras)
        act = codec.encode_actuator_controls(1, omega, vehicle)
        self._att = [getattr(att, f) for f in att.fieldnames][1:]
        self._lpn = [getattr(lpn, f) for f in lpn.fieldnames][1:]
        self._hs = [getattr(hs, f) for f in hs.fieldnames][1:]
        self._act = [getattr(act, f) for f in act.fieldnames][1:]

    def sensor(self, t: int) -> list:
        if self.variant == "link":
            m = self.m
            return [codec.encode_attitude(t, m), codec.encode_local_position_ned(t, m), codec.encode_hil_sensor(t, m, self.extras)]
        ms = (t // 1000) & 0xFFFFFFFF
        return [D.MAVLink_attitude_message(ms, *self._att), D.MAVLink_local_position_ned_message(ms, *self._lpn),
                D.MAVLink_hil_sensor_message(t, *self._hs)]

    def answer(self, t: int):
        if self.variant == "link":
            return codec.encode_actuator_controls(t, self.omega, self.vehicle)
        return D.MAVLink_hil_actuator_controls_message(t, *self._act)

    def wire_sizes(self) -> tuple[list[int], int]:
        mav = D.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
        return [len(msg.pack(mav)) for msg in self.sensor(1_000_001)], len(self.answer(1_000_001).pack(mav))


def mavutil_connection(connect: str, ids: tuple[int, int]):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(connect, source_system=ids[0], source_component=ids[1], dialect=codec.DIALECT_NAME)
    if conn.mav.__class__.__module__ != D.__name__:
        raise RuntimeError(f"pymavlink gave {conn.mav.__class__.__module__}, expected {D.__name__}")
    return conn


# =============================================================================================
# peers: the other end, in a process of its own (python tools/bench_link.py --peer ...)


def peer_floor(a) -> int:
    """Side B of the floor: the controller's role without a controller."""
    msgs = StepMessages(a.scenario, a.variant)
    conn = mavutil_connection(f"udpin:{HOST}:{a.port}", CTL_IDS)
    fd = conn.port.fileno()
    answered = 0
    while answered < a.steps:
        m = conn.recv_msg()
        if m is None:
            if not select.select([fd], [], [], a.idle_timeout)[0]:
                break
            continue
        if m.get_msgId() == MSG_HIL_SENSOR:
            conn.mav.send(msgs.answer(m.time_usec))
            answered += 1
    conn.close()
    return 0


def peer_echo(a) -> int:
    """Raw UDP echo.  mode 'marker': answer a datagram whose first byte is 1 with ``reply_len``
    bytes.  mode 'mavlink': answer a HIL_SENSOR (message id in the MAVLink 2 header) with the
    prebuilt HIL_ACTUATOR_CONTROLS of the same time_usec (relay calibration)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, a.port))
    s.settimeout(a.idle_timeout)
    reply = b"\x02" * a.reply_len
    replies = {}
    if a.mode == "mavlink":
        msgs = StepMessages(a.scenario, "pymavlink")
        mav = D.MAVLink(None, srcSystem=CTL_IDS[0], srcComponent=CTL_IDS[1])
        for k in range(a.rounds):
            t = 1 + k * a.dt_us
            replies[t.to_bytes(8, "little")] = msgs.answer(t).pack(mav)
    try:
        while True:
            data, addr = s.recvfrom(4096)
            if a.mode == "marker":
                if data[0] == 1:
                    s.sendto(reply, addr)
            elif len(data) >= 18 and data[0] == 0xFD and data[7] == MSG_HIL_SENSOR and data[8] == 0 and data[9] == 0:
                r = replies.get(bytes(data[10:18]))
                if r is not None:
                    s.sendto(r, addr)
    except socket.timeout:
        pass
    return 0


def peer_probe(a) -> int:
    """Relay calibration client: paced rounds of ATTITUDE + LOCAL_POSITION_NED + HIL_SENSOR bytes
    to ``--via`` (the relay) and then straight to ``--echo-port``, RTT per round; JSON on stdout."""
    msgs = StepMessages(a.scenario, "pymavlink")
    mav = D.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
    bundles = [[msg.pack(mav) for msg in msgs.sensor(1 + k * a.dt_us)] for k in range(a.rounds)]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    s.settimeout(1.0)
    out = {}
    half = a.rounds // 2
    for phase, dst, ks in (("relay", (HOST, a.via), range(0, half)), ("direct", (HOST, a.echo_port), range(half, a.rounds))):
        rtt, lost = [], 0
        dt = a.dt_us * 1e-6
        t_start = time.monotonic() + 0.05
        for i, k in enumerate(ks):
            slot = t_start + i * dt
            wait = slot - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            t0 = time.perf_counter_ns()
            for b in bundles[k]:
                s.sendto(b, dst)
            try:
                while True:
                    data = s.recv(4096)
                    if bytes(data[10:18]) == (1 + k * a.dt_us).to_bytes(8, "little"):
                        break
            except socket.timeout:
                lost += 1
                continue
            rtt.append(time.perf_counter_ns() - t0)
        out[phase] = {"rtt_us": stats(rtt[WARMUP_STEPS // 4:], 1e-3), "lost": lost}
    print(json.dumps(out))
    return 0


def peer_main(argv) -> int:
    ap = argparse.ArgumentParser(prog="bench_link.py --peer")
    ap.add_argument("--peer", choices=("floor", "echo", "probe"), required=True)
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--steps", type=int, default=0)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--variant", default="link")
    ap.add_argument("--idle-timeout", type=float, default=10.0)
    ap.add_argument("--mode", default="marker")
    ap.add_argument("--reply-len", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=0)
    ap.add_argument("--dt-us", type=int, default=1000)
    ap.add_argument("--via", type=int, default=0)
    ap.add_argument("--echo-port", type=int, default=0)
    a = ap.parse_args(argv)
    return {"floor": peer_floor, "echo": peer_echo, "probe": peer_probe}[a.peer](a)


if __name__ == "__main__":
    sys.exit(peer_main(sys.argv[1:]))
