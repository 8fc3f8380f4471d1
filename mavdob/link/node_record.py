"""The controller node's record: one row per distinct sample answered (``mavdob controller --record``),
and its counters (the --json summary's "counters").

Kept apart from the node, which only moves messages: the rows are what ``mavdob fly`` joins with
the simulator's truth on ``t_usec`` and what the replay compares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

KEYS = ("t_usec", "euler_d_nwu", "f_hat", "tau_hat", "omega_cmd", "core_updated", "saturated", "mode", "session")


class NodeRecord:
    """Rows of the answered samples; ``yaw_setpoint_rad`` is what a hover answer "wants" (level)."""

    def __init__(self, yaw_setpoint_rad: float):
        self.yaw_setpoint_rad = yaw_setpoint_rad
        self.rows: dict[str, list] = {k: [] for k in KEYS}

    def add(self, t_usec: int, telemetry, omega: np.ndarray, updated: bool, saturated: bool, mode: int,
            session: int) -> None:
        """One answered sample; telemetry: the core's (``CoreTelemetry``), or None when it did not run."""
        r = self.rows
        r["t_usec"].append(t_usec)
        r["mode"].append(mode)
        r["session"].append(session)
        if telemetry is None:
            # The hover answer: level attitude wanted, no estimate yet.
            r["euler_d_nwu"].append(np.array([0.0, 0.0, self.yaw_setpoint_rad]))
            r["f_hat"].append(np.zeros(3))
            r["tau_hat"].append(np.zeros(3))
        else:
            r["euler_d_nwu"].append(np.array(telemetry.euler_d_rad, dtype=float))
            r["f_hat"].append(np.array(telemetry.f_hat_m_s2, dtype=float))
            r["tau_hat"].append(np.array(telemetry.tau_hat_rad_s2, dtype=float))
        r["omega_cmd"].append(omega.copy())
        r["core_updated"].append(updated)
        r["saturated"].append(saturated)

    def arrays(self, dt_us: int | None) -> dict[str, np.ndarray]:
        """Per distinct sample answered: t_usec (int64), euler_d_nwu (N,3) rad, f_hat (N,3) m/s^2,
        tau_hat (N,3) rad/s^2, omega_cmd (N,4) rad/s, core_updated, saturated (bool), mode (int8:
        MODE_NORMAL 0, MODE_HOLD 1, MODE_FAILSAFE 2, MODE_STARTUP 3), session (int16: 0, then +1
        per simulator restart), dt_us (the filters' period, -1 if none yet)."""
        r = self.rows
        n = len(r["t_usec"])
        return {
            "t_usec": np.array(r["t_usec"], dtype=np.int64),
            "euler_d_nwu": np.array(r["euler_d_nwu"], dtype=float).reshape(n, 3),
            "f_hat": np.array(r["f_hat"], dtype=float).reshape(n, 3),
            "tau_hat": np.array(r["tau_hat"], dtype=float).reshape(n, 3),
            "omega_cmd": np.array(r["omega_cmd"], dtype=float).reshape(n, 4),
            "core_updated": np.array(r["core_updated"], dtype=bool),
            "saturated": np.array(r["saturated"], dtype=bool),
            "mode": np.array(r["mode"], dtype=np.int8),
            "session": np.array(r["session"], dtype=np.int16),
            "dt_us": np.array(-1 if dt_us is None else dt_us, dtype=np.int64),
        }


@dataclass
class ControllerCounters:
    """What the node did, for its --json summary."""

    samples: int = 0  # HIL_SENSOR received
    replies: int = 0  # HIL_ACTUATOR_CONTROLS sent (== samples, by construction)
    duplicates: int = 0  # repeated samples answered again with their own answer, core not run
    out_of_order: int = 0  # samples older than the newest one, answered with the last command
    core_updates: int = 0
    hover_replies_no_rate: int = 0
    hover_replies_no_state: int = 0
    saturated: int = 0
    rate_mismatches: int = 0  # time_usec steps that differ from the discretisation period
    ridden_through: int = 0  # lost samples the core was run through (ControllerCore.ride_through)
    propagated_state: int = 0  # samples whose older attitude or position was brought forward to the sample
    state_from_attitude: int = 0
    state_from_hil_state: int = 0
    state_from_estimate: int = 0  # --state-source estimate: built from HIL_SENSOR + HIL_GPS
    state_age_max_us: int = 0  # oldest state message used (sample time - state time)
    stale_state: int = 0  # samples answered with a state message older than the sample (held or lost)
    hold_entries: int = 0  # normal -> hold (the state went stale)
    hold_samples: int = 0  # samples answered with the held command
    failsafe_entries: int = 0  # -> failsafe
    failsafe_samples: int = 0  # samples answered with the failsafe command
    recoveries: int = 0  # failsafe -> normal (core rebuilt)
    recapture_starts: int = 0  # sessions whose first state was far or moving: started braking (in failsafe_entries)
    session_resets: int = 0  # new sessions of the simulator (it restarted): everything reset
    heartbeats_sent: int = 0
    sim_heartbeats: int = 0
    unsolicited_acks: int = 0  # COMMAND_ACKs that answer no request of ours (see mavdob/link/request.py)
    state_source_switches: int = 0  # --state-source auto: changes between HIL_STATE_QUATERNION and ATTITUDE
    command_acks: dict = field(default_factory=dict)
    received: dict = field(default_factory=dict)

    def count_state(self, kind: str, age_us: int, switches: int) -> None:
        """A state handed to the core: from which source (kind: "hil-state", "attitude" or
        "estimate", as in ``state_source.py``), how old at its sample (µs), and the source switches so far.
        A state older than its sample is held (a slower state stream) or was lost on the way:
        either way the core flies on it, and it is not recovered (only HIL_SENSOR is re-sent)."""
        if kind == "hil-state":
            self.state_from_hil_state += 1
        elif kind == "attitude":
            self.state_from_attitude += 1
        else:
            self.state_from_estimate += 1
        self.state_age_max_us = max(self.state_age_max_us, age_us)
        self.stale_state += int(age_us > 0)
        self.state_source_switches = switches
