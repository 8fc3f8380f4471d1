#!/usr/bin/env python
"""What starting mavdob costs: ``--help``, and each process's time to ready, cold and warm.

Not a test: a script that prints a table (and optionally writes JSON).

  python tools/bench_startup.py                 # 5 runs of each --help, 3 cold and 3 warm starts
  python tools/bench_startup.py --runs 3 --cold-runs 1 --json out/startup.json

1. ``mavdob --help``, ``mavdob COMMAND --help`` for every command, ``mavdob-sim --help``
   (``python -m mavdob`` / ``python -m sim_bridge``, as the console scripts run them): wall time of
   the whole process, median of --runs.
2. ``mavdob controller`` and ``mavdob-sim``, each listening on a free loopback port with
   ``--ready-file``: wall time from the spawn to the ready file, and the "kernels loaded in" figure
   the process reports (the part of it spent loading or compiling numba kernels).
   - cold: numba's cache empty, as on a fresh install.  Each cold run points NUMBA_CACHE_DIR at a
     new empty directory (mavdob/_jit.py keeps the kernels there instead of in
     mavdob/__pycache__/numba-*), which is the same as deleting that cache, without taking it away
     from anything else running from this tree;
   - warm: the cache filled by the run before.
   - both cold at once: the two processes started together on an empty cache, as the first
     ``mavdob fly`` after an install runs them (each compiles only its own kernels).
3. ``mavdob fly --duration 0.5 --observers proposed --no-plots`` end to end, cold and warm: what
   the main job's first run costs over a later one (0.5 s of flight, so that start-up dominates).
Medians; every figure on this machine as it is (2 cores, shared): compare the rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def time_help(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, *argv], cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def process_argv(which: str, port: int, ready: Path) -> list[str]:
    if which == "controller":
        return ["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "paper",
                "--rate", "1000", "--max-runtime", "600", "--ready-file", str(ready)]
    return ["-m", "sim_bridge", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "paper",
            "--start-timeout", "600", "--ready-file", str(ready)]


def time_to_ready(which: tuple[str, ...], cache_dir: Path | None) -> dict[str, tuple[float, float]]:
    """Start the processes in ``which`` together; per process (seconds to its ready file, the
    kernels_s it reports).  cache_dir: NUMBA_CACHE_DIR for them (None: the tree's own cache)."""
    from mavdob.link.readiness import wait_ready

    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        procs = {}
        start = time.perf_counter()
        for name in which:
            ready = Path(tmp) / f"{name}.ready"
            procs[name] = (subprocess.Popen([sys.executable, *process_argv(name, free_port(), ready)], cwd=ROOT, env=env,
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), ready)
        try:
            while len(out) < len(procs):  # each process's own time to ready, started together
                for name, (proc, ready) in procs.items():
                    if name not in out and ready.exists():
                        out[name] = (time.perf_counter() - start, float(wait_ready(ready, proc)["kernels_s"]))
                    elif proc.poll() is not None or time.perf_counter() - start > 600:
                        raise RuntimeError(f"{name} exited or hung before it was ready")
                time.sleep(0.01)
        finally:
            for proc, _ in procs.values():
                proc.terminate()
                proc.wait(30)
    return out


def time_fly(cache_dir: Path) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mavdob", "fly", "--duration", "0.5", "--observers", "proposed",
                        "--no-plots", "--out", tmp], cwd=ROOT, env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - start


def median(values: list[float]) -> float:
    return statistics.median(values)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    p.add_argument("--runs", type=int, default=5, help="runs of each --help and of each warm start (default: 5)")
    p.add_argument("--cold-runs", type=int, default=3, help="cold starts of each process (default: 3)")
    p.add_argument("--json", type=Path, help="write the figures here")
    a = p.parse_args(argv)
    from mavdob.commands.cli import COMMANDS

    result: dict = {"help_s": {}, "ready_s": {}, "kernels_s": {}}
    helps = {"mavdob --help": ["-m", "mavdob", "--help"], "mavdob-sim --help": ["-m", "sim_bridge", "--help"]}
    helps.update({f"mavdob {name} --help": ["-m", "mavdob", name, "--help"] for name in COMMANDS})
    for label, args in helps.items():
        result["help_s"][label] = median([time_help(args) for _ in range(a.runs)])
    print(f"{'command':36s} {'median s':>9s}")
    for label, t in result["help_s"].items():
        print(f"{label:36s} {t:9.3f}")

    rows: dict[str, dict[str, list]] = {}

    def add(case: str, got: dict) -> None:
        for name, (ready_s, kernels_s) in got.items():
            r = rows.setdefault(f"{name} {case}", {"ready": [], "kernels": []})
            r["ready"].append(ready_s)
            r["kernels"].append(kernels_s)

    with tempfile.TemporaryDirectory() as caches:
        for i in range(a.cold_runs):
            for name in ("controller", "sim"):
                cache = Path(caches) / f"{name}-{i}"
                add("cold", time_to_ready((name,), cache))
                add("warm", time_to_ready((name,), cache))  # the cache the cold run just filled
            add("cold, both at once", time_to_ready(("controller", "sim"), Path(caches) / f"both-{i}"))
        for _ in range(max(0, a.runs - a.cold_runs)):
            for name in ("controller", "sim"):
                add("warm", time_to_ready((name,), Path(caches) / f"{name}-0"))
        fly = {"cold": [], "warm": []}
        for i in range(a.cold_runs):
            cache = Path(caches) / f"fly-{i}"
            fly["cold"].append(time_fly(cache))
            fly["warm"].append(time_fly(cache))
        result["fly_s"] = {k: median(v) for k, v in fly.items()}
    print(f"\n{'process, cache':36s} {'to ready s':>10s} {'kernels s':>10s} {'runs':>5s}")
    for label, r in rows.items():
        result["ready_s"][label] = median(r["ready"])
        result["kernels_s"][label] = median(r["kernels"])
        print(f"{label:36s} {median(r['ready']):10.2f} {median(r['kernels']):10.2f} {len(r['ready']):5d}")
    print(f"\nmavdob fly --duration 0.5 --observers proposed: cold {result['fly_s']['cold']:.2f} s, "
          f"warm {result['fly_s']['warm']:.2f} s (medians of {a.cold_runs})")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
