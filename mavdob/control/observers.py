"""Disturbance observers: acceleration-based for position (AbDOB), velocity-based for attitude (VbDOB).

Both are the DOB of Fig. 2-3 with nominal plants of eq. (20) and (33), written per unit mass or
inertia so that the estimate has the units of the disturbance in eq. (21) and (38)-(40)
(m/s^2 and rad/s^2):

AbDOB (eq. 20, 26):  F_hat = Q(s) [ a_measured - mu ]            (measured acceleration, no derivative)
VbDOB (eq. 33):      tau_hat = s Q(s) [ omega ] - Q(s) [ U / I ]   (s Q(s) is proper: Q is strictly proper)

mu and U are the commands applied during the previous control period, which is what produced
the acceleration and rate measured now, so there is no algebraic loop.

Observer kinds: "none", "conventional", "proposed" and "conventional-matched" (see ObserverSpec).
"""

from __future__ import annotations

import numpy as np

from mavdob.config import OBSERVER_NAMES, ObserverSpec
from mavdob.control.filters import (
    DiscreteFilter,
    StateSpace,
    conventional_q,
    design_bank,
    high_frequency_gain,
    proposed_q,
    stack,
)

POSITION_AXES = ("x", "y", "z")
ATTITUDE_AXES = ("phi", "theta", "psi")


def q_filter(kind: str, spec: ObserverSpec, axis: str) -> StateSpace | None:
    """The continuous Q(s) of one axis for an observer kind; None for "none"."""
    if kind not in OBSERVER_NAMES:
        raise ValueError(f"unknown observer {kind!r} (allowed: {', '.join(OBSERVER_NAMES)})")
    if kind == "none":
        return None
    if kind == "conventional":
        return conventional_q(getattr(spec.conventional_cutoff, axis))
    g = getattr(spec.proposed_lpf, axis)
    g0 = getattr(spec.proposed_g0, axis)
    bands = design_bank(getattr(spec.proposed_harmonics_hz, axis), g, g0)
    q = proposed_q(g, g0, bands)
    if kind == "proposed":
        return q
    return conventional_q(min(high_frequency_gain(q), getattr(spec.matched_cutoff_max, axis)))


class AccelerationDOB:
    """AbDOB of the position loop: estimates F_X, F_Y, F_Z (m/s^2, NWU world), eq. (26)."""

    def __init__(self, kind: str, spec: ObserverSpec, dt_s: float):
        self.kind = kind
        qs = [q_filter(kind, spec, a) for a in POSITION_AXES]
        self.filter = None if qs[0] is None else DiscreteFilter.from_continuous(stack(qs), dt_s, spec.discretisation)
        self.estimate_m_s2 = np.zeros(3)

    def update(self, accel_world_m_s2: np.ndarray, mu_applied_m_s2: np.ndarray) -> np.ndarray:
        """One sample: measured world acceleration and the mu of eq. (28)-(29) that was applied."""
        if self.filter is not None:
            self.estimate_m_s2 = self.filter.step(accel_world_m_s2 - mu_applied_m_s2)
        return self.estimate_m_s2


def velocity_dob_system(q: StateSpace) -> StateSpace:
    """Eq. (33) for one axis: the two-input system [s Q(s), -Q(s)] acting on [omega, U/I].

    One copy of Q's state suffices: with Q = C (sI - A)^-1 B strictly proper,
    s Q = C B + C (sI - A)^-1 A B, so xi' = A xi + [A B, -B] [omega; U/I], y = C xi + [C B, 0] [omega; U/I]
    (half the state of running s Q and Q side by side, the same transfer functions)."""
    if np.any(q.D != 0):
        raise ValueError("s*Q(s) is improper unless Q is strictly proper")
    return StateSpace(q.A, np.hstack([q.A @ q.B, -q.B]), q.C, np.hstack([q.C @ q.B, np.zeros_like(q.D)]))


class VelocityDOB:
    """VbDOB of the attitude loop: estimates tau_phi, tau_theta, tau_psi (rad/s^2, body), eq. (33)."""

    def __init__(self, kind: str, spec: ObserverSpec, dt_s: float):
        self.kind = kind
        qs = [q_filter(kind, spec, a) for a in ATTITUDE_AXES]
        if qs[0] is None:
            self.filter = None
        else:
            sys = stack([velocity_dob_system(q) for q in qs])
            # Reorder inputs from (p, U2/Ixx, q, U3/Iyy, r, U4/Izz) to (p, q, r, U2/Ixx, U3/Iyy, U4/Izz).
            order = [0, 2, 4, 1, 3, 5]
            sys = StateSpace(sys.A, sys.B[:, order], sys.C, sys.D[:, order])
            self.filter = DiscreteFilter.from_continuous(sys, dt_s, spec.discretisation)
        self.estimate_rad_s2 = np.zeros(3)

    def update(self, omega_body_rad_s: np.ndarray, angular_accel_cmd_rad_s2: np.ndarray) -> np.ndarray:
        """One sample: measured body rates and the applied (U2/Ixx, U3/Iyy, U4/Izz) of the last period."""
        if self.filter is not None:
            self.estimate_rad_s2 = self.filter.step(np.concatenate([omega_body_rad_s, angular_accel_cmd_rad_s2]))
        return self.estimate_rad_s2


def filter_arrays(dob: AccelerationDOB | VelocityDOB, inputs: int) -> tuple[np.ndarray, np.ndarray]:
    """(M, x) of ``filter_step`` for an observer; "none" is a filter with no state and zero output
    (column-major like DiscreteFilter.M: the same compiled signature)."""
    if dob.filter is None:
        return np.zeros((3, inputs), order="F"), np.zeros(0)
    return dob.filter.M, dob.filter.x
