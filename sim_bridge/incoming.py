"""What the simulator takes from its controller, and what each message does (methods of SimBridge).

Everything arrives through ``mavdob/link/connection.py``'s ``Receiver`` and the simulator's
``mavdob.link.guard.InboundGuard``, which checks the sender, the signature and the values first:
only the allow-listed controller (default 1:1) may command the rotors, and HIL_ACTUATOR_CONTROLS
must answer a sample that was sent (``_sample_sent``; else unexpected_reply).  Then:
- HIL_ACTUATOR_CONTROLS: the answer to the current sample is the step's command (lockstep), or
  the newest answer is (realtime); an answer to another sample is counted as stale;
- COMMAND_LONG: MAV_CMD_SET_MESSAGE_INTERVAL of the streams (``outgoing.set_interval``) is
  honoured and acknowledged; any other command for us is answered MAV_RESULT_UNSUPPORTED, and one
  the guard refused gets MAV_RESULT_DENIED (``_on_guard_drop``);
- HEARTBEAT: with ``[peer] needs_armed_heartbeat``, whether the controller's HEARTBEAT arms the
  rotors (``_heartbeat_arms``), as jMAVSim's MAVLinkHILSystem has it.

The methods are a mixin of ``bridge.SimBridge``: they read and set the bridge's command state
(``held``, ``fresh``, ``current_usec``, ``first_reply``) and its counters.
"""

from __future__ import annotations

import time

from mavdob.link import codec
from mavdob.link.guard import REFUSED_COMMAND

from .outgoing import TIME_ORIGIN_USEC, set_interval

D = codec.DIALECT


class Incoming:
    """SimBridge's inbound side (module docstring)."""

    def _sample_sent(self, time_usec: int) -> bool:
        """Whether ``time_usec`` is a sample this run has sent (what an answer may echo)."""
        k, rest = divmod(time_usec - TIME_ORIGIN_USEC, self.dt_us)
        return rest == 0 and 0 <= k <= self.max_sent_k

    def _on_guard_drop(self, reason: str, msg, detail: str) -> None:
        """A COMMAND_LONG from our controller that the guard refused still gets its COMMAND_ACK."""
        if reason != REFUSED_COMMAND or msg is None or msg.get_type() != "COMMAND_LONG":
            return
        if not self._for_me(msg):
            return
        if self.conn is not None:
            self._send(D.MAVLink_command_ack_message(msg.command, D.MAV_RESULT_DENIED, 0, 0,
                                                     msg.get_srcSystem(), msg.get_srcComponent()))

    def handle(self, msg) -> None:
        """One accepted message: counted, then what it does (module docstring)."""
        kind = msg.get_type()
        c = self.counters
        c.received[kind] = c.received.get(kind, 0) + 1
        if kind == "HIL_ACTUATOR_CONTROLS":
            self._on_actuators(msg)
        elif kind == "COMMAND_LONG":
            self._on_command(msg)
        elif kind == "HEARTBEAT" and self.scenario.peer.needs_armed_heartbeat:
            # as jMAVSim's MAVLinkHILSystem: a HEARTBEAT without MAV_MODE_FLAG_SAFETY_ARMED disarms
            armed = bool(msg.base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed != (self.armed_heartbeat_wall is not None):
                self.log(f"controller HEARTBEAT: {'armed' if armed else 'disarmed'}")
            self.armed_heartbeat_wall = time.monotonic() if armed else None

    def _on_actuators(self, msg) -> None:
        cmd = codec.decode_actuator_controls(msg, self.vehicle)
        self.controller_lockstep_flag = cmd.lockstep
        c = self.counters
        if cmd.time_usec == self.current_usec:
            c.replies += 1
            self.fresh = cmd
            self.first_reply = True
        else:
            c.stale_replies += 1
            if self.options.clock == "realtime" and cmd.time_usec < self.current_usec:
                c.late_commands += 1
        if self.options.clock == "realtime" and cmd.time_usec >= self.held.time_usec:
            # realtime applies the newest command received; an answer to an older sample never
            # replaces a newer one
            self.held = cmd

    def _for_me(self, msg) -> bool:
        return msg.target_system in (0, self.ids[0]) and msg.target_component in (0, self.ids[1])

    def _heartbeat_arms(self) -> bool:
        """[peer] needs_armed_heartbeat: whether the controller's HEARTBEAT arms the rotors now."""
        peer = self.scenario.peer
        if not peer.needs_armed_heartbeat:
            return True
        t = self.armed_heartbeat_wall
        return t is not None and (peer.heartbeat_timeout_s <= 0 or time.monotonic() - t <= peer.heartbeat_timeout_s)

    def _on_command(self, msg) -> None:
        c = self.counters
        c.commands[str(msg.command)] = c.commands.get(str(msg.command), 0) + 1
        if not self._for_me(msg):
            return
        result = D.MAV_RESULT_UNSUPPORTED
        if msg.command == D.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(msg.param1), float(msg.param2))
        self._send(D.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        return set_interval(self.streams, msg_id, interval_us, self.dt_us, self.log)
