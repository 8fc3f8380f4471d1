"""What the controller node does with its supervisor's decisions (``control/supervisor.py``):
the transitions counted and logged, the fresh core of a recovery, and the samples lost in a short
gap flown through before the core answers the next one.

Kept apart from the node's message moving (``node.py``); the decisions themselves are pure
computation in ``mavdob/control``, tested without sockets.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mavdob.control import supervisor as sv


def on_transition(node: Any, t: int, d: sv.Decision) -> None:
    """Count and log the supervisor's transition at sample time t (µs); on a recovery, rebuild the core."""
    if d.event is None:  # no transition: every sample of a steady mode
        return
    fs, c = node.failsafe, node.counters
    at = f"at t = {t * 1e-6:.3f} s"
    if d.event == sv.HOLD:
        c.hold_entries += 1
        if c.hold_entries <= 10:
            node.log(f"{d.detail} {at}: holding the last command (failsafe after "
                     f"{(fs.state_timeout_s + fs.hold_s) * 1e3:.0f} ms)")
    elif d.event == sv.HOLD_OVER:
        node.log(f"fresh state again {at}: hold over")
    elif d.event in (sv.FAILSAFE, sv.RECAPTURE):
        c.failsafe_entries += 1
        if d.event == sv.RECAPTURE:
            c.recapture_starts += 1
            node.log(f"{d.detail} {at}: braking to a stop before a fresh core takes over")
        elif c.failsafe_entries <= 10:
            node.log(f"failsafe {at} ({d.detail}): level attitude, descending at "
                     f"{fs.descent_rate_m_s:g} m/s on the IMU alone")
    elif d.event == sv.RECOVERED:
        # Re-capture: the fresh core starts with its set point where the vehicle is, and the
        # set point then returns to the scenario's at return_speed_m_s (Supervisor.returning_setpoint).
        # Written in place: the core's kernel holds this very array.
        node._make_core(node.dt_us)
        np.copyto(node.core.setpoint_m, d.setpoint_m)
        c.recoveries += 1
        node.log(f"{d.detail} {at}: failsafe over, a fresh core holds {np.round(node.core.setpoint_m, 3).tolist()} m "
                 f"and returns to the set point at {fs.return_speed_m_s:g} m/s")


def ride_through_gap(node: Any, t: int, m) -> None:
    """Samples lost since the last one the core flew (a gap of whole periods, shorter than the
    hold time): run the core through them first, see ControllerCore.ride_through."""
    if node.last_normal is None or node.dt_us is None:
        return
    t_prev, m_prev = node.last_normal
    periods, rest = divmod(t - t_prev, node.dt_us)
    lost = periods - 1
    if rest == 0 and 0 < lost and lost * node.dt_us <= node.failsafe.hold_s * 1e6:
        node.core.ride_through(m_prev, m, lost)
        node.counters.ridden_through += lost
