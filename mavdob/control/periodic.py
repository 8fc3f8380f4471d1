"""Time-delay periodic disturbance observers: ``periodic`` and ``adaptive`` (not in the paper).

After H. Muramatsu and S. Katsura, "An Adaptive Periodic-Disturbance Observer for
Periodic-Disturbance Suppression", IEEE Trans. Industrial Informatics 14(10), 2018: a disturbance of
period L repeats itself, d(t) = d(t - L), so a time delay of one period is an internal model of the
fundamental and of every harmonic at once; the periodic-disturbance observer (PDOB) puts that delay
inside the Q filter of a DOB, and the adaptive PDOB sets L from a fundamental frequency that an
adaptive notch filter estimates online.

Here in discrete time, with the loop's one-period delay designed in (as ``internal-model`` does).
The raw estimate e_k (the velocity DOB: (omega_k - omega_{k-1})/dt - U_{k-1}/I, which on the
nominal plant is the mean disturbance of the previous period; the acceleration DOB: a_k - mu_{k-1},
the disturbance at t_k) goes through a cascade of stages, each with a sensitivity S_j, so that
what is left acting on the plant is S_1 S_2 ... e (stage j's input is stage j-1's input less its
estimate y).  A *delay line* of one period N has

    S(z) = (1 - D(z)) / (1 - (1 - kappa Q) D(z)),    D(z) = z^-N   (the delay of one period),

with Q a zero-phase low-pass: the triangle h_m = (L - |m|) / L^2, |m| < L, centred on the delayed
sample (it reads L - 1 samples past it, which exist as L <= N), so Q(w) = (sin(L w dt/2) /
(L sin(w dt/2)))^2 is real and in [0, 1] (its half gain at ``bandwidth_rad_s``).  At every harmonic
of the fundamental D = 1 and S = 0, exactly, whatever Q is; kappa Q is the fraction of the error
learnt per period, and sets the width of each notch.  |1 - kappa Q| <= 1 and, Q having no phase,
a plant error that turns the loop by less than 90 degrees (the 20 ms motor lag of `realistic`,
the 10 % inertia error) cannot make the delay loop 1 / (1 - (1 - kappa Q) D) unstable: a causal
Q(z) lags, and with the motor lag it did (`realistic`: 4.9 deg RMS roll, against 0.18 with the
triangle).  This is the zero-phase Q of repetitive control (M. Tomizuka, T.-C. Tsao and K.-K. Chew,
"Analysis and synthesis of discrete-time repetitive controllers", ASME J. Dyn. Sys. Meas. Control
111(3), 1989).  The price is the periodic observers' known weakness: between the harmonics, where
kappa Q is near 1, |S| reaches 2 / (2 - kappa Q), up to 2: an aperiodic disturbance in that band is
amplified, and echoed one period later.

Implementation, per line (y = (1 - S) e, the line's estimate one period late, r = e - y):
    y_{k+1} = y_{k+1-N} + kappa sum_m h_m r_{k+1-N+m}
so the line keeps y and r in a ring buffer of one period and L samples (its only large state).
The triangle's sum (2L - 1 terms: 1855 for the 1 rad/s line) is not added term by term each
sample: the triangle is two boxcars of L convolved, so its sum at the next centre is the last one
plus the difference of two boxcar sums, each of which gains one sample and loses one (four ring
reads, ``periodic_step``); the running sums are made again exactly once a period, which bounds their
rounding drift, and whenever N or L changes.
The velocity DOB answers d_hat_k = y_{k+1} (Q_d = z (1 - S): the residual is S dbar, as for
``internal-model``); the acceleration DOB, whose sample leads the period mean by half a period,
answers (y_k + y_{k+1}) / 2.  Each axis starts with two *base* stages, N = 1 and Q = 1 - exp(-g dt)
(``base_row``: S = (1 - z^-1)/(1 - exp(-g dt) z^-1), a first-order DOB, twice: a type-2 DOB with
the double zero at DC of eq. (18)-(19)), which take constant and slow disturbances at once: a line
of 6.28 s (the 1 rad/s term) needs that long to learn anything, and with one base stage the first
period's roll error was 1.1 deg RMS on `paper`, with two 0.06 deg.  Then one line per fundamental
(attitude on `paper`: 5 Hz, and the 1 rad/s term, in that order).

A period that is not a whole number of samples (1 rad/s at 1 kHz: 6283.185 samples) is a delay
N + f, 0 <= f < 1, read by linear interpolation between the two neighbouring samples,
D = (1 - f) z^-N + f z^-(N+1) (T. I. Laakso et al., "Splitting the unit delay", IEEE Signal
Processing Magazine 13(1), 1996): the notch falls on the true harmonic to within (w dt)^2 / 8 in
gain (1e-7 at 1 rad/s), where rounding to 6283 samples would put it 3e-5 off in frequency.

``adaptive``: a tracked line's fundamental w is estimated every sample from the axis's raw
estimate, band-passed to the tracking range (a Butterworth band-pass of order 8 from
scipy.signal: the other harmonics and the slow terms, which the notch's resonance would otherwise
weigh, pull the estimate towards themselves; order 4 left a bias of 0.01 Hz at 5 Hz), by an
adaptive notch filter with constrained poles and zeros (A. Nehorai, "A minimal parameter adaptive
notch filter with constrained poles and zeros", IEEE Trans. ASSP 33(4), 1985):
    x_k = e_k + rho a x_{k-1} - rho^2 x_{k-2},    n_k = x_k - a x_{k-1} + x_{k-2},   a = 2 cos(w dt)
(n = H e, H = (1 - a z^-1 + z^-2) / (1 - rho a z^-1 + rho^2 z^-2), zero at w).  With the simplified
gradient (the regressor of Nehorai's recursive maximum likelihood, dn/da = -x_{k-1}), near lock
n_k = c x_{k-1} with c = 2 sin(w dt) dt (w - w_true), so with P_k = lam P_{k-1} + (1 - lam) x_{k-1}^2,
    err_k = -n_k x_{k-1} / (2 sin(w dt) dt P_k)     estimates w_true - w (rad/s),
and w follows a type-2 loop, w' = K1 err + nu, nu' = K2 err (K1 = 2 zeta w_n, K2 = w_n^2: a
frequency moving at a steady rate is followed without lag; w_n in rad/s, so the same tuning holds
at 1 kHz and 250 Hz), held within [1 - range, 1 + range] of the nominal fundamental.  The first
steps wait until the normaliser and the band-pass have settled (from zero, the normalised step is
arbitrarily large).  The band-pass delays what the notch sees by its group delay tau_g; the
estimate is brought forward along the loop's rate, w + nu tau_g.

The line then needs, not 2 pi / w, but the period over its last cycle: the delay L with
phase(k+1) - phase(k+1-L) = one cycle (a drifting test signal, 5 Hz +- 20 % over 40 s: residual
0.3 % of the disturbance with that L, 3-9 % with 2 pi / w(t)).  So a tracked line keeps the
phase of its fundamental (the integral of the estimate) beside its samples, and finds L there,
fractional, by linear interpolation: angle-domain repetitive control, the delay line of a
rotating machine indexed by the rotor's angle.  Its buffer holds the longest period allowed; the
phase history starts as the nominal fundamental's past, the notch on the nominal fundamental, so
that it locks onto the fundamental, not a harmonic, and follows it as it drifts.

Arrays (all float64, so that every observer hands core_step the same types: observers without
lines have zero rows):  ``lines`` (J, LINE_SIZE), one row per stage (layout below: its constants,
its running sums, and what a sample passes from one stage to the next, so that a step allocates
nothing), and ``ring`` (3 J, capacity), rows 3j, 3j+1 and 3j+2 stage j's y, r and phase.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import jit

# lines[j, :] layout
AXIS, DELAY_N, DELAY_F, HALF_WIDTH, KAPPA, Y_NEXT, WRITE, CAPACITY = 0, 1, 2, 3, 4, 5, 6, 7
TRACKED, W_HAT, W_MIN, W_MAX, DT, RHO, GAMMA, LAM, X1, X2, POWER = range(8, 19)
W_RATE, GAMMA2, HOLD, TAU_G, PHASE, W_NOW = range(19, 25)
# The triangle's running sums at the centre c = k+1-N (``periodic_step``): the triangle, the boxcars
# r_c..r_{c+L-1} and r_{c-L+1}..r_c, the N and L they were summed at, and the steps left before they
# are summed again exactly.  Then the cascade: the previous line of the same axis (-1: the first), the
# axis's raw estimate at this sample, and this line's input less its y_k (the next line's input).
TRI, BOX_RIGHT, BOX_LEFT, SUM_N, SUM_L, RESUM_IN, PREV_LINE, RAW, STAGE_OUT = range(25, 34)
BAND_SOS, BAND_SECTIONS = 34, 4  # the tracker's band-pass: per section (b0, b1, b2, a1, a2, z1, z2)
LINE_SIZE = BAND_SOS + 7 * BAND_SECTIONS
# The triangle of half-width L samples has |Q| = (sin(L w dt / 2) / (L sin(w dt / 2)))^2, one half
# at L w dt / 2 = 1.3916 (sin x / x = 1/sqrt 2): L = 2.78 / (g dt) puts the half-gain at g.
TRIANGLE_HALF_GAIN = 2.0 * 1.3916
LOOP_DAMPING = 0.9  # the frequency loop's damping ratio: the value tuned on `drift` (0.89), rounded


def triangle_half_width(bandwidth_rad_s: float, dt_s: float) -> int:
    """The half-width L (samples) of the zero-phase triangle Q whose gain is one half at g (rad/s)."""
    return max(1, int(round(TRIANGLE_HALF_GAIN / (bandwidth_rad_s * dt_s))))


def line_row(axis: int, fundamental_hz: float, bandwidth_rad_s: float, dt_s: float, kappa: float = 1.0,
             tracked: bool = False, tracking_range: float = 0.0, notch_rad_s: float = 1.0,
             loop_rad_s: float = 1.0, power_rad_s: float = 1.0) -> np.ndarray:
    """One line's row of ``lines``: the axis (index into the DOB's outputs), its fundamental (Hz), Q's
    half-gain frequency g (rad/s), the control period (s) and the learning gain kappa; for a tracked
    line, its range (fraction of the fundamental), the notch's width (rad/s), the gradient gains on
    the frequency and on its rate, and the normaliser's corner (rad/s)."""
    if not fundamental_hz > 0 or not fundamental_hz * dt_s < 0.5:
        raise ValueError(f"fundamental {fundamental_hz} Hz must be in (0, {0.5 / dt_s:g}) Hz (below Nyquist)")
    if not bandwidth_rad_s > 0:
        raise ValueError(f"delay-line bandwidth must be > 0 rad/s, got {bandwidth_rad_s}")
    if not 0.0 < kappa <= 1.0:
        raise ValueError(f"learning gain must be in (0, 1], got {kappa}")
    row = np.zeros(LINE_SIZE)
    period = 1.0 / (fundamental_hz * dt_s)
    lowest_hz = fundamental_hz * (1.0 - tracking_range) if tracked else fundamental_hz
    longest = math.floor(1.0 / (lowest_hz * dt_s))
    # Q reads L - 1 samples past the delayed one: they must already exist (L <= N), the shortest N
    shortest = period if not tracked else 1.0 / (fundamental_hz * (1.0 + tracking_range) * dt_s)
    half = min(triangle_half_width(bandwidth_rad_s, dt_s), math.floor(shortest))
    row[AXIS], row[KAPPA], row[HALF_WIDTH], row[DT] = axis, kappa, half, dt_s
    row[DELAY_N], row[DELAY_F] = math.floor(period), period - math.floor(period)
    row[CAPACITY] = longest + half + 2
    w0 = 2.0 * math.pi * fundamental_hz
    row[W_HAT], row[W_MIN], row[W_MAX] = w0, w0 * (1.0 - tracking_range), w0 * (1.0 + tracking_range)
    if tracked:
        if not row[W_MAX] * dt_s < math.pi:
            raise ValueError(f"tracked fundamental {fundamental_hz} Hz x (1 + {tracking_range}) reaches Nyquist")
        row[TRACKED] = 1.0
        row[RHO] = math.exp(-notch_rad_s * dt_s)
        # The frequency loop, linearised: w' = K1 (w_true - w) + nu, nu' = K2 (w_true - w) (type 2:
        # a drift at a steady rate followed without lag), natural frequency w_n, damping LOOP_DAMPING.
        row[GAMMA], row[GAMMA2] = 2.0 * LOOP_DAMPING * loop_rad_s, loop_rad_s * loop_rad_s
        row[LAM] = math.exp(-power_rad_s * dt_s)
        # No step before the normaliser and the band-pass have settled (three time constants of the
        # slower): from zero, the normalised gradient's first steps are arbitrarily large.
        row[HOLD] = math.ceil(3.0 / (min(power_rad_s, row[W_MAX] - row[W_MIN]) * dt_s))
        # The tracker's input: the tracking range alone (Butterworth band-pass, scipy's design), so that
        # the other harmonics and the slow terms, far stronger after the notch's resonance, do not
        # pull the estimate off the fundamental (each pulls it towards itself by its power there).
        from scipy import signal  # here, not at import: 1 s that a run without a tracked line need not pay

        sos = signal.butter(BAND_SECTIONS, [row[W_MIN], row[W_MAX]], btype="bandpass", fs=2.0 * math.pi / dt_s,
                            output="sos")
        for k, (b0, b1, b2, _, a1, a2) in enumerate(sos):
            row[BAND_SOS + 7 * k: BAND_SOS + 7 * k + 5] = b0, b1, b2, a1, a2
        # The band-pass delays what the notch sees by its group delay (samples, at the fundamental)
        # (-d phase / d(w dt) of scipy's response of the sections, by a central difference)
        h = 1e-4 * w0 * dt_s
        _, resp = signal.sosfreqz(sos, worN=[w0 * dt_s - h, w0 * dt_s + h])
        row[TAU_G] = -float(np.angle(resp[1] / resp[0])) / (2.0 * h)
    return row


def base_row(axis: int, bandwidth_rad_s: float, dt_s: float) -> np.ndarray:
    """The first stage of every axis: D = z^-1 and Q = kappa = 1 - exp(-g dt) (L = 1), so that
    y_{k+1} = y_k + kappa (e_k - y_k) and S = (1 - z^-1) / (1 - exp(-g dt) z^-1): a first-order DOB
    of bandwidth g, which takes constant and slow disturbances at once, where a line of one long
    period needs that period to learn anything."""
    if not bandwidth_rad_s > 0:
        raise ValueError(f"base bandwidth must be > 0 rad/s, got {bandwidth_rad_s}")
    row = np.zeros(LINE_SIZE)
    row[AXIS], row[DELAY_N], row[HALF_WIDTH], row[CAPACITY], row[DT] = axis, 1.0, 1.0, 3.0, dt_s
    row[KAPPA] = 1.0 - math.exp(-bandwidth_rad_s * dt_s)
    return row


def line_arrays(rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(lines, ring) for ``periodic_step`` from rows of ``line_row``: ring rows 3j, 3j+1 and 3j+2 hold
    line j's y, r = (input - y) and (tracked lines) phase histories.  (0, LINE_SIZE), (0, 1) for none.

    A tracked line's phase history starts as the nominal fundamental's past (phase k / N at sample
    k < 0), so that its first period is the nominal one; ring position p holds sample p - 1 modulo
    the capacity (the first sample, k = 0, is written at position 1).  The rings start at zero, so
    the triangle's running sums start exact at zero, for the N and L of the row.  A line's input is the
    previous line's of the same axis less that line's estimate (the cascade, in the order of rows)."""
    if not rows:
        return np.zeros((0, LINE_SIZE)), np.zeros((0, 1))
    lines = np.array(rows, dtype=float)
    width = int(lines[:, CAPACITY].max())
    ring = np.zeros((3 * len(rows), width))
    last_of_axis: dict[float, int] = {}
    for j, row in enumerate(lines):
        row[TRI], row[BOX_RIGHT], row[BOX_LEFT] = 0.0, 0.0, 0.0
        row[SUM_N], row[SUM_L], row[RESUM_IN] = row[DELAY_N], row[HALF_WIDTH], row[DELAY_N]
        row[PREV_LINE] = last_of_axis.get(row[AXIS], -1)
        last_of_axis[row[AXIS]] = j
        if row[TRACKED] > 0.0:
            cap, period = int(row[CAPACITY]), row[DELAY_N] + row[DELAY_F]
            k = np.arange(cap) - 1.0
            k[1:] -= cap
            ring[3 * j + 2, :cap] = k / period
            row[PHASE], row[W_NOW] = -1.0 / period, row[W_HAT]
    return lines, ring


def triangle_response(half_width: int, w_rad_s, dt_s: float) -> np.ndarray:
    """Q(e^{j w dt}) of the triangle (real and in [0, 1]: zero phase), for the tests and the analysis."""
    x = 0.5 * np.asarray(w_rad_s, dtype=float) * dt_s
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.sin(half_width * x) / (half_width * np.sin(x))
    return np.where(np.abs(np.sin(x)) < 1e-300, 1.0, r) ** 2


@jit
def _wrap(position: int, cap: int) -> int:
    """A ring position from one that may be up to one capacity before or past the ring (a compare,
    where a modulo is an integer division)."""
    if position < 0:
        return position + cap
    return position - cap if position >= cap else position


@jit
def _track(lines, j, e) -> None:
    """One step of a tracked line's adaptive notch filter on the raw estimate e (module docstring)."""
    for k in range(BAND_SECTIONS):  # the band-pass, direct form II transposed (scipy.signal.sosfilt's)
        c = BAND_SOS + 7 * k
        y = lines[j, c] * e + lines[j, c + 5]
        lines[j, c + 5] = lines[j, c + 1] * e - lines[j, c + 3] * y + lines[j, c + 6]
        lines[j, c + 6] = lines[j, c + 2] * e - lines[j, c + 4] * y
        e = y
    w, dt, rho = lines[j, W_HAT], lines[j, DT], lines[j, RHO]
    a = 2.0 * math.cos(w * dt)
    x1, x2 = lines[j, X1], lines[j, X2]
    x = e + rho * a * x1 - rho * rho * x2
    n = x - a * x1 + x2
    p = lines[j, LAM] * lines[j, POWER] + (1.0 - lines[j, LAM]) * x1 * x1
    if lines[j, HOLD] > 0.0:
        lines[j, HOLD] -= 1.0
    elif p > 0.0:
        # Near lock n = c x_{k-1}, c = 2 sin(w dt) dt (w_hat - w_true): n x_{k-1} / P averages c, and
        # err estimates w_true - w_hat (rad/s)
        err = -n * x1 / (p * 2.0 * math.sin(w * dt) * dt)
        lines[j, W_RATE] += lines[j, GAMMA2] * dt * err
        w += lines[j, GAMMA] * dt * err
    w += lines[j, W_RATE] * dt
    if not lines[j, W_MIN] <= w <= lines[j, W_MAX]:  # at a bound: held there, and the rate with it
        w, lines[j, W_RATE] = min(max(w, lines[j, W_MIN]), lines[j, W_MAX]), 0.0
    lines[j, W_HAT] = w
    lines[j, POWER], lines[j, X2], lines[j, X1] = p, x1, x
    # The notch follows the band-passed signal, w(k - tau_g): brought forward along its rate.
    w_now = min(max(w + lines[j, W_RATE] * lines[j, TAU_G] * dt, lines[j, W_MIN]), lines[j, W_MAX])
    lines[j, PHASE] += w_now * dt / (2.0 * math.pi)  # the fundamental's phase at k, in cycles
    lines[j, W_NOW] = w_now


@jit
def _period(lines, ring, j, newest, cap) -> None:
    """A tracked line's period N + f (samples): the phase one cycle before k+1, found in the phase
    history (ring row 3j+2), linearly between samples; walked from the last N (it moves slowly)."""
    phase_next = lines[j, PHASE] + lines[j, W_NOW] * lines[j, DT] / (2.0 * math.pi)  # k+1, predicted
    n = int(lines[j, DELAY_N])
    lo, hi = 2, cap - int(lines[j, HALF_WIDTH]) - 2
    # phase(k+1-m) is at ring position newest - m + 1; want phase_next - phase(k+1-n) <= 1 < ... (n+1)
    while n > lo and phase_next - ring[3 * j + 2, _wrap(newest - n + 1, cap)] > 1.0:
        n -= 1
    while n < hi and phase_next - ring[3 * j + 2, _wrap(newest - n, cap)] <= 1.0:
        n += 1
    a, b = ring[3 * j + 2, _wrap(newest - n + 1, cap)], ring[3 * j + 2, _wrap(newest - n, cap)]
    f = (1.0 - (phase_next - a)) / (a - b) if a > b else 0.0
    lines[j, DELAY_N], lines[j, DELAY_F] = n, min(max(f, 0.0), 1.0)


@jit
def _exact_sums(lines, ring, j, newest, cap, n, half) -> tuple[float, float]:
    """Line j's triangle sums T(c) = sum_m (L - |m|) r_{c+m}, |m| < L, at the centre c = k+1-n and at
    c - 1 (the fractional period's older neighbour), each added in the order of m, from its r ring
    (row 3j+1, ``newest`` the position of sample k); and the boxcars R(c) = r_c + ... + r_{c+L-1} and
    B(c) = r_{c-L+1} + ... + r_c.  Kept in the line as its running sums (TRI, BOX_RIGHT, BOX_LEFT),
    summed at this n and L, the next exact sum one period on.  The ring's wrap-around is a compare, not
    a modulo per term."""
    rr = 3 * j + 1
    a = _wrap(newest - n + 2 - half, cap)  # position of r_{c+m} at m = 1 - L; the older sum reads one before
    b = a - 1 if a > 0 else cap - 1
    t, t_older, right, left = 0.0, 0.0, 0.0, 0.0
    for m in range(1 - half, half):
        x = ring[rr, a]
        w = half - abs(m)
        t += w * x
        t_older += w * ring[rr, b]
        if m <= 0:
            left += x
        if m >= 0:
            right += x
        b = a
        a = a + 1 if a + 1 < cap else 0
    lines[j, TRI], lines[j, BOX_RIGHT], lines[j, BOX_LEFT] = t, right, left
    lines[j, SUM_N], lines[j, SUM_L], lines[j, RESUM_IN] = n, half, n
    return t, t_older


@jit
def periodic_step(lines, ring, io, half_advance) -> None:
    """Every delay line of one DOB, one sample: io holds the raw estimate of each axis on entry and
    the disturbance estimate on exit (axes without lines pass through).  ``half_advance``: answer
    (y_k + y_{k+1}) / 2 (the acceleration DOB) instead of y_{k+1} (the velocity DOB).

    One line after another, in the cascade's order: a line's input is the previous line's of its
    axis less that line's y_k (``PREV_LINE``, ``STAGE_OUT``; the axis's first line reads io), its
    answer reads only its own rings, and the axis's estimate is the sum of its lines' answers, in
    their order.  No allocation: what a sample passes from one line to the next lives in ``lines``.

    A line's answer, y_{k+1} = y_{k+1-n} + kappa T(c) / L^2 at the centre c = k+1-n (and the same at
    c - 1 for a fractional period), takes its triangle sum in O(1): the triangle is two boxcars of
    L convolved, so from one centre to the next
        T(c) = T(c - 1) + (R(c) - B(c - 1))     (R, B: the boxcars of ``_exact_sums``)
    and each boxcar gains one sample and loses one.  A running sum drifts by its roundings, so the
    sums are made again exactly once a period, and whenever n or L has changed (a tracked line's
    period, or a line changed from outside).  m samples after an exact sum the error of T is at most
    2 eps m^2 L max|r| + eps m |T| (the worst case; on the 1 rad/s line, random input with an
    offset: 1.4e-8 on sums near 2.6e6 within a period, the answers within 8e-15 of the direct
    formula's, tests/test_periodic_sums.py).  A half-width of one is r_c itself: exact; the base
    stages (N = L = 1, y_{k+1} = y_k + kappa r_k) keep no ring.

    That arithmetic is written here, not in helpers that take the arrays: numba inlines such a
    kernel with a reference taken and dropped on each array, and those helpers cost 40-55 ns a
    line, where the arithmetic takes 2-5 ns (one line stepped 40,000 times in a compiled loop)."""
    for j in range(lines.shape[0]):
        i, prev = int(lines[j, AXIS]), int(lines[j, PREV_LINE])
        if prev < 0:  # the axis's first line: its raw estimate; io[i] becomes the sum of the answers
            raw = io[i]
            stage = raw
            io[i] = 0.0
        else:
            raw, stage = lines[prev, RAW], lines[prev, STAGE_OUT]
        lines[j, RAW] = raw
        y = lines[j, Y_NEXT]  # y_k, answered at the last step
        r = stage - y
        lines[j, STAGE_OUT] = r
        n, half = int(lines[j, DELAY_N]), int(lines[j, HALF_WIDTH])
        if n == 1 and half == 1:  # a base stage: y_{k+1} = y_k + kappa r_k (/ L^2 = 1, exactly)
            y_next = y + lines[j, KAPPA] * r
            lines[j, Y_NEXT] = y_next
            io[i] += 0.5 * (y + y_next) if half_advance else y_next
            continue
        tracked = lines[j, TRACKED] > 0.0
        if tracked:
            _track(lines, j, raw)
        cap = int(lines[j, CAPACITY])
        w = int(lines[j, WRITE]) + 1
        if w == cap:
            w = 0
        lines[j, WRITE] = w
        ring[3 * j, w], ring[3 * j + 1, w] = y, r
        if tracked:
            ring[3 * j + 2, w] = lines[j, PHASE]
            _period(lines, ring, j, w, cap)
            n = int(lines[j, DELAY_N])
        rr = 3 * j + 1
        p = _wrap(w - n, cap)  # the position of c - 1 (the last sample's centre, for n unchanged)
        c = p + 1 if p + 1 < cap else 0
        if half == 1:
            t, t_older = ring[rr, c], ring[rr, p]
        elif lines[j, SUM_N] != n or lines[j, SUM_L] != half or lines[j, RESUM_IN] <= 0.0:
            t, t_older = _exact_sums(lines, ring, j, w, cap, n, half)
        else:
            lines[j, RESUM_IN] -= 1.0
            t_older, left = lines[j, TRI], lines[j, BOX_LEFT]
            right = lines[j, BOX_RIGHT] - ring[rr, p] + ring[rr, _wrap(p + half, cap)]  # R(c)
            t = t_older + (right - left)
            lines[j, TRI], lines[j, BOX_RIGHT] = t, right
            lines[j, BOX_LEFT] = left + ring[rr, c] - ring[rr, _wrap(p - half + 1, cap)]  # B(c)
        kappa, scale = lines[j, KAPPA], half * half
        y_next = ring[3 * j, c] + kappa * t / scale  # y_{k+1-n} + kappa T(c) / L^2
        f = lines[j, DELAY_F]
        if f > 0.0:  # a fractional period: linear interpolation with the delay n + 1
            y_next = (1.0 - f) * y_next + f * (ring[3 * j, p] + kappa * t_older / scale)
        lines[j, Y_NEXT] = y_next
        io[i] += 0.5 * (y + y_next) if half_advance else y_next
