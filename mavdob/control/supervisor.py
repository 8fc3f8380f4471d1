"""The supervisor: which command answers a sample, when the state goes stale or was never trusted.

Pure computation: one call per sample, with the sample's time, its gyro and accelerometer, the
latest state (``signals.StateEstimate``, paper frames) and that state's age.  The controller node
(``mavdob/link/node.py``) decodes the messages, asks the supervisor, and runs or rebuilds the
``ControllerCore`` as the answer says.  The numerics are ``mavdob/control/failsafe.py``.

Modes (``FailsafeParams``).  The state's age is the sample's time minus the time stamp of the
state it would fly on, on the sample clock (in real time that is the wall clock, so one rule
serves lockstep and real time).
  * age <= state_timeout_s (0.05 s): fresh, mode "normal" (the core runs);
  * state_timeout_s < age <= state_timeout_s + hold_s (0.2 s): mode "hold".  The last command
    computed on fresh data is sent again (at start-up: hover), and the core is frozen;
  * beyond that, or with no state at all for that long after the session's first sample: mode
    "failsafe".  The attitude is dead-reckoned from the last fresh one with the gyro, and the
    vertical speed from the last fresh one with the accelerometer (from level and at rest if
    there never was a state).  The command is level attitude (PD, 10 rad/s, critically damped,
    on the nominal inertia; yaw rate damped), and a descent at 0.5 m/s: a PI on the vertical
    speed (6 /s, 9 /s^2, so that the nominal mass's error is taken up), as a thrust bounded to
    0.5-1.2 nominal hover thrusts and divided by cos(roll) cos(pitch);
  * recovery: with a fresh state again the failsafe brakes the vehicle to a stop on the measured
    velocity (2 /s, tilting at most 0.2 rad, vertical speed target 0).  Once the state has been
    fresh, the speed below recover_speed_m_s (0.1 m/s) and the tilt below takeover_tilt_rad
    (0.05 rad; waited for at most recover_level_wait_s, 1 s, of slow flight, since a vehicle in a
    steady wind must tilt), for recover_s (0.05 s) on end, the
    core is rebuilt (fresh filters and observers, as at start-up) and flies again.  It starts with
    its set point where the vehicle is, and the set point then moves back to the scenario's at
    return_speed_m_s (0.05 m/s).  The core is never handed a large position or velocity error.
    With Table I's gains and the proposed observer (realistic scenario, in process), fresh cores
    diverged when started 0.5 m off in x and y, or 1 m low and 0.3 m to the side, or 0.2 m to the
    side while descending at 0.2 m/s.  Out of "hold" (fresh data back within the hold time) the
    core just resumes, with its state and set point from before the gap;
  * taking over: the first fresh state of a session (a controller started, or restarted mid-flight,
    while the vehicle flies) is flown by a fresh core at the scenario's set point only when it is
    within takeover_offset_m (0.1 m) of it and tilted no more than takeover_tilt_rad (0.05 rad)
    (or anywhere, when the reference is a path that starts where the vehicle is: a take-off), and
    no faster than takeover_speed_m_s (0.1 m/s).  Otherwise the session starts in the failsafe's
    brake-and-recapture path above, for the reason just given: a fresh core's observers start
    knowing no disturbance, and one handed a vehicle the old controller held tilted against it
    lost it (FailsafeParams.takeover_tilt_rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavdob.control.failsafe import DeadReckoning, FailsafeLaw, FailsafeParams, setpoint_toward
from mavdob.params import VehicleParams
from mavdob.signals import StateEstimate

# Modes of the answer to a sample (the node's record "mode")
MODE_NORMAL, MODE_HOLD, MODE_FAILSAFE, MODE_STARTUP = 0, 1, 2, 3
MODE_NAMES = {MODE_NORMAL: "normal", MODE_HOLD: "hold", MODE_FAILSAFE: "failsafe", MODE_STARTUP: "startup"}

# Transitions a Decision reports (None: the mode did not change, or changed without news)
HOLD = "hold"  # normal/startup -> hold: the state went stale
HOLD_OVER = "hold-over"  # hold -> normal: fresh again within the hold time, the core resumes
FAILSAFE = "failsafe"  # -> failsafe: the state is too old, or never came
RECAPTURE = "recapture"  # startup -> failsafe: the first fresh state is far from the set point or moving
RECOVERED = "recovered"  # failsafe -> normal: rebuild the core with its set point at Decision.setpoint_m


@dataclass
class Decision:
    """What answers one sample.

    mode: MODE_*.  event: one of the transitions above, or None.  detail: why, for a log line.
    omega_rad_s: the failsafe's rotor speeds (rad/s), in mode failsafe only.
    setpoint_m: on RECOVERED, the rebuilt core's set point (NWU, m): where the vehicle is.
    """

    mode: int
    event: str | None = None
    detail: str = ""
    omega_rad_s: np.ndarray | None = None
    setpoint_m: np.ndarray | None = None


# The decision of every sample the core flies without news: one object, never changed (step only
# fills omega_rad_s into failsafe decisions), not a new one per sample.
_STEADY_NORMAL = Decision(MODE_NORMAL)


def tilt_rad(state: StateEstimate) -> float:
    """The angle between the body's z axis and the vertical (rad): acos(cos phi cos theta), eq. (9)."""
    phi, theta = float(state.euler_rad[0]), float(state.euler_rad[1])
    return math.acos(min(max(math.cos(phi) * math.cos(theta), -1.0), 1.0))


class Supervisor:
    """The mode machine of the module docstring for one nominal vehicle and one set point."""

    def __init__(self, params: FailsafeParams, vehicle: VehicleParams, setpoint_m, yaw_setpoint_rad: float = 0.0,
                 path_from_vehicle: bool = False):
        self.params = params
        # The core's reference is a path that starts where the vehicle is ([reference] speed_m_s > 0,
        # control/reference.py): a first state far from the set point is a start, not a takeover.
        self.path_from_vehicle = path_from_vehicle
        self.vehicle = vehicle
        self.setpoint_m = np.array(setpoint_m, dtype=float)
        self.reckoning = DeadReckoning(params, vehicle.gravity_m_s2, yaw_setpoint_rad)
        self.law = FailsafeLaw(params, vehicle)
        # the ages that part the modes, in µs (params is frozen): compared at every sample
        self._fresh_us = params.state_timeout_s * 1e6
        self._stale_after_us = (params.state_timeout_s + params.hold_s) * 1e6
        self.reset()

    def reset(self) -> None:
        """A new session: no sample seen, no state, mode startup."""
        self.mode = MODE_STARTUP
        self.session_first_usec: int | None = None
        self.fresh_since_usec: int | None = None
        self.slow_since_usec: int | None = None  # failsafe, fresh state: slow since (the level wait's clock)
        self.core_has_flown = False  # whether this session has had a mode "normal" yet (see "taking over")
        self.reckoning.reset()
        self.law.reset()

    def sample_seen(self, t_usec: int) -> None:
        """Every new sample of the session, also those answered before the core exists: the wait
        for a first state counts from the first."""
        if self.session_first_usec is None:
            self.session_first_usec = t_usec

    def is_fresh(self, age_us: int | None) -> bool:
        return age_us is not None and age_us <= self._fresh_us

    def step(self, t_usec: int, omega_body_rad_s, specific_force_body_m_s2, state: StateEstimate | None,
             age_us: int | None) -> Decision:
        """The mode of sample t_usec, and the failsafe command when that is the answer.

        state: the latest state (None: none yet this session); age_us: its age at t_usec (µs)."""
        self.sample_seen(t_usec)
        fresh = self.is_fresh(age_us)
        fresh_state = state if fresh else None
        if fresh_state is not None:
            self.reckoning.update(t_usec, omega_body_rad_s, specific_force_body_m_s2,
                                  fresh_state.euler_rad, fresh_state.vel_world_m_s[2])
        else:
            self.reckoning.update(t_usec, omega_body_rad_s, specific_force_body_m_s2)
        decision = self._next_mode(t_usec, fresh, age_us, state)
        if decision.mode == MODE_FAILSAFE:
            if self.mode != MODE_FAILSAFE:
                self.law.reset()
            dr = self.reckoning
            decision.omega_rad_s = self.law.omega(dr.euler_rad, dr.vz_m_s, omega_body_rad_s, dr.dt_s,
                                                  None if fresh_state is None else fresh_state.vel_world_m_s)
        self.mode = decision.mode
        self.core_has_flown = self.core_has_flown or decision.mode == MODE_NORMAL
        return decision

    def returning_setpoint(self, setpoint_m, dt_us: int) -> np.ndarray:
        """The core's set point one period of dt_us later, on its way back to the scenario's."""
        return setpoint_toward(setpoint_m, self.setpoint_m, self.params.return_speed_m_s * dt_us * 1e-6)

    def takeover_ok(self, state: StateEstimate) -> bool:
        """Whether a fresh core at the set point may fly from this state (module docstring, "taking over")."""
        offset = float(np.linalg.norm(np.asarray(state.pos_world_m, dtype=float) - self.setpoint_m))
        speed = float(np.linalg.norm(state.vel_world_m_s))
        near = self.path_from_vehicle or (offset <= self.params.takeover_offset_m and self.level(state))
        return near and speed <= self.params.takeover_speed_m_s

    def level(self, state: StateEstimate) -> bool:
        """Whether the vehicle is within takeover_tilt_rad of level (taking over, and recovering)."""
        return tilt_rad(state) <= self.params.takeover_tilt_rad

    def _next_mode(self, t: int, fresh: bool, age_us: int | None, state: StateEstimate | None) -> Decision:
        fs, mode = self.params, self.mode
        stale_after_us = self._stale_after_us
        if fresh:
            if not self.core_has_flown and mode != MODE_FAILSAFE and not self.takeover_ok(state):
                offset = np.asarray(state.pos_world_m, dtype=float) - self.setpoint_m
                return Decision(MODE_FAILSAFE, RECAPTURE,
                                f"first state {float(np.linalg.norm(offset)):.2f} m from the set point, moving at "
                                f"{float(np.linalg.norm(state.vel_world_m_s)):.2f} m/s, tilted "
                                f"{math.degrees(tilt_rad(state)):.1f} deg")
            if mode == MODE_FAILSAFE:
                # hand back once the state has been fresh, and the vehicle slow and level, for recover_s on end;
                # level is waited for at most recover_level_wait_s of slow flight (a vehicle in a steady wind tilts)
                if float(np.linalg.norm(state.vel_world_m_s)) > fs.recover_speed_m_s:
                    self.fresh_since_usec = self.slow_since_usec = None
                    return Decision(MODE_FAILSAFE)
                if self.slow_since_usec is None:
                    self.slow_since_usec = t
                if not self.level(state) and t - self.slow_since_usec < fs.recover_level_wait_s * 1e6:
                    self.fresh_since_usec = None
                    return Decision(MODE_FAILSAFE)
                if self.fresh_since_usec is None:
                    self.fresh_since_usec = t
                if t - self.fresh_since_usec < fs.recover_s * 1e6:
                    return Decision(MODE_FAILSAFE)
                self.fresh_since_usec = self.slow_since_usec = None
                return Decision(MODE_NORMAL, RECOVERED,
                                f"fresh state and below {fs.recover_speed_m_s:g} m/s for {fs.recover_s:g} s",
                                setpoint_m=np.array(state.pos_world_m, dtype=float))
            return Decision(MODE_NORMAL, HOLD_OVER) if mode == MODE_HOLD else _STEADY_NORMAL
        self.fresh_since_usec = self.slow_since_usec = None
        if age_us is None:  # no state in this session yet
            waited_us = t - self.session_first_usec
            if waited_us <= stale_after_us and mode != MODE_FAILSAFE:
                return Decision(MODE_STARTUP)
            reason = f"no state {waited_us * 1e-6:.3f} s after the first sample"
        elif age_us <= stale_after_us:
            if mode in (MODE_FAILSAFE, MODE_HOLD):
                return Decision(mode)
            return Decision(MODE_HOLD, HOLD, f"state {age_us * 1e-3:.0f} ms old")
        else:
            reason = f"state {age_us * 1e-3:.0f} ms old"
        return Decision(MODE_FAILSAFE, FAILSAFE if mode != MODE_FAILSAFE else None, reason)
