"""Pieces the console commands share: observer lists and scenario loading with a clear error."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from mavdob.config import OBSERVER_NAMES, ConfigError, Scenario, load_scenario


def parse_observers(text: str) -> list[str]:
    """'conventional,proposed' -> ['conventional', 'proposed'], refusing unknown names."""
    names = [o.strip() for o in text.split(",") if o.strip()]
    bad = [o for o in names if o not in OBSERVER_NAMES]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown observer(s) {', '.join(bad) or '(none given)'}; allowed: {', '.join(OBSERVER_NAMES)}"
        )
    return names


def positive_arg(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def scenario_from_args(name_or_path: str, duration_s: float | None, prog: str) -> Scenario | None:
    """Load a scenario (and override its duration); on a bad file print why and return None."""
    try:
        scenario = load_scenario(name_or_path)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    if duration_s:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    return scenario


def add_scenario_and_observers(p: argparse.ArgumentParser) -> None:
    """--scenario (default paper) and --observers (default all), as the study commands take them."""
    p.add_argument("--scenario", default="paper", help="built-in name (paper, realistic, ...) or a TOML file (default: paper)")
    p.add_argument("--observers", type=parse_observers, default=list(OBSERVER_NAMES),
                   help=f"comma-separated subset of {','.join(OBSERVER_NAMES)} (default: all)")
