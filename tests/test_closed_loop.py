"""The paper's experiment in process: Table II's trend, determinism, and a flyable vehicle."""

import dataclasses

import numpy as np
import pytest

from mavdob.config import OBSERVER_NAMES, load_scenario
from mavdob.studies.experiment import run_inprocess, summarize, table2

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_table():
    # 10 s instead of 40 s keeps CI short; the ordering below holds over the whole 40 s too
    # (see README, "Table II").
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=10.0)
    table, _ = table2(scenario, OBSERVER_NAMES)
    return table["observers"]


@pytest.mark.parametrize("angle", ["phi", "theta", "psi"])
def test_proposed_beats_conventional_on_attitude_rms_and_both_beat_none(paper_table, angle):
    key = f"rms_{angle}_deg"
    conv, prop, none = paper_table["conventional"], paper_table["proposed"], paper_table["none"]
    assert conv["status"] == prop["status"] == "ok"
    assert prop[key] < conv[key]
    # With no observer, the 10 N m disturbance of eq. (47) overturns the vehicle (Table I gains).
    assert none["status"] == "diverged" or none[key] > conv[key]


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
