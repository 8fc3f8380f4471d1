"""mavdob robustness: the real-time runs through the fault proxy, and the bookkeeping around them."""

import json
import math
import subprocess
import sys

import pytest

from mavdob.studies.robustness import CASES, RMS_KEYS, failsafe_entries, parse_cases, position_rms, targets


def test_parse_cases():
    assert [c.name for c in parse_cases("loss0,loss10,burst,jitter")] == ["loss0", "loss10", "burst", "jitter"]
    assert parse_cases("loss0")[0].faults == "" and parse_cases("loss10")[0].faults == "loss=0.1"
    assert parse_cases("loss15")[0].random_loss == pytest.approx(0.15)
    assert CASES["burst"].random_loss is None  # not part of the hover target
    with pytest.raises(ValueError, match="unknown case 'lost5'"):
        parse_cases("loss0,lost5")


@pytest.mark.parametrize("summary, expected", [
    (None, None),
    ({"counters": {"samples": 3}}, None),
    ({"failsafe": 4}, 4),
    ({"failsafe": {"entries": 2, "active": False}}, 2),
    ({"failsafe": {"hold": {"entered": 1}, "land": {"entered": 2}}}, 3),
    ({"counters": {"failsafe_entries": 5}}, 5),
    ({"link": {"failsafe_entries": 6, "lost_s": 0.2}}, 6),
])
def test_failsafe_entries_read_from_whatever_the_controller_reports(summary, expected):
    assert failsafe_entries(summary) == expected


def _entry(status, loss, pos):
    t = {k: pos for k in RMS_KEYS} if pos is not None else None
    return {"status": status, "random_loss": loss, "table2": t,
            "pos_rms_m": None if pos is None else position_rms(t)}


def test_targets():
    from mavdob.studies.robustness import add_ratios

    cases = {"loss0": _entry("ok", 0.0, 0.001), "loss10": _entry("ok", 0.1, 0.0015),
             "loss30": _entry("diverged", 0.3, None), "burst": _entry("ok", None, 0.01)}
    add_ratios(cases)
    t = targets(cases)
    assert t["nothing_crashed"]["pass"] and t["hover_within_2x_up_to_10pct"]["pass"]
    cases["loss10"] = _entry("ok", 0.1, 0.0025)
    cases["jitter"] = _entry("crashed", None, None)
    add_ratios(cases)
    t = targets(cases)
    assert not t["nothing_crashed"]["pass"] and not t["hover_within_2x_up_to_10pct"]["pass"]
    assert t["hover_within_2x_up_to_10pct"]["pass"] is False and "loss10" in t["hover_within_2x_up_to_10pct"]["detail"]


# Answers later than one period, as a fraction, below which a 3 s real-time hover must stay ok: the
# README's loss-free robustness rows have under 1 %; at 28 % (a loaded 2-core machine) it diverged.
LATE_ANSWERS_FOR_A_FAIR_FLIGHT = 0.05


@pytest.mark.slow
def test_two_short_cases_through_the_proxy(tmp_path):
    out = tmp_path / "rob.json"
    cmd = [sys.executable, "-m", "mavdob", "robustness", "--cases", "loss0,loss10", "--duration", "3",
           "--out", str(tmp_path / "rob"), "--json", str(out), "--no-tlog"]
    proc = subprocess.run(cmd, timeout=120, capture_output=True, text=True)
    assert proc.returncode in (0, 1), proc.stderr  # 1: a target failed, which is a result
    report = json.loads(out.read_text())
    assert list(report["cases"]) == ["loss0", "loss10"]
    assert report["rate_hz"] > 0 and f"{report['rate_hz']:g} Hz" in proc.stdout
    for name, entry in report["cases"].items():
        assert entry["status"] != "crashed", (name, entry["crash_reasons"])
        # 3 s of hover at the default rate does not diverge when the answers come in time.  On a
        # machine too busy to answer within the period (a shared CI host) the flight's quality is
        # a measure of the load, not of the link; that is what the late-answer count says.
        late = entry["sim"]["late_answer_fraction"]
        assert late is not None and 0.0 <= late <= 1.0
        if late <= LATE_ANSWERS_FOR_A_FAIR_FLIGHT:
            assert entry["status"] == "ok", (name, late)
        for key in RMS_KEYS:
            assert math.isfinite(entry["table2"][key]), (name, key)
        assert entry["sim"]["steps"] == entry["sim"]["steps_planned"]
    drops = report["cases"]["loss10"]["proxy_drops"]
    assert drops["forward"]["dropped"] > 0 and drops["back"]["dropped"] > 0
    assert report["cases"]["loss0"]["proxy_drops"]["forward"]["dropped"] == 0
    assert report["targets"]["nothing_crashed"]["pass"] is True
    assert "PASS  nothing crashed" in proc.stdout
    assert "loss-free up to 10 % loss" in proc.stdout
