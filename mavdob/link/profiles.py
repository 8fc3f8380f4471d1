"""What each process takes from its peer: the guard's profiles (``guard.py``, steps 4-5 and 7).

CONTROLLER and SIMULATOR list the message types let through, the commands honoured, whether
sensor time stamps are checked, whether an answer must echo a sample that was sent, and which
accepted messages steer where a listening end sends its answers.
"""

from __future__ import annotations

from dataclasses import dataclass

from mavdob.link import codec

D = codec.DIALECT

@dataclass(frozen=True)
class Profile:
    """What one process takes from its peer.

    accepted_types: message types let through (everything else is unexpected_type);
    commands: COMMAND_LONG commands honoured (others: refused_command);
    interval_msgids: MAV_CMD_SET_MESSAGE_INTERVAL's param1 values honoured (others: refused_command);
    sensor_times: whether sensor time stamps are checked (SENSOR_TIME_FIELDS);
    replies: whether HIL_ACTUATOR_CONTROLS must answer a sample that was sent (``reply_expected``);
    answer_to: a listening (udpin:) end sends to the address its last accepted message of one of
        these types came from (before any, to the first accepted sender).  The controller answers
        where the accepted HIL_SENSOR came from, so an accepted HEARTBEAT or COMMAND_ACK from
        elsewhere does not redirect its answers; the simulator follows its controller's answers
        and HEARTBEATs (a restarted controller on a new port says HEARTBEAT first).
    """

    name: str
    accepted_types: frozenset
    commands: frozenset = frozenset()
    interval_msgids: frozenset = frozenset()
    sensor_times: bool = False
    replies: bool = False
    answer_to: frozenset = frozenset()


CONTROLLER = Profile(
    "controller",
    frozenset({"HIL_SENSOR", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "HIL_GPS", "HEARTBEAT", "COMMAND_ACK"}),
    sensor_times=True,
    answer_to=frozenset({"HIL_SENSOR"}),
)
"""The controller takes sensors, state, HEARTBEAT and COMMAND_ACK from its simulator or autopilot."""

SIMULATOR = Profile(
    "simulator",
    frozenset({"HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "COMMAND_LONG"}),
    commands=frozenset({D.MAV_CMD_SET_MESSAGE_INTERVAL}),
    interval_msgids=frozenset({
        D.MAVLINK_MSG_ID_HEARTBEAT, D.MAVLINK_MSG_ID_HIL_SENSOR, D.MAVLINK_MSG_ID_HIL_GPS,
        D.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, D.MAVLINK_MSG_ID_ATTITUDE, D.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    }),
    replies=True,
    answer_to=frozenset({"HIL_ACTUATOR_CONTROLS", "HEARTBEAT"}),
)
"""The simulator takes actuator commands, HEARTBEAT and SET_MESSAGE_INTERVAL from its controller."""
