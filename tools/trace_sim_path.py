#!/usr/bin/env python
"""Where the simulator's lockstep step goes: the path from the answer's arrival to the next sendto.

  python tools/trace_sim_path.py [--duration 5] [--unsigned] [--cpu] [--scenario paper] [--observer proposed]

Starts ``mavdob controller`` (udpin, as shipped, signed unless --unsigned) and runs ``mavdob-sim``'s
``main`` in this process with time stamps (``time.perf_counter_ns``) taken at the points below, by
wrapping the functions named (each wrapper adds about 0.1-0.3 µs).  Per step k of the flight,
after the first answer:

  ready     select() in ``Receiver._read`` returns: the answer to sample k-1 has arrived
  fed       ``guard.feed`` returns (header checks, pymavlink ``decode`` with CRC and signature,
            content checks); ``decode`` alone is timed inside it
  stepped   ``SimBridge.diverged_check_and_step`` returns (command decoded and applied, RK4)
  measured  ``Simulator.measure`` returns (sensors of sample k)
  built     ``outgoing.sample_messages`` returns (the messages of sample k)
  write     ``conn.write`` is called (the one sendto of sample k); ``pack`` (pymavlink's framing,
            CRC and signing of each message) is timed inside the send
  sent      ``conn.write`` returns
  idle      the next ``select`` is called: the simulator has nothing left to do before the answer

``--cpu``: the stamps are this thread's CPU time (``time.thread_time_ns``, a system call each, about
0.5 µs) instead of the wall clock, so that a segment does not count the time the process was
scheduled out: on a loaded machine the wall-clock segments mostly measure the other processes.
(Waiting in select costs no CPU time: with --cpu the "write -> sent" segment is the send's own cost.)

Prints medians (and p90) per segment in µs.  "path" = write - ready: what the controller waits for
on the simulator's side of the chain; "python" = path - decode - pack: the Python the issue asks to
bring under ~50 µs.  "after" = idle - sent: the work done after the send, overlapping the controller.
"""

from __future__ import annotations

import argparse
import os
import select as _select
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import HOST, REPO, free_udp_port, stop_process, wait_bound  # noqa: E402

import numpy as np  # noqa: E402

POINTS = ("ready", "fed", "stepped", "measured", "built", "write", "sent", "idle")


CLOCK = time.perf_counter_ns  # --cpu: time.thread_time_ns


class Trace:
    """Per-step time stamps (ns) and the decode / pack time summed within each step."""

    def __init__(self, n: int):
        self.t = {p: np.zeros(n + 2, dtype=np.int64) for p in POINTS}
        self.decode = np.zeros(n + 2, dtype=np.int64)
        self.pack = np.zeros(n + 2, dtype=np.int64)
        self.k = 0  # the step being traced: advanced at each write
        self.n = n

    def mark(self, point: str) -> None:
        if self.k <= self.n:
            self.t[point][self.k] = CLOCK()


def install(trace: Trace) -> None:
    """Wrap the functions the points are taken in (module docstring)."""
    from pymavlink.dialects.v20 import common as D

    from mavdob.link import connection
    from sim_bridge import bridge, simulator

    clock = CLOCK

    class Select:  # connection.select, as seen by Receiver._read
        @staticmethod
        def select(r, w, x, timeout):
            trace.mark("idle") if timeout > 0 else None
            out = _select.select(r, w, x, timeout)
            if out[0]:
                trace.mark("ready")
            return out

    connection.select = Select

    def mark_after(owner, name: str, point: str) -> None:
        """owner.name, wrapped: the point is marked when it returns."""
        fn = getattr(owner, name)

        def traced(*a, **kw):
            out = fn(*a, **kw)
            trace.mark(point)
            return out

        setattr(owner, name, traced)

    mark_after(simulator.Simulator, "measure", "measured")
    mark_after(bridge.SimBridge, "diverged_check_and_step", "stepped")
    mark_after(bridge, "sample_messages", "built")  # SimBridge.sample_messages calls the module's
    for cls in (D.MAVLink_heartbeat_message, D.MAVLink_hil_gps_message, D.MAVLink_attitude_message,
                D.MAVLink_local_position_ned_message, D.MAVLink_hil_sensor_message,
                D.MAVLink_hil_state_quaternion_message):
        def traced_pack(self, mav, force_mavlink1=False, _pack=cls.pack):
            t0 = clock()
            out = _pack(self, mav, force_mavlink1=force_mavlink1)
            if trace.k <= trace.n:
                trace.pack[trace.k] += clock() - t0
            return out

        cls.pack = traced_pack
    init = bridge.SimBridge.__init__

    def traced_init(self, conn, *a, **kw):
        init(self, conn, *a, **kw)
        guard = self.guard
        decode = guard.parser.decode
        mark_after(guard, "feed", "fed")

        def traced_decode(buf):
            t0 = clock()
            out = decode(buf)
            if trace.k <= trace.n:
                trace.decode[trace.k] += clock() - t0
            return out

        guard.parser.decode = traced_decode
        write = conn.write

        def traced_write(buf):
            trace.mark("write")
            write(buf)
            trace.mark("sent")
            trace.k += 1

        conn.write = traced_write

    bridge.SimBridge.__init__ = traced_init


def report(trace: Trace, skip: int) -> list[str]:
    t = trace.t
    # step k: ready/fed/stepped are those of the answer to k-1, taken before sample k's write
    sl = slice(skip, trace.k - 1)

    def seg(a, b):
        return (t[b][sl] - t[a][sl]) * 1e-3

    rows = [
        ("ready -> fed (guard.feed)", seg("ready", "fed")),
        ("   of which pymavlink decode", trace.decode[sl] * 1e-3),
        ("fed -> stepped (handle, apply, RK4, checks)", seg("fed", "stepped")),
        ("stepped -> measured (rows, measure)", seg("stepped", "measured")),
        ("measured -> built (sample_messages)", seg("measured", "built")),
        ("built -> write (pack, sign, join)", seg("built", "write")),
        ("   of which pymavlink pack + sign", trace.pack[sl] * 1e-3),
        ("write -> sent (sendto)", seg("write", "sent")),
        ("PATH ready -> write", seg("ready", "write")),
        ("PYTHON on the path (path - decode - pack)", seg("ready", "write") - (trace.decode[sl] + trace.pack[sl]) * 1e-3),
    ]
    after = (t["idle"][slice(skip + 1, trace.k)] - t["sent"][slice(skip, trace.k - 1)]) * 1e-3
    rows.append(("AFTER sent -> next select (record, counters)", after))
    out = [f"{'segment':<48} {'p50 us':>8} {'p90 us':>8}"]
    for name, v in rows:
        out.append(f"{name:<48} {np.median(v):8.1f} {np.percentile(v, 90):8.1f}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--observer", default="proposed")
    ap.add_argument("--unsigned", action="store_true")
    ap.add_argument("--cpu", action="store_true", help="stamp with this thread's CPU time, not the wall clock")
    a = ap.parse_args()
    if a.cpu:
        global CLOCK
        CLOCK = time.thread_time_ns
    work = Path(tempfile.mkdtemp(prefix="trace-sim-"))
    port = free_udp_port()
    key_args = []
    if not a.unsigned:
        key = work / "link.key"
        key.write_bytes(os.urandom(32))
        key.chmod(0o600)
        key_args = ["--signing-key", str(key)]
    ctl = subprocess.Popen([sys.executable, "-m", "mavdob", "controller", "--connect", f"udpin:{HOST}:{port}",
                            "--scenario", a.scenario, "--observer", a.observer, "--rate", "1000", *key_args],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=open(work / "ctl.log", "w"))
    try:
        wait_bound(port, ctl)
        n = int(round(a.duration * 1000))
        trace = Trace(n)
        install(trace)
        from sim_bridge.cli import main as sim_main

        code = sim_main(["--connect", f"udpout:{HOST}:{port}", "--scenario", a.scenario, "--duration", f"{a.duration:g}",
                         "--json", str(work / "sim.json"), *key_args])
    finally:
        stop_process(ctl, 10.0)
    print(f"load average {os.getloadavg()[0]:.2f}; {'unsigned' if a.unsigned else 'signed'}; sim exit {code}; "
          f"{trace.k} steps traced; {'thread CPU time' if a.cpu else 'wall clock'}")
    print("\n".join(report(trace, skip=50)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
