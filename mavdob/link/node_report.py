"""What the controller node reports: its --json summary and its periodic status line.

Read off the node (``node.py``) after or during a run; nothing here is on the way to an answer.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from mavdob.control.supervisor import MODE_NAMES


def status_line(node: Any) -> str:
    """One line: uptime, samples by what answered them, the mode, the guard's counts."""
    c = node.counters
    up = 0.0 if node.start_wall is None else time.monotonic() - node.start_wall
    return (f"status: {up:.0f} s, {c.samples} samples ({c.core_updates} core, {c.hold_samples} hold, "
            f"{c.failsafe_samples} failsafe), mode {MODE_NAMES[node.mode]}; {node.guard.status_text()}")


def summary(node: Any) -> dict:
    """JSON-ready: what ``mavdob controller --json`` writes."""
    c = node.counters
    return {
        "observer": node.observer,
        "scenario": node.scenario.name,
        "state_source": node.state_source,
        "dt_us": node.dt_us,
        "rate_hz": None if node.dt_us is None else 1e6 / node.dt_us,
        "exit_reason": node.exit_reason,
        "first_sample_usec": node.first_sample_usec,
        "last_sample_usec": node.last_sample_usec,
        "hil_state_requested": node.request_hil_state_us is not None,
        "hil_state_request_acked": node.request is not None and node.request.acked,
        "home": node.home if isinstance(node.home, str) else dataclasses.asdict(node.home),
        "counters": {k: v for k, v in vars(c).items()},
        "failsafe": {
            "entries": c.failsafe_entries,
            "samples": c.failsafe_samples,
            "hold_entries": c.hold_entries,
            "hold_samples": c.hold_samples,
            "recoveries": c.recoveries,
            "mode": MODE_NAMES[node.mode],
            "params": dataclasses.asdict(node.failsafe),
        },
        "link": node.guard.summary(),
        "altitude_check": None if node.states.altitude is None else node.states.altitude.summary(),
        "hil_state_alt": node.states.hil_state_alt,
        "position_gate": None if node.states.position_gate is None else node.states.position_gate.summary(),
        "armed": node.arming.armed,
        "landing_usec": node.arming.landing_usec,
        "disarmed_usec": node.arming.disarmed_usec,
        "peer": {"allow": str(node.guard.allow), "pinned": None if node.peer_ids is None else list(node.peer_ids)},
    }
