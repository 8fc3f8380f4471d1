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
     and the period is taken from the time_usec step to the second sample, then checked against
     the medians of the next four windows of 32 steps (``link/period.py``: a simulator's first steps may be off);
  3. without a state yet (no ATTITUDE + LOCAL_POSITION_NED, no HIL_STATE_QUATERNION), the answer
     is the hover command, and the core does not advance (mode "startup");
  4. with a fresh state the core runs once and its rotor speeds are sent (mode "normal");
  5. with a stale state (see "Failsafe" below) the core does not run: the last command is held
     (mode "hold"), and then the failsafe command is sent (mode "failsafe").

The answer first.  Once the guard has checked every frame and the core has run, the answer is
packed and sent; only then come the sample's record row, the HEARTBEAT due, the --tlog records (of
the frames received up to this HIL_SENSOR, then of the answer: the order they crossed the link;
``connection.Receiver(defer_posts=True)``) and the copies kept for a repeat.  In lockstep that
work runs while the simulator steps on the other core (``tests/test_node_after_reply.py``).

Failsafe.  Which of these answers a sample, the failsafe command and the recapture after it are
the supervisor's (``mavdob/control/supervisor.py``, pure computation, tested without sockets): the
node hands it the sample's IMU and the latest state with its age, and runs, freezes or rebuilds the
core as it says (``node_failsafe.py``).

Sessions.  When the guard says a message starts a new session of the simulator (it restarted:
its sensor time went back to its first second after a silence, see ``mavdob/link/guard.py``), the node
drops everything it holds from the old session.  It makes a fresh core, forgets the state, the
answers and the period (unless --rate gives it), and asks again for HIL_STATE_QUATERNION if it
was asked for.  It then flies the new session from its start.

Heartbeats: at 1 Hz of the samples' clock once samples arrive (so a lockstep run is reproducible),
and at 1 Hz of wall time while none arrive (speaking first on udpout:/tcp:, the way PX4 opens a
session with its simulator, and keeping the link alive while the simulator stalls).

Arming.  The node answers armed (MAV_MODE_FLAG_SAFETY_ARMED in HEARTBEAT and in
HIL_ACTUATOR_CONTROLS.mode) from the start.  With ``land_after_s`` (--land-after) it starts the
core's landing (``ControllerCore.land_now``) at that sample time; once the core has landed (that
landing, or the scenario's own ``[reference] land``) it disarms: the answers carry the idle speed
without SAFETY_ARMED, and a HEARTBEAT without it goes out at once.  A peer that needs an armed
HEARTBEAT (``[peer] needs_armed_heartbeat``, jMAVSim) also gets one every wall-clock second while
samples flow, since it times out on wall time (3 s) and a lockstep run may be slower than real time.

Input.  Everything received goes through ``mavdob/link/connection.py``'s ``Receiver`` and the
controller's ``guard.InboundGuard`` (allow-list, signing, sanity and time checks) before
``handle`` sees it.  ``handle`` itself is the unguarded dispatcher that ``mavdob replay`` feeds
from a capture.  The transport helpers are shared with the simulator process
(``sim_bridge/bridge.py``): pymavlink does the framing, they only wait on its socket.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any, Callable

import numpy as np

from mavdob.link import codec
from mavdob.config import Scenario
from mavdob.link.connection import LinkClosed, Receiver, peer_known, sent, write_frames
from mavdob.control.core import ControllerCore
from mavdob.control.failsafe import FailsafeParams
from mavdob.control.supervisor import MODE_FAILSAFE, MODE_HOLD, MODE_NAMES, MODE_NORMAL, MODE_STARTUP, Supervisor
from mavdob.link.guard import CONTROLLER, WRONG_SENDER, InboundGuard, StatusTicker
from mavdob.link.arming import Arming
from mavdob.link.identity import FirstSender, PinGate, peer_allow
from mavdob.link import node_failsafe, node_report
from mavdob.link.node_record import ControllerCounters, NodeRecord
from mavdob.link.period import PeriodFinder
from mavdob.link.request import IntervalRequest
from mavdob.control.estimator import EstimatorParams
from mavdob.link.estimate_source import SensorEstimate
from mavdob.control.position_gate import PositionGate
from mavdob.link.state_source import ESTIMATE, StateSource
from mavdob.signals import StateEstimate

CONTROLLER_SYSTEM_ID = 1
CONTROLLER_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the controller plays the autopilot's part
HEARTBEAT_PERIOD_US = 1_000_000
HEARTBEAT_PERIOD_S = 1.0
LAND_SPEED_M_S = 0.5  # --land-after's descent when the scenario's reference has no speed limit
ANSWER_MEMORY = 256  # answers kept for repeated samples: far more than a link reorders
STATUS_EVERY_S = 5.0  # wall seconds between status lines on stderr (the CLI's --status-every)

__all__ = ["ControllerNode", "ControllerCounters", "FailsafeParams", "MODE_NORMAL", "MODE_HOLD", "MODE_FAILSAFE",
           "MODE_STARTUP", "MODE_NAMES"]


# --------------------------------------------------------------------------------------------
# The controller node


class ControllerNode:
    """ControllerCore on a pymavlink connection: HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out.

    scenario: the same scenario file as in-process runs (nominal vehicle, gains, observer spec, set point).
    observer: none | conventional | proposed | conventional-matched.
    rate_hz: if given, the filters are discretised for dt = round(1e6 / rate_hz) µs at start-up;
        if None, dt is the time_usec step between the first two samples, checked against the
        medians of the next four windows of 32 (link/period.py).
    state_source: "attitude" (ATTITUDE + LOCAL_POSITION_NED), "hil-state" (HIL_STATE_QUATERNION),
        "auto" (HIL_STATE_QUATERNION while fresh, else the younger of the two: link/state_source.py).
    request_hil_state_us: if not None, ask the simulator for HIL_STATE_QUATERNION with
        MAV_CMD_SET_MESSAGE_INTERVAL at this interval (µs; 0 = its default rate, every sample).
    home: the NWU origin for HIL_STATE_QUATERNION's lat/lon/alt, or "first": the first
        HIL_STATE_QUATERNION is taken to be at the scenario's initial position.
    guard: the InboundGuard ``run`` reads through (default: CONTROLLER profile, the allow-list the
        scenario's [peer] names (``identity.peer_allow``), signing as ``conn`` is set up).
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
        land_after_s: float | None = None,
    ):
        self.conn = conn
        self.scenario = scenario
        self.observer = observer
        self.vehicle = scenario.nominal_vehicle()
        self.state_source = state_source
        if state_source == "hil-state" and request_hil_state_us is None:
            request_hil_state_us = 0  # flying on HIL_STATE_QUATERNION means asking for it
        self.request_hil_state_us = request_hil_state_us
        self.log = log or (lambda text: print(f"mavdob controller: {text}", file=sys.stderr))
        estimate = None
        if state_source == ESTIMATE:
            estimate = SensorEstimate(EstimatorParams(), self.vehicle.gravity_m_s2)
        gate = None if scenario.peer.position_gate_m == 0.0 else PositionGate(
            scenario.peer.position_gate_m, scenario.peer.position_gate_tau_s, self.log)
        self.states = StateSource(state_source, home, scenario.reference.initial_position_m, failsafe.state_timeout_s,
                                  self.log, self._count_state, scenario.peer.hil_state_alt, estimate, gate)
        self.request = None if request_hil_state_us is None else IntervalRequest(
            codec.DIALECT.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, request_hil_state_us)
        # Hover: every rotor at the nominal vehicle's hover speed, the answer when the core cannot run.
        self.hover_omega = np.full(4, self.vehicle.hover_omega_rad_s())
        self.idle_omega = np.full(4, max(self.vehicle.omega_min_rad_s, 0.0))  # sent, disarmed, once landed
        self.rate_hz = rate_hz
        self.dt_us: int | None = None
        self.core: ControllerCore | None = None
        self.period = PeriodFinder()  # without rate_hz: the period from the sample steps (link/period.py)
        if rate_hz is not None:
            self._make_core(int(round(1e6 / rate_hz)))
        self.counters = ControllerCounters()
        self.guard = guard if guard is not None else InboundGuard.for_connection(
            CONTROLLER, conn, peer_allow(scenario.peer), log=self.log)
        allow = self.guard.allow
        self.pin_gate = PinGate(allow, self._wrong_sender, self.log) if isinstance(allow, FirstSender) else None
        self.failsafe = failsafe
        self.supervisor = Supervisor(failsafe, self.vehicle, scenario.reference.setpoint_m,
                                     scenario.controller.yaw_setpoint_rad, scenario.reference.speed_m_s > 0)
        self.status_every_s = status_every_s
        self.start_wall: float | None = None
        # Arming (module docstring, "Arming"): armed from the start, disarmed once the core has landed.
        self.arming = Arming(land_after_s, scenario.ground.height_m if scenario.ground.enabled else None,
                             scenario.reference.speed_m_s or LAND_SPEED_M_S, self.log)
        self.heartbeat_wall = scenario.peer.needs_armed_heartbeat  # also at 1 Hz of wall time while samples flow
        # What the hold repeats, and what a ride-through starts from
        self.last_normal_omega = self.hover_omega.copy()
        self.last_normal: tuple[int, Any] | None = None  # (time_usec, Measurement) the core last flew
        self.stop_requested = False
        self.exit_reason = ""
        # Link state
        self.sim_address: tuple[int, int] | None = None
        self.last_sample_usec: int | None = None
        self.first_sample_usec: int | None = None
        self.last_omega = self.hover_omega.copy()
        self.answers: dict[int, np.ndarray] = {}  # time_usec -> rotor speeds sent, the latest ANSWER_MEMORY
        self.next_heartbeat_usec: int | None = None
        self.last_heartbeat_wall = -math.inf
        self.last_sample_wall = -math.inf
        self.last_rx_wall: float | None = None
        # Record: one row per distinct sample answered
        self.record = NodeRecord(scenario.controller.yaw_setpoint_rad)
        self.receiver: Receiver | None = None  # run's; it holds the tlog records of what came in until _logged
        self._unlogged: list = []  # answers sent whose tlog records wait for _logged

    # -- set-up --------------------------------------------------------------------------------
    def _make_core(self, dt_us: int) -> None:
        self.dt_us = dt_us
        self.core = ControllerCore.from_scenario(self.scenario, self.observer, dt_s=dt_us * 1e-6)

    # -- sending -------------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        # As PX4's own (src/modules/mavlink/mavlink_messages.cpp, HEARTBEAT stream): HIL_ENABLED in
        # HIL, SAFETY_ARMED while armed; MAV_STATE_STANDBY once disarmed.  jMAVSim applies controls
        # only while the last one has SAFETY_ARMED (its MAVLinkHILSystem: base_mode & 128).
        d = codec.DIALECT
        self.conn.mav.heartbeat_send(
            d.MAV_TYPE_QUADROTOR,
            d.MAV_AUTOPILOT_GENERIC,
            (d.MAV_MODE_FLAG_SAFETY_ARMED if self.arming.armed else 0) | d.MAV_MODE_FLAG_HIL_ENABLED,
            0,
            d.MAV_STATE_ACTIVE if self.arming.armed else d.MAV_STATE_STANDBY,
        )
        self.counters.heartbeats_sent += 1
        self.last_heartbeat_wall = time.monotonic()

    def _housekeeping(self, now: float) -> None:
        """Wall-clock duties: heartbeats while no samples flow, the HIL_STATE_QUATERNION request."""
        if not peer_known(self.conn):
            return
        quiet = now - self.last_sample_wall > HEARTBEAT_PERIOD_S or self.heartbeat_wall
        if quiet and now - self.last_heartbeat_wall >= HEARTBEAT_PERIOD_S:
            self._send_heartbeat()
        # Retries only: the first request goes out just before the first answer (on_hil_sensor).
        if self.request is not None and self.request.retry_due(now):
            self.request.send(self.conn, self.sim_address)

    # -- receiving -----------------------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        """Dispatch one received message."""
        kind = msg.get_type()
        c = self.counters
        c.received[kind] = c.received.get(kind, 0) + 1
        self.last_rx_wall = time.monotonic()
        if kind == "HIL_SENSOR":
            self.on_hil_sensor(msg)
        elif kind in ("ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "HIL_GPS"):
            self.states.on_message(kind, msg)
        elif kind == "HEARTBEAT":
            c.sim_heartbeats += 1
            if self.sim_address is None:
                self.sim_address = (msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "COMMAND_ACK":
            c.command_acks[str(msg.command)] = int(msg.result)
            own = (self.conn.mav.srcSystem, self.conn.mav.srcComponent)
            if self.request is not None and self.request.answers(msg, own):
                if msg.result != codec.DIALECT.MAV_RESULT_ACCEPTED:
                    self.log(f"the simulator refused the HIL_STATE_QUATERNION request (MAV_RESULT {msg.result})")
            else:
                c.unsolicited_acks += 1

    def _count_state(self, kind: str, age_us: int) -> None:
        self.counters.count_state(kind, age_us, self.states.switches)

    def on_hil_sensor(self, msg: Any) -> None:
        """One sample in, exactly one HIL_ACTUATOR_CONTROLS out."""
        c = self.counters
        c.samples += 1
        self.last_sample_wall = time.monotonic()
        t = int(msg.time_usec)
        if self.request is None and self.states.wants_hil_state():
            # auto, and the peer sends no ATTITUDE + LOCAL_POSITION_NED (PX4's simulators do not)
            self.request_hil_state_us = 0
            self.request = IntervalRequest(codec.DIALECT.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 0)
            self.log("no ATTITUDE + LOCAL_POSITION_NED before the first HIL_SENSOR: asking for HIL_STATE_QUATERNION")
        if self.request is not None and self.request.sent == 0:
            # Sent ahead of the first answer, on the same socket: the simulator reads it before the
            # answer that lets it step, so HIL_STATE_QUATERNION starts at the second sample, every run.
            self.request.send(self.conn, self.sim_address)
        if t in self.answers:
            # a repeated sample (re-sent, or duplicated on the way): the same answer again
            c.duplicates += 1
            self._reply(t, self.answers[t])
            self._logged(msg)
            return
        if self.last_sample_usec is not None and t < self.last_sample_usec:
            # older than the newest sample and never seen (reordered on the way): answered, so that
            # every HIL_SENSOR gets its one reply, but the core does not go back in time.  (The
            # guard drops such samples as time_backwards; a replayed capture may still hold them.)
            c.out_of_order += 1
            self._reply(t, self.last_omega)
            self._logged(msg)
            return
        previous = self.last_sample_usec
        self.last_sample_usec = t
        if self.first_sample_usec is None:
            self.first_sample_usec = t
        self.supervisor.sample_seen(t)

        found = self.period.step(t - previous) if self.rate_hz is None and previous is not None and t > previous else None
        if found is not None:
            self._make_core(found[0])
            self.log(f"period {self.dt_us} µs from {found[1]} ({1e6 / self.dt_us:g} Hz)")
        elif self.core is not None and previous is not None and t > previous and t - previous != self.dt_us:
            if c.rate_mismatches == 0:
                self.log(f"sample step {t - previous} µs differs from the filters' period {self.dt_us} µs")
            c.rate_mismatches += 1

        omega, updated, saturated = self.hover_omega, False, False
        telemetry = None
        disarmed = False
        if not self.arming.armed:
            omega = self.idle_omega
            mode = self.supervisor.mode
        elif self.core is None:
            c.hover_replies_no_rate += 1
            mode = MODE_STARTUP
        else:
            imu = codec.decode_hil_sensor(msg)
            self.states.on_sample(imu, self.dt_us)
            state, age_us = self.states.latest(t)
            estimate = None if state is None else StateEstimate(state.euler_nwu_rad, state.pos_nwu_m, state.vel_nwu_m_s)
            decision = self.supervisor.step(t, imu.omega_flu_rad_s, imu.specific_force_flu_m_s2, estimate, age_us)
            node_failsafe.on_transition(self, t, decision)
            mode = decision.mode
            if mode == MODE_NORMAL:
                setpoint = self.supervisor.returning_setpoint(self.core.setpoint_m, self.dt_us)
                if setpoint is not self.core.setpoint_m:  # on its way back after a failsafe
                    np.copyto(self.core.setpoint_m, setpoint)
                state, moved = self.states.propagated(state, imu.omega_flu_rad_s, t)
                c.propagated_state += int(moved)
                m = codec.measurement_from(imu, state)
                node_failsafe.ride_through_gap(self, t, m)
                cmd = self.core.update(m)
                self.last_normal = (t, m)
                omega, updated, saturated = cmd.omega_rad_s, True, bool(cmd.saturated)
                telemetry = self.core.telemetry
                # before the answer, which says whether the vehicle is armed; its HEARTBEAT after it
                disarmed = self.arming.after_update(self.core, t, self.first_sample_usec)
                c.core_updates += 1
                c.saturated += int(saturated)
            elif mode == MODE_STARTUP:
                c.hover_replies_no_state += 1
            elif mode == MODE_HOLD:
                self.last_normal = None  # a hold is not ridden through: the core stays frozen
                omega = self.last_normal_omega
                c.hold_samples += 1
            else:
                omega = decision.omega_rad_s
                c.failsafe_samples += 1

        # The answer first: the simulator waits for it (lockstep), and what follows, which does not
        # change it, then runs while the simulator steps on the other core.
        self._reply(t, omega)
        self._logged(msg)
        if updated:
            self.last_normal_omega = np.array(omega, dtype=float)
        if disarmed:
            self._send_heartbeat()  # disarmed: say so at once
        if self.next_heartbeat_usec is None or t >= self.next_heartbeat_usec:
            self._send_heartbeat()
            self.next_heartbeat_usec = t + HEARTBEAT_PERIOD_US
        self.last_omega = np.array(omega, dtype=float)
        self.answers[t] = self.last_omega
        if len(self.answers) > ANSWER_MEMORY:
            del self.answers[next(iter(self.answers))]  # dicts keep insertion order: the oldest
        self.record.add(t, telemetry, self.last_omega, updated, saturated, mode, self.counters.session_resets)

    @property
    def peer_ids(self) -> tuple[int, int] | None:
        """The peer a FirstSender allow-list pinned (None: not yet, or the allow-list is fixed)."""
        return None if self.pin_gate is None else self.pin_gate.allow.pinned

    @property
    def home(self):
        """The NWU origin of HIL_STATE_QUATERNION positions (a GeoPoint; "first" until the first one)."""
        return self.states.home

    @property
    def mode(self) -> int:
        """The mode of the last answer (MODE_*)."""
        return self.supervisor.mode

    # -- sessions ----------------------------------------------------------------------------------
    def deliver(self, msg: Any) -> None:
        """An accepted message (``run`` reads through the guard): a new session resets first.
        With a FirstSender allow-list (``identity.py``) the first sensor message pins the peer."""
        gate = self.pin_gate
        if gate is not None and (gate.allow.pinned is None
                                 or (msg.get_srcSystem(), msg.get_srcComponent()) != gate.allow.pinned):
            for m in gate.admit(msg):  # before the pin, or (a datagram that came before it) another sender
                self._deliver(m)
            return
        self._deliver(msg)

    def _deliver(self, msg: Any) -> None:
        if self.guard.is_session_start(msg):
            self.new_session()
        self.handle(msg)

    def _wrong_sender(self, msg: Any) -> None:
        self.guard.drop(WRONG_SENDER, f"{msg.get_type()} from {msg.get_srcSystem()}:{msg.get_srcComponent()}, "
                                      f"not the pinned peer ({self.guard.allow})", msg)

    def new_session(self) -> None:
        """The simulator restarted: forget the old session (module docstring, "Sessions")."""
        c = self.counters
        c.session_resets += 1
        self.log(f"new simulator session (#{c.session_resets + 1}): fresh core, state and answers")
        self.core, self.dt_us = None, None
        self.period.reset()
        if self.rate_hz is not None:
            self._make_core(int(round(1e6 / self.rate_hz)))
        self.states.reset()
        self.last_sample_usec = None
        self.answers.clear()
        self.last_omega = self.hover_omega.copy()
        self.last_normal_omega = self.hover_omega.copy()
        self.last_normal = None
        self.supervisor.reset()
        self.arming.reset()
        self.next_heartbeat_usec = None
        if self.request is not None:
            self.request.reset()

    def _reply(self, t_usec: int, omega: np.ndarray) -> None:
        """Pack and send the answer (pymavlink: CRC, signature); its --tlog record waits for ``_logged``."""
        msg = codec.encode_actuator_controls(t_usec, omega, self.vehicle, armed=self.arming.armed, lockstep=True)
        write_frames(self.conn, [msg])
        self._unlogged.append(msg)
        self.counters.replies += 1

    def _logged(self, sample: Any) -> None:
        """After the answer: the --tlog records of what came in up to ``sample`` and of the answer,
        in the order they crossed the link (received, then sent)."""
        if self.receiver is not None:
            self.receiver.post(upto=sample)
        if self._unlogged:
            sent(self.conn, self._unlogged)
            self._unlogged.clear()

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
        self.open_receiver()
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
                self.serve_once(0.1)
            except LinkClosed as exc:
                self.log(str(exc))
                self.exit_reason = "link-closed"
                break
        return self.exit_reason

    def open_receiver(self) -> Receiver:
        """``run``'s way in: guarded, and the tlog records of what came in posted after each answer."""
        self.receiver = Receiver(self.conn, self.guard, defer_posts=True)
        return self.receiver

    def serve_once(self, timeout_s: float) -> None:
        """One read of ``run``'s loop: wait up to timeout_s, handle what is accepted (answering each
        sample at once), then post the tlog records of what no answer followed."""
        for msg in self.receiver.poll(timeout_s):
            self.deliver(msg)
        self.receiver.post()

    # -- outputs -------------------------------------------------------------------------------
    def status_line(self) -> str:
        """The periodic status line on stderr (``node_report.status_line``)."""
        return node_report.status_line(self)

    def summary(self) -> dict:
        """The --json summary (``node_report.summary``)."""
        return node_report.summary(self)

    def record_arrays(self) -> dict[str, np.ndarray]:
        """The record (``node_record.NodeRecord.arrays``): one row per distinct sample answered."""
        return self.record.arrays(self.dt_us)
