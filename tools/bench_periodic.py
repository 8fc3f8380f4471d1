#!/usr/bin/env python
"""CPU time of the delay lines alone (control/periodic.py ``periodic_step``).  Not a test.

  python tools/bench_periodic.py [--scenario paper] [--steps 40000] [--reps 5]

For ``periodic`` and ``adaptive``, each DOB's lines (VbDOB: attitude, AbDOB: position) as the
scenario builds them, stepped --steps times from a compiled loop on standard normal raw estimates
(a fresh set of lines per repetition), best of --reps, in CPU ns per step.  Run it from two trees
(this one and a copy of a base commit) one after the other: only such ratios mean anything on a
shared machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--steps", type=int, default=40_000)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)

    import numba

    from mavdob.config import load_scenario
    from mavdob.control.observers import AccelerationDOB, VelocityDOB
    from mavdob.control.periodic import periodic_step

    @numba.njit
    def loop(lines, ring, io, raw, half_advance):
        for k in range(raw.shape[0]):
            for i in range(io.size):
                io[i] = raw[k, i]
            periodic_step(lines, ring, io, half_advance)

    sc = load_scenario(args.scenario)
    raw = np.random.default_rng(0).standard_normal((args.steps, 3))
    print(f"{args.scenario}, CPU ns per periodic_step (best of {args.reps} x {args.steps} steps), load "
          f"{open('/proc/loadavg').read().split()[0]}, tree {ROOT}")
    for observer in ("periodic", "adaptive"):
        parts = []
        for cls, half_advance in ((VelocityDOB, False), (AccelerationDOB, True)):
            dob = cls(observer, sc.observers, sc.dt_s)
            loop(dob.lines, dob.ring, np.zeros(3), raw[:10], half_advance)  # compiled or loaded, not timed
            best = float("inf")
            for _ in range(args.reps):
                dob = cls(observer, sc.observers, sc.dt_s)
                t0 = time.process_time()
                loop(dob.lines, dob.ring, np.zeros(3), raw, half_advance)
                best = min(best, time.process_time() - t0)
            parts.append(f"{cls.__name__} ({dob.lines.shape[0]} lines) {1e9 * best / args.steps:.0f}")
        print(f"  {observer}: " + ", ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
