"""mavdob.control.filters: Q filters of eq. (18)-(19) and their discretisation."""

import numpy as np
import pytest

from mavdob.control.filters import (
    DiscreteFilter,
    conventional_q,
    design_bank,
    high_frequency_gain,
    proposed_q,
    proposed_q_response,
)

DT = 1e-3
NYQUIST = np.pi / DT
ATTITUDE_HARMONICS_HZ = (5.0, 10.0, 15.0, 20.0, 25.0)


def paper_attitude_q():
    bands = design_bank(ATTITUDE_HARMONICS_HZ, 30.0, 30.0)
    return proposed_q(30.0, 30.0, bands), bands


def test_conventional_q_has_unit_dc_gain_and_its_corner():
    q = conventional_q(30.0)
    assert abs(q.freqresp(1e-6)[0]) == pytest.approx(1.0)
    assert abs(q.freqresp(30.0)[0]) == pytest.approx(1 / np.sqrt(2))


def test_state_space_assembly_matches_eq_18_19_in_closed_form():
    q, bands = paper_attitude_q()
    w = np.logspace(-1, 3.5, 200)
    assert np.allclose(q.freqresp(w), proposed_q_response(w, 30.0, 30.0, bands), rtol=1e-9, atol=1e-12)


def test_proposed_q_has_unit_dc_gain_and_the_stated_high_frequency_asymptote():
    q, bands = paper_attitude_q()
    assert abs(q.freqresp(1e-6)[0]) == pytest.approx(1.0, abs=1e-6)
    k = high_frequency_gain(q)
    assert k == pytest.approx(30.0 + 30.0 + sum(h - l for l, h in bands))
    w = 1e6
    assert abs(q.freqresp(w)[0]) * w == pytest.approx(k, rel=1e-3)


def test_bands_are_centred_on_the_harmonics_and_not_consecutive():
    bands = design_bank(ATTITUDE_HARMONICS_HZ, 30.0, 30.0)
    for (lo, hi), f in zip(bands, ATTITUDE_HARMONICS_HZ):
        assert np.sqrt(lo * hi) == pytest.approx(2 * np.pi * f)
    # No band's upper edge is the next band's lower edge: the sum does not telescope (ERRATA.md).
    for (_, hi), (lo_next, _) in zip(bands, bands[1:]):
        assert not np.isclose(hi, lo_next)


@pytest.mark.parametrize("make", [lambda: conventional_q(30.0), lambda: paper_attitude_q()[0]])
def test_discretised_q_matches_the_continuous_one_below_a_fifth_of_nyquist(make):
    """Tustin warps frequency by tan(w T/2)/(w T/2): 3.4 % at 0.2 Nyquist; we allow 5 % of |Q|+|1-Q| scale."""
    q = make()
    qd = DiscreteFilter.from_continuous(q, DT, "bilinear")
    w = np.linspace(0.1, 0.2 * NYQUIST, 300)
    hc, hd = q.freqresp(w), qd.freqresp(w)
    assert np.max(np.abs(hc - hd)) < 0.05


def test_streaming_filter_reproduces_scipy_dlsim():
    from scipy import signal

    q, _ = paper_attitude_q()
    qd = DiscreteFilter.from_continuous(q, DT)
    u = np.sin(2 * np.pi * 7.0 * np.arange(500) * DT)
    y_stream = np.array([qd.step(np.array([ui]))[0] for ui in u])
    _, y_ref, _ = signal.dlsim((qd.Ad, qd.Bd, qd.Cd, qd.Dd, DT), u)
    assert np.allclose(y_stream, y_ref[:, 0], atol=1e-12)


def test_proposed_q_is_near_unity_at_the_harmonics_and_conventional_is_not():
    q, _ = paper_attitude_q()
    w = 2 * np.pi * np.array(ATTITUDE_HARMONICS_HZ)
    hq = q.freqresp(w)
    hc = conventional_q(30.0).freqresp(w)
    # Proposed: |1 - Q| <= 0.25 at every harmonic (gain within 25 %, phase within 15 deg);
    # conventional with the same g: |1 - Q| >= 0.7, i.e. it rejects less than a third.
    assert np.all(np.abs(1 - hq) <= 0.25)
    assert np.all(np.abs(np.degrees(np.angle(hq))) <= 15.0)
    assert np.all(np.abs(1 - hc) >= 0.7)
