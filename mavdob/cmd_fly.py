"""``mavdob fly``: the main job.  Simulator and controller as two OS processes on loopback UDP.

For each observer it starts ``mavdob controller`` (listening, ``udpin``) and ``mavdob-sim``
(speaking first, ``udpout``) on a free port, flies the scenario in lockstep, and merges the two
processes' records on the sensor sample time ``time_usec``: the simulator's true state and the
controller's desired angles give the errors of eq. (22) and (34), exactly as the in-process run
computes them.  Then it prints the Table II comparison and writes tlogs, records and figures.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .cmd_common import parse_observers, scenario_from_args
from .config import OBSERVER_NAMES

HELP = "fly a scenario with simulator and controller as two processes over MAVLink and print Table II"
EXAMPLE = """examples:
  mavdob fly                                        # paper scenario, all observers, output in out/fly
  mavdob fly --scenario realistic --observers proposed --json out/fly.json
  mavdob fly --duration 5 --compare-inprocess       # also run in-process and print the difference
"""
# How long a process may take beyond the simulated duration before we call it hung (s):
# lockstep at 1 kHz runs several times faster than real time, so 5x the duration is generous.
HANG_FACTOR = 5.0
HANG_MARGIN_S = 60.0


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


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly_one(scenario_arg: str, scenario, observer: str, out: Path, duration_s: float) -> dict:
    """Run both processes for one observer; returns the paths of their outputs."""
    port = free_udp_port()
    stem = out / observer
    paths = {k: Path(f"{stem}-{k}") for k in ("sim.tlog", "ctl.tlog", "sim.npz", "ctl.npz", "sim.json", "ctl.json")}
    common = ["--scenario", scenario_arg]
    ctl_cmd = [sys.executable, "-m", "mavdob.cli", "controller", "--connect", f"udpin:127.0.0.1:{port}", *common,
               "--observer", observer, "--rate", str(scenario.control_rate_hz),
               "--tlog", str(paths["ctl.tlog"]), "--record", str(paths["ctl.npz"]), "--json", str(paths["ctl.json"])]
    sim_cmd = [sys.executable, "-m", "sim_bridge.cli", "--connect", f"udpout:127.0.0.1:{port}", *common,
               "--seed", str(scenario.seed), "--duration", str(duration_s), "--clock", "lockstep",
               "--tlog", str(paths["sim.tlog"]), "--record", str(paths["sim.npz"]), "--json", str(paths["sim.json"])]
    timeout = HANG_FACTOR * duration_s + HANG_MARGIN_S
    ctl = subprocess.Popen(ctl_cmd)
    try:
        time.sleep(0.3)  # let the controller bind before the simulator speaks
        sim = subprocess.run(sim_cmd, timeout=timeout)
        # Exit code 1 is a flight that diverged: a result for the table, not a failure.
        if sim.returncode not in (0, 1):
            raise RuntimeError(f"mavdob-sim exited with {sim.returncode} (observer {observer})")
    finally:
        ctl.terminate()
        try:
            ctl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            ctl.kill()
            ctl.wait()
    return paths


def run_from_records(scenario, observer: str, sim_npz: Path, ctl_npz: Path, diverged_at_s=None):
    """Join the simulator's true state and the controller's record on time_usec -> a RunResult.

    The errors are those of the in-process run (experiment.error_vector): e = desired - actual,
    with the desired angles the controller used for that sample.
    """
    from sim_bridge.disturbances import PeriodicDisturbance

    from .experiment import RunResult, error_vector

    sim = np.load(sim_npz)
    ctl = np.load(ctl_npz)
    ctl_index = {int(t): i for i, t in enumerate(ctl["t_usec"])}
    pairs = [(i, ctl_index[int(t)]) for i, t in enumerate(sim["t_usec"]) if int(t) in ctl_index]
    si = np.array([i for i, _ in pairs], dtype=int)
    ci = np.array([j for _, j in pairs], dtype=int)
    t_usec = sim["t_usec"][si].astype(np.int64)
    t_s = (t_usec - t_usec[0]) / 1e6 if t_usec.size else np.zeros(0)
    setpoint = scenario.reference.setpoint_m
    state = np.zeros((si.size, 9))
    state[:, 0:3] = sim["pos_nwu"][si]
    state[:, 6:9] = sim["euler_nwu"][si]
    euler_d = ctl["euler_d_nwu"][ci]
    error = np.array([error_vector(setpoint, x, ed) for x, ed in zip(state, euler_d)]).reshape(-1, 6)
    disturbance = PeriodicDisturbance(scenario.disturbance, scenario.vehicle)
    return RunResult(
        scenario=scenario.name,
        observer=observer,
        dt_s=scenario.dt_s,
        t_s=t_s,
        error=error,
        position_m=state[:, 0:3],
        euler_rad=state[:, 6:9],
        euler_d_rad=euler_d,
        disturbance=np.array([disturbance(t) for t in t_s]).reshape(-1, 6),
        estimate=np.hstack([ctl["f_hat"][ci], ctl["tau_hat"][ci]]).reshape(-1, 6),
        omega_rad_s=ctl["omega_cmd"][ci],
        saturated=ctl["saturated"][ci].astype(bool),
        diverged_at_s=diverged_at_s,
    )


def run(args) -> int:
    from .cmd_table2 import write_plots
    from .experiment import format_table2, summarize, table2

    scenario = scenario_from_args(args.scenario, args.duration, "mavdob fly")
    if scenario is None:
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for observer in args.observers:
        print(f"flying '{scenario.name}' with observer '{observer}' ...", file=sys.stderr)
        paths = fly_one(args.scenario, scenario, observer, args.out, scenario.duration_s)
        sim_summary = json.loads(paths["sim.json"].read_text())
        diverged_at = None
        if sim_summary.get("status") == "diverged":
            diverged_at = sim_summary["steps"] * sim_summary["dt_us"] / 1e6
        results[observer] = run_from_records(scenario, observer, paths["sim.npz"], paths["ctl.npz"], diverged_at)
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
