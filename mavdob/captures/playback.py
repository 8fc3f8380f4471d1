"""Playing a capture into a live link, as MAVProxy's playback does.

Every packet's bytes (``msg.get_msgbuf()``, exactly as recorded; packets of message ids the dialect
does not know included, as raw bytes) are written to a pymavlink connection with the recorded
inter-packet timing, optionally sped up.  The timing is the tlog record clock (the capturing
station's), followed by its latest time: a step forward longer than ``max_gap_s`` of capture time is
shortened to it (a damaged timestamp or a long pause must not stall the playback for hours); a
record behind the latest time is late and sent at once, and one more than ``max_gap_s`` behind
makes its time the latest (the clock went back, or the record before was far ahead).  Both are
counted, so a damaged time stamp lengthens a playback by at most ``max_gap_s``.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Any, Callable

from mavdob.captures.reader import Capture

# the longest wait between two packets, in capture seconds (so /speed on the wall clock)
DEFAULT_MAX_GAP_S = 2.0


def _packets(cap: Capture):
    """(time_usec, bytes, type name) of every packet to send, in file order."""
    unknown = iter(cap.unknown_records)
    nxt = next(unknown, None)
    for i, (t_usec, msg) in enumerate(cap.records):
        while nxt is not None and nxt[0] <= i:
            yield nxt[1], nxt[2], "UNKNOWN"
            nxt = next(unknown, None)
        yield t_usec, msg.get_msgbuf(), msg.get_type()
    while nxt is not None:
        yield nxt[1], nxt[2], "UNKNOWN"
        nxt = next(unknown, None)


def play_capture(
    cap: Capture,
    connection: str,
    speed: float = 1.0,
    *,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    conn: Any = None,
) -> dict:
    """Send every packet's recorded bytes to ``connection`` with the recorded timing / ``speed``.

    speed: 1 = recorded speed, 2 = twice as fast; 0 = as fast as possible.  max_gap_s: the longest
    wait between two packets, in capture seconds.  ``conn``: an open pymavlink connection to use
    instead of opening ``connection`` (it is then not closed).
    Returns {"sent", "counts", "unknown_forwarded", "elapsed_s", "capture_span_s",
    "gaps_shortened", "late_records", "max_gap_s", "schedule_s"}.
    """
    if speed < 0 or not math.isfinite(speed):
        raise ValueError(f"speed must be a finite number >= 0, got {speed}")
    if not (max_gap_s > 0 and math.isfinite(max_gap_s)):
        raise ValueError(f"max_gap_s must be a finite number > 0, got {max_gap_s}")
    own = conn is None
    if own:
        from pymavlink import mavutil

        # no dialect: the bytes are written as recorded, nothing is parsed or packed here
        conn = mavutil.mavlink_connection(connection, source_system=255, input=False)
    counts: Counter = Counter()
    sent = shortened = back = 0
    schedule = 0.0  # capture seconds after the first packet at which the current one is due
    start = clock()
    high = None  # the latest record time seen: a record behind it is late, sent at once
    try:
        for t_usec, buf, kind in _packets(cap):
            if high is None:
                high = t_usec
            elif t_usec > high:
                step = (t_usec - high) * 1e-6
                if step > max_gap_s:
                    shortened += 1
                    step = max_gap_s
                schedule += step
                high = t_usec
            elif t_usec < high:
                back += 1
                if (high - t_usec) * 1e-6 > max_gap_s:
                    high = t_usec  # the clock went back for good (or a record was far ahead): follow it
            if speed > 0:
                delay = start + schedule / speed - clock()
                if delay > 0:
                    sleep(delay)
            conn.write(buf)
            counts[kind] += 1
            sent += 1
    finally:
        if own:
            conn.close()
    return {"sent": sent, "counts": dict(counts), "unknown_forwarded": counts.get("UNKNOWN", 0),
            "elapsed_s": clock() - start, "capture_span_s": cap.duration_s, "gaps_shortened": shortened,
            "late_records": back, "max_gap_s": max_gap_s, "schedule_s": schedule}
