#!/usr/bin/env python
"""Speed of the in-process Table II run: whole runs, a per-step breakdown, and RotorPy side by side.

Not a test: a script that prints a table (and optionally writes JSON).

  python tools/bench_inprocess.py                      # paper scenario, 40 s, all observers
  python tools/bench_inprocess.py --duration 10 --observers conventional,proposed --json out/bench.json
  python tools/bench_inprocess.py --duration 5 --profile proposed --no-rotorpy

What it measures, on one core (the process pins itself to one CPU when the OS allows it):

1. whole run: ``mavdob.studies.experiment.run_inprocess`` per observer, wall time and the ratio of
   simulated time to wall time ("x real time"); 1b. the same with ``run_compiled`` (the compiled
   loop of studies/batch.py, what ``mavdob table2`` runs);
2. per control step: the same loop instrumented with ``time.perf_counter`` around
   ``Simulator.step`` (plant: RK4 over one control period), ``Simulator.measure`` (sensors) and
   ``ControllerCore.update`` (observers + controller + mixer); what run_inprocess spends besides
   these (recording, error vector, disturbance for the log) is the difference to the whole run;
3. RotorPy (``pip install rotorpy``; a peer simulator, not a dependency of this project): its
   ``Multirotor`` flown for the same duration at the same step with a trivial hover controller,
   once through ``Multirotor.step`` as shipped (scipy ``solve_ivp``, RK45) and once with its
   right-hand side under a fixed-step RK4 like ours.  Skipped, with the reason, if it does not import.

Target: 50x real time at 1 kHz with RK4, i.e. 20 us per control step.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # tiny matrices: threads only add noise

import argparse  # noqa: E402
import cProfile  # noqa: E402
import dataclasses  # noqa: E402
import gc  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from mavdob.config import OBSERVER_NAMES, load_scenario  # noqa: E402
from mavdob.control.core import ControllerCore  # noqa: E402
from mavdob.studies.experiment import DIVERGED_ANGLE_RAD, DIVERGED_POSITION_M, run_compiled, run_inprocess  # noqa: E402
from sim_bridge.simulator import Simulator  # noqa: E402

from benchlib import table  # noqa: E402  (tools/: the shared report code)

TARGET_REAL_TIME = 50.0  # x real time at the scenario's rate
TARGET_RATE_HZ = 1000.0


def pin_one_core() -> str:
    """Pin this process to one CPU (the lowest it may use); returns a description."""
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return f"pinned to cpu {cpu} of {os.cpu_count()}"


def stats_us(samples_s: np.ndarray) -> dict:
    us = 1e6 * np.asarray(samples_s)
    if us.size == 0:
        return {"mean": math.nan, "median": math.nan, "p99": math.nan}
    return {"mean": float(us.mean()), "median": float(np.median(us)), "p99": float(np.percentile(us, 99))}


# --- ours ---------------------------------------------------------------------------------------


def bench_whole(scenario, observer: str, runner=run_inprocess) -> dict:
    """One run (run_inprocess: Python per step; run_compiled: the compiled loop, as Table II runs it),
    construction included."""
    gc.collect()
    t0 = time.perf_counter()
    r = runner(scenario, observer)
    wall = time.perf_counter() - t0
    steps = r.t_s.size
    sim_s = steps * scenario.dt_s
    return {
        "steps": steps,
        "simulated_s": sim_s,
        "wall_s": wall,
        "x_real_time": sim_s / wall,
        "us_per_step": 1e6 * wall / steps,
        "diverged_at_s": r.diverged_at_s,
    }


def bench_breakdown(scenario, observer: str) -> dict:
    """The control loop of run_inprocess without its recording, each call timed on its own."""
    rng = np.random.default_rng(scenario.seed)
    sim = Simulator(scenario, rng)
    core = ControllerCore.from_scenario(scenario, observer)
    n = scenario.steps
    t_measure, t_core, t_plant = np.zeros(n), np.zeros(n), np.zeros(n)
    setpoint = np.asarray(scenario.reference.setpoint_m)
    clock = time.perf_counter
    done = 0
    gc.collect()
    start = clock()
    for k in range(n):
        t0 = clock()
        m = sim.measure()
        t1 = clock()
        cmd = core.update(m)
        t2 = clock()
        s = sim.state
        if np.max(np.abs(setpoint - s[0:3])) > DIVERGED_POSITION_M or np.max(np.abs(s[6:8])) > DIVERGED_ANGLE_RAD:
            break
        t3 = clock()
        try:
            sim.step(cmd.omega_rad_s)
        except FloatingPointError:
            break
        t4 = clock()
        t_measure[k], t_core[k], t_plant[k] = t1 - t0, t2 - t1, t4 - t3
        done = k + 1
    loop = clock() - start
    out = {
        "steps": done,
        "plant_us": stats_us(t_plant[:done]),
        "sensors_us": stats_us(t_measure[:done]),
        "core_us": stats_us(t_core[:done]),
        "loop_us_per_step": 1e6 * loop / max(done, 1),
    }
    # perf_counter's own cost, to read the small numbers against
    c = [clock() for _ in range(10001)]
    out["timer_overhead_us"] = 1e6 * float(np.median(np.diff(c)))
    return out


def profile_run(scenario, observer: str, top: int = 15) -> str:
    prof = cProfile.Profile()
    prof.enable()
    run_inprocess(scenario, observer)
    prof.disable()
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats("tottime").print_stats(top)
    return buf.getvalue()


# --- RotorPy ------------------------------------------------------------------------------------


def bench_rotorpy(duration_s: float, dt_s: float, params: str) -> dict:
    """RotorPy's Multirotor hovering under a trivial controller, for the same time at the same step."""
    try:
        import importlib
        import importlib.metadata

        from rotorpy.vehicles.multirotor import Multirotor

        quad_params = importlib.import_module(f"rotorpy.vehicles.{params}_params").quad_params
        version = importlib.metadata.version("rotorpy")
    except Exception as exc:  # noqa: BLE001 - any failure means "no comparison"
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}"}

    p = quad_params
    g = 9.81  # RotorPy's own
    w_hover = math.sqrt(p["mass"] * g / (4.0 * p["k_eta"]))
    w_min, w_max = p["rotor_speed_min"], p["rotor_speed_max"]
    initial = {
        "x": np.array([0.0, 0.0, 1.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, w_hover),
    }
    n = int(round(duration_s / dt_s))

    def hover(z, vz):
        """Trivial hover: collective thrust from a PD on altitude, no attitude control needed at rest."""
        thrust = p["mass"] * (g + 4.0 * (1.0 - z) - 3.0 * vz)
        w = math.sqrt(max(thrust, 0.0) / (4.0 * p["k_eta"]))
        return np.full(4, min(max(w, w_min), w_max))

    out = {"available": True, "version": version, "params": params, "steps": n, "variants": {}}

    # (a) as shipped: Multirotor.step -> scipy.integrate.solve_ivp (RK45) over each step
    vehicle = Multirotor(p, initial_state=initial, control_abstraction="cmd_motor_speeds")
    state = {k: v.copy() for k, v in initial.items()}
    t_plant = np.zeros(n)
    clock = time.perf_counter
    gc.collect()
    start = clock()
    for k in range(n):
        control = {"cmd_motor_speeds": hover(state["x"][2], state["v"][2])}
        t0 = clock()
        state = vehicle.step(state, control, dt_s)
        t_plant[k] = clock() - t0
    wall = clock() - start
    out["variants"]["Multirotor.step (solve_ivp RK45)"] = {
        "wall_s": wall, "x_real_time": duration_s / wall, "us_per_step": 1e6 * wall / n,
        "plant_us": stats_us(t_plant), "final_z_m": float(state["x"][2]),
    }

    # (b) its right-hand side under our integrator: fixed-step RK4, four evaluations per step
    rhs = getattr(vehicle, "_s_dot_fn", None)
    if rhs is not None:
        s = Multirotor._pack_state(initial)
        t_plant = np.zeros(n)
        gc.collect()
        start = clock()
        for k in range(n):
            cmd = hover(s[2], s[5])
            t0 = clock()
            k1 = rhs(0.0, s, cmd)
            k2 = rhs(0.0, s + 0.5 * dt_s * k1, cmd)
            k3 = rhs(0.0, s + 0.5 * dt_s * k2, cmd)
            k4 = rhs(0.0, s + dt_s * k3, cmd)
            s = s + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            s[6:10] /= np.linalg.norm(s[6:10])
            t_plant[k] = clock() - t0
        wall = clock() - start
        out["variants"]["its _s_dot_fn under fixed RK4"] = {
            "wall_s": wall, "x_real_time": duration_s / wall, "us_per_step": 1e6 * wall / n,
            "plant_us": stats_us(t_plant), "final_z_m": float(s[2]),
        }
    return out


# --- report -------------------------------------------------------------------------------------


def versus_target(us_per_step: float, dt_s: float) -> str:
    target_us = 1e6 * dt_s / TARGET_REAL_TIME
    f = us_per_step / target_us
    return f"{f:.1f}x slower" if f > 1 else f"{1 / f:.1f}x faster"


def report(res: dict) -> str:
    sc = res["scenario"]
    dt = 1.0 / sc["control_rate_hz"]
    out = [
        f"mavdob in-process benchmark: scenario '{sc['name']}', {sc['duration_s']:g} s at {sc['control_rate_hz']:g} Hz, "
        f"RK4 x {sc['physics_substeps']} substep(s); {res['machine']['pinning']}",
        f"Python {res['machine']['python']}, numpy {res['machine']['numpy']}, {res['machine']['cpu']}, "
        f"load average at start {res['machine']['loadavg'][0]:.2f}" if res["machine"]["loadavg"] else "",
        f"target: {TARGET_REAL_TIME:g}x real time = {1e6 * dt / TARGET_REAL_TIME:.1f} us per control step",
        "",
        "1. whole run (experiment.run_inprocess, recording included)",
    ]
    rows = []
    for obs, r in res["observers"].items():
        w = r["whole"]
        note = "" if w["diverged_at_s"] is None else f"diverged at {w['diverged_at_s']:.2f} s"
        rows.append([obs, w["steps"], f"{w['wall_s']:.2f}", f"{w['x_real_time']:.2f}x", f"{w['us_per_step']:.1f}",
                     versus_target(w["us_per_step"], dt), note])
    out.append(table(rows, ["observer", "steps", "wall s", "real time", "us/step", "vs target", ""]))
    out += ["", "1b. whole run in the compiled loop (experiment.run_compiled, what mavdob table2 runs)"]
    rows = []
    for obs, r in res["observers"].items():
        w = r["compiled"]
        rows.append([obs, w["steps"], f"{w['wall_s']:.3f}", f"{w['x_real_time']:.0f}x", f"{w['us_per_step']:.2f}",
                     f"{r['whole']['us_per_step'] / w['us_per_step']:.1f}x"])
    out.append(table(rows, ["observer", "steps", "wall s", "real time", "us/step", "faster than 1."]))
    out += ["", "2. per control step, us (mean / median / p99); 'rest' = whole-run us/step - the three means"]
    rows = []
    for obs, r in res["observers"].items():
        b = r["breakdown"]
        f = lambda d: f"{d['mean']:.1f} / {d['median']:.1f} / {d['p99']:.0f}"  # noqa: E731
        total = b["plant_us"]["mean"] + b["sensors_us"]["mean"] + b["core_us"]["mean"]
        rows.append([obs, f(b["plant_us"]), f(b["sensors_us"]), f(b["core_us"]), f"{total:.1f}",
                     f"{r['whole']['us_per_step'] - total:.1f}"])
    out.append(table(rows, ["observer", "plant Simulator.step", "sensors .measure", "core .update", "sum", "rest"]))
    timer = next(iter(res["observers"].values()))["breakdown"]["timer_overhead_us"]
    out.append(f"(perf_counter call: {timer:.2f} us)")
    rp = res.get("rotorpy")
    if rp is not None:
        out += ["", "3. RotorPy, same duration and step, trivial hover controller"]
        if not rp["available"]:
            out.append(f"   skipped: {rp['reason']}")
        else:
            ref = res["rotorpy_reference"]
            ours = res["observers"][ref]
            ours_plant = ours["breakdown"]["plant_us"]["mean"]
            ours_loop = ours["whole"]["us_per_step"]
            out.append(f"   rotorpy {rp['version']}, {rp['params']}_params, cmd_motor_speeds, aero as shipped; "
                       f"ours = '{ref}' (plant {ours_plant:.1f} us, whole loop {ours_loop:.1f} us per step)")
            rows = []
            for name, v in rp["variants"].items():
                rows.append([name, f"{v['wall_s']:.2f}", f"{v['x_real_time']:.2f}x", f"{v['us_per_step']:.1f}",
                             f"{v['plant_us']['mean']:.1f}", f"{ours_plant / v['plant_us']['mean']:.3f}",
                             f"{ours_loop / v['us_per_step']:.3f}"])
            out.append(table(rows, ["RotorPy variant", "wall s", "real time", "us/step", "plant us",
                                    "ours/theirs plant", "ours/theirs loop"]))
            out.append("   (ratios of time per step: < 1 means ours is faster; 'loop' compares our whole run,"
                       " controller and recording included, with their plant + trivial controller)")
    if res.get("profile"):
        out += ["", f"4. cProfile of one run_inprocess, observer '{res['profile']['observer']}', top 15 by tottime"
                    " (profiling inflates per-call overhead)", res["profile"]["text"]]
    return "\n".join(out)


def parse_observers(text: str) -> list[str]:
    names = [o.strip() for o in text.split(",") if o.strip()]
    bad = [o for o in names if o not in OBSERVER_NAMES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown observer(s) {bad}; allowed: {', '.join(OBSERVER_NAMES)}")
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper", help="scenario name or TOML file (default: paper)")
    ap.add_argument("--duration", type=float, default=40.0, help="simulated seconds per run (default: 40)")
    ap.add_argument("--observers", type=parse_observers, default=list(OBSERVER_NAMES),
                    help=f"comma-separated subset of {','.join(OBSERVER_NAMES)} (default: all)")
    ap.add_argument("--json", type=Path, help="write the numbers here")
    ap.add_argument("--profile", nargs="?", const="proposed", metavar="OBSERVER",
                    help="also cProfile one run of OBSERVER (default: proposed) and print the top 15 by tottime")
    ap.add_argument("--no-rotorpy", action="store_true", help="skip the RotorPy comparison")
    ap.add_argument("--rotorpy-params", default="hummingbird", choices=("hummingbird", "crazyflie"),
                    help="RotorPy vehicle (default: hummingbird, 0.5 kg, the closer to our 1 kg)")
    args = ap.parse_args(argv)
    if args.profile is not None and args.profile not in OBSERVER_NAMES:
        ap.error(f"--profile: unknown observer {args.profile!r}")

    pinning = pin_one_core()
    scenario = dataclasses.replace(load_scenario(args.scenario), duration_s=args.duration)
    res = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpu": platform.processor() or platform.machine(), "pinning": pinning,
                    "loadavg": os.getloadavg() if hasattr(os, "getloadavg") else None},
        "scenario": {"name": scenario.name, "duration_s": scenario.duration_s,
                     "control_rate_hz": scenario.control_rate_hz, "physics_substeps": scenario.physics_substeps},
        "target": {"x_real_time": TARGET_REAL_TIME, "us_per_step": 1e6 * scenario.dt_s / TARGET_REAL_TIME},
        "observers": {},
    }
    run_inprocess(dataclasses.replace(scenario, duration_s=0.05), args.observers[0])  # warm imports and caches
    run_compiled(dataclasses.replace(scenario, duration_s=0.05), args.observers[0])
    for obs in args.observers:
        print(f"... {obs}: whole run", file=sys.stderr, flush=True)
        whole = bench_whole(scenario, obs)
        print(f"... {obs}: per-step breakdown", file=sys.stderr, flush=True)
        res["observers"][obs] = {"whole": whole, "breakdown": bench_breakdown(scenario, obs),
                                 "compiled": bench_whole(scenario, obs, run_compiled)}
    if not args.no_rotorpy:
        print("... RotorPy", file=sys.stderr, flush=True)
        res["rotorpy"] = bench_rotorpy(scenario.duration_s, scenario.dt_s, args.rotorpy_params)
        ok = [o for o, r in res["observers"].items() if r["whole"]["diverged_at_s"] is None] or list(res["observers"])
        res["rotorpy_reference"] = "proposed" if "proposed" in ok else ok[0]
    if args.profile:
        print(f"... profiling {args.profile}", file=sys.stderr, flush=True)
        res["profile"] = {"observer": args.profile, "text": profile_run(scenario, args.profile)}
    print(report(res))
    write_json(args.json, res)
    return 0


def write_json(path: Path | None, res: dict) -> None:
    """The benchmark's numbers as JSON at ``path`` (nothing when None)."""
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    sys.exit(main())
