"""Shared code of the link benchmarks under tools/ (bench_lockstep, bench_realtime, bench_flood).

Timing and CPU accounting of the machine and of our processes (``CpuMeter``, ``ProcSampler``), the
two processes as shipped (``run_two_process``), ports, affinity, the messages of one step
(``StepMessages``), the peer processes (``tools/bench_peers.py``), tables and the run header.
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

from benchreport import *  # noqa: E402,F401,F403  (tables, header/footer, parsers: re-exported for the scripts)
from benchreport import _load_text, loadavg  # noqa: E402,F401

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
# scenarios and peers


def scenario_for(name: str, rate_hz: float, duration_s: float | None = None):
    from mavdob.config import load_scenario

    sc = load_scenario(name)
    changes = {"control_rate_hz": rate_hz}
    if duration_s is not None:
        changes["duration_s"] = duration_s
    return dataclasses.replace(sc, **changes)


def start_peer(side: str, *args: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve().parent / "bench_peers.py"), "--peer", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pin(proc, side)
    return proc


def run_two_process(scenario_name: str, rate: float, duration: float, observer: str, clock: str, workdir: Path,
                    tag: str, relay=None, profile: bool = False, signing: bool = False, repo: Path = REPO) -> dict:
    """The controller (udpin) and the simulator (udpout) as shipped; with ``signing`` both sign and
    check every message (``--signing-key``, a fresh key in WORKDIR/TAG.key); with ``relay`` (a TimingRelay
    factory taking the controller's port) the simulator speaks to the relay instead; with ``profile``
    both run under ``python -m cProfile -o WORKDIR/TAG-{ctl,sim}.prof``.  ``repo``: the tree both
    processes run from (their working directory: ``python -m`` imports its packages)."""
    py = sys.executable
    prof = {"controller": workdir / f"{tag}-ctl.prof", "sim": workdir / f"{tag}-sim.prof"}
    wrap = (lambda who: [py, "-c", PROFILE_WRAPPER, str(prof[who])]) if profile else (lambda who: [py])  # noqa: E731
    pc = free_udp_port()
    ctl_json, sim_json = workdir / f"{tag}-ctl.json", workdir / f"{tag}-sim.json"
    for p in (ctl_json, sim_json):
        p.unlink(missing_ok=True)
    key_args = []
    if signing:
        key = workdir / f"{tag}.key"
        key.write_bytes(os.urandom(32))
        key.chmod(0o600)
        key_args = ["--signing-key", str(key)]
    ctl_cmd = [*wrap("controller"), *(["mavdob.commands.cli"] if profile else ["-m", "mavdob"]), "controller", "--connect", f"udpin:{HOST}:{pc}", "--scenario", scenario_name,
               "--observer", observer, "--rate", f"{rate:g}", "--json", str(ctl_json), *key_args]
    out = {"controller_cmd": ctl_cmd}
    ctl_log = open(workdir / f"{tag}-ctl.log", "w")
    sim_log = open(workdir / f"{tag}-sim.log", "w")
    ctl = subprocess.Popen(ctl_cmd, cwd=repo, stdout=ctl_log, stderr=subprocess.STDOUT)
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
                   "--clock", clock, "--rate", f"{rate:g}", "--duration", f"{duration:g}", "--json", str(sim_json), *key_args]
        out["sim_cmd"] = sim_cmd
        c0 = _children_cpu_s()
        meter = CpuMeter(track=[ctl])
        sim = subprocess.Popen(sim_cmd, cwd=repo, stdout=sim_log, stderr=subprocess.STDOUT)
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
