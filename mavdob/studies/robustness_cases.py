"""The cases of the robustness study (``mavdob robustness``): one fault-proxy setting each.

Plain data, kept apart from the runner (``robustness.py``) so that ``mavdob robustness --help``
can list the cases without loading the simulator and the controller.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Case:
    """One proxy setting.  ``faults`` applies to both directions (``mavdob proxy --faults``)."""

    name: str
    faults: str
    label: str
    random_loss: float | None = None  # the independent loss probability, for the hover target


def _loss_case(percent: float) -> Case:
    p = percent / 100.0
    name = f"loss{percent:g}"
    return Case(name, f"loss={p:g}" if p > 0 else "", f"loss {percent:g} %", random_loss=p)


BURST_FAULTS = "burst_enter=0.02,burst_exit=0.25"
JITTER_FAULTS = "delay_ms=2,jitter_ms=3"
CASES: dict[str, Case] = {c.name: c for c in (
    *(_loss_case(p) for p in (0, 1, 5, 10, 20, 30)),
    Case("burst", BURST_FAULTS, "burst 0.02/0.25"),
    Case("jitter", JITTER_FAULTS, "delay 2+U(0,3) ms"),
)}
DEFAULT_CASES = tuple(CASES)
HOVER_MAX_LOSS = 0.10  # the hover target holds up to this random loss
HOVER_RATIO = 2.0  # position RMS within this factor of the loss-free case's


def parse_cases(text: str) -> list[Case]:
    """'loss0,loss10,burst' -> cases; 'lossN' for any N in [0, 100] (percent) is accepted too."""
    out = []
    for name in (n.strip() for n in text.split(",")):
        if not name:
            continue
        if name in CASES:
            out.append(CASES[name])
            continue
        m = re.fullmatch(r"loss(\d+(?:\.\d+)?)", name)
        if m and float(m.group(1)) <= 100:
            out.append(_loss_case(float(m.group(1))))
            continue
        raise ValueError(f"unknown case '{name}'; allowed: {', '.join(CASES)} or lossN (N in %)")
    if not out:
        raise ValueError("no case given")
    return out
