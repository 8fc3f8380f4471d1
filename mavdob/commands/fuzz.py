"""``mavdob fuzz``: a seeded soak of both processes' receiving code with generated and mutated frames."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "feed generated and mutated MAVLink frames to the receiving code of the controller and the simulator"
EXAMPLE = """examples:
  mavdob fuzz --count 20000 --seed 1                    # both targets, about a minute
  mavdob fuzz --target simulator --count 1000000 --seed 7 --json out/fuzz.json   # a soak
exit status: 0 no crash, 1 at least one crash (the inputs are in --json, as hex)
"""


# The same as mavdob.studies.fuzz.KINDS and TARGETS (tests/test_cli.py keeps them equal): repeated
# here so that 'mavdob fuzz --help' does not load pymavlink.
KINDS = ("random", "mutated", "fields", "sequences")
TARGETS = ("controller", "simulator")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", choices=(*TARGETS, "both"), default="both")
    p.add_argument("--count", type=int, default=10000, help="inputs per target (default: 10000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kinds", default=",".join(KINDS), help=f"comma-separated subset of {','.join(KINDS)}")
    p.add_argument("--json", type=Path, help="write the report here")


def run(args) -> int:
    import numpy as np

    from mavdob.studies.fuzz import KINDS, TARGETS, format_report, run_fuzz

    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds or args.count < 0:
        print(f"mavdob fuzz: kinds must be a subset of {','.join(KINDS)} and count >= 0", file=sys.stderr)
        return 2
    targets = TARGETS if args.target == "both" else (args.target,)
    rng = np.random.default_rng(args.seed)
    reports = [run_fuzz(t, args.count, r, kinds) for t, r in zip(targets, rng.spawn(len(targets)))]
    for report in reports:
        print(format_report(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"seed": args.seed, "reports": [r.as_dict() for r in reports]}, indent=2))
    return 1 if any(r.crashes for r in reports) else 0
