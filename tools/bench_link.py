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

The parts: tools/bench_lockstep.py (1), tools/bench_realtime.py (2), their peer processes in
tools/bench_peers.py, the shared timing code in tools/benchlib.py; floods: tools/bench_flood.py.

1. ``--lockstep``: steps/s of the lockstep loop against its floor (tools/bench_lockstep.py says how);
2. ``--realtime``: latency and deadlines in real time, through a timing relay (tools/bench_realtime.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from benchlib import make_workdir, parse_affinity, parse_rates, run_footer, run_header


def parse_wakeup(text: str) -> list[str]:
    modes = [m.strip() for m in text.split(",") if m.strip()]
    if not modes or any(m not in ("as-is", "fast") for m in modes):
        raise argparse.ArgumentTypeError("--cpu-wakeup: comma-separated as-is, fast")
    return modes


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--peer"]:
        from bench_peers import peer_main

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
    ap.add_argument("--cpu-wakeup", type=parse_wakeup, default=["as-is"],
                    help="comma-separated subset of as-is (the machine's idle states as they are) and fast (a Linux PM "
                         "QoS request of 0 us held for the whole part, floors included, as mavdob fly holds it: "
                         "mavdob.link.wakeup); --lockstep runs once per mode (default: as-is)")
    ap.add_argument("--profile", action="store_true",
                    help="--lockstep: one more two-process run with both processes under cProfile; top functions of each")
    ap.add_argument("--unsigned", dest="signing", action="store_false",
                    help="--lockstep: the two processes without --signing-key (default: signed, as the target asks)")
    ap.add_argument("--repeats", type=int, default=3, help="--lockstep repeats (default: 3)")
    ap.add_argument("--base", type=Path, metavar="DIR",
                    help="--lockstep: in each repeat, also fly the two processes of the tree at DIR (a copy of a "
                         "base commit, e.g. from git archive; its kernels compiled), right after this tree's, so "
                         "that the two are compared under the same load")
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
    workdir = make_workdir(a.workdir, "bench_link-")
    res, head = run_header("mavdob link benchmark", workdir)
    print("\n".join(head), flush=True)
    body = []
    if a.lockstep:
        from contextlib import nullcontext

        from bench_lockstep import part_lockstep, report_lockstep
        from mavdob.link.wakeup import CpuLatencyRequest

        for mode in a.cpu_wakeup:
            key = "lockstep" if mode == a.cpu_wakeup[0] else f"lockstep_{mode}"
            with CpuLatencyRequest(0) if mode == "fast" else nullcontext() as request:
                if request is not None and not request.granted:
                    print(f"--cpu-wakeup fast: {request.reason}; skipped", flush=True)
                    continue
                res[key] = part_lockstep(a, workdir)
            res[key]["cpu_wakeup"] = mode
            text = [f"--- CPU wake-up: {mode}" + (" (PM QoS request of 0 us held: floors and flights alike)"
                                                   if mode == "fast" else " (the machine's idle states as they are)")]
            text += report_lockstep(res[key])
            print("\n".join(text) + "\n", flush=True)
            body += text + [""]
    if a.realtime:
        from bench_realtime import part_realtime, report_realtime

        res["realtime"] = part_realtime(a, workdir)
        text = report_realtime(res["realtime"])
        print("\n".join(text) + "\n", flush=True)
        body += text + [""]
    run_footer(res, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
