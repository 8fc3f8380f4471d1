"""The controller process: ControllerCore behind a pymavlink connection.

Per HIL_SENSOR received the node sends EXACTLY ONE HIL_ACTUATOR_CONTROLS, echoing that sample's
``time_usec`` (what the simulator's lockstep waits for), with MAV_MODE_FLAG_SAFETY_ARMED in
``mode`` and the lockstep bit in ``flags``.  The Measurement for the core is built at one boundary,
``mavdob/link/codec.py`` (through ``mavdob/frames.py``): accelerometer and gyro from the HIL_SENSOR, attitude,
position and velocity from the latest ATTITUDE + LOCAL_POSITION_NED or HIL_STATE_QUATERNION.

Per sample, in order (the same as ``experiment.run_inprocess``: m = measure; cmd = core.update(m)):
  1. a HIL_SENSOR with a time_usec already answered is a repeat (the simulator re-sends a sample
     it has no answer to; a link may duplicate): it gets the same answer again and the core does
     not advance, so a repeat cannot change the flight.  One older than the newest sample but never
     seen (reordered) is answered with the last command, again without running the core;
  2. without a known period (no ``rate_hz``), the first sample is answered with the hover command
     and the period is taken from the time_usec step to the second sample;
  3. without a state yet (no ATTITUDE + LOCAL_POSITION_NED, no HIL_STATE_QUATERNION), the answer
     is the hover command, and the core does not advance (mode "startup");
  4. with a fresh state the core runs once and its rotor speeds are sent (mode "normal");
  5. with a stale state (see "Failsafe" below) the core does not run: the last command is held
     (mode "hold"), and then the failsafe command is sent (mode "failsafe").

Failsafe (``FailsafeParams``).  The state's age is the sample's time minus the time stamp of the
state message it would fly on (ATTITUDE's at millisecond resolution).  It is measured on the sample
clock, which in real time is the wall clock, so one rule serves lockstep and real time.
  * age <= state_timeout_s (0.05 s): fresh, mode "normal";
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
    fresh, and the speed below recover_speed_m_s (0.1 m/s), for recover_s (0.05 s) on end, the
    core is rebuilt (fresh filters and observers, as at start-up) and flies again.  It starts with
    its set point where the vehicle is, and the set point then moves back to the scenario's at
    return_speed_m_s (0.05 m/s).  The core is never handed a large position or velocity error.
    With Table I's gains and the proposed observer (realistic scenario, in process), fresh cores
    diverged when started 0.5 m off in x and y, or 1 m low and 0.3 m to the side, or 0.2 m to the
    side while descending at 0.2 m/s.  Out of "hold" (fresh data back within the hold time) the core just
    resumes, with its state and set point from before the gap.

Sessions.  When the guard says a message starts a new session of the simulator (it restarted:
its sensor time went back to its first second after a silence, see ``mavdob/link/guard.py``), the node
drops everything it holds from the old session.  It makes a fresh core, forgets the state, the
answers and the period (unless --rate gives it), and asks again for HIL_STATE_QUATERNION if it
was asked for.  It then flies the new session from its start.

Heartbeats: at 1 Hz of the samples' clock once samples arrive (so a lockstep run is reproducible),
and at 1 Hz of wall time while none arrive (speaking first on udpout:/tcp:, the way PX4 opens a
session with its simulator, and keeping the link alive while the simulator stalls).

Input.  Everything received goes through ``mavdob/link/connection.py``'s ``Receiver`` and the
controller's ``guard.InboundGuard`` (allow-list, signing, sanity and time checks) before
``handle`` sees it.  ``handle`` itself is the unguarded dispatcher that ``mavdob replay`` feeds
from a capture.  The transport helpers are shared with the simulator process
(``sim_bridge/bridge.py``): pymavlink does the framing, they only wait on its socket.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from mavdob.link import codec
from mavdob.config import Scenario
from mavdob.link.connection import LinkClosed, Receiver, peer_known
from mavdob.control.laws import euler_rates
from mavdob.control.core import ControllerCore
from mavdob.frames import rotation_zyx
from mavdob.link.guard import CONTROLLER, DEFAULT_CONTROLLER_ALLOW, AllowList, InboundGuard, StatusTicker
from mavdob.control.mixer import Mixer

CONTROLLER_SYSTEM_ID = 1
CONTROLLER_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the controller plays the autopilot's part
HEARTBEAT_PERIOD_US = 1_000_000
HEARTBEAT_PERIOD_S = 1.0
COMMAND_RETRY_S = 1.0
COMMAND_RETRIES = 5
STATE_SOURCES = ("auto", "attitude", "hil-state")
ANSWER_MEMORY = 256  # answers kept for repeated samples: far more than a link reorders
STATUS_EVERY_S = 5.0  # wall seconds between status lines on stderr (the CLI's --status-every)

# Modes of the answer to a sample (record "mode")
MODE_NORMAL, MODE_HOLD, MODE_FAILSAFE, MODE_STARTUP = 0, 1, 2, 3
MODE_NAMES = {MODE_NORMAL: "normal", MODE_HOLD: "hold", MODE_FAILSAFE: "failsafe", MODE_STARTUP: "startup"}


@dataclass(frozen=True)
class FailsafeParams:
    """The controller's stale-state behaviour (module docstring, "Failsafe").  Times in s of the
    sample clock; the failsafe command's gains in SI units."""

    state_timeout_s: float = 0.05  # a state older than this is stale (set it above the state's period)
    hold_s: float = 0.2  # then the last command is held this long before the failsafe
    recover_s: float = 0.05  # fresh state for this long ends the failsafe
    descent_rate_m_s: float = 0.5  # failsafe: descend at this vertical speed
    vertical_kp_1_s: float = 6.0  # failsafe vertical-speed PI: (m/s^2) per (m/s) of error...
    vertical_ki_1_s2: float = 9.0  # ...and per m of its integral (double pole at 3 rad/s), which takes up the mass error
    vertical_integral_max_m_s2: float = 3.0  # anti-windup bound on the integral term
    attitude_bandwidth_rad_s: float = 10.0  # failsafe: level-attitude PD, critically damped
    thrust_min_fraction: float = 0.5  # failsafe thrust bounds, in nominal hover thrusts
    thrust_max_fraction: float = 1.2
    max_dead_reckoning_step_s: float = 0.1  # a longer sample gap is integrated as this much
    return_speed_m_s: float = 0.05  # after a failsafe, the set point moves back from where the vehicle was at this speed
    brake_gain_1_s: float = 2.0  # failsafe with fresh state again: horizontal (m/s^2) per (m/s), to stop the drift...
    brake_tilt_max_rad: float = 0.2  # ...tilting at most this much
    recover_speed_m_s: float = 0.1  # ...and the core takes over once the speed is below this

    def __post_init__(self):
        for name in ("state_timeout_s", "recover_s", "attitude_bandwidth_rad_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FailsafeParams.{name} must be > 0")
        if not self.hold_s >= 0:
            raise ValueError("FailsafeParams.hold_s must be >= 0")


# --------------------------------------------------------------------------------------------
# The controller node


@dataclass
class ControllerCounters:
    """What the node did, for its --json summary."""

    samples: int = 0  # HIL_SENSOR received
    replies: int = 0  # HIL_ACTUATOR_CONTROLS sent (== samples, by construction)
    duplicates: int = 0  # repeated samples answered again with their own answer, core not run
    out_of_order: int = 0  # samples older than the newest one, answered with the last command
    core_updates: int = 0
    hover_replies_no_rate: int = 0
    hover_replies_no_state: int = 0
    saturated: int = 0
    rate_mismatches: int = 0  # time_usec steps that differ from the discretisation period
    ridden_through: int = 0  # lost samples the core was run through (ControllerCore.ride_through)
    propagated_state: int = 0  # samples whose older attitude or position was brought forward to the sample
    state_from_attitude: int = 0
    state_from_hil_state: int = 0
    state_age_max_us: int = 0  # oldest state message used (sample time - state time)
    stale_state: int = 0  # samples answered with a state message older than the sample (held or lost)
    hold_entries: int = 0  # normal -> hold (the state went stale)
    hold_samples: int = 0  # samples answered with the held command
    failsafe_entries: int = 0  # -> failsafe
    failsafe_samples: int = 0  # samples answered with the failsafe command
    recoveries: int = 0  # failsafe -> normal (core rebuilt)
    session_resets: int = 0  # new sessions of the simulator (it restarted): everything reset
    heartbeats_sent: int = 0
    sim_heartbeats: int = 0
    command_acks: dict = field(default_factory=dict)
    received: dict = field(default_factory=dict)


class ControllerNode:
    """ControllerCore on a pymavlink connection: HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out.

    scenario: the same scenario file as in-process runs (nominal vehicle, gains, observer spec, set point).
    observer: none | conventional | proposed | conventional-matched.
    rate_hz: if given, the filters are discretised for dt = round(1e6 / rate_hz) µs at start-up;
        if None, dt is the time_usec step between the first two samples.
    state_source: "attitude" (ATTITUDE + LOCAL_POSITION_NED), "hil-state" (HIL_STATE_QUATERNION),
        "auto" (HIL_STATE_QUATERNION once one has arrived, else ATTITUDE + LOCAL_POSITION_NED).
    request_hil_state_us: if not None, ask the simulator for HIL_STATE_QUATERNION with
        MAV_CMD_SET_MESSAGE_INTERVAL at this interval (µs; 0 = its default rate, every sample).
    home: the NWU origin for HIL_STATE_QUATERNION's lat/lon/alt, or "first": the first
        HIL_STATE_QUATERNION is taken to be at the scenario's initial position.
    guard: the InboundGuard ``run`` reads through (default: CONTROLLER profile, allow-list
        DEFAULT_CONTROLLER_ALLOW, signing as ``conn`` is set up).
    failsafe: FailsafeParams.  status_every_s: status line period in ``run`` (0: none).
    """

    def __init__(
        self,
        conn: Any,
        scenario: Scenario,
        observer: str,
        rate_hz: float | None = None,
        state_source: str = "auto",
        request_hil_state_us: int | None = None,
        home: codec.GeoPoint | str = codec.DEFAULT_HOME,
        log: Callable[[str], None] | None = None,
        guard: InboundGuard | None = None,
        failsafe: FailsafeParams = FailsafeParams(),
        status_every_s: float = 0.0,
    ):
        if state_source not in STATE_SOURCES:
            raise ValueError(f"state_source must be one of {STATE_SOURCES}, got {state_source!r}")
        self.conn = conn
        self.scenario = scenario
        self.observer = observer
        self.vehicle = scenario.nominal_vehicle()
        self.state_source = state_source
        if state_source == "hil-state" and request_hil_state_us is None:
            request_hil_state_us = 0  # flying on HIL_STATE_QUATERNION means asking for it
        self.request_hil_state_us = request_hil_state_us
        self.home = home
        self.log = log or (lambda text: print(f"mavdob controller: {text}", file=sys.stderr))
        # Hover: every rotor at the nominal vehicle's hover speed, the answer when the core cannot run.
        self.hover_omega = np.full(4, self.vehicle.hover_omega_rad_s())
        self.rate_hz = rate_hz
        self.dt_us: int | None = None
        self.core: ControllerCore | None = None
        if rate_hz is not None:
            self._make_core(int(round(1e6 / rate_hz)))
        self.counters = ControllerCounters()
        self.guard = guard if guard is not None else InboundGuard.for_connection(
            CONTROLLER, conn, AllowList.parse(DEFAULT_CONTROLLER_ALLOW), log=self.log)
        self.failsafe = failsafe
        self.failsafe_mixer = Mixer(self.vehicle)
        self.status_every_s = status_every_s
        self.start_wall: float | None = None
        # Failsafe state
        self.mode = MODE_STARTUP
        self.session_first_usec: int | None = None
        self.fresh_since_usec: int | None = None
        self.last_normal_omega = self.hover_omega.copy()
        self.last_normal: tuple[int, Any] | None = None  # (time_usec, Measurement) the core last flew
        self.dr_euler: np.ndarray | None = None  # dead-reckoned attitude (NWU, rad)
        self.dr_vz = 0.0  # dead-reckoned vertical speed (NWU up, m/s)
        self.dr_t_usec: int | None = None
        self.dr_dt_s = 0.0
        self.fs_integral = 0.0  # failsafe vertical-speed PI: its integral term (m/s^2)
        self._state_age_us = 0
        self.stop_requested = False
        self.exit_reason = ""
        # Link state
        self.sim_address: tuple[int, int] | None = None
        self.last_attitude = None
        self.last_position = None
        self.last_hil_state = None
        self._hil_state_cache: tuple[Any, codec.StateSample] | None = None
        self.last_sample_usec: int | None = None
        self.first_sample_usec: int | None = None
        self.last_omega = self.hover_omega.copy()
        self.answers: dict[int, np.ndarray] = {}  # time_usec -> rotor speeds sent, the latest ANSWER_MEMORY
        self.next_heartbeat_usec: int | None = None
        self.last_heartbeat_wall = -math.inf
        self.last_sample_wall = -math.inf
        self.last_rx_wall: float | None = None
        self.request_sent = 0
        self.request_last_wall = -math.inf
        self.request_acked = False
        # Record: one row per distinct sample answered
        self.rows: dict[str, list] = {k: [] for k in ("t_usec", "euler_d_nwu", "f_hat", "tau_hat", "omega_cmd", "core_updated", "saturated", "mode", "session")}

    # -- set-up --------------------------------------------------------------------------------
    def _make_core(self, dt_us: int) -> None:
        self.dt_us = dt_us
        self.core = ControllerCore.from_scenario(self.scenario, self.observer, dt_s=dt_us * 1e-6)

    # -- sending -------------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        d = codec.DIALECT
        self.conn.mav.heartbeat_send(
            d.MAV_TYPE_QUADROTOR,
            d.MAV_AUTOPILOT_GENERIC,
            d.MAV_MODE_FLAG_SAFETY_ARMED | d.MAV_MODE_FLAG_HIL_ENABLED,
            0,
            d.MAV_STATE_ACTIVE,
        )
        self.counters.heartbeats_sent += 1
        self.last_heartbeat_wall = time.monotonic()

    def _send_hil_state_request(self) -> None:
        d = codec.DIALECT
        target = self.sim_address or (0, 0)
        self.conn.mav.command_long_send(
            target[0], target[1], d.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(d.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), float(self.request_hil_state_us), 0, 0, 0, 0, 0,
        )
        self.request_sent += 1
        self.request_last_wall = time.monotonic()

    def _housekeeping(self, now: float) -> None:
        """Wall-clock duties: heartbeats while no samples flow, the HIL_STATE_QUATERNION request."""
        if not peer_known(self.conn):
            return
        if now - self.last_sample_wall > HEARTBEAT_PERIOD_S and now - self.last_heartbeat_wall >= HEARTBEAT_PERIOD_S:
            self._send_heartbeat()
        # Retries only: the first request goes out just before the first answer (on_hil_sensor).
        if (
            self.request_hil_state_us is not None
            and not self.request_acked
            and 0 < self.request_sent < COMMAND_RETRIES
            and now - self.request_last_wall >= COMMAND_RETRY_S
        ):
            self._send_hil_state_request()

    # -- receiving -----------------------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        """Dispatch one received message."""
        kind = msg.get_type()
        c = self.counters
        c.received[kind] = c.received.get(kind, 0) + 1
        self.last_rx_wall = time.monotonic()
        if kind == "HIL_SENSOR":
            self.on_hil_sensor(msg)
        elif kind == "ATTITUDE":
            self.last_attitude = msg
        elif kind == "LOCAL_POSITION_NED":
            self.last_position = msg
        elif kind == "HIL_STATE_QUATERNION":
            self.last_hil_state = msg
        elif kind == "HEARTBEAT":
            c.sim_heartbeats += 1
            if self.sim_address is None:
                self.sim_address = (msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "COMMAND_ACK":
            c.command_acks[str(msg.command)] = int(msg.result)
            if msg.command == codec.DIALECT.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.request_acked = True
                if msg.result != codec.DIALECT.MAV_RESULT_ACCEPTED:
                    self.log(f"the simulator refused the HIL_STATE_QUATERNION request (MAV_RESULT {msg.result})")

    def _propagated(self, state: codec.StateSample, imu: codec.ImuSample, t: int) -> codec.StateSample:
        """The state brought forward to the sample time t when its messages are older (one was
        lost, or a stream runs slower than HIL_SENSOR): the attitude through eq. (11) with this
        sample's gyro, the position with its own velocity.  Ages at the resolution of the
        messages (milliseconds for ATTITUDE and LOCAL_POSITION_NED)."""
        cache = self._hil_state_cache
        if cache is not None and state is cache[1]:  # from HIL_STATE_QUATERNION: one time stamp
            age_att = age_pos = (t - state.time_usec) * 1e-6
        else:
            t_ms = t // 1000
            age_att = (t_ms - int(self.last_attitude.time_boot_ms)) * 1e-3
            age_pos = (t_ms - int(self.last_position.time_boot_ms)) * 1e-3
        if age_att <= 0.0 and age_pos <= 0.0:
            return state
        self.counters.propagated_state += 1
        euler, pos = state.euler_nwu_rad, state.pos_nwu_m
        if age_att > 0.0:
            euler = euler + euler_rates(euler, imu.omega_flu_rad_s) * age_att
        if age_pos > 0.0:
            pos = pos + state.vel_nwu_m_s * age_pos
        return dataclasses.replace(state, euler_nwu_rad=euler, pos_nwu_m=pos)

    def _ride_through_gap(self, t: int, m) -> None:
        """Samples lost since the last one the core flew (a gap of whole periods, shorter than the
        hold time): run the core through them first, see ControllerCore.ride_through."""
        if self.last_normal is None or self.dt_us is None:
            return
        t_prev, m_prev = self.last_normal
        periods, rest = divmod(t - t_prev, self.dt_us)
        lost = periods - 1
        if rest == 0 and 0 < lost and lost * self.dt_us <= self.failsafe.hold_s * 1e6:
            self.core.ride_through(m_prev, m, lost)
            self.counters.ridden_through += lost

    def _state(self, sample_usec: int) -> codec.StateSample | None:
        """The latest state in the paper's frames, from the source chosen (see the class docstring)."""
        use_hil = self.state_source == "hil-state" or (self.state_source == "auto" and self.last_hil_state is not None)
        c = self.counters
        if use_hil:
            msg = self.last_hil_state
            if msg is None:
                return None
            if self._hil_state_cache is None or self._hil_state_cache[0] is not msg:
                if self.home == "first":
                    self.home = codec.home_from_hil_state(msg, self.scenario.reference.initial_position_m)
                    self.log(f"home from the first HIL_STATE_QUATERNION: {self.home}")
                self._hil_state_cache = (msg, codec.decode_hil_state_quaternion(msg, self.home))
            state = self._hil_state_cache[1]
            c.state_from_hil_state += 1
            self._count_age(sample_usec - state.time_usec)
            return state
        if self.last_attitude is None or self.last_position is None:
            return None
        state = codec.state_from_attitude_position(self.last_attitude, self.last_position)
        c.state_from_attitude += 1
        # ATTITUDE carries milliseconds: compare at that resolution
        self._count_age((sample_usec // 1000) * 1000 - state.time_usec)
        return state

    def _count_age(self, age_us: int) -> None:
        # A state older than its sample is held (a slower state stream) or was lost on the way:
        # either way the core flies on it, and it is not recovered (only HIL_SENSOR is re-sent).
        c = self.counters
        self._state_age_us = age_us  # the age the failsafe reads (ATTITUDE's at millisecond resolution)
        c.state_age_max_us = max(c.state_age_max_us, age_us)
        c.stale_state += int(age_us > 0)

    def on_hil_sensor(self, msg: Any) -> None:
        """One sample in, exactly one HIL_ACTUATOR_CONTROLS out."""
        c = self.counters
        c.samples += 1
        self.last_sample_wall = time.monotonic()
        t = int(msg.time_usec)
        if self.request_hil_state_us is not None and self.request_sent == 0:
            # Sent ahead of the first answer, on the same socket: the simulator reads it before the
            # answer that lets it step, so HIL_STATE_QUATERNION starts at the second sample, every run.
            self._send_hil_state_request()
        if t in self.answers:
            # a repeated sample (re-sent, or duplicated on the way): the same answer again
            c.duplicates += 1
            self._reply(t, self.answers[t])
            return
        if self.last_sample_usec is not None and t < self.last_sample_usec:
            # older than the newest sample and never seen (reordered on the way): answered, so that
            # every HIL_SENSOR gets its one reply, but the core does not go back in time.  (The
            # guard drops such samples as time_backwards; a replayed capture may still hold them.)
            c.out_of_order += 1
            self._reply(t, self.last_omega)
            return
        previous = self.last_sample_usec
        self.last_sample_usec = t
        if self.first_sample_usec is None:
            self.first_sample_usec = t
        if self.session_first_usec is None:
            self.session_first_usec = t

        if self.core is None and previous is not None and t > previous:
            self._make_core(t - previous)
            self.log(f"period {self.dt_us} µs from the first two samples ({1e6 / self.dt_us:g} Hz)")
        elif self.core is not None and previous is not None and t > previous and t - previous != self.dt_us:
            if c.rate_mismatches == 0:
                self.log(f"sample step {t - previous} µs differs from the filters' period {self.dt_us} µs")
            c.rate_mismatches += 1

        omega, updated, saturated = self.hover_omega, False, False
        telemetry = None
        if self.core is None:
            c.hover_replies_no_rate += 1
            mode = MODE_STARTUP
        else:
            state = self._state(t)
            imu = codec.decode_hil_sensor(msg)
            age_us = None if state is None else self._state_age_us
            fresh = age_us is not None and age_us <= self.failsafe.state_timeout_s * 1e6
            self._dead_reckon(t, imu, state if fresh else None)
            mode = self._next_mode(t, fresh, age_us, state)
            if mode == MODE_NORMAL:
                self._return_setpoint(t)
                m = codec.measurement_from(imu, self._propagated(state, imu, t))
                self._ride_through_gap(t, m)
                cmd = self.core.update(m)
                self.last_normal = (t, m)
                omega, updated, saturated = cmd.omega_rad_s, True, bool(cmd.saturated)
                telemetry = self.core.telemetry
                c.core_updates += 1
                c.saturated += int(saturated)
                self.last_normal_omega = np.array(omega, dtype=float)
            elif mode == MODE_STARTUP:
                c.hover_replies_no_state += 1
            elif mode == MODE_HOLD:
                self.last_normal = None  # a hold is not ridden through: the core stays frozen
                omega = self.last_normal_omega
                c.hold_samples += 1
            else:
                if self.mode != MODE_FAILSAFE:
                    self.fs_integral = 0.0
                omega = self._failsafe_omega(imu, state if fresh else None)
                c.failsafe_samples += 1
        self.mode = mode

        if self.next_heartbeat_usec is None or t >= self.next_heartbeat_usec:
            self._send_heartbeat()
            self.next_heartbeat_usec = t + HEARTBEAT_PERIOD_US
        self.last_omega = np.array(omega, dtype=float)
        self.answers[t] = self.last_omega
        if len(self.answers) > ANSWER_MEMORY:
            del self.answers[next(iter(self.answers))]  # dicts keep insertion order: the oldest
        self._reply(t, self.last_omega)
        self._record(t, telemetry, self.last_omega, updated, saturated, mode)

    # -- failsafe --------------------------------------------------------------------------------
    def _next_mode(self, t: int, fresh: bool, age_us: int | None, state: codec.StateSample | None) -> int:
        """The mode of this sample (module docstring, "Failsafe"), counting and logging transitions."""
        fs, c, mode = self.failsafe, self.counters, self.mode
        if fresh:
            if mode == MODE_FAILSAFE:
                # hand back once the state has been fresh, and the vehicle slow, for recover_s on end
                if float(np.linalg.norm(state.vel_nwu_m_s)) > fs.recover_speed_m_s:
                    self.fresh_since_usec = None
                    return MODE_FAILSAFE
                if self.fresh_since_usec is None:
                    self.fresh_since_usec = t
                if t - self.fresh_since_usec < fs.recover_s * 1e6:
                    return MODE_FAILSAFE
                self.fresh_since_usec = None
                self._make_core(self.dt_us)
                # Re-capture: the fresh core starts with its set point where the vehicle is, and the
                # set point then returns to the scenario's at return_speed_m_s (see _return_setpoint).
                self.core.setpoint_m = np.array(state.pos_nwu_m, dtype=float)
                c.recoveries += 1
                self.log(f"fresh state and below {fs.recover_speed_m_s:g} m/s for {fs.recover_s:g} s at t = {t * 1e-6:.3f} s: "
                         f"failsafe over, a fresh core "
                         f"holds {np.round(self.core.setpoint_m, 3).tolist()} m and returns to the set point at "
                         f"{fs.return_speed_m_s:g} m/s")
                return MODE_NORMAL
            if mode == MODE_HOLD:
                self.log(f"fresh state again at t = {t * 1e-6:.3f} s: hold over")
            return MODE_NORMAL
        self.fresh_since_usec = None
        if age_us is None:  # no state in this session yet
            waited_us = t - (self.session_first_usec if self.session_first_usec is not None else t)
            if waited_us <= (fs.state_timeout_s + fs.hold_s) * 1e6 and mode != MODE_FAILSAFE:
                return MODE_STARTUP
            reason = f"no state {waited_us * 1e-6:.3f} s after the first sample"
        elif age_us <= (fs.state_timeout_s + fs.hold_s) * 1e6:
            if mode == MODE_FAILSAFE:
                return MODE_FAILSAFE
            if mode != MODE_HOLD:
                c.hold_entries += 1
                if c.hold_entries <= 10:
                    self.log(f"state {age_us * 1e-3:.0f} ms old at t = {t * 1e-6:.3f} s: holding the last command "
                             f"(failsafe after {(fs.state_timeout_s + fs.hold_s) * 1e3:.0f} ms)")
            return MODE_HOLD
        else:
            reason = f"state {age_us * 1e-3:.0f} ms old"
        if mode != MODE_FAILSAFE:
            c.failsafe_entries += 1
            if c.failsafe_entries <= 10:
                self.log(f"failsafe at t = {t * 1e-6:.3f} s ({reason}): level attitude, descending at "
                         f"{fs.descent_rate_m_s:g} m/s on the IMU alone")
        return MODE_FAILSAFE

    def _return_setpoint(self, t: int) -> None:
        """After a failsafe: move the core's set point back to the scenario's, return_speed_m_s at most."""
        target = np.asarray(self.scenario.reference.setpoint_m, dtype=float)
        sp = self.core.setpoint_m
        gap = target - sp
        dist = float(np.linalg.norm(gap))
        if dist == 0.0:
            return
        step = self.failsafe.return_speed_m_s * self.dt_us * 1e-6
        self.core.setpoint_m = target.copy() if dist <= step else sp + gap * (step / dist)

    def _dead_reckon(self, t: int, imu: codec.ImuSample, fresh_state: codec.StateSample | None) -> None:
        """Attitude from the gyro and vertical speed from the accelerometer, from the last fresh state."""
        dt = 0.0 if self.dr_t_usec is None else min(max((t - self.dr_t_usec) * 1e-6, 0.0), self.failsafe.max_dead_reckoning_step_s)
        self.dr_t_usec = t
        self.dr_dt_s = dt  # the failsafe's integrator step
        if fresh_state is not None:
            self.dr_euler = np.array(fresh_state.euler_nwu_rad, dtype=float)
            self.dr_vz = float(fresh_state.vel_nwu_m_s[2])
            return
        if self.dr_euler is None:
            # never had a state: start level, at rest (the simulator starts at rest, level)
            self.dr_euler = np.array([0.0, 0.0, self.scenario.controller.yaw_setpoint_rad])
            self.dr_vz = 0.0
            return
        phi, theta, _ = self.dr_euler
        p, q, r = (float(v) for v in imu.omega_flu_rad_s)
        ct = math.cos(theta)
        ct = math.copysign(max(abs(ct), 0.1), ct)  # keep away from the Euler singularity
        sf, cf, tt = math.sin(phi), math.cos(phi), math.sin(theta) / ct
        self.dr_euler = self.dr_euler + dt * np.array([p + (sf * q + cf * r) * tt, cf * q - sf * r, (sf * q + cf * r) / ct])
        accel_up = float((rotation_zyx(*self.dr_euler) @ np.asarray(imu.specific_force_flu_m_s2, dtype=float))[2])
        self.dr_vz += dt * (accel_up - self.vehicle.gravity_m_s2)

    def _failsafe_omega(self, imu: codec.ImuSample, fresh_state: codec.StateSample | None) -> np.ndarray:
        """The failsafe command (FailsafeParams): the rotor speeds, through the nominal vehicle's mixer.

        Without a fresh state: level attitude, descending at descent_rate_m_s, on the dead-reckoned
        attitude and vertical speed.  With a fresh state again (waiting to hand back to the core):
        brake to a stop on the measured velocity, tilting at most brake_tilt_max_rad."""
        fs, v = self.failsafe, self.vehicle
        phi, theta, psi = self.dr_euler
        p, q, r = (float(x) for x in imu.omega_flu_rad_s)
        g = v.gravity_m_s2
        phi_d = theta_d = 0.0
        vz_target = -fs.descent_rate_m_s
        if fresh_state is not None:
            vz_target = 0.0
            vx, vy = (float(x) for x in fresh_state.vel_nwu_m_s[:2])
            ax, ay = -fs.brake_gain_1_s * vx, -fs.brake_gain_1_s * vy
            # small-angle inverse of the thrust direction R e3 (frames.rotation_zyx) for yaw psi:
            # a_x = g (c theta + s phi), a_y = g (s theta - c phi)
            c, s_ = math.cos(psi), math.sin(psi)
            lim = fs.brake_tilt_max_rad
            theta_d = min(max((c * ax + s_ * ay) / g, -lim), lim)
            phi_d = min(max((s_ * ax - c * ay) / g, -lim), lim)
        wn = fs.attitude_bandwidth_rad_s
        kp, kd = wn * wn, 2.0 * wn
        ixx, iyy, izz = v.inertia_kg_m2
        torques = (ixx * (kp * (phi_d - phi) - kd * p), iyy * (kp * (theta_d - theta) - kd * q), izz * (-kd * r))
        error = vz_target - self.dr_vz
        bound = fs.vertical_integral_max_m_s2
        self.fs_integral = min(max(self.fs_integral + fs.vertical_ki_1_s2 * error * self.dr_dt_s, -bound), bound)
        accel = g + fs.vertical_kp_1_s * error + self.fs_integral
        tilt = max(math.cos(phi) * math.cos(theta), 0.5)
        hover_thrust = v.mass_kg * g
        u1 = min(max(v.mass_kg * accel / tilt, fs.thrust_min_fraction * hover_thrust), fs.thrust_max_fraction * hover_thrust)
        return self.failsafe_mixer.mix(np.array([u1, *torques])).omega_rad_s

    # -- sessions ----------------------------------------------------------------------------------
    def deliver(self, msg: Any) -> None:
        """An accepted message (``run`` reads through the guard): a new session resets first."""
        if self.guard.is_session_start(msg):
            self.new_session()
        self.handle(msg)

    def new_session(self) -> None:
        """The simulator restarted: forget the old session (module docstring, "Sessions")."""
        c = self.counters
        c.session_resets += 1
        self.log(f"new simulator session (#{c.session_resets + 1}): fresh core, state and answers")
        self.core, self.dt_us = None, None
        if self.rate_hz is not None:
            self._make_core(int(round(1e6 / self.rate_hz)))
        self.last_attitude = self.last_position = self.last_hil_state = None
        self._hil_state_cache = None
        self.last_sample_usec = None
        self.session_first_usec = None
        self.answers.clear()
        self.last_omega = self.hover_omega.copy()
        self.last_normal_omega = self.hover_omega.copy()
        self.last_normal = None
        self.mode = MODE_STARTUP
        self.fresh_since_usec = None
        self.dr_euler, self.dr_vz, self.dr_t_usec = None, 0.0, None
        self.next_heartbeat_usec = None
        if self.request_hil_state_us is not None:
            self.request_sent, self.request_acked = 0, False

    def _reply(self, t_usec: int, omega: np.ndarray) -> None:
        self.conn.mav.send(codec.encode_actuator_controls(t_usec, omega, self.vehicle, armed=True, lockstep=True))
        self.counters.replies += 1

    def _record(self, t_usec: int, telemetry, omega: np.ndarray, updated: bool, saturated: bool, mode: int) -> None:
        r = self.rows
        r["t_usec"].append(t_usec)
        r["mode"].append(mode)
        r["session"].append(self.counters.session_resets)
        if telemetry is None:
            # The hover answer: level attitude wanted, no estimate yet.
            r["euler_d_nwu"].append(np.array([0.0, 0.0, self.scenario.controller.yaw_setpoint_rad]))
            r["f_hat"].append(np.zeros(3))
            r["tau_hat"].append(np.zeros(3))
        else:
            r["euler_d_nwu"].append(np.array(telemetry.euler_d_rad, dtype=float))
            r["f_hat"].append(np.array(telemetry.f_hat_m_s2, dtype=float))
            r["tau_hat"].append(np.array(telemetry.tau_hat_rad_s2, dtype=float))
        r["omega_cmd"].append(omega.copy())
        r["core_updated"].append(updated)
        r["saturated"].append(saturated)

    # -- the loop ------------------------------------------------------------------------------
    def run(self, max_runtime_s: float | None = None, link_timeout_s: float = 5.0) -> str:
        """Serve samples until stopped; returns why it stopped.

        Stops on ``stop_requested`` (set by the CLI's SIGTERM/SIGINT handler), after
        ``max_runtime_s`` of wall time, or when nothing has been accepted from the simulator for
        ``link_timeout_s`` after it was first heard (its HEARTBEATs come at 1 Hz of *sim* time, so
        its samples count as signs of life too: a lockstep simulator slower than real time would
        otherwise look dead).  Garbage, or messages from anyone else, do not count.
        """
        start = time.monotonic()
        self.start_wall = start
        receiver = Receiver(self.conn, self.guard)
        ticker = StatusTicker(self.status_every_s, self.log, self.status_line)
        while True:
            now = time.monotonic()
            if self.stop_requested:
                self.exit_reason = "signal"
                break
            if max_runtime_s is not None and now - start >= max_runtime_s:
                self.exit_reason = "max-runtime"
                break
            if self.last_rx_wall is not None and now - self.last_rx_wall >= link_timeout_s:
                self.exit_reason = "link-timeout"
                break
            self.guard.tick(now)
            ticker.maybe(now)
            self._housekeeping(now)
            try:
                for msg in receiver.poll(0.1):
                    self.deliver(msg)
            except LinkClosed as exc:
                self.log(str(exc))
                self.exit_reason = "link-closed"
                break
        return self.exit_reason

    def status_line(self) -> str:
        c = self.counters
        up = 0.0 if self.start_wall is None else time.monotonic() - self.start_wall
        return (f"status: {up:.0f} s, {c.samples} samples ({c.core_updates} core, {c.hold_samples} hold, "
                f"{c.failsafe_samples} failsafe), mode {MODE_NAMES[self.mode]}; {self.guard.status_text()}")

    # -- outputs -------------------------------------------------------------------------------
    def summary(self) -> dict:
        c = self.counters
        return {
            "observer": self.observer,
            "scenario": self.scenario.name,
            "state_source": self.state_source,
            "dt_us": self.dt_us,
            "rate_hz": None if self.dt_us is None else 1e6 / self.dt_us,
            "exit_reason": self.exit_reason,
            "first_sample_usec": self.first_sample_usec,
            "last_sample_usec": self.last_sample_usec,
            "hil_state_requested": self.request_hil_state_us is not None,
            "hil_state_request_acked": self.request_acked,
            "home": self.home if isinstance(self.home, str) else dataclasses.asdict(self.home),
            "counters": {k: v for k, v in vars(c).items()},
            "failsafe": {
                "entries": c.failsafe_entries,
                "samples": c.failsafe_samples,
                "hold_entries": c.hold_entries,
                "hold_samples": c.hold_samples,
                "recoveries": c.recoveries,
                "mode": MODE_NAMES[self.mode],
                "params": dataclasses.asdict(self.failsafe),
            },
            "link": self.guard.summary(),
        }

    def record_arrays(self) -> dict[str, np.ndarray]:
        """Per distinct sample answered: t_usec (int64), euler_d_nwu (N,3) rad, f_hat (N,3) m/s^2,
        tau_hat (N,3) rad/s^2, omega_cmd (N,4) rad/s, core_updated, saturated (bool), mode (int8:
        MODE_NORMAL 0, MODE_HOLD 1, MODE_FAILSAFE 2, MODE_STARTUP 3), session (int16: 0, then +1
        per simulator restart)."""
        r = self.rows
        n = len(r["t_usec"])
        return {
            "t_usec": np.array(r["t_usec"], dtype=np.int64),
            "euler_d_nwu": np.array(r["euler_d_nwu"], dtype=float).reshape(n, 3),
            "f_hat": np.array(r["f_hat"], dtype=float).reshape(n, 3),
            "tau_hat": np.array(r["tau_hat"], dtype=float).reshape(n, 3),
            "omega_cmd": np.array(r["omega_cmd"], dtype=float).reshape(n, 4),
            "core_updated": np.array(r["core_updated"], dtype=bool),
            "saturated": np.array(r["saturated"], dtype=bool),
            "mode": np.array(r["mode"], dtype=np.int8),
            "session": np.array(r["session"], dtype=np.int16),
            "dt_us": np.array(-1 if self.dt_us is None else self.dt_us, dtype=np.int64),
        }
