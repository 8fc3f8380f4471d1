"""``mavdob analyze``: each observer's effective sensitivity, noise gain and margins in the sampled loop."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mavdob.commands.common import add_scenario_and_observers, scenario_from_args

HELP = "each observer's sensitivity at the disturbance harmonics, noise gain and margins, in the sampled loop"
EXAMPLE = """examples:
  mavdob analyze                                 # the paper scenario, all observers
  mavdob analyze --scenario realistic --observers proposed,internal-model --json out/analysis.json
  mavdob analyze --plots out/figs                # |S_eff| curves with the harmonics marked
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_and_observers(p)
    p.add_argument("--json", type=Path, help="write the analysis as JSON here")
    p.add_argument("--plots", type=Path, help="write the sensitivity curves as PNG to this folder (needs matplotlib)")


def run(args) -> int:
    import warnings

    from mavdob.studies.analysis import analyse, analysis_json, format_analysis

    scenario = scenario_from_args(args.scenario, None, "mavdob analyze")
    if scenario is None:
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # python-control's notes on its own method choice
        results = analyse(scenario, args.observers)
    print(format_analysis(scenario, results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(analysis_json(scenario, results), indent=2))
    if args.plots:
        try:
            from mavdob.studies.plots import write_sensitivity_figures
        except ImportError as exc:
            print(f"mavdob: no figures ({exc}); install the 'plot' extra: pip install '.[plot]'", file=sys.stderr)
            return 0
        for path in write_sensitivity_figures(scenario, results, args.plots):
            print(f"wrote {path}")
    return 0
