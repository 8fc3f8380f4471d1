"""mavdob.control.observers: AbDOB (eq. 20) and VbDOB (eq. 33) recover known disturbances on the nominal plant."""

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.control.filters import StateSpace
from mavdob.control.observers import AccelerationDOB, VelocityDOB, q_filter, velocity_dob_axis, velocity_dob_system

DT = 1e-3
SPEC = load_scenario("paper").observers  # the paper scenario's Q filters


def run_abdob(kind, disturbance, seconds=3.0, mu=lambda t: np.zeros(3)):
    """Nominal plant of eq. (20) per unit mass: a = mu + F.  Returns times and estimates."""
    obs = AccelerationDOB(kind, SPEC, DT)
    t = np.arange(int(seconds / DT)) * DT
    est = np.array([obs.update(mu(tk) + disturbance(tk), mu(tk)) for tk in t])
    return t, est


def run_vbdob(kind, omega_of_t, seconds=3.0):
    """Nominal plant of eq. (33) per unit inertia with U = 0: omega' = tau, given in closed form."""
    obs = VelocityDOB(kind, SPEC, DT)
    t = np.arange(int(seconds / DT)) * DT
    est = np.array([obs.update(omega_of_t(tk), np.zeros(3)) for tk in t])
    return t, est


@pytest.mark.parametrize("kind", ["conventional", "proposed", "conventional-matched", "type2", "internal-model"])
def test_abdob_recovers_a_constant_force(kind):
    f = np.array([0.5, -0.3, 1.2])
    t, est = run_abdob(kind, lambda tk: f, seconds=3.0)
    assert np.allclose(est[-1], f, rtol=1e-3)


@pytest.mark.parametrize("kind", ["conventional", "proposed", "conventional-matched", "type2", "internal-model"])
def test_vbdob_recovers_a_constant_torque_without_differentiating(kind):
    tau = np.array([0.4, -0.2, 0.1])
    t, est = run_vbdob(kind, lambda tk: tau * tk, seconds=1.0)
    assert np.allclose(est[-1], tau, rtol=1e-3)


def sinusoid_error(est, truth, t, after_s=1.0):
    sel = t >= after_s
    return np.sqrt(np.mean((est[sel] - truth[sel]) ** 2)) / np.sqrt(np.mean(truth[sel] ** 2))


# --- the VbDOB in its own loop on the exact discrete nominal plant ------------------------------
# omega' = u + d with u held over each period: omega_{k+1} = omega_k + dt (u_k + dbar_k), dbar_k the
# exact mean of d over [t_k, t_k+1].  The observer reads omega_k and u_{k-1}, as core_step feeds it.
EQ47_HZ = (1.0 / (2 * np.pi), 5.0, 10.0, 15.0, 20.0, 25.0)
EQ47_AMPLITUDE = (1.0, 2.0, 2.0, 2.0, 2.0, 2.0)


def mean_over_period(t0, w, amplitude=1.0):
    """Mean of amplitude*sin(w t) over [t0, t0 + DT]."""
    return amplitude * (np.cos(w * t0) - np.cos(w * (t0 + DT))) / (w * DT)


def dob_loop(kind, seconds, d_mean, u_extra):
    """u_k = -tau_hat_k + u_extra(k): the DOB's own loop (no PD).  Returns t, tau_hat (phi axis),
    and the residual u_k + dbar_k - u_extra(k) = dbar_k - tau_hat_k that the plant sees."""
    obs = VelocityDOB(kind, SPEC, DT)
    n = int(round(seconds / DT))
    omega, u_prev = 0.0, 0.0
    est, resid = np.empty(n), np.empty(n)
    for k in range(n):
        tau_hat = obs.update(np.array([omega, 0.0, 0.0]), np.array([u_prev, 0.0, 0.0]))[0]
        u = -tau_hat + u_extra(k)
        d = d_mean(k * DT)
        est[k], resid[k] = tau_hat, d - tau_hat
        omega += DT * (u + d)
        u_prev = u
    return np.arange(n) * DT, est, resid


def amplitudes(t, y, hz, since_s):
    """Least-squares amplitude of y at each frequency (with a constant), over t >= since_s."""
    sel = t >= since_s
    w = 2 * np.pi * np.asarray(hz)
    basis = np.column_stack([np.ones(sel.sum()), *np.sin(np.outer(t[sel], w)).T, *np.cos(np.outer(t[sel], w)).T])
    c, *_ = np.linalg.lstsq(basis, y[sel], rcond=None)
    return np.hypot(c[1:1 + w.size], c[1 + w.size:])


def paths(kind, hz):
    """F_w P + F_u z^-1 at z = exp(j w dt): the observer's two input paths closed on the plant
    P = dt/(z - 1) (for a Q discretised from Q(s): Q_d (k P - z^-1); for internal-model: 0)."""
    sys = velocity_dob_axis(kind, SPEC, "phi", DT)
    w = 2 * np.pi * np.asarray(hz)
    z = np.exp(1j * w * DT)
    return sys.freqresp(w, 0, 0) * DT / (z - 1) + sys.freqresp(w, 0, 1) / z, sys.freqresp(w, 0, 1)


@pytest.mark.parametrize("kind", ["conventional", "proposed", "type2", "internal-model"])
def test_vbdob_lets_through_what_the_sampled_loop_formula_says_at_every_harmonic_of_eq_47(kind):
    """Residual / d = (1 - z^-1 Q_d) / (1 + Q_d (k P - z^-1)) (issue 8) at all six harmonics,
    measured in the loop and predicted from the observer's own discrete filter."""
    w = 2 * np.pi * np.array(EQ47_HZ)
    d_mean = lambda t: sum(mean_over_period(t, wi, a) for wi, a in zip(w, EQ47_AMPLITUDE))  # noqa: E731
    t, _, resid = dob_loop(kind, 10.0, d_mean, lambda k: 0.0)
    measured = amplitudes(t, resid, EQ47_HZ, 10.0 - 2 * np.pi) / np.array(EQ47_AMPLITUDE)
    loop, from_u = paths(kind, EQ47_HZ)
    z = np.exp(1j * w * DT)
    predicted = np.abs((1 + from_u / z) / (1 + loop))
    assert np.allclose(measured, predicted, rtol=0.03, atol=2e-5), (measured, predicted)
    if kind == "internal-model":
        assert np.all(measured < 1e-4)
    if kind == "proposed":
        # 1 - Q of the continuous design is 0.22 at 25 Hz; the delayed loop lets 0.40 through.
        assert measured[-1] > 0.35


@pytest.mark.parametrize("kind", ["conventional", "proposed", "internal-model"])
def test_vbdob_with_a_nonzero_control_input(kind):
    """A 25 Hz control input of 5 rad/s^2 on top of the compensation: the internal-model estimate
    does not move (it is exact on the nominal plant, whatever U is); a discretised continuous Q
    leaks U into the estimate by (F_w P + F_u z^-1) / (1 + F_w P + F_u z^-1), as predicted."""
    f = 25.0
    w = 2 * np.pi * f
    d_mean = lambda t: mean_over_period(t, 2 * np.pi * 5.0, 2.0)  # noqa: E731
    u_extra = lambda k: 5.0 * np.sin(w * k * DT)  # noqa: E731
    t, est_u, _ = dob_loop(kind, 3.0, d_mean, u_extra)
    _, est_0, _ = dob_loop(kind, 3.0, d_mean, lambda k: 0.0)
    leak = amplitudes(t, est_u - est_0, [f], 1.0)[0] / 5.0
    loop, _ = paths(kind, [f])
    predicted = abs(loop[0] / (1 + loop[0]))
    assert leak == pytest.approx(predicted, rel=0.03, abs=1e-9)
    if kind == "internal-model":
        assert np.max(np.abs(est_u - est_0)) < 1e-9
    else:
        assert leak > 0.01


def test_abdob_internal_model_estimates_the_period_mean_at_the_z_harmonics():
    """The accelerometer sees d(t_k); mu_k acts on the mean of d over [t_k, t_k+1]: the estimate
    is advanced half a period and matches that mean to within (w dt)^2/12 at 10-50 Hz."""
    hz = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
    f = lambda tk: np.array([0.0, 0.0, sum(2 * np.sin(2 * np.pi * h * tk) for h in hz)])  # noqa: E731
    t, est = run_abdob("internal-model", f, seconds=2.0)
    target = sum(mean_over_period(t, 2 * np.pi * h, 2.0) for h in hz)
    assert sinusoid_error(est[:, 2], target, t, after_s=1.0) < 0.01
    # Against the sample itself it is half a period early: several percent off at 50 Hz.
    sample = sum(2 * np.sin(2 * np.pi * h * t) for h in hz)
    assert sinusoid_error(est[:, 2], sample, t, after_s=1.0) > 0.05


def test_abdob_conventional_recovers_a_slow_sinusoid():
    w = 1.0  # rad/s, well inside the 30 rad/s z-axis bandwidth
    t, est = run_abdob("conventional", lambda tk: np.array([0.0, 0.0, np.sin(w * tk)]), seconds=8.0)
    truth = np.sin(w * t)
    assert sinusoid_error(est[:, 2], truth, t, after_s=2.0) < 0.05


def test_abdob_proposed_tracks_the_z_harmonics_of_eq_46():
    f = lambda tk: np.array([0.0, 0.0, sum(2 * np.sin(2 * np.pi * 10 * l * tk) for l in range(1, 6))])  # noqa: E731
    t, est_p = run_abdob("proposed", f)
    _, est_c = run_abdob("conventional", f)
    truth = np.array([f(tk)[2] for tk in t])
    err_p = sinusoid_error(est_p[:, 2], truth, t)
    err_c = sinusoid_error(est_c[:, 2], truth, t)
    assert err_p < 0.25
    assert err_c > 0.8


def test_no_observer_estimates_nothing():
    t, est = run_abdob("none", lambda tk: np.ones(3), seconds=0.1)
    assert np.all(est == 0)


def test_unknown_observer_is_refused_with_the_allowed_names():
    with pytest.raises(ValueError, match="allowed: none, conventional, proposed"):
        AccelerationDOB("fancy", SPEC, DT)


@pytest.mark.parametrize("kind", ["conventional", "proposed"])
def test_vbdob_with_one_copy_of_q_is_s_q_and_minus_q(kind):
    """Eq. (33) realised on one copy of Q's state has the transfer functions s Q(s) and -Q(s)."""
    q = q_filter(kind, SPEC, "phi")
    sys = velocity_dob_system(q)
    assert sys.order == q.order
    w = np.logspace(-1, 3.5, 60)
    from_omega = StateSpace(sys.A, sys.B[:, [0]], sys.C, sys.D[:, [0]]).freqresp(w)
    from_u = StateSpace(sys.A, sys.B[:, [1]], sys.C, sys.D[:, [1]]).freqresp(w)
    assert np.allclose(from_omega, 1j * w * q.freqresp(w), rtol=1e-9, atol=1e-12)
    assert np.allclose(from_u, -q.freqresp(w), rtol=1e-9, atol=1e-12)


def test_abdob_internal_model_x_leaves_out_what_the_tilt_loop_cannot_cancel():
    """paper.toml blocks 10-50 Hz on x and y: the x estimate holds a slow force but none of eq. (46)."""
    hz = (10.0, 20.0, 30.0, 40.0, 50.0)
    f = lambda tk: np.array([0.3 + sum(2 * np.sin(2 * np.pi * h * tk) for h in hz), 0.0, 0.0])  # noqa: E731
    t, est = run_abdob("internal-model", f, seconds=3.0)
    sel = t >= 2.0
    assert np.allclose(est[sel, 0], 0.3, atol=0.01)
    assert np.all(amplitudes(t, est[:, 0], hz, 2.0) < 1e-3)
