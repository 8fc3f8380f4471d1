"""Flights: the in-air windows of a capture.

A capture holds the ground before, between and after flights, where the motors idle or stop and
the vehicle's acceleration is the ground's reaction.  An estimate over that ground is not a
disturbance, so every figure is taken over in-air windows, found from what the capture has:

- the armed state (HEARTBEAT ``base_mode`` / PX4 ``vehicle_status.arming_state``);
- the motor outputs above idle (:data:`mavdob.captures.thrust.ABOVE_IDLE_A`);
- the landed state (EXTENDED_SYS_STATE ``landed_state`` = IN_AIR, PX4 ``vehicle_land_detected``),
  which, when present, replaces the height test below;
- otherwise the height above the take-off point (the height just before the motors came up) and,
  where the autopilot's hover thrust is known, the collective thrust: a window counts as a flight
  only if it rises :data:`LEFT_GROUND_M` above the take-off point or holds :data:`LIFT_FRACTION` of
  the hover thrust for :data:`MIN_FLIGHT_S`, and is trimmed to where it is :data:`IN_AIR_HEIGHT_M`
  above it or lifting (so spool-up and touch-down stay out).

Windows closer than :data:`MERGE_GAP_S` are one flight; flights shorter than :data:`MIN_FLIGHT_S`
are dropped.  States are held from one message to the next (zero-order hold), on a
:data:`GRID_DT_S` grid.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np

GRID_DT_S = 0.1
LEFT_GROUND_M = 1.0
IN_AIR_HEIGHT_M = 0.5
MERGE_GAP_S = 5.0  # a telemetry gap of a few samples inside a flight is not a landing
MIN_FLIGHT_S = 3.0
# the take-off point: the median height over this long before the motors came up
TAKEOFF_REFERENCE_S = 3.0
# a collective thrust this close to the hover thrust lifts the vehicle
LIFT_FRACTION = 0.8
# a held state older than this is unknown (telemetry lost)
STALE_S = 5.0


@dataclass
class Flight:
    start_s: float
    end_s: float
    source: str

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def to_json(self) -> dict:
        return {**asdict(self), "duration_s": self.duration_s}


def hold(t_grid: np.ndarray, t: np.ndarray, values: np.ndarray, stale_s: float = STALE_S) -> tuple[np.ndarray, np.ndarray]:
    """(values held from the last sample at or before each grid time, known mask)."""
    if not len(t):
        return np.zeros(len(t_grid), dtype=values.dtype if len(values) else bool), np.zeros(len(t_grid), dtype=bool)
    order = np.argsort(t, kind="stable")
    t, values = np.asarray(t)[order], np.asarray(values)[order]
    j = np.searchsorted(t, t_grid, side="right") - 1
    known = (j >= 0) & (t_grid - t[np.clip(j, 0, None)] <= stale_s)
    return values[np.clip(j, 0, None)], known


def _windows(mask: np.ndarray, t_grid: np.ndarray) -> list[tuple[float, float]]:
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t_grid[a]), float(t_grid[b])) for a, b in zip(starts, stops)]


def _merge(windows: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in windows:
        if out and a - out[-1][1] <= MERGE_GAP_S:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out if b - a >= MIN_FLIGHT_S]


def segment_flights(
    span_s: tuple[float, float],
    armed: Optional[tuple[np.ndarray, np.ndarray]] = None,
    motors_active: Optional[tuple[np.ndarray, np.ndarray]] = None,
    in_air: Optional[tuple[np.ndarray, np.ndarray]] = None,
    height: Optional[tuple[np.ndarray, np.ndarray]] = None,
    lift: Optional[tuple[np.ndarray, np.ndarray]] = None,
    labels: Optional[dict[str, str]] = None,
) -> tuple[list[Flight], str]:
    """The flights in ``span_s`` (s on the capture axis) and what they rest on.

    Each state is (times s, values) or None when the capture lacks it: armed (bool), motors_active
    (bool: outputs above idle), in_air (bool, the landed state), height (m, up), lift (bool: the
    collective thrust at least :data:`LIFT_FRACTION` of the autopilot's hover thrust, which no vehicle
    standing on the ground holds for long; it stands in for the height where the height is bad, e.g.
    before the EKF has its origin).  labels name the message each came from, for the source text.
    Returns ([], reason) when nothing flew.
    """
    labels = labels or {}
    lo, hi = span_s
    if not hi > lo:
        return [], "the capture spans no time"
    grid = lo + GRID_DT_S * np.arange(int((hi - lo) / GRID_DT_S) + 1)
    mask = np.ones(len(grid), dtype=bool)
    used = []
    for key, state, text in (("armed", armed, "armed"), ("motors", motors_active, "motors above idle"),
                             ("in_air", in_air, "landed state in air")):
        if state is None or not len(state[0]):
            continue
        v, known = hold(grid, state[0], np.asarray(state[1], dtype=bool))
        mask &= v & known
        used.append(f"{text} ({labels.get(key, key)})")
    if not used:
        return [], "no armed state, motor outputs or landed state in the capture: flights cannot be told apart"
    windows = _windows(mask, grid)
    # the take-off point: the height when the vehicle was armed (or, without an armed state, when the
    # window opened): a window that opens in the air after a telemetry gap keeps its flight's reference
    armed_starts = np.array([a for a, _ in _windows(hold(grid, armed[0], np.asarray(armed[1], dtype=bool))[0], grid)]) \
        if armed is not None and len(armed[0]) else np.empty(0)
    has_height = height is not None and len(height[0]) > 1
    has_lift = lift is not None and len(lift[0]) > 0
    if not (in_air is not None and len(in_air[0])) and (has_height or has_lift):
        lifted, _ = hold(grid, lift[0], np.asarray(lift[1], dtype=bool)) if has_lift else (np.zeros(len(grid), bool), None)
        parts = []
        if has_height:
            parts.append(f"> {IN_AIR_HEIGHT_M:g} m above take-off, reaching {LEFT_GROUND_M:g} m ({labels.get('height', 'height')})")
        if has_lift:
            parts.append(f"thrust >= {LIFT_FRACTION:g} of hover for {MIN_FLIGHT_S:g} s ({labels.get('lift', 'hover thrust')})")
        used.append("(" + " or ".join(parts) + ")")
        windows = _off_the_ground(windows, grid, lifted, height if has_height else None, armed_starts)
    source = " & ".join(used)
    flights = [Flight(a, b, source) for a, b in _merge(windows)]
    if not flights:
        return [], f"nothing flew: no window of {MIN_FLIGHT_S:g} s or more with {source}"
    return flights, source


def _off_the_ground(windows: list[tuple[float, float]], grid: np.ndarray, lifted: np.ndarray,
                    height: Optional[tuple[np.ndarray, np.ndarray]], armed_starts: np.ndarray) -> list[tuple[float, float]]:
    """Each window kept where it is above its own take-off point or lifting, if it ever left the ground."""
    if height is not None:
        order = np.argsort(height[0])
        t, z = np.asarray(height[0], dtype=float)[order], np.asarray(height[1], dtype=float)[order]
    out = []
    for a, b in windows:
        inside = (grid >= a) & (grid <= b)
        up = np.zeros(len(grid), dtype=bool)
        left = False
        if height is not None:
            earlier = armed_starts[armed_starts <= a]
            a0 = float(earlier[-1]) if len(earlier) else a
            before = (t >= a0 - TAKEOFF_REFERENCE_S) & (t <= a0)
            ref_sel = before if before.any() else (t >= a0) & (t <= a0 + 1.0)
            cover = (grid >= t[0]) & (grid <= t[-1]) & inside
            if ref_sel.any() and cover.any():
                rel = np.interp(grid, t, z) - float(np.median(z[ref_sel]))
                up |= cover & (rel > IN_AIR_HEIGHT_M)
                left = bool(np.max(rel[cover]) >= LEFT_GROUND_M)
        lift_in = lifted & inside
        left = left or lift_in.sum() * GRID_DT_S >= MIN_FLIGHT_S
        if left:
            out.extend(_windows(inside & (up | lift_in), grid))
    return out


def in_flights(t: np.ndarray, flights: list[Flight]) -> np.ndarray:
    """Mask of the times inside any flight."""
    t = np.asarray(t, dtype=float)
    sel = np.zeros(len(t), dtype=bool)
    for f in flights:
        sel |= (t >= f.start_s) & (t <= f.end_s)
    return sel
