"""One MAV_CMD_SET_MESSAGE_INTERVAL request of the controller, its retries and its answer.

A COMMAND_ACK answers the request only when it is for the same command, addressed to this process
(target_system/target_component ours, or 0 when the sender leaves the MAVLink 2 extension fields
out), and while the request is outstanding: sent and not yet answered.  Any other ACK (for another
command, for another system, unsolicited or a second one) is counted by the node but neither stops
the retries nor reads as the answer.
"""

from __future__ import annotations

import math
import time
from typing import Any

from mavdob.link import codec

COMMAND_RETRY_S = 1.0
COMMAND_RETRIES = 5


class IntervalRequest:
    """Ask for message ``msg_id`` at ``interval_us`` (0: the sender's default rate) over ``conn``."""

    def __init__(self, msg_id: int, interval_us: int):
        self.msg_id = msg_id
        self.interval_us = interval_us
        self.reset()

    def reset(self) -> None:
        self.sent = 0
        self.last_wall = -math.inf
        self.acked = False
        self.result: int | None = None

    @property
    def outstanding(self) -> bool:
        return self.sent > 0 and not self.acked

    def send(self, conn: Any, target: tuple[int, int] | None) -> None:
        d = codec.DIALECT
        system, component = target or (0, 0)
        conn.mav.command_long_send(system, component, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   float(self.msg_id), float(self.interval_us), 0, 0, 0, 0, 0)
        self.sent += 1
        self.last_wall = time.monotonic()

    def retry_due(self, now: float) -> bool:
        """Retries only (the first request is sent by the node at the first sample)."""
        return self.outstanding and self.sent < COMMAND_RETRIES and now - self.last_wall >= COMMAND_RETRY_S

    def answers(self, ack: Any, own: tuple[int, int]) -> bool:
        """Whether COMMAND_ACK ``ack`` answers this request (module docstring); if so it is taken."""
        if ack.command != codec.DIALECT.MAV_CMD_SET_MESSAGE_INTERVAL or not self.outstanding:
            return False
        target = (int(getattr(ack, "target_system", 0) or 0), int(getattr(ack, "target_component", 0) or 0))
        if target[0] not in (0, own[0]) or target[1] not in (0, own[1]):
            return False
        self.acked, self.result = True, int(ack.result)
        return True
