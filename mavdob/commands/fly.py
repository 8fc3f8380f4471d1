"""``mavdob fly``: the main job.  Simulator and controller as two OS processes on loopback UDP.

The flights themselves are in :mod:`mavdob.studies.fly`; this module parses the arguments, prints
the Table II comparison and writes tlogs, records and figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavdob.commands.common import parse_observers, scenario_from_args
from mavdob.config import OBSERVER_NAMES

HELP = "fly a scenario with simulator and controller as two processes over MAVLink and print Table II"
EXAMPLE = """examples:
  mavdob fly                                        # paper scenario, all observers, output in out/fly
  mavdob fly --scenario realistic --observers proposed --json out/fly.json
  mavdob fly --duration 5 --compare-inprocess       # also run in-process and print the difference
  # as PX4 flies its simulators: raw sensors only, the controller estimates its own state
  mavdob fly --scenario realistic --profile px4 --state-source estimate --observers conventional,proposed
  # every message signed (MAVLink 2 signing) and checked by each process's guard
  head -c 32 /dev/urandom > link.key && mavdob fly --observers proposed --signing-key link.key
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper", help="built-in name or a TOML file (default: paper)")
    p.add_argument("--observers", type=parse_observers, default=list(OBSERVER_NAMES),
                   help=f"comma-separated subset of {','.join(OBSERVER_NAMES)} (default: all)")
    p.add_argument("--duration", type=float, help="override the scenario's duration (s)")
    p.add_argument("--out", type=Path, default=Path("out/fly"), help="folder for tlogs, records, figures (default: out/fly)")
    p.add_argument("--json", type=Path, help="write the table as JSON here (same form as 'mavdob table2 --json')")
    p.add_argument("--no-plots", action="store_true", help="do not write figures")
    p.add_argument("--compare-inprocess", action="store_true",
                   help="also run the in-process Table II and print the largest difference")
    p.add_argument("--profile", choices=("default", "px4"), default="default",
                   help="what the simulator sends: px4 = only HEARTBEAT, HIL_SENSOR, HIL_GPS and, on request, "
                        "HIL_STATE_QUATERNION, as PX4's simulators (mavdob-sim --profile; default: default)")
    p.add_argument("--state-source", choices=("auto", "attitude", "hil-state", "estimate"), default="auto",
                   help="where the controller takes its state from (mavdob controller --state-source; default: auto)")
    p.add_argument("--cpu-wakeup", choices=("fast", "as-is"), default="fast",
                   help="fast: hold a Linux PM QoS request (/dev/cpu_dma_latency = 0 us) during the flights, so that "
                        "idle CPUs answer lockstep's wake-ups at once (root only; refused quietly otherwise, and said "
                        "so); as-is: leave the machine's idle states alone (default: fast)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="both processes sign every message with this key and accept only messages signed with "
                        "it (their --signing-key: 32 raw bytes, 64 hex digits or a passphrase)")


def run(args) -> int:
    from contextlib import nullcontext

    from mavdob.commands.table2 import write_plots
    from mavdob.link.wakeup import CpuLatencyRequest
    from mavdob.studies.experiment import format_table2, summarize, table2

    scenario = scenario_from_args(args.scenario, args.duration, "mavdob fly")
    if scenario is None:
        return 2
    link_args = []
    if args.signing_key is not None:
        from mavdob.link.signing import KeyFileError, load_key

        try:  # a bad key file is refused here, before two processes start only to refuse it each
            load_key(args.signing_key, warn=lambda _text: None)  # each process warns for itself
        except KeyFileError as exc:
            print(f"mavdob fly: --signing-key: {exc}", file=sys.stderr)
            return 2
        link_args = ["--signing-key", str(args.signing_key)]
    args.out.mkdir(parents=True, exist_ok=True)
    # Lockstep wakes a sleeping process at every message: keep idle CPUs from halting meanwhile
    with CpuLatencyRequest(0) if args.cpu_wakeup == "fast" else nullcontext() as wakeup:
        if wakeup is not None:
            print(wakeup.describe(), file=sys.stderr)
        results = fly_all(args, scenario, link_args)
    summaries = {obs: summarize(r, scenario.settle_time_s) for obs, r in results.items()}
    table = {"scenario": scenario.name, "settle_time_s": scenario.settle_time_s, "observers": summaries}
    print(format_table2(table))
    print(f"tlogs and records in {args.out}/")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(table, indent=2))
    if args.compare_inprocess:
        inproc, _ = table2(scenario, args.observers)
        print(compare_tables(table, inproc))
    if not args.no_plots:
        write_plots(scenario, results, args.out / "figures")
    return 0


def fly_all(args, scenario, link_args: list[str]) -> dict:
    """Each observer's two-process flight, one after the other -> {observer: RunResult}."""
    from mavdob.studies.fly import fly_one, run_from_records

    results = {}
    for observer in args.observers:
        print(f"flying '{scenario.name}' with observer '{observer}' ...", file=sys.stderr)
        paths = fly_one(args.scenario, scenario, observer, args.out, scenario.duration_s,
                        sim_args=["--profile", args.profile, *link_args],
                        ctl_args=["--state-source", args.state_source, *link_args])
        sim_summary = json.loads(paths["sim.json"].read_text())
        print(link_line(sim_summary, signed=bool(link_args)), file=sys.stderr)
        diverged_at = None
        if sim_summary.get("status") == "diverged":
            diverged_at = sim_summary["steps"] * sim_summary["dt_us"] / 1e6
        results[observer] = run_from_records(scenario, observer, paths["sim.npz"], paths["ctl.npz"], diverged_at)
    return results


def link_line(sim_summary: dict, signed: bool) -> str:
    """The simulator's own account of the flight's link: steps per second of wall time (its JSON's
    steps_per_s: the steps after the first answer over the flight's wall time)."""
    rate, steps = sim_summary.get("steps_per_s"), sim_summary.get("steps")
    how = "signed" if signed else "unsigned"
    if not rate:
        return f"  link: {steps} steps ({how}), too few to time"
    dt_s = sim_summary.get("dt_us", 0) / 1e6
    x = f", {rate * dt_s:.2f}x real time" if dt_s else ""
    return f"  link: {steps} steps, {rate:.0f} steps/s of wall time{x} (lockstep, {how}, the simulator's count)"


def compare_tables(two_process: dict, in_process: dict) -> str:
    """Largest relative difference between two Table II dicts, per observer."""
    lines = ["two-process vs in-process (largest relative difference over the Table II entries):"]
    for obs, a in two_process["observers"].items():
        b = in_process["observers"].get(obs, {})
        diffs = [
            abs(a[k] - b[k]) / max(abs(b[k]), 1e-12)
            for k in a
            if isinstance(a.get(k), float) and isinstance(b.get(k), float) and k != "saturated_fraction"
        ]
        status = f"{a['status']} / {b.get('status')}"
        lines.append(f"  {obs}: {max(diffs) if diffs else float('nan'):.3g}  ({status})")
    return "\n".join(lines)
