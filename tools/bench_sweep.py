#!/usr/bin/env python
"""Speed and memory of the compiled loop and of sweeps, with RotorPy side by side.  Not a test.

  python tools/bench_sweep.py                       # all four parts, default sizes
  python tools/bench_sweep.py --parts table2,sweep --sweep-duration 4 --sweep-samples 16
  /tmp/venv-rotorpy/bin/python tools/bench_sweep.py --parts rotorpy   # where rotorpy is installed

Parts (each printed as it finishes, all in one run so that the figures share the machine's load):

0. kernels: CPU time per call of the loop's three kernels (sensors, plant, core), each called
   40,000 times in a row from a compiled loop, on borrowed arrays as ``batch.fly`` calls them
   (``_jit.borrowed``: no reference counts).
1. table2: ``mavdob table2 --observers proposed`` (the paper's 40 s at 1 kHz, and the same 40 s
   without the disturbance for the estimates' noise rows) as a user runs it, in a fresh
   interpreter pinned to one core, against a fresh interpreter that only imports what that
   command imports; the difference is what the run costs beyond interpreter + imports (target:
   0.2 s).  Alternated, median of --reps.  Also, inside one process, where that CPU time goes.
2. sweep: a Monte Carlo sweep of the paper scenario with every observer (so every filter bank) at
   1 kHz with RK4, on --workers local processes; vehicle-steps per second of wall time, process
   start-up and per-sample set-up included (target: 1,000,000 on this 2-core machine).  Also the
   compiled loop alone (fly_vehicles, one core, set-up excluded).
3. rotorpy: RotorPy on the same duration and step: its batched mode (BatchedMultirotor, torch,
   RK4) for as many vehicles as the sweep flies, when torch and rotorpy import; and its numpy
   Multirotor under fixed-step RK4, one vehicle after another.
4. memory: a sweep of --memory-samples samples (default 10,000, every observer, a short duration:
   the loop keeps no series, and the per-sample noise is 15 x 8 bytes a step, 4.8 MB at 40 s),
   its peak resident memory summed over the parent and its workers, sampled every 0.1 s
   (target: under 1 GiB).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from mavdob.config import OBSERVER_NAMES  # noqa: E402

TARGET_TABLE2_S = 0.2
TARGET_VEHICLE_STEPS_S = 1_000_000
TARGET_RSS_BYTES = 1 << 30
IMPORTS_OF_TABLE2 = ("import mavdob.commands.cli, mavdob.commands.common, mavdob.commands.table2, "
                     "mavdob.studies.experiment")
# The modules `mavdob table2` has loaded when it ends (numpy, scipy, numba, ours, and the parts of numba
# that it imports at its first kernel call), in the order they were first imported: the baseline
# imports exactly these, so that "beyond the imports" is what the run itself costs.
MODULES_OF_TABLE2 = """
import contextlib, io, json, sys
from mavdob.commands.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    main(["table2", "--observers", "proposed"])
print(json.dumps(list(sys.modules)))
"""
IMPORT_MODULES = """
import importlib, sys
failed = 0
for name in open(sys.argv[1]).read().split():
    try:
        importlib.import_module(name)
    except ImportError:
        failed += 1
if len(sys.argv) > 2:  # and numba's own start-up: the first call of a one-line cached kernel
    sys.path.insert(0, sys.argv[2])
    import numba_probe
    numba_probe.probe(1.0)
sys.exit(3 if failed else 0)
"""
INSIDE_TABLE2 = """
import json, time
clock = time.process_time  # CPU time: the wall clock also counts the other sessions' turns
t0 = clock()
import numpy as np
from mavdob.config import load_scenario
from mavdob.studies import batch, experiment
t1 = clock()
sc = load_scenario("paper")
quiet_sc = experiment.without_disturbance(sc)
# as experiment.table2 draws them: once for both flights (before shared_noise: each its own draw)
noise = experiment.shared_noise(sc) if hasattr(experiment, "shared_noise") else None
v = batch.Vehicle(sc, "proposed", np.random.default_rng(sc.seed), noise=noise)
q = batch.Vehicle(quiet_sc, "proposed", np.random.default_rng(sc.seed), noise=noise)
t2 = clock()
rec, quiet = experiment._series(sc.steps), experiment._series(sc.steps)
acc = np.zeros(batch.METRIC_SIZE)
batch.fly(v.sim_args, v.state, v.omega_held, v.core._kernel_args, v.noise, v.setpoint, 0, 1, v.settle_step, acc, *rec)
t3 = clock()
batch.fly(v.sim_args, v.state, v.omega_held, v.core._kernel_args, v.noise, v.setpoint, 1, sc.steps, v.settle_step, acc, *rec)
t4 = clock()
batch.fly(q.sim_args, q.state, q.omega_held, q.core._kernel_args, q.noise, q.setpoint, 0, sc.steps, q.settle_step, acc, *quiet)
t5 = clock()
r = experiment._result(sc, "proposed", rec, sc.steps, None)
rq = experiment._result(quiet_sc, "proposed", quiet, sc.steps, None)
experiment.format_table2({"scenario": "paper", "settle_time_s": 5.0,
                          "observers": {"proposed": experiment.summarize(r, 5.0, rq)}})
t6 = clock()
print(json.dumps({"imports_s": t1 - t0, "setup_s": t2 - t1, "first_step_s (kernel load)": t3 - t2,
                  "loop_s": t4 - t3, "us_per_step": 1e6 * (t4 - t3) / (sc.steps - 1),
                  "quiet_loop_s (no disturbance, for the noise rows)": t5 - t4, "tables_s": t6 - t5}))
"""


def one_core():
    cpu = max(os.sched_getaffinity(0))
    return lambda: os.sched_setaffinity(0, {cpu})


def timed(cmd: list[str]) -> tuple[float, float]:
    """(wall s, CPU s: user + system) of a command run in a fresh process pinned to one core.  The CPU
    time is the steadier figure on a shared machine: it leaves out the time spent waiting for the core."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, preexec_fn=one_core())
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise RuntimeError(f"{cmd} exited with {proc.returncode}")
    return wall, usage.ru_utime + usage.ru_stime


def cpu_seconds() -> float:
    """User + system CPU time of this process and its waited-for children so far."""
    import resource

    return sum(u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF),
                                                resource.getrusage(resource.RUSAGE_CHILDREN)))


def bench_table2(reps: int) -> dict:
    """The command against an interpreter that imports exactly the modules it loads (``imports``), and,
    for comparison with earlier rounds, against one that imports only IMPORTS_OF_TABLE2 (``listed``)."""
    full = [sys.executable, "-m", "mavdob", "table2", "--observers", "proposed"]
    timed(full)  # kernels compiled or loaded once, files in the page cache
    names = json.loads(subprocess.run([sys.executable, "-c", MODULES_OF_TABLE2], cwd=ROOT, check=True,
                                      capture_output=True, text=True).stdout)
    with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as f:
        f.write("\n".join(names))
    imports = [sys.executable, "-c", IMPORT_MODULES, f.name]
    started = [*imports, str(ROOT / "tools")]
    listed = [sys.executable, "-c", IMPORTS_OF_TABLE2]
    timed(started)  # the probe kernel compiled once, if it is not cached yet
    a, b, c, n = [], [], [], []
    try:
        for _ in range(reps):
            a.append(timed(full))
            b.append(timed(imports))
            n.append(timed(started))
            c.append(timed(listed))
    finally:
        os.unlink(f.name)
    inside = subprocess.run([sys.executable, "-c", INSIDE_TABLE2], cwd=ROOT, check=True, capture_output=True,
                            text=True, preexec_fn=one_core())
    out = {"runs": reps, "modules": len(names), "inside": json.loads(inside.stdout)}
    for i, clock in enumerate(("wall", "cpu")):
        out[f"command_{clock}_s"] = statistics.median(x[i] for x in a)
        out[f"imports_{clock}_s"] = statistics.median(y[i] for y in b)
        out[f"beyond_imports_{clock}_s"] = statistics.median(x[i] - y[i] for x, y in zip(a, b))
        out[f"listed_imports_{clock}_s"] = statistics.median(y[i] for y in c)
        out[f"beyond_listed_imports_{clock}_s"] = statistics.median(x[i] - y[i] for x, y in zip(a, c))
        out[f"numba_started_{clock}_s"] = statistics.median(y[i] for y in n)
        out[f"beyond_numba_start_{clock}_s"] = statistics.median(x[i] - y[i] for x, y in zip(a, n))
    out["met"] = out["beyond_imports_cpu_s"] <= TARGET_TABLE2_S
    out["met_beyond_numba_start"] = out["beyond_numba_start_cpu_s"] <= TARGET_TABLE2_S
    return out


def sweep_spec(duration_s: float, samples: int, observers=OBSERVER_NAMES):
    from mavdob.studies.sweep import spec_from_dict

    return spec_from_dict({
        "scenario": "paper", "observers": list(observers), "seed": 1, "duration_s": duration_s,
        "settle_time_s": min(5.0, duration_s / 2), "samples": samples,
        "vary": {"uncertainty.mass_factor": [0.7, 1.3], "uncertainty.inertia_factor": [0.7, 1.3],
                 "disturbance.frequency_factor": [0.8, 1.2]},
    }, "bench")


def steps_flown(rows: dict, dt_s: float, steps: int) -> int:
    div = rows["status"] == "diverged"
    return int((~div).sum() * steps + np.sum(np.round(rows["diverged_at_s"][div] / dt_s) + 1))


def bench_sweep(duration_s: float, samples: int, workers: int) -> dict:
    from mavdob.studies import batch
    from mavdob.studies.sweep import run_sweep

    spec = sweep_spec(duration_s, samples)
    sc = spec.scenario(spec.sample(0)[0])
    t0, c0 = time.perf_counter(), cpu_seconds()
    rows = run_sweep(spec, workers=workers, progress=False)
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    n = steps_flown(rows, sc.dt_s, sc.steps)
    out = {"samples": samples, "observers": len(spec.observers), "duration_s": duration_s, "workers": workers,
           "wall_s": wall, "cpu_s": cpu, "vehicle_steps": n, "vehicle_steps_per_s": n / wall,
           "vehicle_steps_per_cpu_s": n / cpu,
           "diverged_fraction": float(np.mean(rows["status"] == "diverged"))}
    out["met"] = out["vehicle_steps_per_s"] >= TARGET_VEHICLE_STEPS_S
    out["command"] = bench_sweep_command(duration_s, samples, workers)
    out["command"]["vehicle_steps_per_s"] = n / out["command"]["wall_s"]
    # The compiled loop alone, one core: one sample's vehicles, set-up excluded; best of 3 flights
    # (the least disturbed by the machine's other work)
    values, rng = spec.sample(0)
    noise = batch.draw_noise(rng, sc.steps)
    loop = {}
    for obs in spec.observers:
        v = [batch.Vehicle(spec.scenario(values), obs, noise=noise)]
        batch.fly_vehicles(v, noise[None, :10], [0])  # loaded before it is timed
        loop[obs] = math.inf
        for _ in range(3):
            v = [batch.Vehicle(spec.scenario(values), obs, noise=noise)]
            t0 = time.process_time()
            _, steps, _ = batch.fly_vehicles(v, noise[None], [0])
            loop[obs] = min(loop[obs], 1e6 * (time.process_time() - t0) / int(steps[0]))
    out["loop_us_per_step_one_core"] = loop
    out["loop_us_per_step_mean"] = statistics.mean(loop.values())
    # A sample's set-up (its noise and its vehicles, sweep.sample_vehicles), one core, CPU
    from mavdob.studies.sweep import sample_vehicles

    t0 = time.process_time()
    for i in range(8):
        sample_vehicles(spec, i % samples)
    out["setup_ms_per_sample"] = 1e3 * (time.process_time() - t0) / 8
    return out


def bench_sweep_command(duration_s: float, samples: int, workers: int) -> dict:
    """The same sweep as a user runs it, ``mavdob sweep SPEC --workers N`` in a fresh interpreter: wall
    and CPU (its workers included) from start to exit, imports and numba's start included."""
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.toml"
        spec.write_text(f'scenario = "paper"\nobservers = {json.dumps(list(OBSERVER_NAMES))}\nseed = 1\n'
                        f"duration_s = {duration_s}\nsettle_time_s = {min(5.0, duration_s / 2)}\nsamples = {samples}\n"
                        '[vary]\n"uncertainty.mass_factor" = [0.7, 1.3]\n"uncertainty.inertia_factor" = [0.7, 1.3]\n'
                        '"disturbance.frequency_factor" = [0.8, 1.2]\n')
        cmd = [sys.executable, "-m", "mavdob", "sweep", str(spec), "--workers", str(workers), "--out", tmp, "--no-plots",
               "--no-progress", "--format", "csv"]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        if os.waitstatus_to_exitcode(status):
            raise RuntimeError(f"{cmd} failed")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime}


def bench_kernels(reps: int = 5) -> dict:
    """CPU us per call of the loop's three kernels, each called 40,000 times from a compiled loop
    (no Python between calls), best of ``reps``; paper scenario, proposed observer."""
    import numba

    from mavdob._jit import borrowed, keep_alive
    from mavdob.config import load_scenario
    from mavdob.control.core import core_step
    from mavdob.studies import batch
    from sim_bridge.simulator import advance, sample

    @numba.njit
    def sensors(n, sim, state, omega, noise):
        sim, state, omega, noise = borrowed(sim), borrowed(state), borrowed(omega), borrowed(noise)
        dt_s, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, std, accel_bias, gyro_bias, g = sim[:14]
        owned = (np.empty(6), np.empty(15))
        d, values = borrowed(owned)
        for k in range(n):
            sample(state, omega, k * dt_s, c, alloc, spin, waves, gains, noise[k], std, accel_bias, gyro_bias, g, d,
                   values)
        keep_alive(owned)
        return owned[1]

    @numba.njit
    def plant(n, sim, state, omega, noise):
        sim, state, omega = borrowed(sim), borrowed(state), borrowed(omega)
        dt_s, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, std, accel_bias, gyro_bias, g = sim[:14]
        owned = (np.empty(16), np.empty(4))
        out, held = borrowed(owned)
        for k in range(n):
            advance(state, omega, k * dt_s, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, held, out)
        keep_alive(owned)
        return owned[0]

    @numba.njit
    def controller(n, values, core):
        values, core = borrowed(values), borrowed(core)
        owned = (np.empty(3), np.empty(3), np.empty(3), np.empty(4), np.empty(4), np.empty(4), np.empty(3))
        f_hat, tau_hat, euler_d, u_demand, omega_cmd, u_achieved, pos_d = borrowed(owned)
        for k in range(n):
            core_step(values[0:3], values[3:6], values[6:9], values[9:12], values[12:15], core, k == 0,
                      f_hat, tau_hat, euler_d, u_demand, omega_cmd, u_achieved, pos_d)
        keep_alive(owned)
        return owned[0]

    sc = load_scenario("paper")
    v = batch.Vehicle(sc, "proposed", np.random.default_rng(1))
    n = sc.steps
    values = sensors(1, v.sim_args, v.state, v.omega_held, v.noise)
    out = {}
    for name, f, args in (("sensors (simulator.sample)", sensors, (n, v.sim_args, v.state, v.omega_held, v.noise)),
                          ("plant (simulator.advance, RK4)", plant, (n, v.sim_args, v.state, v.omega_held, v.noise)),
                          ("core (core.core_step)", controller, (values.copy(), v.core._kernel_args))):
        args = args if f is not controller else (n, *args)
        f(*args)  # compiled now
        best = math.inf
        for _ in range(reps):
            t0 = time.process_time()
            f(*args)
            best = min(best, time.process_time() - t0)
        out[name] = 1e6 * best / n
    return out


def bench_rotorpy(duration_s: float, dt_s: float, vehicles: int) -> dict:
    out = {}
    try:
        import torch
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import BatchedMultirotor, BatchedMultirotorParams
    except Exception as exc:  # noqa: BLE001 - any failure means "no comparison"
        out["batched"] = {"available": False, "reason": f"{type(exc).__name__}: {exc}"}
    else:
        torch.set_num_threads(2)
        dev = torch.device("cpu")
        params = BatchedMultirotorParams([quad_params] * vehicles, vehicles, dev)
        w_hover = math.sqrt(quad_params["mass"] * 9.81 / (4.0 * quad_params["k_eta"]))
        state = {"x": torch.zeros(vehicles, 3, dtype=torch.double), "v": torch.zeros(vehicles, 3, dtype=torch.double),
                 "q": torch.tensor([[0.0, 0.0, 0.0, 1.0]] * vehicles, dtype=torch.double),
                 "w": torch.zeros(vehicles, 3, dtype=torch.double),
                 "wind": torch.zeros(vehicles, 3, dtype=torch.double),
                 "rotor_speeds": torch.full((vehicles, 4), w_hover, dtype=torch.double)}
        quad = BatchedMultirotor(params, vehicles, state, dev, control_abstraction="cmd_motor_speeds", integrator="rk4")
        n = int(round(duration_s / dt_s))
        control = {"cmd_motor_speeds": torch.full((vehicles, 4), w_hover, dtype=torch.double)}
        t0 = time.perf_counter()
        for _ in range(n):
            state = quad.step(state, control, dt_s)
        wall = time.perf_counter() - t0
        out["batched"] = {"available": True, "version": __import__("importlib.metadata").metadata.version("rotorpy"),
                          "torch": torch.__version__, "threads": torch.get_num_threads(), "vehicles": vehicles,
                          "steps": n, "wall_s": wall, "vehicle_steps_per_s": vehicles * n / wall,
                          "final_z_spread_m": float(state["x"][:, 2].max() - state["x"][:, 2].min())}
    from bench_inprocess import bench_rotorpy as per_vehicle

    one = per_vehicle(duration_s, dt_s, "hummingbird")
    if one.get("available"):
        v = one["variants"].get("its _s_dot_fn under fixed RK4")
        out["numpy_rk4"] = {"available": True, "version": one["version"], "us_per_step": v["us_per_step"],
                            "vehicle_steps_per_s": 1e6 / v["us_per_step"]}
    else:
        out["numpy_rk4"] = one
    return out


def tree_rss(pid: int) -> int:
    """Resident bytes of a process and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
        except OSError:
            pass
        todo += children.get(p, [])
    return total


def bench_memory(samples: int, duration_s: float, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.toml"
        vary = ('"uncertainty.mass_factor" = [0.7, 1.3]\n"uncertainty.inertia_factor" = [0.7, 1.3]\n'
                '"disturbance.frequency_factor" = [0.8, 1.2]\n')
        spec.write_text(f'scenario = "paper"\nobservers = {json.dumps(list(OBSERVER_NAMES))}\nseed = 1\n'
                        f"duration_s = {duration_s}\nsettle_time_s = {duration_s / 2}\nsamples = {samples}\n"
                        f"batch_size = 16\n[vary]\n{vary}")
        cmd = [sys.executable, "-m", "mavdob", "sweep", str(spec), "--workers", str(workers), "--out", tmp,
               "--no-plots", "--no-progress"]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, tree_rss(proc.pid))
            time.sleep(0.1)
        wall = time.perf_counter() - t0
        if proc.returncode:
            raise RuntimeError(f"sweep exited with {proc.returncode}")
        from mavdob.studies.sweep import read_table

        rows = len(read_table(Path(tmp) / "rows.parquet")["sample"])
    return {"samples": samples, "rows": rows, "duration_s": duration_s, "workers": workers, "wall_s": wall,
            "peak_rss_bytes": peak, "peak_rss_mib": peak / 2**20, "met": peak < TARGET_RSS_BYTES}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", default="kernels,table2,sweep,rotorpy,memory")
    ap.add_argument("--reps", type=int, default=5, help="table2: alternated runs (default 5)")
    ap.add_argument("--sweep-duration", type=float, default=4.0, help="s per flight (default 4)")
    ap.add_argument("--sweep-samples", type=int, default=16, help="samples, each flown by 4 observers (default 16)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--memory-samples", type=int, default=10_000)
    ap.add_argument("--memory-duration", type=float, default=0.2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    parts = args.parts.split(",")
    res = {"loadavg_at_start": os.getloadavg(), "cpus": os.cpu_count()}
    print(f"load average at start {res['loadavg_at_start'][0]:.2f} on {res['cpus']} cpus", flush=True)
    if "table2" in parts:
        r = res["table2"] = bench_table2(args.reps)
        print(f"1. mavdob table2 --observers proposed (40 s at 1 kHz), one core, median of {r['runs']}, CPU (wall): "
              f"{r['command_cpu_s']:.2f} s ({r['command_wall_s']:.2f} s); imports alone {r['imports_cpu_s']:.2f} s "
              f"({r['imports_wall_s']:.2f} s) for its {r['modules']} modules; beyond imports "
              f"{r['beyond_imports_cpu_s']:.3f} s ({r['beyond_imports_wall_s']:.3f} s); target {TARGET_TABLE2_S} s: "
              f"{'met' if r['met'] else 'NOT met'}; against IMPORTS_OF_TABLE2 alone "
              f"({r['listed_imports_cpu_s']:.2f} s) {r['beyond_listed_imports_cpu_s']:.3f} s; against the same imports "
              f"and numba's own start-up (tools/numba_probe.py, {r['numba_started_cpu_s']:.2f} s) "
              f"{r['beyond_numba_start_cpu_s']:.3f} s: target {'met' if r['met_beyond_numba_start'] else 'NOT met'} "
              f"counting numba's start-up with the imports")
        print("   inside: " + ", ".join(f"{k} {v:.3f}" for k, v in r["inside"].items()), flush=True)
    if "kernels" in parts:
        r = res["kernels"] = bench_kernels()
        print("0. kernels, CPU us per call inside a compiled loop (paper, proposed): "
              + ", ".join(f"{k} {u:.2f}" for k, u in r.items()), flush=True)
    if "sweep" in parts:
        r = res["sweep"] = bench_sweep(args.sweep_duration, args.sweep_samples, args.workers)
        print(f"2. sweep: {r['samples']} samples x {r['observers']} observers x {r['duration_s']:g} s at 1 kHz (RK4), "
              f"{r['workers']} workers: {r['wall_s']:.1f} s wall, {r['vehicle_steps_per_s']:,.0f} vehicle-steps/s "
              f"(target {TARGET_VEHICLE_STEPS_S:,}: {'met' if r['met'] else 'NOT met'}); "
              f"{r['vehicle_steps_per_cpu_s']:,.0f} per CPU-second; "
              f"{100 * r['diverged_fraction']:.0f} % of flights diverged")
        cm = r["command"]
        print(f"   as a command (mavdob sweep, imports and start included): {cm['wall_s']:.1f} s wall, {cm['cpu_s']:.1f} s "
              f"CPU, {cm['vehicle_steps_per_s']:,.0f} vehicle-steps/s")
        print("   compiled loop alone, one core, CPU us per vehicle-step (best of 3): "
              + ", ".join(f"{o} {u:.2f}" for o, u in r["loop_us_per_step_one_core"].items())
              + f"; mean {r['loop_us_per_step_mean']:.2f}")
        print(f"   a sample's set-up (noise and {r['observers']} vehicles), one core: {r['setup_ms_per_sample']:.1f} ms CPU",
              flush=True)
    if "rotorpy" in parts:
        vehicles = args.sweep_samples * len(OBSERVER_NAMES)
        r = res["rotorpy"] = bench_rotorpy(args.sweep_duration, 1e-3, vehicles)
        b, nrk = r["batched"], r["numpy_rk4"]
        print("3. RotorPy, same duration and step: batched "
              + (f"({b['vehicles']} vehicles, torch {b['torch']} on {b['threads']} threads, RK4) "
                 f"{b['vehicle_steps_per_s']:,.0f} vehicle-steps/s"
                 if b["available"] else f"skipped ({b['reason']})")
              + "; numpy Multirotor under fixed RK4 "
              + (f"{nrk['vehicle_steps_per_s']:,.0f} vehicle-steps/s ({nrk['version']})" if nrk.get("available")
                 else f"skipped ({nrk.get('reason')})"), flush=True)
        if "sweep" in res:
            ours = res["sweep"]["vehicle_steps_per_s"]
            for name, theirs in (("batched", b), ("numpy RK4", nrk)):
                if theirs.get("available"):
                    print(f"   ours / RotorPy {name}: {ours / theirs['vehicle_steps_per_s']:.1f}x")
    if "memory" in parts:
        r = res["memory"] = bench_memory(args.memory_samples, args.memory_duration, args.workers)
        print(f"4. memory: sweep of {r['samples']} samples ({r['rows']} rows, {r['duration_s']:g} s each, "
              f"{r['workers']} workers) in {r['wall_s']:.0f} s: peak RSS {r['peak_rss_mib']:.0f} MiB "
              f"(target < 1024 MiB: {'met' if r['met'] else 'NOT met'})", flush=True)
    from bench_inprocess import write_json

    write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
