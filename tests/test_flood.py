"""Floods (issue 12, item 2): the guard's cheap path and its accounting, and the simulator's count of
late answers.  No timing is asserted (tools/bench_flood.py measures the flight under a flood);
these check that each flood datagram is dropped unread and counted under one reason with its
bytes, and that a real-time simulator counts the answers that miss their period.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from mavdob.link import guard as G
from link_harness import REPO, ControllerHarness, SimHarness


def test_a_short_flood_is_dropped_unread_and_its_cost_counted():
    """tools/bench_flood.py's sender (64 KB datagrams of genuine-looking frames, and small ones from a
    stranger) against a controller on a real socket; then a genuine sample is still answered."""
    h = ControllerHarness()
    try:
        h.step(0)
        sender = subprocess.run(
            [sys.executable, str(REPO / "tools" / "bench_flood.py"), "--send", f"127.0.0.1:{h.port}", "--seconds", "0.5",
             "--big-rate", "20", "--small-rate", "2000"], cwd=REPO, capture_output=True, text=True, timeout=120)
        assert sender.returncode == 0, sender.stderr
        h.step(1)
        c = h.guard.counters
        # what reached the socket (the kernel may have dropped some of the flood)
        assert c.dropped[G.OVERSIZED] >= 1 and c.dropped[G.WRONG_SENDER] >= 100
        assert c.dropped_total == c.dropped[G.OVERSIZED] + c.dropped[G.WRONG_SENDER] == c.unread_drops
        assert c.decoded == c.accepted == c.datagrams - c.unread_drops  # only the genuine datagrams were parsed
        assert c.dropped_bytes >= 65_000 * c.dropped[G.OVERSIZED] + 50 * c.dropped[G.WRONG_SENDER]
        assert c.drop_time_s > 0
        assert h.node.counters.core_updates == 2
    finally:
        h.close()


def test_realtime_simulator_counts_answers_later_than_one_period():
    """At 50 Hz real time, samples left unanswered (as a flood or a stall would leave them) are
    late_answers, in the --json summary and on the status line; answered ones are not."""
    h = SimHarness(clock="realtime", rate_hz=50.0, duration_s=1.0)
    try:
        skipped = 0
        for k in range(40):
            s = h.recv()
            if k % 4 == 3:
                skipped += 1
                continue
            h.send(h.answer(s.time_usec))
        h.thread.join(30)
        summary = h.bridge.summary()
        assert summary["status"] == "completed"
        assert summary["late_answers"] >= skipped
        assert np.isclose(summary["late_answer_fraction"], summary["late_answers"] / h.bridge.counters.periods)
        assert h.bridge.counters.periods >= 39
        assert "answers later than a period" in h.bridge.status_line()
    finally:
        h.close()
