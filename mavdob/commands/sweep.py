"""``mavdob sweep``: Monte Carlo and grid sweeps of the in-process loop, locally or on a Dask cluster."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "fly thousands of in-process flights over varied scenario keys (Monte Carlo or grid), every observer on each draw"
EXAMPLE = """examples:
  mavdob sweep examples/sweep-mistuned.toml --workers 2          # local processes
  mavdob sweep spec.toml --out out/sweep --json out/sweep/summary.json --format csv
  mavdob sweep spec.toml --scheduler tcp://10.0.0.5:8786         # a Dask cluster:
      # on the scheduler host:  dask scheduler --host 10.0.0.5
      # on each worker host:    dask worker tcp://10.0.0.5:8786   (mavdob installed there)

spec (TOML):
  scenario = "paper"   observers = ["conventional", "proposed"]   seed = 1
  duration_s = 10.0    samples = 200
  [vary]
  "uncertainty.mass_factor" = [0.7, 1.3]                    # range: uniform draws
  "noise.gyro_std_rad_s" = { grid = [0.002, 0.005, 0.01] }  # grid: every value
  [pass]
  rms_phi_deg = 1.0                                         # optional pass criterion
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, help="the sweep spec (TOML)")
    p.add_argument("--workers", type=_count, default=1,
                   help="local worker processes (default: 1, this process)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--out", type=Path, default=Path("out/sweep"), help="folder for rows and figures (default: out/sweep)")
    p.add_argument("--format", choices=("parquet", "csv"), default="parquet", help="rows file format (default: parquet)")
    p.add_argument("--json", type=Path, help="write the summary as JSON here")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _count(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text!r}")
    return value


def run(args) -> int:
    import os

    # Before numpy loads (the workers inherit it): the filter design's tiny matrices run several
    # times slower with BLAS threads spinning on the cores the flights need.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from mavdob.config import ConfigError
    from mavdob.studies.sweep import SchedulerUnreachable, format_summary, load_spec, run_sweep, summarize, write_table

    try:
        spec = load_spec(args.spec)
    except ConfigError as exc:
        print(f"mavdob sweep: {exc}", file=sys.stderr)
        return 2
    if args.scheduler and not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        print(f"mavdob sweep: --scheduler must be an address such as tcp://HOST:8786, got {args.scheduler!r}",
              file=sys.stderr)
        return 2
    try:
        table = run_sweep(spec, workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress)
    except SchedulerUnreachable as exc:
        print(f"mavdob sweep: {exc}", file=sys.stderr)
        return 2
    summary = summarize(spec, table)
    print(format_summary(spec, summary))
    path = write_table(table, args.out, args.format)
    print(f"wrote {path} ({len(table['sample'])} rows)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"spec": str(args.spec), "samples": spec.total, "seed": spec.seed,
                                         "observers": summary}, indent=2))
    if not args.no_plots:
        from mavdob.studies.sweep_plots import write_sweep_figures

        try:
            paths = write_sweep_figures(spec, table, args.out)
        except ImportError as exc:
            print(f"mavdob: no figures ({exc}); install the 'plot' extra: pip install '.[plot]'", file=sys.stderr)
        else:
            for p in paths:
                print(f"wrote {p}")
    return 0
