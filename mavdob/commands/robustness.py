"""``mavdob robustness``: Table II RMS errors through the fault-injecting proxy, in real time.

One case per proxy setting (random loss 0-30 %, a burst channel, delay with jitter); each case runs
``mavdob controller``, ``mavdob proxy`` and ``mavdob-sim --clock realtime`` as three processes (see
``mavdob/studies/robustness.py``), then prints one row per case and the issue's two targets as PASS/FAIL.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavdob.commands.common import positive_arg, scenario_from_args
from mavdob.config import OBSERVER_NAMES
from mavdob.studies.robustness_cases import BURST_FAULTS, CASES, DEFAULT_CASES, JITTER_FAULTS, parse_cases

# 1 kHz in real time is beyond three Python processes on a 2-core machine: with the proxy in the
# loop about half the answers miss their 1 ms period, and the paper scenario, whose observers
# need the answer within the period, diverges loss-free.  500 Hz keeps the paper scenario stable
# (in-process it is stable at 500 Hz, diverges at 250 Hz) and leaves 2 ms for the round trip.
DEFAULT_RATE_HZ = 500.0
DEFAULT_DURATION_S = 10.0

HELP = "Table II RMS errors in real time through the fault proxy: loss 0-30 %, bursts, jitter; PASS/FAIL targets"
EXAMPLE = f"""cases (faults on both directions; --cases takes a comma-separated subset, or lossN for N %):
  {', '.join(n for n in CASES if n.startswith('loss'))}: independent loss
  burst: {BURST_FAULTS} (Gilbert channel; mean burst 4 datagrams)
  jitter: {JITTER_FAULTS}

targets: nothing crashes in any case; position RMS within 2x the loss-free case up to 10 % loss.
exit status: 0 both targets pass, 1 a target fails, 2 bad arguments.

examples:
  mavdob robustness --json out/robustness.json      # all 8 cases, 10 s each, ~2 min
  mavdob robustness --cases loss0,loss10 --duration 3 --out /tmp/rob
  mavdob robustness --rate 1000 --observer conventional --no-tlog
"""


def _cases(text: str):
    try:
        return parse_cases(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper", help="built-in name or a TOML file (default: paper)")
    p.add_argument("--observer", choices=OBSERVER_NAMES, default="proposed", help="disturbance observer (default: proposed)")
    p.add_argument("--cases", type=_cases, default=[CASES[n] for n in DEFAULT_CASES],
                   help=f"comma-separated subset of {','.join(CASES)} (default: all)")
    p.add_argument("--duration", type=positive_arg, default=DEFAULT_DURATION_S,
                   help=f"seconds of real time per case (default: {DEFAULT_DURATION_S:g})")
    p.add_argument("--rate", type=positive_arg, default=DEFAULT_RATE_HZ,
                   help=f"link and control rate, Hz, for both processes (default: {DEFAULT_RATE_HZ:g}; the "
                        "scenario's 1 kHz misses most deadlines in real time on a small machine)")
    p.add_argument("--seed", type=int, default=1, help="the proxy's fault seed, the same for every case (default: 1)")
    p.add_argument("--out", type=Path, default=Path("out/robustness"),
                   help="folder for records, tlogs, the processes' --json and stderr (default: out/robustness)")
    p.add_argument("--no-tlog", action="store_true", help="do not write tlogs (less CPU per sample)")
    p.add_argument("--json", type=Path, help="write every case's entries and counters and the targets here")


def run(args) -> int:
    from mavdob.studies.robustness import format_table, run_all, scenario_for

    scenario = scenario_from_args(args.scenario, args.duration, "mavdob robustness")
    if scenario is None:
        return 2
    if not 10.0 <= args.rate <= 20000.0:
        print(f"mavdob robustness: --rate must be in [10, 20000] Hz, got {args.rate:g}", file=sys.stderr)
        return 2
    names = [c.name for c in args.cases]
    if len(set(names)) != len(names):
        print("mavdob robustness: a case is named twice in --cases", file=sys.stderr)
        return 2
    scenario = scenario_for(scenario, args.rate, args.duration)
    report = run_all(args.cases, scenario_arg=args.scenario, scenario=scenario, observer=args.observer,
                     rate_hz=args.rate, duration_s=args.duration, seed=args.seed, out=args.out,
                     tlogs=not args.no_tlog)
    print(format_table(report))
    print(f"records, tlogs and process outputs in {args.out}/")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    ok = all(t["pass"] is not False for t in report["targets"].values())
    return 0 if ok else 1
