"""mavdob.control.observers: AbDOB (eq. 20) and VbDOB (eq. 33) recover known disturbances on the nominal plant."""

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.control.filters import StateSpace
from mavdob.control.observers import AccelerationDOB, VelocityDOB, q_filter, velocity_dob_system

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


@pytest.mark.parametrize("kind", ["conventional", "proposed", "conventional-matched"])
def test_abdob_recovers_a_constant_force(kind):
    f = np.array([0.5, -0.3, 1.2])
    t, est = run_abdob(kind, lambda tk: f, seconds=3.0)
    assert np.allclose(est[-1], f, rtol=1e-3)


@pytest.mark.parametrize("kind", ["conventional", "proposed", "conventional-matched"])
def test_vbdob_recovers_a_constant_torque_without_differentiating(kind):
    tau = np.array([0.4, -0.2, 0.1])
    t, est = run_vbdob(kind, lambda tk: tau * tk, seconds=1.0)
    assert np.allclose(est[-1], tau, rtol=1e-3)


def sinusoid_error(est, truth, t, after_s=1.0):
    sel = t >= after_s
    return np.sqrt(np.mean((est[sel] - truth[sel]) ** 2)) / np.sqrt(np.mean(truth[sel] ** 2))


def test_vbdob_proposed_recovers_a_harmonic_of_eq_47_and_conventional_does_not():
    w = 2 * np.pi * 10.0  # a harmonic of eq. (47)
    tau = lambda tk: 2.0 * np.sin(w * tk) * np.ones(3)  # noqa: E731
    omega = lambda tk: 2.0 * (1 - np.cos(w * tk)) / w * np.ones(3)  # noqa: E731
    t, est_p = run_vbdob("proposed", omega)
    _, est_c = run_vbdob("conventional", omega)
    truth = np.array([tau(tk) for tk in t])
    assert sinusoid_error(est_p[:, 0], truth[:, 0], t) < 0.1
    assert sinusoid_error(est_c[:, 0], truth[:, 0], t) > 0.7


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
