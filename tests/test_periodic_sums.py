"""The delay line's triangle sums in O(1) a sample (control/periodic.py ``periodic_step``), against the
direct formula (issue 11).

The reference here evaluates a line as the module docstring writes it, every sum in full:
    r_k = u_k - y_k,   y_{k+1} = (1 - f) (y_{k+1-N} + kappa T(k+1-N) / L^2) + f (y_{k-N} + kappa T(k-N) / L^2),
    T(c) = sum_{|m| < L} (L - |m|) r_{c+m},
with every sample before the first zero.  It is the formula the package summed term by term before
the running sums; it lives only here.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob.control.periodic import (BOX_LEFT, BOX_RIGHT, CAPACITY, DELAY_F, DELAY_N, HALF_WIDTH, KAPPA,
                                     RESUM_IN, TRI, WRITE, line_arrays, line_row, periodic_step)

DT = 1e-3
EPS = np.finfo(float).eps


def reference(u: np.ndarray, n_k: np.ndarray, f_k: np.ndarray, half_k, kappa: float) -> np.ndarray:
    """y_{k+1} for each sample k of the input u, each sum evaluated in full (the slow reference), with
    the period N + f and the half-width L (one, or one per sample) that sample k used."""
    y, r = np.zeros(u.size + 1), np.zeros(u.size)
    half_k = np.broadcast_to(np.asarray(half_k, dtype=int), u.shape)

    def tri(c: int, half: int) -> float:
        m = np.arange(1 - half, half)
        idx = c + m
        return float(np.dot(half - np.abs(m), np.where(idx >= 0, r[np.maximum(idx, 0)], 0.0)))

    for k in range(u.size):
        r[k] = u[k] - y[k]
        n, f, half = int(n_k[k]), f_k[k], int(half_k[k])
        y_next = (y[k + 1 - n] if k + 1 - n >= 0 else 0.0) + kappa * tri(k + 1 - n, half) / half**2
        if f > 0.0:
            y_next = (1.0 - f) * y_next + f * ((y[k - n] if k - n >= 0 else 0.0) + kappa * tri(k - n, half) / half**2)
        y[k + 1] = y_next
    return y[1:]


def fly_line(lines, ring, u, changes=None):
    """One line alone, sample by sample: its answers, and the N, f and L each sample used.
    ``changes``: {k: {column: value}}, forced on the line before sample k (as a tracked line's
    estimate moves its N)."""
    out, n_k, f_k, half_k = (np.empty(u.size) for _ in range(4))
    io = np.zeros(1)
    for k in range(u.size):
        for column, value in (changes or {}).get(k, {}).items():
            lines[0, column] = value
        io[0] = u[k]
        periodic_step(lines, ring, io, False)
        out[k], n_k[k], f_k[k], half_k[k] = io[0], lines[0, DELAY_N], lines[0, DELAY_F], lines[0, HALF_WIDTH]
    return out, n_k, f_k, half_k


def relative_error(y: np.ndarray, y_ref: np.ndarray) -> float:
    return float(np.max(np.abs(y - y_ref)) / np.max(np.abs(y_ref)))


def test_the_1_rad_s_line_equals_the_direct_sums_over_many_periods_and_a_period_change():
    """The `paper` attitude line of the 1 rad/s term (N = 6283, f = 0.185, L = 928: 1855 terms a sum),
    on random input with an offset (large sums: the drift of a running sum shows most), five
    periods, then its period forced to 6000 (the centre jumps: the sums must be made again), a
    period later its half-width to 600, and two more: max relative error of the answers under 1e-9
    against the direct formula."""
    lines, ring = line_arrays([line_row(0, 1 / (2 * math.pi), 3.0, DT)])
    half = int(lines[0, HALF_WIDTH])
    assert (lines[0, DELAY_N], half) == (6283, 928) and lines[0, DELAY_F] > 0.18
    rng = np.random.default_rng(11)
    u = 3.0 + rng.standard_normal(8 * 6283)
    y, n_k, f_k, half_k = fly_line(lines, ring, u, {5 * 6283: {DELAY_N: 6000}, 6 * 6283: {HALF_WIDTH: 600}})
    assert n_k[-1] == 6000 and half_k[-1] == 600
    y_ref = reference(u, n_k, f_k, half_k, lines[0, KAPPA])
    assert relative_error(y, y_ref) < 1e-9
    # and after the changes alone (stale sums would be off by much of the offset's triangle)
    late = slice(5 * 6283, None)
    assert relative_error(y[late], y_ref[late]) < 1e-9


def test_a_tracked_line_whose_period_moves_equals_the_direct_sums():
    """An `adaptive` 5 Hz line (L = 14) on a 5 Hz tone drifting by 15 % over 20 s, with noise: its
    period moves (N changes many times, the sums are made again each time) and its answers stay
    within 1e-9 of the direct formula's on the same N and f."""
    lines, ring = line_arrays([line_row(0, 5.0, 200.0, DT, tracked=True, tracking_range=0.2, notch_rad_s=6.0,
                                        loop_rad_s=2.0, power_rad_s=3.0)])
    rng = np.random.default_rng(12)
    k = np.arange(20000)
    f_hz = 5.0 * (1.0 + 0.15 * np.sin(2 * np.pi * k * DT / 40.0))
    u = np.sin(np.cumsum(2 * np.pi * f_hz * DT)) + 0.3 * rng.standard_normal(k.size)
    y, n_k, f_k, _ = fly_line(lines, ring, u)
    assert np.count_nonzero(np.diff(n_k)) > 20 and np.ptp(n_k) >= 20
    assert relative_error(y, reference(u, n_k, f_k, int(lines[0, HALF_WIDTH]), lines[0, KAPPA])) < 1e-9


def test_the_running_sums_stay_within_their_rounding_bound_and_are_exact_after_each_re_sum():
    """The triangle's running sum against the direct sum of the ring, sample by sample, for the
    1 rad/s line: once a period (RESUM_IN back at N) it is the direct sum bit for bit, and in between
    its error stays under the worst-case bound of ``periodic_step`` (2 eps m^2 L max|r| after m
    samples, plus eps |T| a sample); with the re-sum removed (the count held high) the error keeps
    growing, past three times its largest within a period by the tenth period."""
    def direct(ring, row, cap, w, n, half) -> float:
        t = 0.0
        for m in range(1 - half, half):  # in the order of m, as _exact_sums adds
            t += (half - abs(m)) * ring[1, (w - n + 1 + m) % cap]
        return t

    def fly(re_sum: bool, steps: int, check_every: int):
        lines, ring = line_arrays([line_row(0, 1 / (2 * math.pi), 3.0, DT)])
        row, cap = lines[0], int(lines[0, CAPACITY])
        n, half = int(row[DELAY_N]), int(row[HALF_WIDTH])
        rng = np.random.default_rng(13)
        io, errors, exact_after_re_sum = np.zeros(1), [], []
        for k in range(steps):
            io[0] = 3.0 + rng.standard_normal()
            if not re_sum:
                row[RESUM_IN] = 1e9
            periodic_step(lines, ring, io, False)
            if k % check_every == 0 or row[RESUM_IN] == n:
                t = direct(ring, row, cap, int(row[WRITE]), n, half)
                since = n - row[RESUM_IN]  # samples since the last exact sum
                r_max = np.max(np.abs(ring[1]))
                bound = 2 * EPS * since**2 * half * r_max + EPS * since * abs(t) + 1e-300
                errors.append((k, abs(row[TRI] - t), bound))
                if row[RESUM_IN] == n and k > 0:
                    exact_after_re_sum.append(row[TRI] == t)
        return errors, exact_after_re_sum

    errors, exact = fly(True, 3 * 6283, 499)
    assert len(exact) == 2 and all(exact)
    assert all(err <= bound for _, err, bound in errors)
    # the first period reads mostly the zeros before the first sample: its sums are small
    within_a_period = max(err for k, err, _ in errors if k > 6283)  # measured 1.4e-8, on sums near 2.6e6
    errors_held, _ = fly(False, 10 * 6283, 499)
    assert max(err for k, err, _ in errors_held if k > 9 * 6283) > 3 * within_a_period  # measured 6x


def test_the_base_stages_and_the_cascade_are_unchanged():
    """The base stage (L = 1) is y_{k+1} = y_k + kappa r_k exactly, and a line fed by another of its axis
    reads that line's input less its estimate (the cascade): two stages by hand."""
    from mavdob.control.periodic import base_row

    lines, ring = line_arrays([base_row(0, 30.0, DT), base_row(0, 30.0, DT)])
    kappa = lines[0, KAPPA]
    rng = np.random.default_rng(14)
    y1 = y2 = 0.0
    io = np.zeros(1)
    for _ in range(200):
        e = rng.standard_normal()
        io[0] = e
        periodic_step(lines, ring, io, False)
        y1, y2 = y1 + kappa * (e - y1), y2 + kappa * ((e - y1) - y2)
        assert io[0] == y1 + y2
    assert lines[0, BOX_LEFT] == lines[0, BOX_RIGHT] == 0.0 and not ring.any()  # no sums, no ring for N = L = 1
