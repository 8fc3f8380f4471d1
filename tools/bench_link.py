#!/usr/bin/env python
"""Speed and latency of the two-process MAVLink link (``mavdob controller`` + ``mavdob-sim`` over UDP).

Not a test: a script that starts the two processes on loopback, prints tables with a PASS/FAIL line
per target, and optionally writes JSON.  Pick one part or both.

  python tools/bench_link.py --lockstep                                   # 10 s of sim time, 3 repeats
  python tools/bench_link.py --lockstep --duration 10 --repeats 3 --affinity none,same,split --profile \
      --json out/link_lockstep.json
  python tools/bench_link.py --realtime --duration 60 --rate 1000,500 --json out/link_rt.json
  # 10 minutes at 1 kHz and nothing else (the default --realtime also runs each rate again without the
  # relay, and at --fallback-rate 500 if a target fails: up to 4x as long)
  python tools/bench_link.py --realtime --duration 600 --rate 1000 --fallback-rate 0 --no-direct-run

1. ``--lockstep``: steps per second of the lockstep loop at --rate (default 1000 Hz).
   Per repeat, interleaved so that a change of machine load hits every row alike:
   * in-process: ``mavdob.studies.experiment.run_inprocess`` (no link), steps / wall time;
   * two-process: ``python -m mavdob.commands.cli controller --connect udpin:127.0.0.1:P --rate R --json ..``
     and ``python -m sim_bridge.cli --connect udpout:127.0.0.1:P --clock lockstep --duration D
     --json ..``; steps/s is the sim's own ``steps_per_s`` (steps after the first answer over
     ``flight_time_s``);
   * floor: this process (side A, the simulator's role) and a peer process (side B, the
     controller's) over loopback UDP through pymavlink ``mavutil`` connections, no simulator and
     no controller.  Per step A builds ATTITUDE + LOCAL_POSITION_NED + HIL_SENSOR with
     ``codec.encode_*`` from a fixed Measurement (MAVLink 2, common dialect), sends them
     (``conn.mav.send``: pack + sendto, one datagram each, as the simulator does); B reads them
     with ``recv_msg`` (pymavlink decode), builds and sends one HIL_ACTUATOR_CONTROLS echoing
     time_usec (``codec.encode_actuator_controls``); A reads it with ``recv_msg``.  The variant
     "pymavlink only" builds the same messages with the pymavlink constructors from field values
     computed once (no numpy, no frame conversion per step);
   * codec: pymavlink build / pack / decode (``MAVLink.parse_char``) per message type, timeit,
     in this process;
   * bare UDP: raw sockets, no MAVLink, between this process and an echo peer: the same
     datagram sizes (3 out, 1 back) and a single datagram each way.
   Targets: two-process lockstep >= 4x real time; floor / two-process <= 1.5.

2. ``--realtime``: the sim's ``--clock realtime`` at --rate for --duration wall seconds (default
   600), with a timing relay in this process between the two: the sim speaks to the relay, the
   relay to the controller.  The relay stamps ``time.monotonic_ns()`` when a HIL_SENSOR passes
   towards the controller and when the HIL_ACTUATOR_CONTROLS with the same time_usec passes
   back.  The difference is the sensor-to-actuator latency, as seen on the wire next to the
   simulator.  Datagrams are forwarded first, then classified: the message id from the MAVLink 2
   header, then (default ``--relay-parser pymavlink``) ``MAVLink.parse_buffer`` for time_usec of
   those two types only; ``--relay-parser header`` reads time_usec from the payload bytes instead.
   The relay is one extra hop per direction, so its own cost is measured first with a raw echo
   (``relay calibration``): round-trip time of a paced client to an echo process, direct and
   through the relay, and the latency the relay reports for an echo that does no work.
   The sim's ``missed_deadlines`` and ``late_commands`` come from its --json; each rate is then run
   again without the relay (``--no-direct-run`` skips it), for those counters alone.  Samples in the
   first --warmup seconds (default 0.5) are left out of the percentiles and shown separately.
   Targets: p99 < 1 ms, no missed deadline.  With several --rate values each is run in turn;
   with --fallback-rate (default 500) that rate is run too when a target fails at all the others.

Every measurement records the load average and the CPU used meanwhile by processes not ours
(``/proc/stat`` busy time minus this process's and its children's), on this 2-core shared machine.
``--affinity`` pins the processes (none, the default: as shipped; same: all on one CPU; split:
simulator side and controller side on a CPU each).  ``--profile`` adds one lockstep run with both
processes under cProfile (CPU time), to see where their time per step goes.
Only loopback (127.0.0.1) is used.  Subprocess logs and JSON go to --workdir (default: a new
directory under /tmp), which is kept.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: mavutil's dialect choice reads it
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import array  # noqa: E402
import dataclasses  # noqa: E402
import errno  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import select  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as D  # noqa: E402

from mavdob.link import codec  # noqa: E402

HOST = "127.0.0.1"
TARGET_X_REAL_TIME = 4.0
TARGET_FLOOR_RATIO = 1.5
TARGET_P99_MS = 1.0
MSG_HIL_SENSOR = D.MAVLINK_MSG_ID_HIL_SENSOR  # 107
MSG_HIL_ACTUATOR_CONTROLS = D.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS  # 93
SIM_IDS = (1, 200)  # the simulator's system/component ids (sim_bridge.bridge)
CTL_IDS = (1, 1)  # the controller's
PROFILE_TOP = 20  # --profile: rows of each process's cProfile, by tottime
PROFILE_FILTER = r"mavdob/|sim_bridge/|pymavlink|numpy|socket|select|numba|cpudispatcher"  # the flight, not the imports
# python -c PROFILE_WRAPPER OUT.prof MODULE ARGS...: run MODULE as __main__ under cProfile timed by CPU time
# (time.process_time), so that a process that waits for the other, or is preempted by it, is not charged for it.
PROFILE_WRAPPER = (
    "import cProfile, runpy, sys, time\n"
    "out, mod = sys.argv[1], sys.argv[2]\n"
    "sys.argv = [mod] + sys.argv[3:]\n"
    "p = cProfile.Profile(time.process_time)\n"
    "p.enable()\n"
    "try:\n"
    "    runpy.run_module(mod, run_name='__main__', alter_sys=True)\n"
    "except SystemExit:\n"
    "    pass\n"
    "finally:\n"
    "    p.disable()\n"
    "    p.dump_stats(out)\n"
)
WARMUP_STEPS = 200  # floor / raw UDP: rounds run before the clock starts


# =============================================================================================
# machine: load, CPU accounting, ports


def loadavg() -> list[float] | None:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def _proc_stat_busy_s() -> float | None:
    """Busy CPU seconds of the whole machine, all CPUs (user+nice+system+irq+softirq+steal)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()[1:]
    except OSError:
        return None
    v = [int(x) for x in fields]
    busy = v[0] + v[1] + v[2] + v[5] + v[6] + (v[7] if len(v) > 7 else 0)
    return busy / os.sysconf("SC_CLK_TCK")


def _rusage_s(who) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def _pid_cpu_s(pid: int) -> float | None:
    """utime + stime of a live (or zombie, not yet reaped) process, from /proc/PID/stat."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class CpuMeter:
    """Wall time, load average and CPU (in cores) of the machine, of us, and of everybody else,
    between construction and ``stop()``.

    Ours = this process + our children over the window: children that end within it count through
    RUSAGE_CHILDREN (their whole life), so those already running at the start (``track``) have
    what they had used by then taken off; those still running at the end count through /proc."""

    def __init__(self, track=()):
        self.load0 = loadavg()
        self.busy0 = _proc_stat_busy_s()
        self.track = [(p, _pid_cpu_s(p.pid)) for p in track if p.poll() is None]
        self.self0 = _rusage_s(resource.RUSAGE_SELF)
        self.children0 = _rusage_s(resource.RUSAGE_CHILDREN)
        self.t0 = time.monotonic()

    def stop(self) -> dict:
        wall = time.monotonic() - self.t0
        busy1 = _proc_stat_busy_s()
        live = 0.0
        for p, cpu0 in self.track:
            if cpu0 is None:
                continue
            if p.poll() is None:
                now = _pid_cpu_s(p.pid)
                live += (now - cpu0) if now is not None else 0.0
            else:
                live -= cpu0  # reaped within the window: RUSAGE_CHILDREN has its whole life
        own = (_rusage_s(resource.RUSAGE_SELF) - self.self0) + (_rusage_s(resource.RUSAGE_CHILDREN) - self.children0) + live
        out = {"wall_s": wall, "loadavg_start": self.load0, "loadavg_end": loadavg(), "own_cores": own / wall}
        if self.busy0 is not None and busy1 is not None and wall > 0:
            total = (busy1 - self.busy0) / wall
            out["machine_busy_cores"] = total
            out["others_cores"] = max(0.0, total - own / wall)
        return out


AFFINITY = {"mode": "none", "a": 0, "b": 0, "orig": None}
"""--affinity: none = the scheduler's choice (as shipped); same = every process of the benchmark on one CPU;
split = the simulator's side (simulator, this process: floor side A, raw client, relay) on one CPU and the
controller's side (controller, floor side B, echo peers) on another."""


def set_affinity_mode(mode: str) -> None:
    if not hasattr(os, "sched_setaffinity"):
        if mode != "none":
            raise SystemExit("--affinity same/split needs os.sched_setaffinity")
        return
    if AFFINITY["orig"] is None:
        AFFINITY["orig"] = os.sched_getaffinity(0)
    cpus = sorted(AFFINITY["orig"])
    AFFINITY.update(mode=mode, a=cpus[0], b=cpus[1] if len(cpus) > 1 else cpus[0])
    os.sched_setaffinity(0, AFFINITY["orig"] if mode == "none" else {AFFINITY["a"]})


def pin(proc: subprocess.Popen, side: str) -> None:
    """Pin our child to its side's CPU under --affinity same/split (side 'a': the simulator's, 'b': the controller's)."""
    mode = AFFINITY["mode"]
    if mode == "none":
        return
    try:
        os.sched_setaffinity(proc.pid, {AFFINITY["a"] if mode == "same" else AFFINITY[side]})
    except OSError:
        pass


def affinity_text(mode: str) -> str:
    if mode == "none":
        return "affinity: none (the scheduler's choice, as shipped)"
    if mode == "same":
        return f"affinity: same (every process on CPU {AFFINITY['a']})"
    return f"affinity: split (simulator side on CPU {AFFINITY['a']}, controller side on CPU {AFFINITY['b']})"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def udp_port_bound(port: int) -> bool:
    """Whether a UDP socket is bound to 127.0.0.1:``port`` (or 0.0.0.0), read from /proc/net/udp; where
    that does not exist, a bind without SO_REUSEADDR is tried (which could, for a moment, take the port)."""
    try:
        with open("/proc/net/udp") as f:
            lines = f.read().splitlines()[1:]
    except OSError:
        lines = None
    if lines is not None:
        want = {f"0100007F:{port:04X}", f"00000000:{port:04X}"}
        return any(line.split()[1] in want for line in lines if len(line.split()) > 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((HOST, port))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def wait_bound(port: int, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not udp_port_bound(port):
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[:4]}... exited with {proc.returncode} before binding UDP {port}")
        if time.monotonic() > t_end:
            raise RuntimeError(f"nothing bound UDP {port} within {timeout_s:g} s")
        time.sleep(0.02)


def stop_process(proc: subprocess.Popen, timeout_s: float = 30.0) -> int:
    """SIGTERM our own child by its handle, then SIGKILL if it does not go."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class ProcSampler:
    """CPU seconds (utime + stime from /proc/PID/stat) of some processes of ours, sampled on demand, so
    that their CPU over the flight alone (start-up and shut-down left out) can be read off."""

    def __init__(self, procs: dict):
        self.procs = procs
        self.rows: list[tuple] = []
        self.next_t = 0.0

    def _cpu(self, pid: int) -> float:
        v = _pid_cpu_s(pid)
        return math.nan if v is None else v

    def maybe(self, every_s: float = 0.05) -> None:
        now = time.monotonic()
        if now >= self.next_t:
            self.next_t = now + every_s
            self.rows.append((now, *(self._cpu(p.pid) for p in self.procs.values())))

    def cores(self, t0: float, t1: float) -> dict:
        """Mean cores used by each process between the samples nearest inside [t0, t1]."""
        inside = [r for r in self.rows if t0 <= r[0] <= t1 and not any(math.isnan(v) for v in r[1:])]
        if len(inside) < 2 or inside[-1][0] - inside[0][0] < 0.2:
            return {}
        a, b = inside[0], inside[-1]
        dt = b[0] - a[0]
        return {"window_s": dt, **{name: (b[i + 1] - a[i + 1]) / dt for i, name in enumerate(self.procs)}}


def _children_cpu_s() -> float:
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return c.ru_utime + c.ru_stime


def stats(values, scale: float = 1.0) -> dict:
    a = np.asarray(values, dtype=float) * scale
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "mean": float(a.mean()), "p50": float(np.percentile(a, 50)),
            "p90": float(np.percentile(a, 90)), "p99": float(np.percentile(a, 99)),
            "p99_9": float(np.percentile(a, 99.9)), "max": float(a.max()), "min": float(a.min())}


# =============================================================================================
# the messages of one step, as the simulator and the controller build them


def scenario_for(name: str, rate_hz: float, duration_s: float | None = None):
    from mavdob.config import load_scenario

    sc = load_scenario(name)
    changes = {"control_rate_hz": rate_hz}
    if duration_s is not None:
        changes["duration_s"] = duration_s
    return dataclasses.replace(sc, **changes)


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


def start_peer(side: str, *args: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--peer", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pin(proc, side)
    return proc


# =============================================================================================
# part 1: lockstep


def bench_inprocess(scenario_name: str, rate: float, duration: float, observer: str) -> dict:
    from mavdob.studies.experiment import run_inprocess

    sc = scenario_for(scenario_name, rate, duration)
    gc.collect()
    meter = CpuMeter()
    t0 = time.perf_counter()
    r = run_inprocess(sc, observer)
    wall = time.perf_counter() - t0
    steps = int(r.t_s.size)
    return {"steps": steps, "wall_s": wall, "steps_per_s": steps / wall, "diverged_at_s": r.diverged_at_s,
            "machine": meter.stop()}


def run_two_process(scenario_name: str, rate: float, duration: float, observer: str, clock: str, workdir: Path,
                    tag: str, relay=None, profile: bool = False) -> dict:
    """The controller (udpin) and the simulator (udpout) as shipped; with ``relay`` (a TimingRelay
    factory taking the controller's port) the simulator speaks to the relay instead; with ``profile``
    both run under ``python -m cProfile -o WORKDIR/TAG-{ctl,sim}.prof``."""
    py = sys.executable
    prof = {"controller": workdir / f"{tag}-ctl.prof", "sim": workdir / f"{tag}-sim.prof"}
    wrap = (lambda who: [py, "-c", PROFILE_WRAPPER, str(prof[who])]) if profile else (lambda who: [py])  # noqa: E731
    pc = free_udp_port()
    ctl_json, sim_json = workdir / f"{tag}-ctl.json", workdir / f"{tag}-sim.json"
    for p in (ctl_json, sim_json):
        p.unlink(missing_ok=True)
    ctl_cmd = [*wrap("controller"), *(["mavdob.commands.cli"] if profile else ["-m", "mavdob"]), "controller", "--connect", f"udpin:{HOST}:{pc}", "--scenario", scenario_name,
               "--observer", observer, "--rate", f"{rate:g}", "--json", str(ctl_json)]
    out = {"controller_cmd": ctl_cmd}
    ctl_log = open(workdir / f"{tag}-ctl.log", "w")
    sim_log = open(workdir / f"{tag}-sim.log", "w")
    ctl = subprocess.Popen(ctl_cmd, cwd=REPO, stdout=ctl_log, stderr=subprocess.STDOUT)
    pin(ctl, "b")
    relay_obj = None
    sim = None
    try:
        wait_bound(pc, ctl)
        port = pc
        if relay is not None:
            relay_obj = relay(pc)
            port = relay_obj.port
        sim_cmd = [*wrap("sim"), *(["sim_bridge.cli"] if profile else ["-m", "sim_bridge"]), "--connect", f"udpout:{HOST}:{port}", "--scenario", scenario_name,
                   "--clock", clock, "--rate", f"{rate:g}", "--duration", f"{duration:g}", "--json", str(sim_json)]
        out["sim_cmd"] = sim_cmd
        c0 = _children_cpu_s()
        meter = CpuMeter(track=[ctl])
        sim = subprocess.Popen(sim_cmd, cwd=REPO, stdout=sim_log, stderr=subprocess.STDOUT)
        pin(sim, "a")
        sampler = ProcSampler({"sim": sim, "controller": ctl})
        limit = 120.0 + 30.0 * duration
        t_limit = time.monotonic() + limit

        def sim_done() -> bool:
            sampler.maybe()
            return sim.poll() is not None

        if relay_obj is not None:
            relay_obj.run(sim_done, limit)
        while not sim_done() and time.monotonic() < t_limit:
            time.sleep(0.01)
        t_exit = time.monotonic()
        if sim.poll() is None:
            out["error"] = f"simulator still running after {limit:g} s: killed"
            sim.kill()
        sim.wait()
        c1 = _children_cpu_s()
        out["sim_exit"] = sim.returncode
        out["controller_exit"] = stop_process(ctl)
        c2 = _children_cpu_s()
        out["machine"] = meter.stop()
        out["cpu_s"] = {"sim": c1 - c0, "controller": c2 - c1}
    except Exception as exc:  # noqa: BLE001 - a failed run is reported, not a traceback
        out["error"] = f"{type(exc).__name__}: {exc}"
        if sim is not None:
            stop_process(sim, 5.0)
        stop_process(ctl, 5.0)
    finally:
        ctl_log.close()
        sim_log.close()
        if relay_obj is not None:
            relay_obj.close()
            out["relay"] = relay_obj.results()
    for key, path in (("sim", sim_json), ("controller", ctl_json)):
        try:
            out[key] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            out.setdefault("error", f"no {key} --json ({exc}); see {path.with_suffix('.log')}")
    flight = out.get("sim", {}).get("flight_time_s") or 0.0
    if "cpu_s" in out and flight > 0.5:
        # CPU over the flight: the sampled window inside [exit - flight, exit], 0.25 s in from each end
        # (the sim's flight ends a few ms before it exits, after writing its --json)
        out["flight_cores"] = sampler.cores(t_exit - flight + 0.25, t_exit - 0.25)
    try:
        out["sim_last_line"] = (workdir / f"{tag}-sim.log").read_text().strip().splitlines()[-1]
    except (OSError, IndexError):
        pass
    if profile:
        out["profiles"] = {}
        for who, path in prof.items():
            try:
                import io
                import pstats

                buf = io.StringIO()
                st = pstats.Stats(str(path), stream=buf).sort_stats("tottime")
                st.print_stats(PROFILE_FILTER, PROFILE_TOP)
                text = buf.getvalue()
                out["profiles"][who] = text[text.find("   ncalls"):] if "   ncalls" in text else text
                total = pstats.Stats(str(path)).total_tt
                out["profiles"][who + "_total_s"] = total
            except (OSError, TypeError, ValueError) as exc:
                out["profiles"][who] = f"no profile: {exc}"
    return out


def bench_floor(scenario_name: str, rate: float, steps: int, variant: str) -> dict:
    """Side A here (the simulator's role), side B in a peer process: steps/s of pymavlink + UDP alone."""
    dt_us = int(round(1e6 / rate))
    msgs = StepMessages(scenario_name, variant)
    port = free_udp_port()
    total = steps + WARMUP_STEPS
    peer = start_peer("b", "floor", "--port", str(port), "--steps", str(total), "--scenario", scenario_name,
                      "--variant", variant)
    out = {"variant": variant, "steps": steps}
    try:
        wait_bound(port, peer)
        conn = mavutil_connection(f"udpout:{HOST}:{port}", SIM_IDS)
        fd = conn.port.fileno()
        clock = time.perf_counter_ns
        per_step = np.zeros(total, dtype=np.int64)
        timeouts = 0
        meter = None
        t_begin = 0
        for k in range(total):
            if k == WARMUP_STEPS:
                meter = CpuMeter(track=[peer])
                t_begin = clock()
            t = 1 + k * dt_us
            t0 = clock()
            for msg in msgs.sensor(t):
                conn.mav.send(msg)
            while True:
                r = conn.recv_msg()
                if r is None:
                    if not select.select([fd], [], [], 1.0)[0]:
                        timeouts += 1
                        if timeouts > 5:
                            raise RuntimeError("floor peer does not answer")
                        for msg in msgs.sensor(t):  # lost on loopback: send again
                            conn.mav.send(msg)
                    continue
                if r.get_msgId() == MSG_HIL_ACTUATOR_CONTROLS and r.time_usec == t:
                    break
            per_step[k] = clock() - t0
        wall = (clock() - t_begin) * 1e-9
        conn.close()
        out.update({"wall_s": wall, "steps_per_s": steps / wall, "timeouts": timeouts,
                    "step_us": stats(per_step[WARMUP_STEPS:], 1e-3), "machine": meter.stop()})
    except Exception as exc:  # noqa: BLE001
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        stop_process(peer, 5.0)
    return out


def bench_raw_udp(out_sizes: list[int], back_size: int, rounds: int) -> dict:
    """Round trips of raw datagrams to an echo process: ``out_sizes`` out (the last one marked), one
    of ``back_size`` back.  Blocking sockets, no MAVLink."""
    port = free_udp_port()
    peer = start_peer("b", "echo", "--port", str(port), "--mode", "marker", "--reply-len", str(back_size),
                      "--idle-timeout", "10")
    out = {"out_bytes": out_sizes, "back_bytes": back_size, "rounds": rounds}
    try:
        wait_bound(port, peer)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect((HOST, port))
        s.settimeout(1.0)
        payloads = [bytes([0]) + b"\x00" * (n - 1) for n in out_sizes[:-1]] + [bytes([1]) + b"\x00" * (out_sizes[-1] - 1)]
        clock = time.perf_counter_ns
        rtt = np.zeros(rounds + WARMUP_STEPS, dtype=np.int64)
        lost = 0
        t_begin = 0
        for k in range(rounds + WARMUP_STEPS):
            if k == WARMUP_STEPS:
                t_begin = clock()
            t0 = clock()
            for p in payloads:
                s.send(p)
            try:
                s.recv(4096)
            except socket.timeout:
                lost += 1
            rtt[k] = clock() - t0
        wall = (clock() - t_begin) * 1e-9
        s.close()
        out.update({"wall_s": wall, "round_trips_per_s": rounds / wall, "lost": lost,
                    "rtt_us": stats(rtt[WARMUP_STEPS:], 1e-3)})
    except Exception as exc:  # noqa: BLE001
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        stop_process(peer, 5.0)
    return out


def bench_codec(scenario_name: str, number: int = 2000, repeat: int = 5) -> dict:
    """Per message type, microseconds per call (best of ``repeat``): build with codec.encode_* (ours),
    build with the pymavlink constructor (fields given), pack (MAVLink 2 framing + CRC), decode
    (a MAVLink parser's parse_char on one packed message)."""
    link_msgs = StepMessages(scenario_name, "link")
    pm_msgs = StepMessages(scenario_name, "pymavlink")
    t = 1_000_001
    mav = D.MAVLink(None, srcSystem=SIM_IDS[0], srcComponent=SIM_IDS[1])
    rows = {}
    # a mavutil connection for post_message, the bookkeeping recv_msg does after each decode (bound, never read)
    mavfile = mavutil_connection(f"udpin:{HOST}:{free_udp_port()}", CTL_IDS)

    def best(fn) -> float:
        return 1e6 * min(timeit.repeat(fn, number=number, repeat=repeat)) / number

    for msg in [*link_msgs.sensor(t), link_msgs.answer(t)]:
        name = msg.get_type()
        buf = msg.pack(mav)
        parser = D.MAVLink(None)
        back = parser.parse_char(buf)
        assert back is not None and back.get_type() == name
        rows[name] = {
            "bytes": len(buf),
            "pack_us": best(lambda: msg.pack(mav)),
            "decode_us": best(lambda: parser.parse_char(buf)),
            "post_message_us": best(lambda: (back.__dict__.pop("_posted", None), mavfile.post_message(back))),
        }
    # the builders, per message
    m, ex = link_msgs.m, link_msgs.extras
    own = {
        "ATTITUDE": (lambda: codec.encode_attitude(t, m), lambda: D.MAVLink_attitude_message(t // 1000, *pm_msgs._att)),
        "LOCAL_POSITION_NED": (lambda: codec.encode_local_position_ned(t, m),
                               lambda: D.MAVLink_local_position_ned_message(t // 1000, *pm_msgs._lpn)),
        "HIL_SENSOR": (lambda: codec.encode_hil_sensor(t, m, ex), lambda: D.MAVLink_hil_sensor_message(t, *pm_msgs._hs)),
        "HIL_ACTUATOR_CONTROLS": (lambda: codec.encode_actuator_controls(t, link_msgs.omega, link_msgs.vehicle),
                                  lambda: D.MAVLink_hil_actuator_controls_message(t, *pm_msgs._act)),
    }
    for name, (fl, fp) in own.items():
        rows[name]["build_link_us"] = best(fl)
        rows[name]["build_pymavlink_us"] = best(fp)
        r = rows[name]
        r["pymavlink_us"] = r["build_pymavlink_us"] + r["pack_us"] + r["decode_us"]
        r["with_link_us"] = r["build_link_us"] + r["pack_us"] + r["decode_us"]
    mavfile.close()
    per_step = {k: sum(r[k] for r in rows.values())
                for k in ("pymavlink_us", "with_link_us", "pack_us", "decode_us", "post_message_us", "build_link_us",
                          "build_pymavlink_us")}
    return {"messages": rows, "per_step": per_step, "number": number, "repeat": repeat}


def part_lockstep(a, workdir: Path) -> dict:
    log("codec timeit")
    codec = bench_codec(a.scenario)
    from mavdob.studies.experiment import run_inprocess

    run_inprocess(scenario_for(a.scenario, a.rates[0], 0.05), a.observer)  # warm imports
    out = {"modes": {}}
    for mode in a.affinity:
        set_affinity_mode(mode)
        try:
            out["modes"][mode] = lockstep_mode(a, workdir, mode, codec)
        finally:
            set_affinity_mode("none")
    if a.profile:
        log("two-process lockstep under cProfile")
        out["profile"] = run_two_process(a.scenario, a.rates[0], a.lockstep_duration, a.observer, "lockstep", workdir,
                                         "lockstep-profile", profile=True)
    return out


def lockstep_mode(a, workdir: Path, mode: str, codec: dict) -> dict:
    rate = a.rates[0]
    steps = int(round(a.lockstep_duration * rate))
    out_sizes, back_size = StepMessages(a.scenario, "link").wire_sizes()
    res = {"rate_hz": rate, "duration_s": a.lockstep_duration, "steps": steps, "repeats": a.repeats,
           "scenario": a.scenario, "observer": a.observer, "wire": {"out_bytes": out_sizes, "back_bytes": back_size},
           "affinity": mode, "affinity_text": affinity_text(mode), "codec": codec, "runs": []}
    for i in range(a.repeats):
        run = {}
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: in-process")
        run["inprocess"] = bench_inprocess(a.scenario, rate, a.lockstep_duration, a.observer)
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: two-process lockstep")
        run["two_process"] = run_two_process(a.scenario, rate, a.lockstep_duration, a.observer, "lockstep", workdir,
                                             f"lockstep-{mode}-{i + 1}")
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: floor (codec.encode_* + pymavlink + UDP)")
        run["floor"] = bench_floor(a.scenario, rate, steps, "link")
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: floor (pymavlink only + UDP)")
        run["floor_pymavlink"] = bench_floor(a.scenario, rate, steps, "pymavlink")
        log(f"[{mode}] repeat {i + 1}/{a.repeats}: bare UDP")
        run["udp_3x1"] = bench_raw_udp(out_sizes, back_size, steps)
        run["udp_1x1"] = bench_raw_udp([out_sizes[-1]], back_size, steps)
        res["runs"].append(run)
    # summaries: median over repeats
    def med(path):
        vals = []
        for r in res["runs"]:
            v = r
            for p in path:
                v = v.get(p) if isinstance(v, dict) else None
            if isinstance(v, (int, float)):
                vals.append(float(v))
        return {"median": statistics.median(vals), "min": min(vals), "max": max(vals), "values": vals} if vals else None

    summ = {
        "inprocess": med(("inprocess", "steps_per_s")),
        "two_process": med(("two_process", "sim", "steps_per_s")),
        "floor": med(("floor", "steps_per_s")),
        "floor_pymavlink": med(("floor_pymavlink", "steps_per_s")),
        "udp_3x1": med(("udp_3x1", "round_trips_per_s")),
        "udp_1x1": med(("udp_1x1", "round_trips_per_s")),
    }
    res["summary"] = summ
    tp, fl = summ["two_process"], summ["floor"]
    targets = []
    if tp:
        x = tp["median"] / rate
        targets.append({"name": f"[{mode}] two-process lockstep >= {TARGET_X_REAL_TIME:g}x real time", "value": x,
                        "text": f"{x:.2f}x", "pass": x >= TARGET_X_REAL_TIME})
    if tp and fl:
        ratio = fl["median"] / tp["median"]
        targets.append({"name": f"[{mode}] floor / two-process <= {TARGET_FLOOR_RATIO:g}", "value": ratio,
                        "text": f"{ratio:.2f}", "pass": ratio <= TARGET_FLOOR_RATIO})
    res["targets"] = targets
    return res


# =============================================================================================
# part 2: real time, through a timing relay


class TimingRelay:
    """UDP relay, simulator <-> controller, stamping HIL_SENSOR out and HIL_ACTUATOR_CONTROLS back.

    ``port``: where the simulator sends (udpout:127.0.0.1:port).  The relay forwards to the
    controller's port from a socket of its own; the controller (udpin) answers that socket, and the
    relay forwards the answer to the simulator's address.  Each datagram is forwarded before it is
    looked at."""

    def __init__(self, ctl_port: int, parser: str = "pymavlink", dt_us: int = 1000):
        self.parser = parser
        self.dt_us = dt_us
        self.s_sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s_sim.bind((HOST, 0))
        self.port = self.s_sim.getsockname()[1]
        self.s_ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s_ctl.bind((HOST, 0))
        self.s_ctl.connect((HOST, ctl_port))
        for s in (self.s_sim, self.s_ctl):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self.mav = D.MAVLink(None)
        self.mav.robust_parsing = True
        self.sent_ns: dict[int, int] = {}
        self.lat_ns = array.array("q")
        self.lat_t = array.array("q")
        self.c = {"to_controller": 0, "to_sim": 0, "sensors": 0, "answers": 0, "repeated_sensors": 0,
                  "unmatched_answers": 0, "parse_errors": 0, "refused": 0, "dropped_no_sim_addr": 0}
        self.cpu_s = 0.0
        self.wall_s = 0.0

    def _time_usec(self, data: bytes, msgid: int) -> int | None:
        if self.parser == "header":
            n = data[1]
            return int.from_bytes(bytes(data[10:10 + min(8, n)]).ljust(8, b"\x00"), "little")
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # noqa: BLE001 - counted
            msgs = None
        if not msgs or msgs[0].get_msgId() != msgid:
            self.c["parse_errors"] += 1
            return None
        return int(msgs[0].time_usec)

    def run(self, stop, limit_s: float) -> None:
        s_sim, s_ctl = self.s_sim, self.s_ctl
        socks = [s_sim, s_ctl]
        mono = time.monotonic_ns
        sent_ns, lat_ns, lat_t, c = self.sent_ns, self.lat_ns, self.lat_t, self.c
        sim_addr = None
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t_begin = time.monotonic()
        next_check = t_begin + 0.1
        while True:
            ready = select.select(socks, [], [], 0.05)[0]
            for s in ready:
                while True:
                    try:
                        data, addr = s.recvfrom(4096)
                    except BlockingIOError:
                        break
                    except ConnectionRefusedError:
                        c["refused"] += 1
                        continue
                    now = mono()
                    if s is s_sim:
                        sim_addr = addr
                        try:
                            s_ctl.send(data)
                        except ConnectionRefusedError:
                            c["refused"] += 1
                        c["to_controller"] += 1
                        if len(data) > 17 and data[0] == 0xFD and data[7] == MSG_HIL_SENSOR and data[8] == 0 and data[9] == 0:
                            t = self._time_usec(data, MSG_HIL_SENSOR)
                            if t is not None:
                                c["sensors"] += 1
                                if t in sent_ns:
                                    c["repeated_sensors"] += 1
                                else:
                                    sent_ns[t] = now
                    else:
                        if sim_addr is None:
                            c["dropped_no_sim_addr"] += 1
                            continue
                        s_sim.sendto(data, sim_addr)
                        c["to_sim"] += 1
                        if len(data) > 17 and data[0] == 0xFD and data[7] == MSG_HIL_ACTUATOR_CONTROLS and data[8] == 0 and data[9] == 0:
                            t = self._time_usec(data, MSG_HIL_ACTUATOR_CONTROLS)
                            if t is not None:
                                c["answers"] += 1
                                t0 = sent_ns.pop(t, None)
                                if t0 is None:
                                    c["unmatched_answers"] += 1
                                else:
                                    lat_ns.append(now - t0)
                                    lat_t.append(t)
            now_s = time.monotonic()
            if now_s >= next_check:
                next_check = now_s + 0.1
                if stop() or now_s - t_begin > limit_s:
                    break
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        self.wall_s = time.monotonic() - t_begin
        self.cpu_s = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)

    def close(self) -> None:
        self.s_sim.close()
        self.s_ctl.close()

    def results(self, warmup_s: float = 0.0) -> dict:
        lat_us = np.frombuffer(self.lat_ns, dtype=np.int64) * 1e-3 if len(self.lat_ns) else np.zeros(0)
        t = np.frombuffer(self.lat_t, dtype=np.int64) if len(self.lat_t) else np.zeros(0, dtype=np.int64)
        keep = t >= warmup_s * 1e6
        main, warm = lat_us[keep], lat_us[~keep]
        out = {"parser": self.parser, "counters": dict(self.c), "unanswered_sensors": len(self.sent_ns),
               "cpu_s": self.cpu_s, "wall_s": self.wall_s, "warmup_s": warmup_s,
               "latency_us": stats(main), "warmup_latency_us": stats(warm)}
        if main.size:
            dt = self.dt_us
            out["over_1ms"] = int((main > 1000.0).sum())
            out["over_period"] = int((main > dt).sum())
            worst = np.argsort(main)[-5:][::-1]
            tk = t[keep]
            out["worst"] = [{"time_usec": int(tk[j]), "latency_us": float(main[j])} for j in worst]
        return out


def relay_calibration(scenario_name: str, rate: float, rounds: int, parser: str) -> dict:
    """Relay's own cost: RTT of a paced client to an echo process, through the relay and direct,
    and what the relay reports as latency when the peer is an instant echo."""
    dt_us = int(round(1e6 / rate))
    echo_port = free_udp_port()
    echo = start_peer("b", "echo", "--port", str(echo_port), "--mode", "mavlink", "--rounds", str(rounds),
                      "--dt-us", str(dt_us), "--scenario", scenario_name, "--idle-timeout", "30")
    out = {"rounds": rounds, "rate_hz": rate}
    relay = None
    try:
        wait_bound(echo_port, echo)
        relay = TimingRelay(echo_port, parser, dt_us)
        probe = start_peer("a", "probe", "--via", str(relay.port), "--echo-port", str(echo_port), "--rounds", str(rounds),
                           "--dt-us", str(dt_us), "--scenario", scenario_name)
        meter = CpuMeter(track=[echo, probe])
        relay.run(lambda: probe.poll() is not None, 120.0 + 3.0 * rounds * dt_us * 1e-6)
        stdout, stderr = probe.communicate(timeout=30)
        out["machine"] = meter.stop()
        out["probe"] = json.loads(stdout)
        out["relay"] = relay.results()
        d, r = out["probe"]["direct"]["rtt_us"], out["probe"]["relay"]["rtt_us"]
        if d.get("n") and r.get("n"):
            out["added_per_direction_us"] = {k: (r[k] - d[k]) / 2.0 for k in ("p50", "p99")}
    except Exception as exc:  # noqa: BLE001
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        if relay is not None:
            relay.close()
        stop_process(echo, 5.0)
    return out


def part_realtime(a, workdir: Path) -> dict:
    res = {"duration_s": a.realtime_duration, "scenario": a.scenario, "observer": a.observer,
           "relay_parser": a.relay_parser, "warmup_s": a.warmup, "runs": {}}

    def one(rate: float, mode: str) -> dict:
        set_affinity_mode(mode)
        try:
            return one_pinned(rate, mode)
        finally:
            set_affinity_mode("none")

    def one_pinned(rate: float, mode: str) -> dict:
        dt_us = int(round(1e6 / rate))
        label = f"{rate:g} Hz" + ("" if mode == "none" else f" [{mode}]")
        tag = f"{rate:g}" + ("" if mode == "none" else f"-{mode}")
        log(f"realtime {label}: relay calibration")
        cal = relay_calibration(a.scenario, rate, 2 * int(min(5.0, a.realtime_duration) * rate), a.relay_parser)
        log(f"realtime {label}: {a.realtime_duration:g} s through the relay")
        holder = {}

        def make_relay(ctl_port):
            holder["r"] = TimingRelay(ctl_port, a.relay_parser, dt_us)
            return holder["r"]

        run = run_two_process(a.scenario, rate, a.realtime_duration, a.observer, "realtime", workdir,
                              f"realtime-{tag}", relay=make_relay)
        if "r" in holder:
            run["relay"] = holder["r"].results(a.warmup)
        direct = None
        if a.direct_run:
            log(f"realtime {label}: {a.realtime_duration:g} s without the relay (the sim's counters only)")
            direct = run_two_process(a.scenario, rate, a.realtime_duration, a.observer, "realtime", workdir,
                                     f"realtime-{tag}-direct")
        sim = run.get("sim", {})
        lat = run.get("relay", {}).get("latency_us", {})
        targets = []
        if lat.get("n"):
            targets.append({"name": f"{label}: latency p99 < {TARGET_P99_MS:g} ms", "value": lat["p99"] / 1000.0,
                            "text": f"{lat['p99'] / 1000.0:.3f} ms", "pass": lat["p99"] < 1000.0 * TARGET_P99_MS})
        if "missed_deadlines" in sim:
            targets.append({"name": f"{label}: no missed deadline", "value": sim["missed_deadlines"],
                            "text": f"{sim['missed_deadlines']} missed", "pass": sim["missed_deadlines"] == 0})
        if not targets:
            targets.append({"name": f"{label}: run", "value": None, "text": run.get("error", "no data"), "pass": False})
        return {"rate_hz": rate, "affinity": mode, "label": label, "calibration": cal, "run": run, "direct": direct,
                "targets": targets}

    rates = list(a.rates)
    for mode in a.affinity:
        for rate in rates:
            r = one(rate, mode)
            res["runs"][r["label"]] = r
    all_fail = all(not all(t["pass"] for t in r["targets"]) for r in res["runs"].values())
    if a.fallback_rate and all_fail and a.fallback_rate not in rates:
        log(f"a target failed at {', '.join(f'{r:g}' for r in rates)} Hz: also at the fallback {a.fallback_rate:g} Hz")
        for mode in a.affinity:
            r = one(a.fallback_rate, mode)
            res["runs"][r["label"]] = r
        res["fallback_run"] = True
    res["targets"] = [t for r in res["runs"].values() for t in r["targets"]]
    return res


# =============================================================================================
# report


def table(rows, head) -> str:
    cells = [head] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if j == 0 else c.rjust(w) for j, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _load_text(m: dict | None) -> str:
    if not m:
        return "?"
    la0, la1 = m.get("loadavg_start"), m.get("loadavg_end")
    s = f"load {la0[0]:.2f}->{la1[0]:.2f}" if la0 and la1 else "load ?"
    if "others_cores" in m:
        s += f", others {m['others_cores']:.2f} cores"
    return s


def report_lockstep(part: dict) -> list[str]:
    out = []
    for i, res in enumerate(part["modes"].values()):
        out += report_lockstep_mode(res, codec=(i == 0))
        out.append("")
    pr = part.get("profile")
    if pr:
        sim = pr.get("sim", {})
        n = sim.get("steps") or 0
        out.append(f"   cProfile of one two-process lockstep run, both processes profiled by CPU time (time.process_time; "
                   f"profiling inflates per-call cost: {sim.get('steps_per_s') or 0:.0f} steps/s here), {n} steps; top "
                   f"{PROFILE_TOP} by tottime of the flight's code (mavdob, sim_bridge, pymavlink, numpy, sockets; "
                   "start-up imports filtered out, their CPU is in the total)")
        for who in ("sim", "controller"):
            total = pr.get("profiles", {}).get(who + "_total_s")
            head = f"   --- {who}" + (f": {total:.2f} s of CPU profiled in all (start-up included), "
                                     f"{1e6 * total / max(n, 1):.0f} us per step" if total else "")
            out += [head, pr.get("profiles", {}).get(who, pr.get("error", "no profile")).rstrip(), ""]
    if len(part["modes"]) > 1:
        out.append("   all targets:")
        for res in part["modes"].values():
            for t in res["targets"]:
                out.append(f"   {'PASS' if t['pass'] else 'FAIL'}  {t['name']}: {t['text']}")
    return out


def report_lockstep_mode(res: dict, codec: bool = True) -> list[str]:
    rate = res["rate_hz"]
    s = res["summary"]
    out = [f"1. LOCKSTEP at {rate:g} Hz: scenario '{res['scenario']}', observer {res['observer']}, "
           f"{res['duration_s']:g} s of sim time = {res['steps']} steps, {res['repeats']} repeat(s); "
           f"{res['affinity_text']}; median [min - max] over the repeats"]

    def cell(entry):
        if not entry:
            return ["-", "-", "-", "-"]
        m = entry["median"]
        return [f"{m:.0f}", f"[{entry['min']:.0f} - {entry['max']:.0f}]", f"{m / rate:.2f}x", f"{1e6 / m:.1f}"]

    rows = [
        ["in-process (experiment.run_inprocess)", *cell(s["inprocess"])],
        ["two-process lockstep (controller + mavdob-sim, UDP)", *cell(s["two_process"])],
        ["floor: codec.encode_* + pymavlink + UDP, 3 out / 1 back", *cell(s["floor"])],
        ["floor: pymavlink only + UDP (fields precomputed)", *cell(s["floor_pymavlink"])],
        [f"bare UDP, {len(res['wire']['out_bytes'])} datagrams out / 1 back (raw sockets)", *cell(s["udp_3x1"])],
        ["bare UDP, 1 datagram out / 1 back (raw sockets)", *cell(s["udp_1x1"])],
    ]
    out.append(table(rows, ["loop", "steps/s", "range", "x real time", "us/step"]))
    out.append(f"   wire: {'+'.join(str(b) for b in res['wire']['out_bytes'])} bytes out "
               f"(ATTITUDE, LOCAL_POSITION_NED, HIL_SENSOR), {res['wire']['back_bytes']} back (HIL_ACTUATOR_CONTROLS)")
    # per repeat, with load
    rows = []
    for i, r in enumerate(res["runs"]):
        tp = r["two_process"]
        sim = tp.get("sim", {})
        fc = tp.get("flight_cores") or {}
        sps = sim.get("steps_per_s") or math.nan
        fl = r["floor"]
        rows.append([
            f"#{i + 1}",
            f"{r['inprocess']['steps_per_s']:.0f}",
            f"{sim.get('steps_per_s') or 0:.0f}" if not tp.get("error") else f"ERROR {tp['error'][:60]}",
            f"{sim.get('flight_time_s', float('nan')):.2f}",
            f"{1e6 * fc.get('sim', math.nan) / sps:.0f} / {1e6 * fc.get('controller', math.nan) / sps:.0f}",
            f"{sim.get('timeouts', '-')}/{sim.get('resends', '-')}",
            f"{fl.get('steps_per_s', 0):.0f}" if "error" not in fl else "ERROR",
            f"{r['floor_pymavlink'].get('steps_per_s', 0):.0f}",
            f"{r['udp_3x1'].get('rtt_us', {}).get('p50', math.nan):.0f} / {r['udp_1x1'].get('rtt_us', {}).get('p50', math.nan):.0f}",
            _load_text(tp.get("machine")),
        ])
    out += ["", "   per repeat (two-process: steps/s from the sim's --json; CPU us per step of each process over the "
                "flight, from /proc/PID/stat, start-up left out)"]
    out.append(table(rows, ["rep", "in-proc/s", "2-proc/s", "flight s", "CPU us/step sim / ctl", "tmo/resend",
                            "floor/s", "floor pm/s", "UDP RTT p50 us 3x1 / 1x1", "during the 2-proc run"]))
    c = res["codec"]
    rows = []
    for name, r in (c["messages"].items() if codec else ()):
        rows.append([name, r["bytes"], f"{r['build_link_us']:.1f}", f"{r['build_pymavlink_us']:.1f}", f"{r['pack_us']:.1f}",
                     f"{r['decode_us']:.1f}", f"{r['pymavlink_us']:.1f}", f"{r['with_link_us']:.1f}",
                     f"{r['post_message_us']:.1f}"])
    p = c["per_step"]
    rows.append(["per step (3 + 1 messages)", "", f"{p['build_link_us']:.1f}", f"{p['build_pymavlink_us']:.1f}",
                 f"{p['pack_us']:.1f}", f"{p['decode_us']:.1f}", f"{p['pymavlink_us']:.1f}", f"{p['with_link_us']:.1f}",
                 f"{p['post_message_us']:.1f}"])
    if codec:
        out += ["", f"   codec, in-process, us per call (timeit, best of {c['repeat']} x {c['number']}): 'pymavlink' = "
                "build (pymavlink constructor) + pack (MAVLink 2 frame + CRC) + decode (MAVLink.parse_char); "
                "'with link' = the same with mavdob.link.codec.encode_* as the builder; post_message = mavutil's "
                "bookkeeping after each recv_msg decode"]
        out.append(table(rows, ["message", "bytes", "link build", "pm build", "pack", "decode", "pymavlink",
                                "with link", "post_message"]))
    # budget
    if s["two_process"] and s["floor"] and s["inprocess"]:
        us = lambda e: 1e6 / e["median"] if e else math.nan  # noqa: E731
        us_tp, us_fl, us_fp, us_ip, us_u3 = (us(s[k]) for k in ("two_process", "floor", "floor_pymavlink", "inprocess", "udp_3x1"))
        cpu = {"sim": [], "controller": []}
        for r in res["runs"]:
            fc = r["two_process"].get("flight_cores") or {}
            sps = (r["two_process"].get("sim") or {}).get("steps_per_s")
            for k in cpu:
                if sps and k in fc:
                    cpu[k].append(1e6 * fc[k] / sps)
        cs, cc = (statistics.median(v) if v else math.nan for v in (cpu["sim"], cpu["controller"]))
        p = c["per_step"]
        out += ["", "   where the time per step goes (medians over the repeats, us per step):",
                f"     bare UDP round trip, 3 out / 1 back, raw sockets       {us_u3:7.1f}",
                f"     pymavlink codec of the 4 messages (timeit)             {p['pymavlink_us']:7.1f}   "
                f"(+ {p['post_message_us']:.1f} mavutil post_message; + {p['build_link_us'] - p['build_pymavlink_us']:.1f}"
                " with codec.encode_* as builders)",
                f"     floor, pymavlink only                                  {us_fp:7.1f}   (UDP + codec + mavutil send/recv_msg,"
                " select, wake-ups)",
                f"     floor, codec.encode_*                                   {us_fl:7.1f}",
                f"     in-process step (plant + sensors + core + recording)   {us_ip:7.1f}",
                f"     floor + in-process                                     {us_fl + us_ip:7.1f}",
                f"     two-process lockstep                                   {us_tp:7.1f}   = floor + in-process "
                f"+ {us_tp - us_fl - us_ip:.1f}",
                f"     CPU per step over the flight: sim {cs:.0f} + controller {cc:.0f} = {cs + cc:.0f}   (lockstep alternates "
                "the two: wall per step >= the sum less any overlap; sum ~ wall means each process is busy in its own "
                "code, not waiting on the wire)"]
    out += ["", "   targets:"]
    for t in res["targets"]:
        out.append(f"   {'PASS' if t['pass'] else 'FAIL'}  {t['name']}: {t['text']}")
    return out


def _ms(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v / 1000.0:.3f}"


def report_realtime(res: dict) -> list[str]:
    out = [f"2. REAL TIME: scenario '{res['scenario']}', observer {res['observer']}, {res['duration_s']:g} s per rate, "
           f"sensor-to-actuator latency at a timing relay (parser: {res['relay_parser']}), first {res['warmup_s']:g} s "
           "left out of the percentiles"]
    rows, cal_rows, sim_rows = [], [], []
    for key, r in res["runs"].items():
        run = r["run"]
        rl = run.get("relay", {})
        lat = rl.get("latency_us", {})
        wl = rl.get("warmup_latency_us", {})
        sim = run.get("sim", {})
        rows.append([key, lat.get("n", 0), _ms(lat.get("p50")), _ms(lat.get("p90")), _ms(lat.get("p99")),
                     _ms(lat.get("p99_9")), _ms(lat.get("max")), rl.get("over_1ms", "-"), rl.get("over_period", "-"),
                     rl.get("unanswered_sensors", "-"), _ms(wl.get("max")), _load_text(run.get("machine"))])
        fc = run.get("flight_cores") or {}
        sim_rows.append([key, sim.get("status", run.get("error", "?")), f"{sim.get('steps', '-')}/{sim.get('steps_planned', '-')}",
                         sim.get("replies", "-"), sim.get("missed_deadlines", "-"), sim.get("late_commands", "-"),
                         sim.get("stale_replies", "-"), sim.get("idle_steps", "-"),
                         f"{fc.get('sim', math.nan):.2f} / {fc.get('controller', math.nan):.2f} / "
                         f"{rl.get('cpu_s', math.nan) / max(rl.get('wall_s', 0), 1e-9):.2f}", _load_text(run.get("machine"))])
        dr = r.get("direct")
        if dr:
            ds, dfc = dr.get("sim", {}), dr.get("flight_cores") or {}
            sim_rows.append([f"{key}, no relay", ds.get("status", dr.get("error", "?")),
                             f"{ds.get('steps', '-')}/{ds.get('steps_planned', '-')}", ds.get("replies", "-"),
                             ds.get("missed_deadlines", "-"), ds.get("late_commands", "-"), ds.get("stale_replies", "-"),
                             ds.get("idle_steps", "-"),
                             f"{dfc.get('sim', math.nan):.2f} / {dfc.get('controller', math.nan):.2f} / -",
                             _load_text(dr.get("machine"))])
        cal = r["calibration"]
        if "error" in cal:
            cal_rows.append([key, f"ERROR {cal['error']}", "", "", "", "", ""])
        else:
            d, v = cal["probe"]["direct"]["rtt_us"], cal["probe"]["relay"]["rtt_us"]
            ad = cal.get("added_per_direction_us", {})
            cl = cal["relay"]["latency_us"]
            cal_rows.append([key, f"{d.get('p50', math.nan):.0f} / {d.get('p99', math.nan):.0f}",
                             f"{v.get('p50', math.nan):.0f} / {v.get('p99', math.nan):.0f}",
                             f"{ad.get('p50', math.nan):.0f} / {ad.get('p99', math.nan):.0f}",
                             f"{cl.get('p50', math.nan):.0f} / {cl.get('p99', math.nan):.0f} / {cl.get('max', math.nan):.0f}",
                             cal["probe"]["direct"]["lost"] + cal["probe"]["relay"]["lost"], _load_text(cal.get("machine"))])
    out.append(table(rows, ["rate", "samples", "p50 ms", "p90 ms", "p99 ms", "p99.9 ms", "max ms", "> 1 ms", "> period",
                            "unanswered", "warm-up max ms", "during the run"]))
    out += ["", "   the simulator's own counters (its --json), through the relay and (no relay) straight, sim <-> "
                "controller, in a run of its own; CPU in cores over the flight: sim / controller / relay"]
    out.append(table(sim_rows, ["rate", "status", "steps", "replies", "missed deadlines", "late commands", "stale",
                                "idle steps", "CPU cores", "during the run"]))
    out += ["", "   relay calibration (paced raw client -> echo process, the same datagrams, no controller): RTT us "
                "p50 / p99, direct and through the relay; added per direction = (relay - direct) / 2; "
                "'relay sees' = the latency the relay reports for an echo that does no work"]
    out.append(table(cal_rows, ["rate", "RTT direct", "RTT via relay", "added/direction", "relay sees p50/p99/max",
                                "lost", "during"]))
    out += ["", "   targets:"]
    for t in res["targets"]:
        out.append(f"   {'PASS' if t['pass'] else 'FAIL'}  {t['name']}: {t['text']}")
    return out


def log(text: str) -> None:
    print(f"... {text}", file=sys.stderr, flush=True)


def parse_rates(text: str) -> list[float]:
    try:
        rates = [float(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rate {text!r}: comma-separated numbers, e.g. 1000 or 1000,500") from None
    if not rates or any(not 10.0 <= r <= 20000.0 for r in rates):
        raise argparse.ArgumentTypeError("--rate: each in [10, 20000] Hz")
    return rates


def parse_affinity(text: str) -> list[str]:
    modes = [m.strip() for m in text.split(",") if m.strip()]
    if not modes or any(m not in ("none", "same", "split") for m in modes):
        raise argparse.ArgumentTypeError("--affinity: comma-separated none, same, split")
    return modes


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--peer"]:
        return peer_main(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lockstep", action="store_true", help="part 1: lockstep steps/s, floor, codec, bare UDP")
    ap.add_argument("--realtime", action="store_true", help="part 2: real-time latency and deadlines through a relay")
    ap.add_argument("--duration", type=float, help="seconds: of sim time for --lockstep (default 10), of wall = sim "
                    "time for --realtime (default 600)")
    ap.add_argument("--realtime-duration", type=float, help="--realtime's duration when both parts run (default: "
                    "--duration, else 600)")
    ap.add_argument("--scenario", default="paper", help="scenario name or TOML file (default: paper)")
    ap.add_argument("--observer", default="proposed", help="the controller's --observer (default: proposed)")
    ap.add_argument("--rate", dest="rates", type=parse_rates, default=[1000.0],
                    help="control rate(s), Hz, comma-separated; --lockstep uses the first (default: 1000)")
    ap.add_argument("--fallback-rate", type=float, default=500.0,
                    help="--realtime: also run at this rate when a target fails at every --rate (0: never; default 500)")
    ap.add_argument("--affinity", type=parse_affinity, default=["none"],
                    help="comma-separated subset of none (the scheduler's choice, as shipped), same (every process on "
                         "one CPU), split (simulator side on one CPU, controller side on another); each is run in turn "
                         "(default: none)")
    ap.add_argument("--profile", action="store_true",
                    help="--lockstep: one more two-process run with both processes under cProfile; top functions of each")
    ap.add_argument("--repeats", type=int, default=3, help="--lockstep repeats (default: 3)")
    ap.add_argument("--relay-parser", choices=("pymavlink", "header"), default="pymavlink",
                    help="--realtime: time_usec via pymavlink parse_buffer or from the payload bytes (default: pymavlink)")
    ap.add_argument("--no-direct-run", dest="direct_run", action="store_false",
                    help="--realtime: skip the second run per rate without the relay (the sim's counters only)")
    ap.add_argument("--warmup", type=float, default=0.5, help="--realtime: sim seconds left out of the percentiles (default 0.5)")
    ap.add_argument("--workdir", type=Path, help="subprocess logs and JSON (default: a new directory under /tmp)")
    ap.add_argument("--json", type=Path, help="write all the numbers here")
    a = ap.parse_args(argv)
    if not (a.lockstep or a.realtime):
        ap.error("choose --lockstep and/or --realtime")
    a.lockstep_duration = a.duration if a.duration is not None else 10.0
    a.realtime_duration = a.realtime_duration or (a.duration if a.duration is not None and not a.lockstep else 600.0)
    workdir = a.workdir or Path(tempfile.mkdtemp(prefix="bench_link-"))
    workdir.mkdir(parents=True, exist_ok=True)

    import pymavlink

    res = {
        "command": [sys.executable, *sys.argv],
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "pymavlink": getattr(pymavlink, "__version__", None) or _dist_version("pymavlink"),
                    "cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "loadavg_start": loadavg()},
        "workdir": str(workdir),
        "git": git_state(),
    }
    head = [f"mavdob link benchmark: Python {res['machine']['python']}, pymavlink {res['machine']['pymavlink']}, "
            f"numpy {np.__version__}, {res['machine']['cpus']} CPUs, load average at start "
            + (" ".join(f"{v:.2f}" for v in res["machine"]["loadavg_start"]) if res["machine"]["loadavg_start"] else "?"),
            f"code: {res['git']}; logs: {workdir}", ""]
    print("\n".join(head), flush=True)
    body = []
    if a.lockstep:
        res["lockstep"] = part_lockstep(a, workdir)
        text = report_lockstep(res["lockstep"])
        print("\n".join(text) + "\n", flush=True)
        body += text + [""]
    if a.realtime:
        res["realtime"] = part_realtime(a, workdir)
        text = report_realtime(res["realtime"])
        print("\n".join(text) + "\n", flush=True)
        body += text + [""]
    res["machine"]["loadavg_end"] = loadavg()
    res["git_end"] = git_state()
    if res["git_end"] != res["git"]:
        print(f"note: the code changed during the run: at the end {res['git_end']}")
    print(f"load average at the end: {' '.join(f'{v:.2f}' for v in res['machine']['loadavg_end'] or [])}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=2, default=float))
    return 0


def git_state() -> str:
    """HEAD and the files that differ from it (read-only git commands): the code the processes ran."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True,
                               text=True, timeout=10).stdout.split("\n")
        changed = [line[3:] for line in dirty if line.strip()]
        return f"git {head}" + (f" + uncommitted changes in {', '.join(changed)}" if changed else " (clean)")
    except (OSError, subprocess.SubprocessError):
        return "git: unknown"


def _dist_version(name: str) -> str | None:
    try:
        import importlib.metadata

        return importlib.metadata.version(name)
    except Exception:  # noqa: BLE001
        return None


if __name__ == "__main__":
    sys.exit(main())
