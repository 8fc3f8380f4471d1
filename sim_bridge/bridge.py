"""The simulator process: Simulator behind a pymavlink connection, the way PX4's simulators talk.

Per sample k (time_usec = TIME_ORIGIN_USEC + k * dt_us, dt_us = round(1e6 / rate) exactly):

  1. m = sim.measure()                       (once per sample: the noise stream is the in-process one)
  2. send, in this order: HEARTBEAT (1 Hz of sim time), HIL_GPS (10 Hz), HIL_STATE_QUATERNION
     (only once requested), ATTITUDE and LOCAL_POSITION_NED (at their rates; not in the px4
     profile), and HIL_SENSOR last: it is the controller's trigger.  All in ONE UDP datagram
     (``connection.send_frames``; ``--one-frame-per-datagram``: one each).  After the send,
     while the controller works (``_after_send``): the counters, the record rows of the last step
     and of this sample, the noise of the next sample (``Simulator.draw_noise``), the message
     hooks: the --tlog record of what was received (``Receiver.defer_posts``).  On
     the way from an answer to the next send there is only what the next sample depends on:
     the guard's checks and decode of the answer, the step, the sensors and the messages;
  3. lockstep: wait for the HIL_ACTUATOR_CONTROLS whose time_usec equals this HIL_SENSOR's; other
     answers are counted as stale and ignored.  realtime: wait for the wall clock, applying the
     newest answer received; a sample whose answer has not arrived when its period ends is
     counted in late_answers (later than one period, or never: the degradation a missed-deadline
     count does not show);
  4. sim.step(omega) for one control period.

This is ``experiment.run_inprocess`` with MAVLink in the middle: m = sim.measure(); cmd =
core.update(m); sim.step(cmd.omega_rad_s).  The only differences are the wire's: float32 fields,
and the integer units of HIL_STATE_QUATERNION / HIL_GPS.

Time.  time_usec = 1 + k * dt_us: never 0, because 0 means "no time stamp" in MAVLink and PX4
(which checks ``timestamp > 0``); the sample is taken at k * dt_us, 1 µs earlier.  The sim clock is
``Simulator.t_s = k * dt``, with the scenario's rate set to 1e6 / dt_us so that both agree.

Start-up.  A udpin:/tcpin: end cannot send before its peer is known, so the bridge first waits
(up to ``start_timeout_s``) for the controller's first packet or connection.  Then it sends sample
0 and, until the first answer, re-sends it every ``reply_timeout_s``, still within
``start_timeout_s`` in all; without any answer by then it gives up (StartTimeout, exit code 3).
After the first answer a lockstep wait longer than ``reply_timeout_s`` is reported, counted as a
timeout, and the last command is held for that step; within that wait the sample is re-sent every
``resend_interval_s``.  A lost HIL_SENSOR or answer then costs a re-send, not a change of the
flight (the controller answers a repeated time_usec with the answer it gave); a lost ATTITUDE,
LOCAL_POSITION_NED or HIL_STATE_QUATERNION is not recovered: the controller flies that sample on
the state it has (its ``stale_state`` counter).  The realtime clock starts after that same handshake.

What the messages carry.  HIL_SENSOR's accelerometer and gyro, ATTITUDE, LOCAL_POSITION_NED,
HIL_STATE_QUATERNION and HIL_GPS carry the sensor model's Measurement (with its noise), so that the
controller sees the same data whichever state source it reads.  (PX4's simulators send the noise-free
truth in HIL_STATE_QUATERNION, for logging; ours is what the controller flies on, and the truth is
in --record.)  The magnetometer, barometer, temperature and airspeed fields are noise-free
functions of the true state (sensors.py has no noise model for them).

Rotors.  controls[0..3] are rotors 1..4 in the airframe's order (airframe.py), c = omega / omega_max
(codec.omega_to_control).  A command without MAV_MODE_FLAG_SAFETY_ARMED stops the rotors: omega = 0.

Input (``incoming.py``).  Everything received goes through ``mavdob/link/connection.py``'s
``Receiver`` and the simulator's ``mavdob.link.guard.InboundGuard``.  Only the allow-listed
controller (default 1:1) may command the rotors.  HIL_ACTUATOR_CONTROLS must answer a sample that
was sent (else unexpected_reply) and carry finite controls in [-1, 1].  COMMAND_LONG is honoured
only for MAV_CMD_SET_MESSAGE_INTERVAL of the streams above.  Other commands are refused, counted
and answered MAV_RESULT_DENIED.  Every other message type is dropped and counted.  The counters
and the --json summary are in ``report.py``.

No answer (``hold_time_s``, default 0.2 s of sim time).  The command applied is the newest answer.
Once the current sample is more than hold_time_s newer than the sample that answer was for, the
rotors idle instead: omega = max(omega_min, 0), armed, the speed an ESC holds at zero throttle
(counted as idle_steps, logged once per episode).  The next answer ends it.  In real time this is
a wall-clock bound, since the sim clock is the wall clock.  In lockstep each sample first waits
up to reply_timeout_s for its answer (re-sent every resend_interval_s), then steps on with the
held command.  So while the controller is silent the flight advances one step per
reply_timeout_s, and the rotors idle after hold_time_s / dt such steps.  After
``controller_timeout_s`` (default 30 s, wall clock) with nothing accepted from the controller, the
run ends: status "controller lost", exit code 5.  The controller's HEARTBEATs and answers are its
signs of life.  The guard reports "peer lost" after 2 s without them and "peer back" when they
return.  A restarted controller answers the re-sent current sample and the flight goes on.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from mavdob.link import codec
from mavdob.config import Scenario
from mavdob.link.connection import LinkClosed, Receiver, peer_known, send_frames
from mavdob.link.guard import DEFAULT_SIMULATOR_ALLOW, SIMULATOR, AllowList, InboundGuard, StatusTicker

from .flight_record import FlightRecord
from .incoming import Incoming
from .outgoing import MSG_HIL_STATE_QUATERNION, TIME_ORIGIN_USEC, make_streams, preload_kernels, sample_messages  # noqa: F401 (the id: tests)
from .report import BridgeCounters, status_line, summary  # noqa: F401 (BridgeCounters: part of this module's interface)
from .simulator import Simulator

SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = 200  # the component id PX4's Gazebo bridge sends its HIL messages from
CLOCKS = ("lockstep", "realtime")
PROFILES = ("default", "px4")
DIVERGED_POSITION_M = 100.0  # as experiment.DIVERGED_POSITION_M: the vehicle has left hover for good
DIVERGED_ANGLE_RAD = math.pi / 2

D = codec.DIALECT


class StartTimeout(RuntimeError):
    """No controller answered within the start timeout."""


class ControllerLost(RuntimeError):
    """Nothing accepted from the controller for controller_timeout_s after the first answer."""


@dataclass(frozen=True)
class BridgeOptions:
    """How the bridge runs (the CLI flags of ``mavdob-sim``).  Rates in Hz, times in s."""

    clock: str = "lockstep"
    rate_hz: float | None = None  # None: the scenario's control_rate_hz
    attitude_rate_hz: float | None = None  # None: every sample
    position_rate_hz: float | None = None
    gps_rate_hz: float = 10.0
    profile: str = "default"
    reply_timeout_s: float = 1.0
    start_timeout_s: float = 30.0
    resend_interval_s: float = 0.2  # lockstep, after the first answer; 0 = never
    home: codec.GeoPoint = codec.DEFAULT_HOME
    hold_time_s: float = 0.2  # sim time a command is held without a newer answer, then the rotors idle
    controller_timeout_s: float = 30.0  # wall time without anything from the controller: exit 5
    status_every_s: float = 0.0  # wall seconds between status lines (0: none; the CLI's default is 5)
    one_frame_per_datagram: bool = False  # True: each message in a datagram of its own (connection.send_frames)


class SimBridge(Incoming):
    """Simulator + MAVLink link.  ``run()`` flies ``scenario.steps`` samples and returns an exit code."""

    def __init__(
        self,
        conn: Any,
        scenario: Scenario,
        seed: int,
        options: BridgeOptions = BridgeOptions(),
        log: Callable[[str], None] | None = None,
        guard: InboundGuard | None = None,
    ):
        if options.clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}")
        if options.profile not in PROFILES:
            raise ValueError(f"profile must be one of {PROFILES}")
        self.conn = conn
        self.options = options
        self.log = log or (lambda text: print(f"mavdob-sim: {text}", file=sys.stderr))
        rate = scenario.control_rate_hz if options.rate_hz is None else options.rate_hz
        self.dt_us = int(round(1e6 / rate))
        # The simulator's period is exactly dt_us, so that Simulator.t_s and time_usec agree.
        self.scenario = dataclasses.replace(scenario, control_rate_hz=1e6 / self.dt_us, seed=seed)
        self.seed = seed
        self.sim = Simulator(self.scenario, np.random.default_rng(seed))
        self.vehicle = self.scenario.vehicle
        self.n_steps = self.scenario.steps
        self._setpoint = tuple(float(v) for v in self.scenario.reference.setpoint_m)
        self.streams = make_streams(options.gps_rate_hz, options.attitude_rate_hz, options.position_rate_hz,
                                    self.dt_us, px4=options.profile == "px4")
        preload_kernels()
        # run's three messages of every sample, filled again each sample (outgoing.sample_messages)
        # rather than constructed: a sample's bundle is packed (send_frames, and every re-send of
        # it) and its bytes recorded (the --tlog hook writes them at once) before the next is built
        self._kept: dict = {}
        self.counters = BridgeCounters()
        self.stop_requested = False
        self.status = "not started"
        self.wall_time_s = 0.0  # from start-up, including the wait for the controller
        self.flight_time_s = 0.0  # from the first answer to the end: what steps_per_s is measured over
        self.first_reply_wall: float | None = None
        # The command held: the hover speeds the simulator starts with, until the first answer.
        self.held = codec.ActuatorCommand(time_usec=-1, omega_rad_s=self.sim.omega_cmd.copy(), armed=True, lockstep=False)
        self.fresh: codec.ActuatorCommand | None = None
        self.current_usec = -1
        self.first_reply = False
        self.controller_lockstep_flag: bool | None = None
        self.max_sent_k = -1  # the newest sample sent (replies to later ones are unexpected_reply)
        self.idling = False
        self.idle_omega = np.full(4, max(self.vehicle.omega_min_rad_s, 0.0))
        self.guard = guard if guard is not None else InboundGuard.for_connection(
            SIMULATOR, conn, AllowList.parse(DEFAULT_SIMULATOR_ALLOW), log=self.log)
        self.guard.reply_expected = self._sample_sent
        self.guard.on_drop = self._on_guard_drop
        self.receiver = Receiver(conn, self.guard) if conn is not None else None
        if self.receiver is not None:
            # the message hooks (the --tlog record) of what arrives wait until the
            # process would sleep: the answer is applied and the next sample sent first (_poll)
            self.receiver.defer_posts = True
        # Who we speak as (mavdob-sim --source-id, or the scenario's [peer]): commands must name it or 0.
        self.ids = (SIM_SYSTEM_ID, SIM_COMPONENT_ID) if conn is None else (conn.mav.srcSystem, conn.mav.srcComponent)
        # [peer] needs_armed_heartbeat: the rotors obey only while the controller's last HEARTBEAT,
        # no older than heartbeat_timeout_s of wall time (jMAVSim's clock), said armed.
        self.armed_heartbeat_wall: float | None = None
        self.start_wall: float | None = None
        self.ticker = StatusTicker(options.status_every_s, self.log, self.status_line)
        self.record = FlightRecord()
        self.rows = self.record.rows  # per-step lists, appended to as the run goes
        # the last step's command row (FlightRecord.add_command's arguments), recorded after the
        # next sample's send (_after_send) rather than on the way to it
        self._unrecorded: tuple | None = None

    # -- time ----------------------------------------------------------------------------------
    def time_usec(self, k: int) -> int:
        return TIME_ORIGIN_USEC + k * self.dt_us

    # -- outgoing ------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        self.conn.mav.send(msg)
        kind = msg.get_type()
        self.counters.sent[kind] = self.counters.sent.get(kind, 0) + 1

    def _send_sample(self, bundle: list) -> None:
        """A sample's messages in one datagram (``connection.send_frames``), then the counters:
        the bookkeeping comes after the send, while the controller works on the sample."""
        send_frames(self.conn, bundle, self.options.one_frame_per_datagram)
        sent = self.counters.sent
        for msg in bundle:
            kind = msg.get_type()
            sent[kind] = sent.get(kind, 0) + 1

    def sample_messages(self, k: int, m, kept: dict | None = None) -> list:
        """The messages of sample k, in sending order: HIL_SENSOR last (``outgoing.sample_messages``).
        ``kept`` (run's): the ATTITUDE, LOCAL_POSITION_NED and HIL_SENSOR objects of the sample
        before, filled again; without it (an in-process caller that keeps messages), new ones."""
        return sample_messages(self.streams, k, self.time_usec(k), m, self.sim.state, self.options.home,
                               self.scenario.noise.position_std_m, self.scenario.peer.hil_state_alt, kept)

    def _poll(self, timeout_s: float):
        """Every read goes through here: the guard's clock duties, the status line, the
        controller-lost check, then the accepted messages.  What was accepted before goes to the
        message hooks (the --tlog record) first (``Receiver.defer_posts``): the process is about to wait anyway."""
        self.receiver.post()
        now = time.monotonic()
        self.guard.tick(now)
        self.ticker.maybe(now)
        silence = self.guard.silence_s(now)
        if self.first_reply and silence is not None and silence >= self.options.controller_timeout_s:
            raise ControllerLost(f"nothing from the controller for {silence:.1f} s: giving up")
        return self.receiver.poll(timeout_s)

    # -- the loop ------------------------------------------------------------------------------
    def _wait_for_peer(self) -> None:
        start = time.monotonic()
        while not peer_known(self.conn):
            if self.stop_requested:
                return
            if time.monotonic() - start > self.options.start_timeout_s:
                raise StartTimeout(f"no controller contacted {self.conn.address} within {self.options.start_timeout_s:g} s")
            for msg in self._poll(0.1):
                self.handle(msg)

    def _wait_first_reply(self, bundle: list, start: float) -> None:
        """Sample 0 until a first answer: re-sent every reply_timeout_s, within start_timeout_s."""
        last_send = time.monotonic()
        while self.fresh is None and not self.stop_requested:
            now = time.monotonic()
            if now - start > self.options.start_timeout_s:
                raise StartTimeout(f"no HIL_ACTUATOR_CONTROLS within {self.options.start_timeout_s:g} s")
            if now - last_send >= self.options.reply_timeout_s:
                self._send_sample(bundle)
                self.counters.resends += 1
                last_send = now
            wait = min(self.options.reply_timeout_s - (now - last_send), 0.1)
            for msg in self._poll(wait):
                self.handle(msg)
                if self.fresh is not None:
                    break

    def _wait_lockstep(self, bundle: list) -> None:
        """Wait for the answer to the current sample, up to reply_timeout_s.

        Every resend_interval_s without an answer the sample is sent again: a HIL_SENSOR or an
        answer lost on the way is recovered without changing the flight, since the controller
        answers a repeated time_usec with the command it already sent for it."""
        now = time.monotonic()
        deadline = now + self.options.reply_timeout_s
        resend = self.options.resend_interval_s
        next_resend = now + resend if resend > 0 else math.inf
        while self.fresh is None and not self.stop_requested:
            now = time.monotonic()
            left = deadline - now
            if left <= 0:
                self.counters.timeouts += 1
                if self.counters.timeouts <= 10:
                    self.log(f"no answer to sample time_usec={self.current_usec} within "
                             f"{self.options.reply_timeout_s:g} s: holding the last command")
                return
            if now >= next_resend:
                self._send_sample(bundle)
                self.counters.resends += 1
                next_resend = now + resend
            # at most 0.1 s at a time: a stop request (SIGTERM) is seen promptly even with a long reply timeout
            for msg in self._poll(min(left, next_resend - now, 0.1)):
                self.handle(msg)
                if self.fresh is not None:
                    # stop reading here: what follows belongs to the next sample
                    break

    def _wait_until(self, deadline: float) -> None:
        """realtime: read and apply commands until the wall clock reaches ``deadline``."""
        while not self.stop_requested:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            for msg in self._poll(left):
                self.handle(msg)

    def _command_for_step(self) -> codec.ActuatorCommand:
        """The held command, or idling rotors once it is more than hold_time_s of sim time old."""
        cmd = self.held
        age_us = self.current_usec - cmd.time_usec
        if self.first_reply and cmd.time_usec >= 0 and age_us > self.options.hold_time_s * 1e6:
            c = self.counters
            c.idle_steps += 1
            if not self.idling:
                self.idling = True
                c.idle_episodes += 1
                if c.idle_episodes <= 10:
                    self.log(f"no answer newer than sample time_usec={cmd.time_usec} for {age_us * 1e-6:.3f} s "
                             f"(hold time {self.options.hold_time_s:g} s): idling the rotors at "
                             f"{self.idle_omega[0]:g} rad/s")
            return codec.ActuatorCommand(cmd.time_usec, self.idle_omega.copy(), armed=True, lockstep=cmd.lockstep)
        if self.idling:
            self.idling = False
            if self.counters.idle_episodes <= 10:
                self.log(f"answers again (sample time_usec={cmd.time_usec}): rotors commanded again")
        return cmd

    def _apply(self, cmd: codec.ActuatorCommand) -> None:
        """One control period with ``cmd`` held; a disarmed command stops the rotors."""
        omega = cmd.omega_rad_s
        model = self.sim.model
        w_min = model.w_min
        if not cmd.armed or not self._heartbeat_arms():
            self.counters.disarmed_steps += 1
            omega = np.zeros(4)
            # The model clamps commands to omega_min, the idle speed an armed ESC holds; a disarmed
            # ESC stops its motor, so the clamp is lowered to 0 for this step.
            model.w_min = min(w_min, 0.0)
        try:
            self.sim.step(omega)
        finally:
            model.w_min = w_min

    def _after_send(self, k: int) -> None:
        """What sample k's send does not wait for, done while the controller works on it: the last
        step's command row, sample k's state row, and the noise of sample k + 1 drawn ahead
        (``Simulator.draw_noise``: the same draws, in the same order)."""
        self._flush_record()
        self.record.add_state(self.time_usec(k), self.sim.state)
        self.sim.draw_noise()

    def _flush_record(self) -> None:
        if self._unrecorded is not None:
            self.record.add_command(*self._unrecorded)
            self._unrecorded = None

    def _diverged(self) -> bool:
        # plain float comparisons: this runs every step, and numpy's reductions on 3 elements cost
        # more than the whole test (NaN compares False, as np.max of a NaN did)
        x, y, z, _, _, _, phi, theta = self.sim.state[:8].tolist()
        sx, sy, sz = self._setpoint
        return (abs(sx - x) > DIVERGED_POSITION_M or abs(sy - y) > DIVERGED_POSITION_M or abs(sz - z) > DIVERGED_POSITION_M
                or abs(phi) > DIVERGED_ANGLE_RAD or abs(theta) > DIVERGED_ANGLE_RAD)

    def run(self) -> int:
        """Fly the scenario; 0 = done (or stopped by a signal), 1 = diverged, 3 = no controller,
        4 = the controller closed the TCP connection, 5 = the controller was lost (controller_timeout_s)."""
        if self.receiver is None:
            raise ValueError("SimBridge.run needs a connection")
        start = time.monotonic()
        self.start_wall = start
        self.status = "running"
        code = 0
        try:
            self._wait_for_peer()
            t_start = None
            for k in range(self.n_steps):
                if self.stop_requested:
                    self.status = "interrupted"
                    break
                realtime = self.options.clock == "realtime"
                if realtime and t_start is not None:
                    slot = t_start + k * self.dt_us * 1e-6
                    lateness = time.monotonic() - slot
                    if lateness > self.dt_us * 1e-6:
                        # more than a period behind: count it and re-base the clock rather than sprint
                        self.counters.missed_deadlines += 1
                        t_start += lateness
                    elif lateness < 0:
                        self._wait_until(slot)
                self.current_usec = self.time_usec(k)
                self.fresh = None
                m = self.sim.measure()
                bundle = self.sample_messages(k, m, self._kept)
                self.max_sent_k = k
                self._send_sample(bundle)
                self._after_send(k)  # after the send: it overlaps with the controller's work
                if not self.first_reply:
                    self._wait_first_reply(bundle, start)
                    self.first_reply_wall = time.monotonic()
                    if realtime:
                        t_start = time.monotonic() - k * self.dt_us * 1e-6
                elif realtime:
                    self._wait_until(t_start + (k + 1) * self.dt_us * 1e-6)
                    self.counters.periods += 1
                    if self.fresh is None:  # this sample's answer is later than one period, or lost
                        self.counters.late_answers += 1
                else:
                    self._wait_lockstep(bundle)
                if not realtime and self.fresh is not None:
                    self.held = self.fresh
                if self.diverged_check_and_step():
                    code = 1
                    break
                self.counters.steps += 1
            else:
                self.status = "completed"
        except StartTimeout as exc:
            self.log(str(exc))
            self.status = "no controller"
            code = 3
        except LinkClosed as exc:
            self.log(str(exc))
            self.status = "link closed"
            code = 4
        except ControllerLost as exc:
            self.log(str(exc))
            self.status = "controller lost"
            code = 5
        finally:
            end = time.monotonic()
            self.wall_time_s = end - start
            if self.first_reply_wall is not None:
                self.flight_time_s = end - self.first_reply_wall
            self._flush_record()
            self.record.trim()
            self.receiver.post()
        return code

    def diverged_check_and_step(self) -> bool:
        """Step with the held command; True (and status 'diverged') if the vehicle has left hover.
        The step's command row is kept for ``_after_send`` (none when the step failed: the
        record then ends at the step before)."""
        held = self.held
        try:
            self._apply(self._command_for_step())
        except FloatingPointError as exc:
            self.log(str(exc))
            self.status = "diverged"
            return True
        # Simulator.step makes omega_cmd afresh each period: kept without a copy
        self._unrecorded = (held.time_usec, held.armed, self.idling, self.sim.omega_cmd)
        if self._diverged():
            self.log(f"diverged at t = {self.sim.t_s:.3f} s")
            self.status = "diverged"
            return True
        return False

    # -- outputs -------------------------------------------------------------------------------
    def status_line(self) -> str:
        return status_line(self)

    def summary(self) -> dict:
        return summary(self)

    def record_arrays(self) -> dict[str, np.ndarray]:
        """The run's record (``flight_record.FlightRecord.arrays``), for --record."""
        return self.record.arrays(self.dt_us, self.seed, self.scenario.reference.setpoint_m)
