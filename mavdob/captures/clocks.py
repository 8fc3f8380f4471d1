"""Time stamps that survive damage: lone outliers, clock resets, and one time axis for all streams.

A telemetry capture holds two clocks for each sample: the ground station's (the tlog record
header) and the vehicle's own (``time_boot_ms`` / ``time_usec``).  The vehicle clock carries no
link jitter and, in a SITL running faster than real time, is the one the physics ran on; but
either clock can be damaged.  The rules here:

- A *lone outlier* is a short run (at most :data:`MAX_OUTLIER_RUN` samples) that leaves the
  sequence and comes back to it: a record moved by two days, one time stamp that steps back once.
  It is dropped from its stream (the sample's values are then interpolated across from its
  neighbours), never taken as the end of the stream.
- A step back (or a jump forward) that *persists* is a clock reset: a reboot, a 32-bit wrap, a
  SITL restart.  The samples after it form a new segment.  Each segment is placed on the common
  axis by its own offset against the ground clock, unless that offset agrees with the reference
  one to within :data:`SAME_EPOCH_TOLERANCE_S`, in which case its vehicle times are kept as they
  are (a gap in the telemetry, not a reset).
- After that a sample that is not later than the one before it (a repeat, an overlap after a
  re-anchored reset) is dropped, because interpolation needs strictly increasing times.

The common axis is the vehicle clock minus one offset, chosen so that the capture's start (the first
good tlog record) is at 0: seconds since the capture start *as the vehicle counts them*.  Every
dropped sample is counted by reason; :class:`StreamClock` says how many were used.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

# a longer run that leaves and comes back is taken as real data (e.g. a reboot that lasted a while)
MAX_OUTLIER_RUN = 3
# vehicle-vs-ground clock offsets closer than this are the same epoch; a radio link buffers bursts for
# a second or two, a reboot or wrap moves the offset by the vehicle's uptime (tens of s and more)
SAME_EPOCH_TOLERANCE_S = 5.0
# a step between samples longer than this many median intervals is a gap (reported; interpolated across)
GAP_FACTOR = 3.0


def median_interval(t: np.ndarray) -> float:
    """Median of the positive differences of t (s); NaN with fewer than two distinct times."""
    d = np.diff(np.asarray(t, dtype=float))
    d = d[d > 0]
    return float(np.median(d)) if d.size else float("nan")


def lone_outliers(t: np.ndarray, step_limit: float, max_run: int = MAX_OUTLIER_RUN, slack: float = 0.0) -> np.ndarray:
    """Boolean mask of the samples in short runs that leave a sequence and come back to it.

    From the last good sample p, sample i is accepted when it is *in line* with p
    (0 < t[i] - t[p] <= step_limit * (i - p)) and earlier than its successor.  Otherwise the first j of the next ``max_run`` samples that is *in line*
    with p ends a run, and the run's samples outside
    (t[p], t[j]) are outliers.  With no such j the sequence really changed at i (a reset, a lasting
    jump) and i is kept: the caller splits a segment there.  A damaged first time stamp is found by
    checking the first samples against the pair after them.  slack: a step back or a departure
    smaller than this is jitter, not an outlier (a ground station's records are out of order by
    milliseconds when two threads write them).
    """
    t = np.asarray(t, dtype=float)
    n = len(t)
    bad = np.zeros(n, dtype=bool)
    if n < 3 or not step_limit > 0:
        return bad

    def in_line(i: int, p: int) -> bool:
        return -slack < t[i] - t[p] <= step_limit * (i - p) + slack and (slack > 0 or t[i] > t[p])

    start = 0
    # a damaged start: a first sample after its successor, or far before the pair that follows it
    while start < min(max_run, n - 2) and in_line(start + 2, start + 1) and (
        t[start] >= t[start + 1] + slack or t[start + 1] - t[start] > 10 * step_limit + slack
    ):
        start += 1
    bad[:start] = True
    p, i = start, start + 1
    while i < n:
        if in_line(i, p) and (i + 1 == n or t[i] < t[i + 1] + slack):
            p, i = i, i + 1
            continue
        back = next((j for j in range(i + 1, min(i + 1 + max_run, n)) if in_line(j, p)), None)
        if back is None:
            p, i = i, i + 1
            continue
        run = slice(i, back)
        bad[run] = (t[run] <= t[p] - slack) | (t[run] >= t[back] + slack)
        p, i = back, back + 1
    return bad


@dataclass
class StreamClock:
    """One stream's samples on the common axis.

    keep: mask over the stream's samples that are used; times_s: their times on the axis, strictly
    increasing.  dropped: reason -> count (``outlier``, ``not_increasing``).  re_anchored: samples in
    segments placed by their own offset (after a clock reset).  time_base: the clock used.
    """

    keep: np.ndarray
    times_s: np.ndarray
    time_base: str
    dropped: dict[str, int] = field(default_factory=dict)
    re_anchored: int = 0
    segments: int = 1

    @property
    def used(self) -> int:
        return int(np.count_nonzero(self.keep))


@dataclass
class VehicleClock:
    """The vehicle clock against the ground clock: vehicle_s ~= rate * tlog_s + offset_s overall, and
    the reference stream's own (tlog, axis) pairs, which map ground-clock times onto the axis where a
    SITL's speed-up changed during the capture (a straight line would be seconds off there)."""

    rate: float
    offset_s: float
    tlog_ref_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    axis_ref_s: np.ndarray = field(default_factory=lambda: np.empty(0))

    def from_tlog(self, tlog_s: np.ndarray) -> np.ndarray:
        """Ground-clock times (s from capture start) on the common axis."""
        w = np.asarray(tlog_s, dtype=float)
        if len(self.tlog_ref_s) < 2:
            return self.rate * w
        out = np.interp(w, self.tlog_ref_s, self.axis_ref_s)
        lo, hi = w < self.tlog_ref_s[0], w > self.tlog_ref_s[-1]
        out[lo] = self.axis_ref_s[0] + self.rate * (w[lo] - self.tlog_ref_s[0])
        out[hi] = self.axis_ref_s[-1] + self.rate * (w[hi] - self.tlog_ref_s[-1])
        return out


def _segments(t: np.ndarray, step_limit: float) -> list[slice]:
    """Split at every persistent step back and every forward jump beyond a day of samples."""
    cuts = [0]
    d = np.diff(t)
    for i in np.flatnonzero((d <= 0) | (d > max(step_limit * 1e4, 86400.0))):
        if d[i] < 0 or d[i] > 0:  # a repeat (d == 0) stays in its segment and is dropped later
            cuts.append(int(i) + 1)
    cuts.append(len(t))
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


def _clean(vehicle_s: np.ndarray) -> tuple[np.ndarray, float]:
    """(outlier mask, step limit) of a vehicle clock sequence."""
    dt = median_interval(vehicle_s)
    limit = GAP_FACTOR * dt if np.isfinite(dt) else 0.0
    return lone_outliers(vehicle_s, limit), limit


def fit_vehicle_clock(vehicle_s: np.ndarray, tlog_s: np.ndarray) -> Optional[VehicleClock]:
    """Rate and offset of the vehicle clock against the ground clock, from the stream's longest clean segment.

    The rate is a least-squares slope; the offset the median of vehicle - rate * tlog, robust to the
    link's bursts.  None if the stream has no usable clock (fewer than two distinct times).
    """
    vehicle_s, tlog_s = np.asarray(vehicle_s, dtype=float), np.asarray(tlog_s, dtype=float)
    if len(vehicle_s) < 2:
        return None
    out, limit = _clean(vehicle_s)
    v, w = vehicle_s[~out], tlog_s[~out]
    segs = _segments(v, limit)
    if not segs:
        return None
    main = max(segs, key=lambda s: s.stop - s.start)
    v, w = v[main], w[main]
    if len(v) < 2 or v[-1] <= v[0]:
        return None
    rate = float(np.polyfit(w, v, 1)[0]) if w[-1] > w[0] else 1.0
    if not (np.isfinite(rate) and rate > 0):
        rate = 1.0
    offset = float(np.median(v - rate * w))
    # the pairs for from_tlog: ground times made non-decreasing (a burst may be logged out of order),
    # thinned to one per distinct ground time
    w_mono = np.maximum.accumulate(w)
    first = np.concatenate([[True], np.diff(w_mono) > 0])
    return VehicleClock(rate, offset, w_mono[first], v[first] - offset)


def stream_clock(vehicle_s: np.ndarray, tlog_s: np.ndarray, ref: Optional[VehicleClock], clock_field: str) -> StreamClock:
    """Place one stream on the common axis (see the module docstring for the rules)."""
    vehicle_s, tlog_s = np.asarray(vehicle_s, dtype=float), np.asarray(tlog_s, dtype=float)
    n = len(vehicle_s)
    dropped: Counter = Counter()
    if n == 0:
        return StreamClock(np.zeros(0, dtype=bool), np.empty(0), clock_field)
    usable = ref is not None and n > 1 and np.ptp(vehicle_s) > 0
    if not usable:
        # no vehicle clock (constant, or nothing to fit it to): the ground clock, with its own outliers out
        rate = ref.rate if ref is not None else 1.0
        out = lone_outliers(tlog_s, GAP_FACTOR * median_interval(tlog_s)) if n > 2 else np.zeros(n, dtype=bool)
        dropped["outlier"] += int(out.sum())
        times = np.where(out, np.nan, rate * tlog_s)
        base = "tlog"
    else:
        out, limit = _clean(vehicle_s)
        dropped["outlier"] += int(out.sum())
        idx = np.flatnonzero(~out)
        times = np.full(n, np.nan)
        re_anchored = 0
        segs = _segments(vehicle_s[idx], limit)
        for seg in segs:
            k = idx[seg]
            own = float(np.median(vehicle_s[k] - ref.rate * tlog_s[k]))
            if abs(own - ref.offset_s) <= SAME_EPOCH_TOLERANCE_S:
                times[k] = vehicle_s[k] - ref.offset_s
            else:
                times[k] = vehicle_s[k] - own
                re_anchored += len(k)
        base = clock_field + (" (re-anchored after a clock reset)" if re_anchored else "")
    keep = np.isfinite(times)
    # strictly increasing: drop what is not later than the running maximum
    running = -np.inf
    for i in np.flatnonzero(keep):
        if times[i] > running:
            running = times[i]
        else:
            keep[i] = False
            dropped["not_increasing"] += 1
    clock = StreamClock(keep, times[keep], base, {k: v for k, v in dropped.items() if v})
    if usable:
        clock.re_anchored, clock.segments = re_anchored, len(segs)
    return clock


def count_gaps(t: np.ndarray, dt: float) -> int:
    """Steps longer than GAP_FACTOR intervals."""
    return int(np.sum(np.diff(t) > GAP_FACTOR * dt)) if len(t) > 1 and dt > 0 else 0


def points_in_gaps(grid: np.ndarray, t: np.ndarray, dt: float) -> int:
    """Grid points that fall inside a gap of the stream t (they are interpolated across it)."""
    if len(t) < 2 or not dt > 0 or not len(grid):
        return 0
    j = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    span = t[j] - t[j - 1]
    return int(np.count_nonzero(span > GAP_FACTOR * dt))
