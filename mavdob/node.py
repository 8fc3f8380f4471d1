"""The controller process: ControllerCore behind a pymavlink connection.

Per HIL_SENSOR received the node sends EXACTLY ONE HIL_ACTUATOR_CONTROLS, echoing that sample's
``time_usec`` (what the simulator's lockstep waits for), with MAV_MODE_FLAG_SAFETY_ARMED in
``mode`` and the lockstep bit in ``flags``.  The Measurement for the core is built at one boundary,
``mavdob/link.py`` (through ``mavdob/frames.py``): accelerometer and gyro from the HIL_SENSOR, attitude,
position and velocity from the latest ATTITUDE + LOCAL_POSITION_NED or HIL_STATE_QUATERNION.

Per sample, in order (the same as ``experiment.run_inprocess``: m = measure; cmd = core.update(m)):
  1. a HIL_SENSOR with a time_usec already answered is a repeat (the simulator re-sends a sample
     it has no answer to; a link may duplicate): it gets the same answer again and the core does
     not advance, so a repeat cannot change the flight.  One older than the newest sample but never
     seen (reordered) is answered with the last command, again without running the core;
  2. without a known period (no ``rate_hz``), the first sample is answered with the hover command
     and the period is taken from the time_usec step to the second sample;
  3. without a state yet (no ATTITUDE + LOCAL_POSITION_NED, no HIL_STATE_QUATERNION), the answer
     is the hover command, and the core does not advance;
  4. otherwise the core runs once and its rotor speeds are sent.

Heartbeats: at 1 Hz of the samples' clock once samples arrive (so a lockstep run is reproducible),
and at 1 Hz of wall time while none arrive (speaking first on udpout:/tcp:, the way PX4 opens a
session with its simulator, and keeping the link alive while the simulator stalls).

The transport helpers here (``open_link``, ``peer_known``, ``poll``) are shared with the simulator
process (``sim_bridge/bridge.py``): pymavlink does the framing, they only wait on its socket.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import link
from .connection import LinkClosed, peer_known, poll
from .config import Scenario
from .core import ControllerCore

CONTROLLER_SYSTEM_ID = 1
CONTROLLER_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the controller plays the autopilot's part
HEARTBEAT_PERIOD_US = 1_000_000
HEARTBEAT_PERIOD_S = 1.0
COMMAND_RETRY_S = 1.0
COMMAND_RETRIES = 5
STATE_SOURCES = ("auto", "attitude", "hil-state")
ANSWER_MEMORY = 256  # answers kept for repeated samples: far more than a link reorders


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
    state_from_attitude: int = 0
    state_from_hil_state: int = 0
    state_age_max_us: int = 0  # oldest state message used (sample time - state time)
    stale_state: int = 0  # samples answered with a state message older than the sample (held or lost)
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
    """

    def __init__(
        self,
        conn: Any,
        scenario: Scenario,
        observer: str,
        rate_hz: float | None = None,
        state_source: str = "auto",
        request_hil_state_us: int | None = None,
        home: link.GeoPoint | str = link.DEFAULT_HOME,
        log: Callable[[str], None] | None = None,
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
        self.dt_us: int | None = None
        self.core: ControllerCore | None = None
        if rate_hz is not None:
            self._make_core(int(round(1e6 / rate_hz)))
        self.counters = ControllerCounters()
        self.stop_requested = False
        self.exit_reason = ""
        # Link state
        self.sim_address: tuple[int, int] | None = None
        self.last_attitude = None
        self.last_position = None
        self.last_hil_state = None
        self._hil_state_cache: tuple[Any, link.StateSample] | None = None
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
        self.rows: dict[str, list] = {k: [] for k in ("t_usec", "euler_d_nwu", "f_hat", "tau_hat", "omega_cmd", "core_updated", "saturated")}

    # -- set-up --------------------------------------------------------------------------------
    def _make_core(self, dt_us: int) -> None:
        self.dt_us = dt_us
        self.core = ControllerCore.from_scenario(self.scenario, self.observer, dt_s=dt_us * 1e-6)

    # -- sending -------------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        d = link.DIALECT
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
        d = link.DIALECT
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
            if msg.command == link.DIALECT.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.request_acked = True
                if msg.result != link.DIALECT.MAV_RESULT_ACCEPTED:
                    self.log(f"the simulator refused the HIL_STATE_QUATERNION request (MAV_RESULT {msg.result})")

    def _state(self, sample_usec: int) -> link.StateSample | None:
        """The latest state in the paper's frames, from the source chosen (see the class docstring)."""
        use_hil = self.state_source == "hil-state" or (self.state_source == "auto" and self.last_hil_state is not None)
        c = self.counters
        if use_hil:
            msg = self.last_hil_state
            if msg is None:
                return None
            if self._hil_state_cache is None or self._hil_state_cache[0] is not msg:
                if self.home == "first":
                    self.home = link.home_from_hil_state(msg, self.scenario.reference.initial_position_m)
                    self.log(f"home from the first HIL_STATE_QUATERNION: {self.home}")
                self._hil_state_cache = (msg, link.decode_hil_state_quaternion(msg, self.home))
            state = self._hil_state_cache[1]
            c.state_from_hil_state += 1
            self._count_age(sample_usec - state.time_usec)
            return state
        if self.last_attitude is None or self.last_position is None:
            return None
        state = link.state_from_attitude_position(self.last_attitude, self.last_position)
        c.state_from_attitude += 1
        # ATTITUDE carries milliseconds: compare at that resolution
        self._count_age((sample_usec // 1000) * 1000 - state.time_usec)
        return state

    def _count_age(self, age_us: int) -> None:
        # A state older than its sample is held (a slower state stream) or was lost on the way:
        # either way the core flies on it, and it is not recovered (only HIL_SENSOR is re-sent).
        c = self.counters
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
            # every HIL_SENSOR gets its one reply, but the core does not go back in time
            c.out_of_order += 1
            self._reply(t, self.last_omega)
            return
        previous = self.last_sample_usec
        self.last_sample_usec = t
        if self.first_sample_usec is None:
            self.first_sample_usec = t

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
        else:
            state = self._state(t)
            if state is None:
                c.hover_replies_no_state += 1
            else:
                m = link.measurement_from(link.decode_hil_sensor(msg), state)
                cmd = self.core.update(m)
                omega, updated, saturated = cmd.omega_rad_s, True, bool(cmd.saturated)
                telemetry = self.core.telemetry
                c.core_updates += 1
                c.saturated += int(saturated)

        if self.next_heartbeat_usec is None or t >= self.next_heartbeat_usec:
            self._send_heartbeat()
            self.next_heartbeat_usec = t + HEARTBEAT_PERIOD_US
        self.last_omega = np.array(omega, dtype=float)
        self.answers[t] = self.last_omega
        if len(self.answers) > ANSWER_MEMORY:
            del self.answers[next(iter(self.answers))]  # dicts keep insertion order: the oldest
        self._reply(t, self.last_omega)
        self._record(t, telemetry, self.last_omega, updated, saturated)

    def _reply(self, t_usec: int, omega: np.ndarray) -> None:
        self.conn.mav.send(link.encode_actuator_controls(t_usec, omega, self.vehicle, armed=True, lockstep=True))
        self.counters.replies += 1

    def _record(self, t_usec: int, telemetry, omega: np.ndarray, updated: bool, saturated: bool) -> None:
        r = self.rows
        r["t_usec"].append(t_usec)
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
        ``max_runtime_s`` of wall time, or when nothing has come from the simulator for
        ``link_timeout_s`` after it was first heard (its HEARTBEATs come at 1 Hz of *sim* time, so
        its samples count as signs of life too: a lockstep simulator slower than real time would
        otherwise look dead).
        """
        start = time.monotonic()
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
            self._housekeeping(now)
            try:
                for msg in poll(self.conn, 0.1):
                    self.handle(msg)
            except LinkClosed as exc:
                self.log(str(exc))
                self.exit_reason = "link-closed"
                break
        return self.exit_reason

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
        }

    def record_arrays(self) -> dict[str, np.ndarray]:
        """Per distinct sample answered: t_usec (int64), euler_d_nwu (N,3) rad, f_hat (N,3) m/s^2,
        tau_hat (N,3) rad/s^2, omega_cmd (N,4) rad/s, core_updated, saturated (bool)."""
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
            "dt_us": np.array(-1 if self.dt_us is None else self.dt_us, dtype=np.int64),
        }
