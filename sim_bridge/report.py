"""What the simulator process counts and reports: its counters, the status line, the --json summary.

Kept apart from the run loop (``bridge.py``), which only increments the counters.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class BridgeCounters:
    """What the bridge did, for its --json summary."""

    steps: int = 0
    replies: int = 0  # answers to the current sample (lockstep: the ones that advanced the clock)
    stale_replies: int = 0  # answers to another sample (lockstep: ignored)
    late_commands: int = 0  # realtime: answers that arrived after their sample's period
    late_answers: int = 0  # realtime: samples whose answer was not in by the end of their period (late or never)
    periods: int = 0  # realtime: samples whose period ended after the first answer (late_answers' denominator)
    timeouts: int = 0  # lockstep waits that gave up after reply_timeout_s
    missed_deadlines: int = 0  # realtime: samples that started more than one period late
    resends: int = 0  # samples sent again: sample 0 until a first answer, then any unanswered one
    disarmed_steps: int = 0
    idle_steps: int = 0  # steps flown with idling rotors: no answer newer than hold_time_s
    idle_episodes: int = 0
    commands: dict = field(default_factory=dict)  # COMMAND_LONG command id -> count
    sent: dict = field(default_factory=dict)
    received: dict = field(default_factory=dict)


def status_line(bridge) -> str:
    """The status line printed every --status-every seconds."""
    c = bridge.counters
    k = max(bridge.max_sent_k, 0)
    late = ""
    if bridge.options.clock == "realtime":
        late = f"{c.late_answers} answers later than a period ({100 * late_fraction(c):.1f} %), "
    return (f"status: step {k}/{bridge.n_steps} (t = {k * bridge.dt_us * 1e-6:.2f} s), {c.replies} replies, {late}"
            f"{c.timeouts} timeouts, {c.idle_steps} idle steps; {bridge.guard.status_text()}")


def late_fraction(c: BridgeCounters) -> float:
    """realtime: the fraction of periods whose answer was not in by the period's end."""
    return c.late_answers / c.periods if c.periods else 0.0


def summary(bridge) -> dict:
    """The run's summary (``mavdob-sim --json``): its status, settings, counters and the guard's."""
    c = bridge.counters
    return {
        "status": bridge.status,
        "scenario": bridge.scenario.name,
        "seed": bridge.seed,
        "clock": bridge.options.clock,
        "profile": bridge.options.profile,
        "source_id": list(bridge.ids),
        "hil_state_alt": bridge.scenario.peer.hil_state_alt,
        "needs_armed_heartbeat": bridge.scenario.peer.needs_armed_heartbeat,
        "dt_us": bridge.dt_us,
        "rate_hz": 1e6 / bridge.dt_us,
        "steps_planned": bridge.n_steps,
        "steps": c.steps,
        "replies": c.replies,
        "stale_replies": c.stale_replies,
        "timeouts": c.timeouts,
        "late_commands": c.late_commands,
        # realtime: samples whose answer had not arrived by the end of their period (later, or never)
        "late_answers": c.late_answers if bridge.options.clock == "realtime" else None,
        "late_answer_fraction": late_fraction(c) if bridge.options.clock == "realtime" else None,
        "missed_deadlines": c.missed_deadlines,
        "resends": c.resends,
        "disarmed_steps": c.disarmed_steps,
        "idle_steps": c.idle_steps,
        "controller_lockstep_flag": bridge.controller_lockstep_flag,
        "wall_time_s": bridge.wall_time_s,
        "flight_time_s": bridge.flight_time_s,
        # the first step is excluded: it includes the wait for the controller's first answer
        "steps_per_s": (c.steps - 1) / bridge.flight_time_s if bridge.flight_time_s > 0 and c.steps > 1 else None,
        "streams": {s.name: s.period for s in bridge.streams.values()},
        "counters": {"sent": c.sent, "received": c.received, "commands": c.commands},
        "failsafe": {
            "hold_time_s": bridge.options.hold_time_s,
            "controller_timeout_s": bridge.options.controller_timeout_s,
            "idle_steps": c.idle_steps,
            "idle_episodes": c.idle_episodes,
            "idle_omega_rad_s": float(bridge.idle_omega[0]),
        },
        "link": bridge.guard.summary(),
    }
