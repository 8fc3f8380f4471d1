"""The paper's experiment in process: Table II's trend, determinism, and a flyable vehicle."""

import dataclasses

import numpy as np
import pytest

from mavdob.config import OBSERVER_NAMES, load_scenario
from mavdob.studies.experiment import run_inprocess, summarize, table2

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_table():
    # 10 s instead of 40 s keeps CI short; the bounds below hold over the whole 40 s too
    # (README, "Table II"), where the whole-run ratios are smaller still.
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=10.0)
    table, _ = table2(scenario, OBSERVER_NAMES, estimate_noise=True)
    return table["observers"]


# Settled attitude RMS bounds (deg) for the proposed DOB: measured 0.18 / 0.12 / 0.07 on 10 s.
# A 30 rad/s Q in its place gives 4.8 / 1.5 / 1.1, and with the bank deleted (a 60 rad/s type-2 Q)
# 0.59 / 0.61 / 0.36: either fails here.
PROPOSED_SETTLED_MAX_DEG = {"phi": 0.25, "theta": 0.18, "psi": 0.1}


@pytest.mark.parametrize("angle", ["phi", "theta", "psi"])
def test_proposed_rejects_the_attitude_harmonics_and_conventional_does_not(paper_table, angle):
    key = f"rms_{angle}_deg_settled"
    conv, prop, none = paper_table["conventional"], paper_table["proposed"], paper_table["none"]
    assert conv["status"] == prop["status"] == "ok"
    assert prop[key] < PROPOSED_SETTLED_MAX_DEG[angle]
    assert conv[key] > 4 * prop[key]
    assert none["status"] == "diverged"


@pytest.mark.parametrize("angle", ["phi", "theta", "psi"])
def test_internal_model_meets_issue_8(paper_table, angle):
    """Settled RMS at most a third of proposed's, whole-run RMS at most two thirds, and the
    torque estimate no noisier."""
    im, prop = paper_table["internal-model"], paper_table["proposed"]
    assert im["status"] == "ok"
    assert im[f"rms_{angle}_deg_settled"] <= prop[f"rms_{angle}_deg_settled"] / 3
    assert im[f"rms_{angle}_deg"] <= 2 * prop[f"rms_{angle}_deg"] / 3
    assert im[f"noise_{angle}_rad_s2"] <= prop[f"noise_{angle}_rad_s2"]


@pytest.mark.parametrize("angle", ["phi", "theta", "psi"])
def test_the_plain_type2_q_beats_the_bank_on_attitude(paper_table, angle):
    """The same high-frequency gain, no bank: better on every attitude axis (README, issue 8)."""
    key = f"rms_{angle}_deg_settled"
    assert paper_table["type2"][key] < paper_table["proposed"][key]


def test_the_proposed_torque_estimate_is_far_noisier_than_the_conventional_one(paper_table):
    """The price of its 600 rad/s asymptote: over 10x the conventional estimate's noise."""
    assert paper_table["proposed"]["noise_phi_rad_s2"] > 10 * paper_table["conventional"]["noise_phi_rad_s2"]


def _attitude_terms_only(scenario, keep):
    """The paper scenario with the attitude disturbance reduced to the terms ``keep`` selects."""
    d = scenario.disturbance
    terms = tuple(t for t in d.phi if keep(t))
    return dataclasses.replace(scenario, disturbance=dataclasses.replace(d, phi=terms, theta=terms, psi=terms))


def test_without_an_observer_the_sin_t_term_alone_overturns_the_vehicle():
    """README: the 1 N m sin(t) term of eq. (47) alone overturns it; the 5-25 Hz harmonics alone do not."""
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=10.0)
    slow = summarize(run_inprocess(_attitude_terms_only(scenario, lambda t: t.frequency_hz < 1.0), "none"), 5.0)
    fast = summarize(run_inprocess(_attitude_terms_only(scenario, lambda t: t.frequency_hz >= 1.0), "none"), 5.0)
    assert slow["status"] == "diverged"
    assert fast["status"] == "ok" and fast["rms_phi_deg"] < 10.0


def test_same_seed_same_numbers():
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=1.0)
    a = run_inprocess(scenario, "proposed")
    b = run_inprocess(scenario, "proposed")
    assert np.array_equal(a.error, b.error)
    c = run_inprocess(scenario, "proposed", seed=scenario.seed + 1)
    assert not np.array_equal(a.error, c.error)


# Bound for the flyable vehicle: 5 cm RMS and 15 cm max position error, 2 deg RMS attitude error.
@pytest.mark.parametrize("observer", OBSERVER_NAMES)
def test_realistic_vehicle_hovers_with_every_observer(observer):
    scenario = dataclasses.replace(load_scenario("realistic"), duration_s=8.0)
    s = summarize(run_inprocess(scenario, observer), scenario.settle_time_s)
    assert s["status"] == "ok"
    for axis in ("x", "y", "z"):
        assert s[f"rms_{axis}_m"] < 0.05 if observer != "none" else s[f"rms_{axis}_m"] < 0.25
        assert s[f"max_{axis}_m"] < 0.15 if observer != "none" else s[f"max_{axis}_m"] < 0.5
    for angle in ("phi", "theta", "psi"):
        assert s[f"rms_{angle}_deg"] < (2.0 if observer != "none" else 5.0)
