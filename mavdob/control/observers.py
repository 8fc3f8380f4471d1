"""Disturbance observers: acceleration-based for position (AbDOB), velocity-based for attitude (VbDOB).

Both are the DOB of Fig. 2-3 with nominal plants of eq. (20) and (33), written per unit mass or
inertia so that the estimate has the units of the disturbance in eq. (21) and (38)-(40)
(m/s^2 and rad/s^2):

AbDOB (eq. 20, 26):  F_hat = Q(s) [ a_measured - mu ]            (measured acceleration, no derivative)
VbDOB (eq. 33):      tau_hat = s Q(s) [ omega ] - Q(s) [ U / I ]   (s Q(s) is proper: Q is strictly proper)

mu and U are the commands applied during the previous control period, which is what produced
the acceleration and rate measured now, so there is no algebraic loop.

Observer kinds: "none", "conventional", "proposed", "conventional-matched", "type2" (continuous Q,
discretised), "internal-model" (designed in discrete time, delay included), and "periodic" and
"adaptive" (a raw estimate here, then the time-delay lines of ``control/periodic.py``); see ObserverSpec.
"""

from __future__ import annotations

import copy
import functools

import numpy as np
from scipy.linalg import block_diag

from mavdob.config import OBSERVER_NAMES, ObserverSpec
from mavdob.control import design_cache
from mavdob.control.filters import (
    DiscreteFilter,
    DiscreteStateSpace,
    StateSpace,
    conventional_q,
    design_bank,
    high_frequency_gain,
    internal_model_q,
    notch_filter,
    notch_sensitivity,
    proposed_q,
    series,
    type2_q,
)
from mavdob.control.periodic import LINE_SIZE, base_row, line_arrays, line_row, periodic_step

POSITION_AXES = ("x", "y", "z")
ATTITUDE_AXES = ("phi", "theta", "psi")
# Observers whose Q is designed in continuous time and discretised; "internal-model" is designed
# in discrete time with the loop's one-period delay.
CONTINUOUS_KINDS = ("conventional", "proposed", "conventional-matched", "type2")
# Observers whose filter is the raw estimate, fed to the delay lines of control/periodic.py.
DELAY_LINE_KINDS = ("periodic", "adaptive")


def q_filter(kind: str, spec: ObserverSpec, axis: str) -> StateSpace | None:
    """The continuous Q(s) of one axis; None for "none" and for "internal-model" (discrete only)."""
    if kind not in OBSERVER_NAMES:
        raise ValueError(f"unknown observer {kind!r} (allowed: {', '.join(OBSERVER_NAMES)})")
    if kind not in CONTINUOUS_KINDS:
        return None
    if kind == "conventional":
        return conventional_q(getattr(spec.conventional_cutoff, axis))
    g = getattr(spec.proposed_lpf, axis)
    g0 = getattr(spec.proposed_g0, axis)
    bands = design_bank(getattr(spec.proposed_harmonics_hz, axis), g, g0)
    q = proposed_q(g, g0, bands)
    if kind == "proposed":
        return q
    k = min(high_frequency_gain(q), getattr(spec.matched_cutoff_max, axis))
    return conventional_q(k) if kind == "conventional-matched" else type2_q(k)


def _discretise(sys: StateSpace, dt_s: float, method: str) -> DiscreteStateSpace:
    return DiscreteFilter.from_continuous(sys, dt_s, method).as_system()


def _internal_model(spec: ObserverSpec, axis: str, dt_s: float) -> tuple:
    return (getattr(spec.internal_model_harmonics_hz, axis), getattr(spec.internal_model_bandwidth_rad_s, axis), dt_s)


def acceleration_dob_axis(kind: str, spec: ObserverSpec, axis: str, dt_s: float) -> DiscreteStateSpace | None:
    """One axis of the AbDOB (eq. 26) at period dt: F_hat = G(z) [a_measured - mu_applied].

    Continuous kinds: G = Q discretised.  internal-model: the accelerometer at t_k sees d(t_k)
    itself (no delay), while mu_k acts on the mean of d over [t_k, t_k+1], which leads d(t_k) by
    half a period.  G = (1 + z)/2 (1 - S_d(z)) is 1 - S_d (unit gain, zero phase at each
    harmonic) advanced by half a sample: at a harmonic, G = exp(j w dt/2) cos(w dt/2), within
    (w dt)^2/12 of the period mean (0.8 % at 50 Hz and 1 kHz).  Then, if the axis has
    ``internal_model_blocked_hz``, notched there (``filters.notch_filter``)."""
    if kind in DELAY_LINE_KINDS:  # the raw estimate a - mu, for the delay lines
        return DiscreteStateSpace(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.ones((1, 1)), dt_s)
    if kind == "internal-model":
        s = notch_sensitivity(*_internal_model(spec, axis, dt_s))
        n = s.A.shape[0]
        g = StateSpace(s.A, s.B, -s.C @ (np.eye(n) + s.A) / 2.0, -s.C @ s.B / 2.0)
        blocked = getattr(spec.internal_model_blocked_hz, axis)
        if blocked:
            b = notch_filter(blocked, getattr(spec.internal_model_bandwidth_rad_s, axis), dt_s)
            g = series(g, StateSpace(b.A, b.B, b.C, b.D))  # a cascade: the same algebra in discrete time
        return DiscreteStateSpace(g.A, g.B, g.C, g.D, dt_s)
    q = q_filter(kind, spec, axis)
    return None if q is None else _discretise(q, dt_s, spec.discretisation)


def velocity_dob_axis(kind: str, spec: ObserverSpec, axis: str, dt_s: float) -> DiscreteStateSpace | None:
    """One axis of the VbDOB (eq. 33) at period dt: inputs (omega_k, U_{k-1}/I), output tau_hat_k.

    Continuous kinds: eq. (33), [s Q(s), -Q(s)] discretised (``velocity_dob_system``).

    internal-model: with the input held over each period (zero-order hold), the nominal plant
    omega' = U/I + d gives exactly omega_k - omega_{k-1} = dt (U_{k-1}/I + dbar_{k-1}), dbar being
    the mean of d over the period.  So e_k = (omega_k - omega_{k-1})/dt - U_{k-1}/I = dbar_{k-1}
    = z^-1 dbar_k: the raw estimate is one period late.  tau_hat = Q_d(z) e with
    Q_d = z (1 - S_d) (``filters.internal_model_q``) leaves the plant the residual
    dbar - z^-1 Q_d dbar = S_d dbar, which is zero at every harmonic, whatever the feedback
    loop does (the estimate does not depend on U on the nominal plant).  State: (omega_{k-1}, Q_d's).
    """
    if kind in DELAY_LINE_KINDS:  # the raw estimate (omega_k - omega_{k-1})/dt - U_{k-1}/I, state omega_{k-1}
        return DiscreteStateSpace(np.zeros((1, 1)), np.array([[1.0, 0.0]]), np.array([[-1.0 / dt_s]]),
                                  np.array([[1.0 / dt_s, -1.0]]), dt_s)
    if kind == "internal-model":
        q = internal_model_q(*_internal_model(spec, axis, dt_s))
        n = q.A.shape[0]
        bq, dq = q.B[:, 0], float(q.D[0, 0])
        A = np.zeros((n + 1, n + 1))
        A[1:, 0], A[1:, 1:] = -bq / dt_s, q.A
        B = np.zeros((n + 1, 2))
        B[0, 0], B[1:, 0], B[1:, 1] = 1.0, bq / dt_s, -bq
        C = np.hstack([[[-dq / dt_s]], q.C])
        D = np.array([[dq / dt_s, -dq]])
        return DiscreteStateSpace(A, B, C, D, dt_s)
    q = q_filter(kind, spec, axis)
    return None if q is None else _discretise(velocity_dob_system(q), dt_s, spec.discretisation)


def delay_lines(kind: str, spec: ObserverSpec, axes: tuple[str, ...], dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(lines, ring) of ``periodic.periodic_step`` for the axes of one DOB: on each axis two base
    stages, then one line per fundamental in ``periodic_fundamentals_hz``, in the order given (the
    cascade's order), each Q's half-gain at ``periodic_bandwidth_rad_s`` but at most
    ``periodic_max_harmonic`` times its fundamental; for "adaptive", those in ``adaptive_tracked_hz``
    tracked.  Zero rows for the other kinds.  The rows (a tracked line's band-pass is scipy's design)
    are made once per process and kept on disk (control/design_cache.py); the arrays are new."""
    return line_arrays(list(_line_rows(kind, spec, axes, float(dt_s))))


@functools.lru_cache(maxsize=64)
def _line_rows(kind: str, spec: ObserverSpec, axes: tuple[str, ...], dt_s: float) -> np.ndarray:
    """The rows of ``delay_lines`` as one (rows, LINE_SIZE) array (nothing writes it)."""
    if kind not in DELAY_LINE_KINDS:
        return np.zeros((0, LINE_SIZE))
    key = ("delay lines", kind, spec, axes, dt_s)
    return design_cache.cached(key, lambda: {"rows": np.array(_design_rows(kind, spec, axes, dt_s), dtype=float)},
                               code=("observers.py", "periodic.py"))["rows"]


def _design_rows(kind: str, spec: ObserverSpec, axes: tuple[str, ...], dt_s: float) -> list[np.ndarray]:
    rows = []
    if kind in DELAY_LINE_KINDS:
        for i, axis in enumerate(axes):
            tracked = getattr(spec.adaptive_tracked_hz, axis) if kind == "adaptive" else ()
            for _ in range(2):  # a type-2 base: S_b^2, a double zero at DC (periodic.base_row)
                rows.append(base_row(i, getattr(spec.periodic_base_rad_s, axis), dt_s))
            for f in getattr(spec.periodic_fundamentals_hz, axis):
                g = getattr(spec.periodic_bandwidth_rad_s, axis)
                if f not in tracked:
                    g = min(g, spec.periodic_max_harmonic * 2.0 * np.pi * f)
                rows.append(line_row(i, f, g, dt_s, getattr(spec.periodic_learning_gain, axis), f in tracked,
                                     spec.adaptive_range, spec.adaptive_notch_rad_s, spec.adaptive_loop_rad_s,
                                     spec.adaptive_power_rad_s))
    return rows


def stacked_filter(systems: list[DiscreteStateSpace], input_order=None) -> DiscreteFilter:
    """One streaming filter for independent axes (inputs and outputs concatenated, then reordered)."""
    A, B, C, D = (block_diag(*[getattr(s, m) for s in systems]) for m in "ABCD")
    if input_order is not None:
        B, D = B[:, input_order], D[:, input_order]
    return DiscreteFilter(A, B, C, D, systems[0].dt_s)


class AccelerationDOB:
    """AbDOB of the position loop: estimates F_X, F_Y, F_Z (m/s^2, NWU world), eq. (26)."""

    def __init__(self, kind: str, spec: ObserverSpec, dt_s: float):
        self.kind = kind
        self.filter = _fresh(_designed(AccelerationDOB, kind, spec, dt_s))
        self.lines, self.ring = delay_lines(kind, spec, POSITION_AXES, dt_s)
        self.estimate_m_s2 = np.zeros(3)

    def update(self, accel_world_m_s2: np.ndarray, mu_applied_m_s2: np.ndarray) -> np.ndarray:
        """One sample: measured world acceleration and the mu of eq. (28)-(29) that was applied."""
        if self.filter is not None:
            self.estimate_m_s2 = self.filter.step(accel_world_m_s2 - mu_applied_m_s2)
            periodic_step(self.lines, self.ring, self.estimate_m_s2, True)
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
        self.filter = _fresh(_designed(VelocityDOB, kind, spec, dt_s))
        self.lines, self.ring = delay_lines(kind, spec, ATTITUDE_AXES, dt_s)
        self.estimate_rad_s2 = np.zeros(3)

    def update(self, omega_body_rad_s: np.ndarray, angular_accel_cmd_rad_s2: np.ndarray) -> np.ndarray:
        """One sample: measured body rates and the applied (U2/Ixx, U3/Iyy, U4/Izz) of the last period."""
        if self.filter is not None:
            self.estimate_rad_s2 = self.filter.step(np.concatenate([omega_body_rad_s, angular_accel_cmd_rad_s2]))
            periodic_step(self.lines, self.ring, self.estimate_rad_s2, False)
        return self.estimate_rad_s2


# A sweep builds every observer once per sample, with the same ObserverSpec and period whatever
# keys it varies (the observers depend on nothing else): designing and discretising them every time
# cost more than a 4 s flight.  So each design is made once per process, and kept on disk for the
# next run (control/design_cache.py); every observer gets its own state (``_fresh``) and shares the
# design's matrices, which nothing writes.
@functools.lru_cache(maxsize=64)
def _designed(dob: type, kind: str, spec: ObserverSpec, dt_s: float) -> DiscreteFilter | None:
    """The stacked filter of an AbDOB or VbDOB (its three axes), as designed for (kind, spec, dt)."""
    key = ("observer filter", dob.__name__, kind, spec, float(dt_s))
    m = design_cache.cached(key, lambda: _design(dob, kind, spec, dt_s))
    return None if m is None else DiscreteFilter(m["Ad"], m["Bd"], m["Cd"], m["Dd"], dt_s)


def _design(dob: type, kind: str, spec: ObserverSpec, dt_s: float) -> dict[str, np.ndarray] | None:
    if dob is AccelerationDOB:
        systems = [acceleration_dob_axis(kind, spec, a, dt_s) for a in POSITION_AXES]
        f = None if systems[0] is None else stacked_filter(systems)
    else:
        systems = [velocity_dob_axis(kind, spec, a, dt_s) for a in ATTITUDE_AXES]
        # Inputs from (p, U2/Ixx, q, U3/Iyy, r, U4/Izz) to (p, q, r, U2/Ixx, U3/Iyy, U4/Izz).
        f = None if systems[0] is None else stacked_filter(systems, [0, 2, 4, 1, 3, 5])
    return None if f is None else {m: getattr(f, m) for m in design_cache.MATRICES}


def _fresh(design: DiscreteFilter | None) -> DiscreteFilter | None:
    """A filter of that design with its own zero state; it shares the design's matrices and their
    product entries M (nothing writes them), instead of forming M again for every observer built."""
    if design is None:
        return None
    fresh = copy.copy(design)
    fresh.x = np.zeros_like(design.x)
    return fresh


def filter_arrays(dob: AccelerationDOB | VelocityDOB, inputs: int) -> tuple[np.ndarray, ...]:
    """(M, x, lines, ring): ``filter_step``'s (M, x) for an observer, then its delay lines'
    (``periodic.periodic_step``; zero rows for observers without).  "none" is a filter with no
    state and no entries: zero output (a (0, 3) C-ordered array like DiscreteFilter.M: the same
    compiled signature)."""
    if dob.filter is None:
        return np.zeros((0, 3)), np.zeros(0), dob.lines, dob.ring
    return dob.filter.M, dob.filter.x, dob.lines, dob.ring
