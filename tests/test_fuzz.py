"""Property-based fuzzing (hypothesis) of both processes' receiving code, bounded for CI.

Every input goes through the process's own guard and handler (mavdob.studies.fuzz.Harness): nothing may
raise, the guard may never catch an error of its own (guard_error), and every datagram that is
not accepted is counted under a reason.  `mavdob fuzz --count N` is the long, seeded soak.
"""

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavdob.commands import cli
from mavdob.studies.fuzz import KINDS, TARGETS, D, FrameFactory, Harness, generate, run_fuzz

D_SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                      suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module", params=TARGETS)
def harness(request):
    return Harness(request.param)


def dropped_total(h) -> int:
    return sum(h.guard.counters.dropped.values())


@D_SETTINGS
@given(data=st.binary(max_size=400))
def test_arbitrary_bytes_never_crash(harness, data):
    before = dropped_total(harness)
    accepted = harness.feed(data)
    assert harness.guard.counters.dropped.get("guard_error", 0) == 0
    if data and not accepted:
        assert dropped_total(harness) > before  # what is not accepted is counted


@D_SETTINGS
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(KINDS))
def test_generated_and_mutated_frames_never_crash(harness, seed, kind):
    rng = np.random.default_rng(seed)
    factory = FrameFactory(harness.target)
    for _ in range(5):
        harness.feed(generate(factory, kind, rng))
    assert harness.guard.counters.dropped.get("guard_error", 0) == 0


floats = st.floats(allow_nan=True, allow_infinity=True, width=32)


@D_SETTINGS
@given(acc=st.tuples(floats, floats, floats), gyro=st.tuples(floats, floats, floats), pressure=floats)
def test_hil_sensor_values_are_accepted_only_when_sane(acc, gyro, pressure):
    h = Harness("controller")
    sim_packer = FrameFactory("controller").mav  # packs with the simulator's ids
    frame = bytes(D.MAVLink_hil_sensor_message(1000, *acc, *gyro, 0.2, 0.0, 0.4, pressure, 0.0, 10.0, 15.0, 0x1FFF, 0).pack(sim_packer))
    accepted = h.feed(frame)
    values = (*acc, *gyro, pressure)
    if not all(math.isfinite(v) for v in values):
        assert accepted == 0 and h.guard.last_reason == "not_finite"
    elif max(abs(v) for v in acc) > 16 * 9.81 or not 300 <= pressure <= 1100:
        assert accepted == 0 and h.guard.last_reason == "absurd_value"
    assert h.guard.counters.dropped.get("guard_error", 0) == 0


def test_fuzz_run_counts_every_input_and_finds_no_crash():
    report = run_fuzz("controller", 400, np.random.default_rng(5))
    assert report.inputs == 400 and sum(report.by_kind.values()) == 400
    assert not report.crashes
    assert report.dropped["bad_crc"] > 0 and report.dropped["not_finite"] > 0 and report.dropped["garbage"] > 0


def test_fuzz_command_writes_its_report(tmp_path, capsys):
    out = tmp_path / "fuzz.json"
    assert cli.main(["fuzz", "--count", "300", "--seed", "3", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert [r["target"] for r in report["reports"]] == list(TARGETS)
    assert all(r["inputs"] == 300 and r["crashes"] == 0 for r in report["reports"])
    assert "crashes: 0" in capsys.readouterr().out


def test_fuzzed_samples_reach_the_handler_one_frame_per_datagram():
    """A sample is sent as one datagram per frame; the guard drops multi-frame datagrams unread,
    so the sequences must be fed frame by frame to reach the control step at all."""
    report = run_fuzz("controller", 200, np.random.default_rng(6), kinds=("sequences",))
    assert not report.crashes and report.accepted_messages > 200  # 3 frames a sample, most intact

