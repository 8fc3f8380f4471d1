"""Q filters of the disturbance observers, built as continuous systems and discretised by scipy.signal.

Every Q is assembled from first-order low-pass sections g/(s+g), as the paper builds it, and kept
in state-space form (a polynomial transfer function of order 12 with corner frequencies near
1000 rad/s is numerically ill-conditioned).

conventional DOB:  Q(s) = g / (s + g)
proposed DOB, eq. (18)-(19):
    Q(s)  = g/(s+g) + s/(s+g) * Q1(s)
    Q1(s) = g0/(s+g0) + sum_k [ gh_k/(s+gh_k) - gl_k/(s+gl_k) ]

ERRATA.md: with consecutive edges (gh_k = gl_{k+1}) the bank telescopes to one wide band.  Here
every band has its own pair of edges, centred geometrically on one disturbance harmonic w_k:
gl_k = w_k / rho_k, gh_k = w_k * rho_k.  A lone band peaks with zero phase at w_k; the widths
rho_k are chosen by least squares so that |1 - Q(j w_k)| is as small as possible over all
harmonics together (``design_bank``), which the paper leaves open.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag  # loaded by numba anyway; scipy.signal and .optimize are imported where
# they are used: a run whose designs come from the disk cache (control/design_cache.py) needs neither

from mavdob._jit import jit
from mavdob.control import design_cache

BAND_RATIO_MIN = 1.02  # narrower bands than this have almost no gain: (rho^2-1)/(rho^2+1) < 0.02
BAND_RATIO_MAX = 4.0


@dataclass(frozen=True)
class StateSpace:
    """A continuous linear system dx/dt = A x + B u, y = C x + D u."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def freqresp(self, w_rad_s) -> np.ndarray:
        """Frequency response of a SISO system at w (rad/s)."""
        w = np.atleast_1d(np.asarray(w_rad_s, dtype=float))
        n = self.order
        out = np.empty(w.shape, dtype=complex)
        for i, wi in enumerate(w):
            out[i] = (self.C @ np.linalg.solve(1j * wi * np.eye(n) - self.A, self.B) + self.D)[0, 0]
        return out

    def derivative(self) -> "StateSpace":
        """s * G(s) for a strictly proper G: y' = C (A x + B u), so (A, B, C A, C B)."""
        if np.any(self.D != 0):
            raise ValueError("s*G(s) is improper unless G is strictly proper")
        return StateSpace(self.A, self.B, self.C @ self.A, self.C @ self.B)


def lowpass(g_rad_s: float) -> StateSpace:
    """First-order low-pass g/(s+g)."""
    if not g_rad_s > 0:
        raise ValueError(f"cut-off must be > 0 rad/s, got {g_rad_s}")
    return StateSpace(np.array([[-g_rad_s]]), np.array([[g_rad_s]]), np.array([[1.0]]), np.zeros((1, 1)))


def parallel(*systems: StateSpace, signs=None) -> StateSpace:
    """Sum of SISO systems (each times its sign) driven by the same input."""
    signs = np.ones(len(systems)) if signs is None else np.asarray(signs, dtype=float)
    A = block_diag(*[s.A for s in systems])
    B = np.vstack([s.B for s in systems])
    C = np.hstack([k * s.C for k, s in zip(signs, systems)])
    D = sum(k * s.D for k, s in zip(signs, systems))
    return StateSpace(A, B, C, D)


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """second(first(u)) for SISO systems."""
    n1, n2 = first.order, second.order
    A = np.block([[first.A, np.zeros((n1, n2))], [second.B @ first.C, second.A]])
    B = np.vstack([first.B, second.B @ first.D])
    C = np.hstack([second.D @ first.C, second.C])
    D = second.D @ first.D
    return StateSpace(A, B, C, D)


def highpass(g_rad_s: float) -> StateSpace:
    """First-order high-pass s/(s+g) = 1 - g/(s+g)."""
    lp = lowpass(g_rad_s)
    return StateSpace(lp.A, lp.B, -lp.C, np.ones((1, 1)))


def conventional_q(g_rad_s: float) -> StateSpace:
    """Conventional DOB: Q(s) = g/(s+g)."""
    return lowpass(g_rad_s)


def band_edges(harmonics_rad_s, ratios) -> list[tuple[float, float]]:
    """(gl_k, gh_k) = (w_k / rho_k, w_k * rho_k) for each harmonic."""
    return [(w / r, w * r) for w, r in zip(harmonics_rad_s, ratios)]


def q1_bank(g0_rad_s: float, bands) -> StateSpace:
    """Eq. (19): Q1 = g0/(s+g0) + sum_k [gh_k/(s+gh_k) - gl_k/(s+gl_k)]."""
    parts = [lowpass(g0_rad_s)]
    signs = [1.0]
    for gl, gh in bands:
        if not 0 < gl < gh:
            raise ValueError(f"band edges must satisfy 0 < low < high, got ({gl}, {gh})")
        parts += [lowpass(gh), lowpass(gl)]
        signs += [1.0, -1.0]
    return parallel(*parts, signs=signs)


def proposed_q(g_rad_s: float, g0_rad_s: float, bands) -> StateSpace:
    """Eq. (18): Q = g/(s+g) + s/(s+g) * Q1(s), with Q1 of eq. (19)."""
    return parallel(lowpass(g_rad_s), series(q1_bank(g0_rad_s, bands), highpass(g_rad_s)))


def proposed_q_response(w_rad_s, g_rad_s: float, g0_rad_s: float, bands) -> np.ndarray:
    """Q(jw) of eq. (18)-(19) in closed form (used by the design and by the tests)."""
    s = 1j * np.asarray(w_rad_s, dtype=float)
    q1 = g0_rad_s / (s + g0_rad_s)
    for gl, gh in bands:
        q1 = q1 + gh / (s + gh) - gl / (s + gl)
    return g_rad_s / (s + g_rad_s) + s / (s + g_rad_s) * q1


def design_bank(harmonics_hz, g_rad_s: float, g0_rad_s: float) -> list[tuple[float, float]]:
    """Band edges for eq. (19): one band centred on each harmonic, widths by least squares.

    Minimises sum_k |1 - Q(j w_k)|^2 over rho_k in [BAND_RATIO_MIN, BAND_RATIO_MAX], starting
    from rho = 1.3.  Deterministic (no random start).  Returns [] for no harmonics.
    """
    return list(_design_bank(tuple(sorted(float(h) for h in harmonics_hz)), float(g_rad_s), float(g0_rad_s)))


# Deterministic, and asked for with the same arguments by phi, theta and psi and by every observer
# built in a process (a Table II run builds four): solved once.
@functools.lru_cache(maxsize=64)
def _design_bank(harmonics_hz: tuple[float, ...], g_rad_s: float, g0_rad_s: float) -> tuple[tuple[float, float], ...]:
    w = 2.0 * np.pi * np.asarray(harmonics_hz, dtype=float)
    if w.size == 0:
        return ()

    def residual(log_rho):
        q = proposed_q_response(w, g_rad_s, g0_rad_s, band_edges(w, np.exp(log_rho)))
        return np.abs(1.0 - q)

    from scipy.optimize import least_squares

    x0 = np.full(w.size, np.log(1.3))
    sol = least_squares(residual, x0, bounds=(np.log(BAND_RATIO_MIN), np.log(BAND_RATIO_MAX)))
    return tuple(band_edges(w, np.exp(sol.x)))


def high_frequency_gain(q: StateSpace) -> float:
    """K in Q(s) ~ K/s as s -> inf (rad/s): C B for a strictly proper Q.

    For g/(s+g) it is g; for eq. (18)-(19) it is g + g0 + sum_k (gh_k - gl_k).  A conventional Q with
    this cut-off has the same high-frequency noise gain: the "conventional-matched" observer.
    """
    return float((q.C @ q.B)[0, 0])


def product_entries(M: np.ndarray) -> np.ndarray:
    """The nonzero entries of a matrix as ``filter_step`` reads them: rows (i, j, M[i, j]) of a
    C-ordered (nnz, 3) float64 array, column by column and down each column (matvec's order).

    The three axes of an observer are stacked block-diagonally: the proposed VbDOB's M is 42 x 45
    with 195 nonzero entries of 1890, and the dense product spent most of its time adding zeros.
    (Indices as floats are exact below 2**53.)"""
    cols, rows = np.nonzero(np.asarray(M).T)  # by column, then by row
    return np.ascontiguousarray(np.column_stack([rows, cols, np.asarray(M)[rows, cols]]), dtype=float)


@jit
def filter_step(M: np.ndarray, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> None:
    """One sample of x[k+1] = Ad x[k] + Bd u[k], y[k] = Cd x[k] + Dd u[k] as one product:
    (y[k], x[k+1]) = [[Cd, Dd], [Ad, Bd]] (x[k], u[k]).  Writes y, updates x in place.

    M holds that matrix's nonzero entries (``product_entries``).  Each z[i] adds its terms in the
    order of j, as ``matvec``'s dense loop does; the terms it skips are exact zeros, and adding
    +-0 to a sum that starts at +0 changes nothing, so the numbers are the dense product's, bit
    for bit.  Without building (x, u): this runs twice every sample."""
    filter_step_with(M, x, u, y, np.empty(y.size + x.size))


@jit
def filter_step_with(M: np.ndarray, x: np.ndarray, u: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
    """``filter_step`` in the caller's scratch z (at least y.size + x.size long): the controller
    core keeps one for every sample instead of allocating it (about 20 ns and two reference counts)."""
    n, ny = x.size, y.size
    for i in range(ny + n):
        z[i] = 0.0
    for e in range(M.shape[0]):
        i, j = int(M[e, 0]), int(M[e, 1])
        z[i] += M[e, 2] * (x[j] if j < n else u[j - n])
    for i in range(ny):
        y[i] = z[i]
    for i in range(n):
        x[i] = z[ny + i]


@dataclass
class DiscreteFilter:
    """A streaming discrete multi-input multi-output filter x[k+1] = Ad x[k] + Bd u[k], y = Cd x + Dd u.

    The state ``x`` is updated in place (callers may hold on to it)."""

    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    dt_s: float

    def __post_init__(self):
        self.x = np.zeros(self.Ad.shape[0])
        self.M = product_entries(np.block([[self.Cd, self.Dd], [self.Ad, self.Bd]]))

    @classmethod
    def from_continuous(cls, sys: StateSpace, dt_s: float, method: str = "bilinear") -> "DiscreteFilter":
        """Discretise with scipy.signal.cont2discrete ('bilinear' is Tustin)."""
        from scipy import signal

        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((sys.A, sys.B, sys.C, sys.D), dt_s, method=method)
        return cls(np.asarray(Ad), np.asarray(Bd), np.asarray(Cd), np.asarray(Dd), dt_s)

    def reset(self) -> None:
        self.x[:] = 0.0

    def as_system(self) -> "DiscreteStateSpace":
        return DiscreteStateSpace(self.Ad, self.Bd, self.Cd, self.Dd, self.dt_s)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Advance one sample with input u; returns y[k] = Cd x[k] + Dd u[k]."""
        y = np.empty(self.Cd.shape[0])
        filter_step(self.M, self.x, np.asarray(u, dtype=float), y)
        return y

    def freqresp(self, w_rad_s, out: int = 0, inp: int = 0) -> np.ndarray:
        """Frequency response from input ``inp`` to output ``out`` at w (rad/s)."""
        return self.as_system().freqresp(w_rad_s, out, inp)


def yaw_rate_prefilter(cutoff_hz: float, dt_s: float) -> "tuple[np.ndarray, np.ndarray]":
    """(M, x) of ``filter_step`` for the yaw-rate prefilter (``ControllerParams.yaw_rate_cutoff_hz``):
    the body rates in, the same rates out with the yaw rate through a first-order low-pass (Tustin
    at dt_s, starting at rest); roll and pitch rates pass through exactly.  cutoff_hz = 0: no state
    and M = [I], every rate passed through (M as ``product_entries`` gives it, as every filter's)."""
    if cutoff_hz <= 0:
        return product_entries(np.eye(3)), np.zeros(0)
    g = 2 * np.pi * cutoff_hz
    rates = StateSpace(np.array([[-g]]), np.array([[0.0, 0.0, g]]), np.array([[0.0], [0.0], [1.0]]),
                       np.diag([1.0, 1.0, 0.0]))
    Ad, Bd, Cd, Dd, _ = design_cache.cont2discrete((rates.A, rates.B, rates.C, rates.D), dt_s, method="bilinear")
    f = DiscreteFilter(Ad, Bd, Cd, Dd, dt_s)  # from_continuous's filter, the discretisation kept on disk
    return f.M, f.x


def type2_q(k_rad_s: float) -> StateSpace:
    """Type-2 Q(s) = (2 tau s + 1) / (tau s + 1)^2 with tau = 2/K, so that Q ~ K/s at high frequency.

    1 - Q = tau^2 s^2 / (tau s + 1)^2 has the double zero at s = 0 that eq. (18)-(19) gives the
    proposed Q, with none of the bank: the plain baseline for it.  It is eq. (18) with
    g = g0 = K/2 and no bands (g/(s+g) + s g/(s+g)^2 = (2 g s + g^2)/(s+g)^2)."""
    if not k_rad_s > 0:
        raise ValueError(f"high-frequency gain must be > 0 rad/s, got {k_rad_s}")
    return proposed_q(k_rad_s / 2.0, k_rad_s / 2.0, ())


@dataclass(frozen=True)
class DiscreteStateSpace:
    """A discrete linear system x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k] at period dt_s."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt_s: float

    def freqresp(self, w_rad_s, out: int = 0, inp: int = 0) -> np.ndarray:
        """Frequency response at z = exp(j w dt) (w in rad/s)."""
        z = np.exp(1j * np.atleast_1d(np.asarray(w_rad_s, dtype=float)) * self.dt_s)
        n = self.A.shape[0]
        return np.array([self.C[out] @ np.linalg.solve(zi * np.eye(n) - self.A, self.B[:, inp]) + self.D[out, inp]
                         for zi in z])


def notch_sensitivity(harmonics_hz, bandwidth_rad_s: float, dt_s: float) -> DiscreteStateSpace:
    """The internal model S_d(z) = prod_i N_i(z) / N_i(z / rho), rho = exp(-bandwidth dt).

    N_0 = 1 - z^-1 (a zero at z = 1: constant disturbances, the unit DC gain every Q here has) and
    N_i = 1 - 2 cos(w_i dt) z^-1 + z^-2 for each harmonic w_i (a pair of zeros on the unit circle at
    exp(+-j w_i dt)).  The poles are the zeros pulled inwards to radius rho: S_d is 1 away from the
    harmonics, and each notch is about ``bandwidth_rad_s`` wide at -3 dB: the constrained
    pole-zero notch of A. Nehorai, "A minimal parameter adaptive notch filter with constrained poles
    and zeros", IEEE Trans. ASSP 33(4), 1985.  Built as a cascade of first- and
    second-order sections in state space: a product polynomial with ten roots within 0.2 rad of
    z = 1 would lose the zeros to rounding.
    """
    return _notch_cascade(harmonics_hz, bandwidth_rad_s, dt_s, at_dc=True)


def notch_filter(harmonics_hz, bandwidth_rad_s: float, dt_s: float) -> DiscreteStateSpace:
    """prod_i N_i(z) / N_i(z / rho) over the harmonics only (no zero at z = 1), scaled to unit DC
    gain: a filter that removes those frequencies and passes slow ones (``notch_sensitivity``)."""
    cascade = _notch_cascade(harmonics_hz, bandwidth_rad_s, dt_s, at_dc=False)
    n = cascade.A.shape[0]
    dc = float((cascade.C @ np.linalg.solve(np.eye(n) - cascade.A, cascade.B) + cascade.D)[0, 0])
    return DiscreteStateSpace(cascade.A, cascade.B, cascade.C / dc, cascade.D / dc, dt_s)


def _notch_cascade(harmonics_hz, bandwidth_rad_s: float, dt_s: float, at_dc: bool) -> DiscreteStateSpace:
    if not bandwidth_rad_s > 0:
        raise ValueError(f"notch bandwidth must be > 0 rad/s, got {bandwidth_rad_s}")
    rho = math.exp(-bandwidth_rad_s * dt_s)
    sections = [([1.0, -1.0], [1.0, -rho])] if at_dc else []
    for f in sorted(harmonics_hz):
        c = math.cos(2.0 * math.pi * f * dt_s)
        if not f * dt_s < 0.5:
            raise ValueError(f"harmonic {f} Hz is at or above the Nyquist frequency of {0.5 / dt_s:g} Hz")
        sections.append(([1.0, -2.0 * c, 1.0], [1.0, -2.0 * rho * c, rho * rho]))
    if not sections:
        return DiscreteStateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)), dt_s)
    from scipy import signal

    # The algebra of a cascade is the same in discrete time: ``series`` on the (A, B, C, D) of each section.
    cascade = functools.reduce(series, (StateSpace(*signal.tf2ss(num, den)) for num, den in sections))
    return DiscreteStateSpace(cascade.A, cascade.B, cascade.C, cascade.D, dt_s)


def internal_model_q(harmonics_hz, bandwidth_rad_s: float, dt_s: float) -> DiscreteStateSpace:
    """Q_d(z) = z (1 - S_d(z)), so that 1 - z^-1 Q_d = S_d exactly (``notch_sensitivity``).

    S_d's leading coefficient is 1, so 1 - S_d = -C (zI - A)^-1 B is strictly proper and
    Q_d = z (1 - S_d) is proper: (A, B, -C A, -C B)."""
    s = notch_sensitivity(harmonics_hz, bandwidth_rad_s, dt_s)
    if not np.allclose(s.D, 1.0):
        raise AssertionError("S_d must start with 1")
    return DiscreteStateSpace(s.A, s.B, -s.C @ s.A, -s.C @ s.B, dt_s)
