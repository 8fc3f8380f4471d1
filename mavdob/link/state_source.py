"""Where the controller's attitude, position and velocity come from: the latest state messages.

``StateSource`` keeps the latest ATTITUDE, LOCAL_POSITION_NED and HIL_STATE_QUATERNION of a session
and gives, for a sample time, the state to fly on (``codec.StateSample``, paper frames) and its age:
  * "attitude": ATTITUDE + LOCAL_POSITION_NED, stamped with the older of the two, at their
    millisecond resolution;
  * "hil-state": HIL_STATE_QUATERNION (microseconds); its position through a position-innovation
    gate when the scenario's [peer] sets one (``control/position_gate.py``);
  * "auto": HIL_STATE_QUATERNION while it is fresh (no older than ``state_timeout_s``); when it goes
    stale, or never came, whichever of the two is younger, so that a stream that stops does not
    pin the controller to it while the other still flows.
  * "estimate": the state built from HIL_SENSOR and HIL_GPS alone (``estimate_source.py``), at
    the sample's own time.
"auto" asks for HIL_STATE_QUATERNION (the node's request) when the peer sends no ATTITUDE +
LOCAL_POSITION_NED: ``wants_hil_state``.
``propagated`` brings an older state forward to the sample time with the sample's gyro (eq. 11)
and the state's own velocity.

HIL_STATE_QUATERNION.alt: common.xml says mm above sea level; jMAVSim fills it with 1000 x its NED
down coordinate (``[peer] hil_state_alt = "ned-down"``).  ``on_message`` brings such a message to
the spec's convention at once (alt = 1000 x (reference - down), the reference fixed for the run),
so that everything after it reads one convention.  Before the first state of a session is handed
out, ``check_altitude`` compares every height the peer reports (``altitude_check.py``) and sides
with the ones that agree: the other convention, or an offset, for the source that does not.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any, Callable

import numpy as np

from mavdob.control.laws import euler_rates
from mavdob.control.position_gate import PositionGate
from mavdob.link import codec
from mavdob.link.altitude_check import AltitudeVerdict, cross_check
from mavdob.link.estimate_source import SensorEstimate

STATE_SOURCES = ("auto", "attitude", "hil-state", "estimate")
HIL, ATTITUDE, ESTIMATE = "hil-state", "attitude", "estimate"


class StateSource:
    """The latest state of one session (module docstring).

    home: the NWU origin of HIL_STATE_QUATERNION's lat/lon/alt, or "first": the first one is
    taken to be at ``initial_position_m``.  ``counts(kind, age_us)`` is called for every state
    handed out (kind HIL or ATTITUDE)."""

    def __init__(self, source: str, home, initial_position_m, state_timeout_s: float,
                 log: Callable[[str], None], counts: Callable[[str, int], None],
                 hil_state_alt: str = "msl", estimate: SensorEstimate | None = None,
                 position_gate: PositionGate | None = None):
        if source not in STATE_SOURCES:
            raise ValueError(f"state_source must be one of {STATE_SOURCES}, got {source!r}")
        if source == ESTIMATE and estimate is None:
            raise ValueError("state_source 'estimate' needs a SensorEstimate")
        self.source = source
        self.home = home
        self.hil_state_alt = hil_state_alt
        # ned-down: the fixed altitude (m) the peer's NED origin is taken to be at (see the docstring)
        self._ned_ref_m = (home if isinstance(home, codec.GeoPoint) else codec.DEFAULT_HOME).alt_m
        self.estimate = estimate
        self.position_gate = position_gate  # on HIL_STATE_QUATERNION's position (control/position_gate.py)
        self._hil_home = None  # the HIL_STATE_QUATERNION the home was taken from (home "first")
        self.initial_position_m = initial_position_m
        self.state_timeout_us = state_timeout_s * 1e6
        self.log = log
        self.counts = counts
        self.switches = 0  # auto: changes of the source flown on
        self.reset()

    def reset(self) -> None:
        self.attitude = None
        self.position = None
        self.hil_state = None
        self._hil_cache: tuple[Any, codec.StateSample] | None = None
        self.used: str | None = None  # the source of the last state handed out
        self.gps = None  # the newest HIL_GPS
        self._imu: codec.ImuSample | None = None  # estimate: the sample the estimate is at
        self._hil_raw = None  # the newest HIL_STATE_QUATERNION as received (before on_message's convention)
        self._last_imu: codec.ImuSample | None = None  # the newest HIL_SENSOR (its barometer: heights)
        self.z_offset_m = {HIL: 0.0, ATTITUDE: 0.0}  # added to a source's height (check_altitude)
        self.altitude: AltitudeVerdict | None = None  # the cross-check's verdict, once made
        self._checked = False
        if self.estimate is not None:
            self.estimate.reset()
        if self.position_gate is not None:
            self.position_gate.reset()

    def wants_hil_state(self) -> bool:
        """auto: no ATTITUDE + LOCAL_POSITION_NED has come, so HIL_STATE_QUATERNION must be asked for."""
        return self.source == "auto" and (self.attitude is None or self.position is None)

    def on_message(self, kind: str, msg: Any) -> None:
        if kind == "ATTITUDE":
            self.attitude = msg
        elif kind == "LOCAL_POSITION_NED":
            self.position = msg
        elif kind == "HIL_STATE_QUATERNION":
            self._hil_raw = msg
            self.hil_state = self._spec_alt(msg, self.hil_state_alt)
        elif kind == "HIL_GPS":
            self.gps = msg
            if self.estimate is not None:
                self.estimate.on_gps(msg)

    def _spec_alt(self, msg: Any, convention: str) -> Any:
        """A HIL_STATE_QUATERNION with ``alt`` in the spec's convention (mm MSL)."""
        if convention == "ned-down":
            msg = copy.copy(msg)
            msg.alt = int(round(self._ned_ref_m * 1000.0 - msg.alt))
        return msg

    def resolve_home(self, msg: Any) -> None:
        """home "first": the first HIL_STATE_QUATERNION or HIL_GPS (both carry lat, lon, alt in the
        same units) is taken to be at the scenario's initial position."""
        if self.home == "first":
            self._hil_home = msg if msg.get_type() == "HIL_STATE_QUATERNION" else None
            self.home = codec.home_from_hil_state(msg, self.initial_position_m)
            self.log(f"home from the first {msg.get_type()}: {self.home}")

    def on_sample(self, imu: codec.ImuSample, dt_us: int | None) -> None:
        """Every HIL_SENSOR: kept for the altitude cross-check's barometer; estimate: into the filters."""
        self._last_imu = imu
        if self.estimate is None or dt_us is None:
            return
        if not self.estimate.started():
            if self.estimate.gps_msg is None:
                return
            self.resolve_home(self.estimate.gps_msg)
        if self.estimate.update(imu, dt_us * 1e-6, self.home):
            self._imu = imu

    def _from_hil(self, sample_usec: int) -> tuple[codec.StateSample, int] | None:
        msg = self.hil_state
        if msg is None:
            return None
        if self._hil_cache is None or self._hil_cache[0] is not msg:
            self.resolve_home(msg)
            state = codec.decode_hil_state_quaternion(msg, self.home)
            if self.position_gate is not None:  # before the height offset: that is ours, not a jump
                state.pos_nwu_m = self.position_gate.apply(state.time_usec, state.pos_nwu_m, state.vel_nwu_m_s)
            state.pos_nwu_m[2] += self.z_offset_m[HIL]
            self._hil_cache = (msg, state)
        state = self._hil_cache[1]
        return state, sample_usec - state.time_usec

    def _from_attitude(self, sample_usec: int) -> tuple[codec.StateSample, int] | None:
        if self.attitude is None or self.position is None:
            return None
        state = codec.state_from_attitude_position(self.attitude, self.position)
        offset = self.z_offset_m[ATTITUDE]
        if offset:  # only after the altitude cross-check moved this source (a numpy element add per sample otherwise)
            state.pos_nwu_m[2] += offset
        # ATTITUDE carries milliseconds: compare at that resolution
        return state, (sample_usec // 1000) * 1000 - state.time_usec

    def latest(self, sample_usec: int) -> tuple[codec.StateSample | None, int | None]:
        """(state, age in µs at sample_usec) from the source chosen, or (None, None) without one."""
        if self.source == ESTIMATE:
            imu = self._imu
            kind, got = ESTIMATE, None
            if imu is not None and imu.time_usec == sample_usec:
                got = self.estimate.state(imu), 0
        elif self.source == HIL:
            kind, got = HIL, self._from_hil(sample_usec)
        elif self.source == ATTITUDE:
            kind, got = ATTITUDE, self._from_attitude(sample_usec)
        else:
            kind, got = HIL, self._from_hil(sample_usec)
            if got is None or got[1] > self.state_timeout_us:
                other = self._from_attitude(sample_usec)
                if other is not None and (got is None or other[1] < got[1]):
                    kind, got = ATTITUDE, other
        if got is None:
            return None, None
        if not self._checked:
            self._checked = True
            if self.check_altitude():
                return self.latest(sample_usec)  # a source was corrected: choose again
        if self.source == "auto" and self.used is not None and kind != self.used:
            self.switches += 1
            if self.switches <= 10:
                self.log(f"state from {'HIL_STATE_QUATERNION' if kind == HIL else 'ATTITUDE + LOCAL_POSITION_NED'} "
                         f"now (the other is {got[1] * 1e-3:.0f} ms old or older)")
        self.used = kind
        self.counts(kind, got[1])
        return got

    def heights(self) -> dict[str, float]:
        """Every height the peer reports now, as NWU height above the origin (m): the cross-check's input."""
        if self.home == "first" and self.gps is not None:
            self.resolve_home(self.gps)
        out = {}
        if self.hil_state is not None:
            self._from_hil(0)
            out["HIL_STATE_QUATERNION"] = float(self._hil_cache[1].pos_nwu_m[2])
        if isinstance(self.home, codec.GeoPoint):
            if self.gps is not None:
                out["HIL_GPS"] = float(codec.decode_hil_gps(self.gps, self.home)[0][2])
            extras = None if self._last_imu is None else self._last_imu.extras
            if extras is not None and extras.fields_updated & codec.HIL_SENSOR_BARO:
                out["barometer"] = extras.pressure_alt_m - self.home.alt_m
        if self.position is not None:
            out["LOCAL_POSITION_NED"] = -float(self.position.z) + self.z_offset_m[ATTITUDE]
        return out

    def check_altitude(self) -> bool:
        """The cross-check (``altitude_check.py``) and its resolution; True if a source was changed."""
        heights = self.heights()
        if len(heights) < 2:
            return False
        v = self.altitude = cross_check(heights)
        changed = False
        for name in v.outliers:
            off = v.reference_m - heights[name]
            if name == "HIL_STATE_QUATERNION":
                if self._try_other_convention():
                    v.resolution.append(f"HIL_STATE_QUATERNION.alt read as {self.hil_state_alt!r} "
                                        f"(then {self.heights()[name]:.2f} m)")
                else:
                    self.z_offset_m[HIL] += off
                    self._hil_cache = None
                    v.resolution.append(f"HIL_STATE_QUATERNION height offset by {off:+.2f} m")
                changed = True
            elif name == "LOCAL_POSITION_NED":
                self.z_offset_m[ATTITUDE] += off
                v.resolution.append(f"LOCAL_POSITION_NED height offset by {off:+.2f} m")
                changed = True
        if changed and self.position_gate is not None:
            self.position_gate.reset()  # a source re-read is our change, not the peer's jump
            self._hil_cache = None
        self.log(v.text())
        return changed

    def _try_other_convention(self) -> bool:
        """Read HIL_STATE_QUATERNION.alt in the other convention; keep it if the heights then agree
        (the home too is taken again when it came from the misread message)."""
        saved = self.hil_state_alt, self.hil_state, self.home, self._hil_home
        self.hil_state_alt = "msl" if self.hil_state_alt == "ned-down" else "ned-down"
        self.hil_state, self._hil_cache = self._spec_alt(self._hil_raw, self.hil_state_alt), None
        if self._hil_home is not None:
            self.home = "first"
            self.resolve_home(self.hil_state)
        again = cross_check(self.heights())
        if "HIL_STATE_QUATERNION" in again.consistent and not again.outliers:
            return True
        self.hil_state_alt, self.hil_state, self.home, self._hil_home = saved
        self._hil_cache = None
        return False

    def propagated(self, state: codec.StateSample, omega_body_rad_s: np.ndarray, t: int) -> tuple[codec.StateSample, bool]:
        """The state brought forward to the sample time t when its messages are older (one was
        lost, or a stream runs slower than HIL_SENSOR): the attitude through eq. (11) with this
        sample's gyro, the position with its own velocity.  Ages at the resolution of the
        messages (milliseconds for ATTITUDE and LOCAL_POSITION_NED).  Returns (state, whether it moved)."""
        if self.used == ESTIMATE:  # built at the sample itself
            return state, False
        if self.used == HIL:  # HIL_STATE_QUATERNION: one time stamp
            age_att = age_pos = (t - state.time_usec) * 1e-6
        else:
            t_ms = t // 1000
            age_att = (t_ms - int(self.attitude.time_boot_ms)) * 1e-3
            age_pos = (t_ms - int(self.position.time_boot_ms)) * 1e-3
        if age_att <= 0.0 and age_pos <= 0.0:
            return state, False
        euler, pos = state.euler_nwu_rad, state.pos_nwu_m
        if age_att > 0.0:
            euler = euler + euler_rates(euler, omega_body_rad_s) * age_att
        if age_pos > 0.0:
            pos = pos + state.vel_nwu_m_s * age_pos
        return dataclasses.replace(state, euler_nwu_rad=euler, pos_nwu_m=pos), True
