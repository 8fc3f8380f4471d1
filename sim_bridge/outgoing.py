"""What the simulator sends, and when: its message streams and the messages of one sample.

The order within a sample, and why HIL_SENSOR comes last, is in ``bridge.py``'s docstring.  The
streams are phase-locked to the sample clock; MAV_CMD_SET_MESSAGE_INTERVAL changes their periods
(``set_interval``).  The magnetometer, barometer, temperature and airspeed fields of HIL_SENSOR are
noise-free functions of the true state (``sensor_extras``): sensors.py models noise for the IMU,
attitude and position only.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from mavdob._jit import preload
from mavdob.frames import measurement_nwu_to_ned
from mavdob.link import codec

from .sensors import N_EXTRAS, hil_sensor_extras

D = codec.DIALECT
TIME_ORIGIN_USEC = 1  # time_usec of sample k is TIME_ORIGIN_USEC + k * dt_us: never 0 (bridge.py, "Time")
MSG_HEARTBEAT = D.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = D.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = D.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_HIL_GPS = D.MAVLINK_MSG_ID_HIL_GPS
MSG_HIL_STATE_QUATERNION = D.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_HIL_SENSOR = D.MAVLINK_MSG_ID_HIL_SENSOR


class Stream:
    """A message sent every ``period`` samples, phase-locked to the sim clock (k % period == 0).

    period None = off.  ``default`` is what MAV_CMD_SET_MESSAGE_INTERVAL's interval 0 restores.
    """

    def __init__(self, name: str, default_period: int | None, enabled: bool = True, available: bool = True):
        self.name = name
        self.default = default_period
        self.period = default_period if enabled else None
        self.available = available
        self.sent = 0

    def due(self, k: int) -> bool:
        return self.available and self.period is not None and k % self.period == 0


def period_steps(rate_hz: float | None, dt_us: int) -> int:
    """Samples between two messages of a stream at ``rate_hz`` (None or above the sample rate: every sample)."""
    if rate_hz is None or rate_hz <= 0:
        return 1
    return max(1, int(round(1e6 / rate_hz / dt_us)))


def make_streams(gps_rate_hz: float, attitude_rate_hz: float | None, position_rate_hz: float | None,
                 dt_us: int, px4: bool) -> dict[int, Stream]:
    """The streams by message id.  HIL_STATE_QUATERNION starts off (it is sent once requested);
    the px4 profile has no ATTITUDE or LOCAL_POSITION_NED, as PX4's simulators send neither."""
    return {
        MSG_HEARTBEAT: Stream("HEARTBEAT", period_steps(1.0, dt_us)),
        MSG_HIL_GPS: Stream("HIL_GPS", period_steps(gps_rate_hz, dt_us)),
        MSG_HIL_STATE_QUATERNION: Stream("HIL_STATE_QUATERNION", 1, enabled=False),
        MSG_ATTITUDE: Stream("ATTITUDE", period_steps(attitude_rate_hz, dt_us), available=not px4),
        MSG_LOCAL_POSITION_NED: Stream("LOCAL_POSITION_NED", period_steps(position_rate_hz, dt_us), available=not px4),
    }


def heartbeat():
    """A simulator, not an autopilot: MAV_AUTOPILOT_INVALID, as non-flight-controller components say."""
    return D.MAVLink_heartbeat_message(D.MAV_TYPE_QUADROTOR, D.MAV_AUTOPILOT_INVALID, D.MAV_MODE_FLAG_HIL_ENABLED, 0,
                                       D.MAV_STATE_ACTIVE, 3)


def sensor_extras(state: np.ndarray, home: codec.GeoPoint) -> list[float]:
    """Magnetometer, barometer, temperature, airspeed: noise-free, from the true state (NWU/FLU,
    see model.py), as ``codec.hil_sensor_of`` takes them (``sensors.hil_sensor_extras``, one call)."""
    out = np.empty(N_EXTRAS)
    hil_sensor_extras(state, home.alt_m, out)
    return out.tolist()


def sample_messages(streams: dict[int, Stream], k: int, t_usec: int, m, state: np.ndarray, home: codec.GeoPoint,
                    position_std_m: float, hil_state_alt: str = "msl", kept: dict | None = None) -> list:
    """The messages of sample k (sent at ``t_usec``; ``m`` its Measurement, ``state`` the true
    state), in sending order: HIL_SENSOR last.  ``hil_state_alt`` "ned-down": HIL_STATE_QUATERNION.alt
    holds 1000 x the NED down coordinate, as jMAVSim fills it (``config.PeerSpec``), not mm MSL.
    ``kept``: message id -> the message object of the last call, filled again instead of a new one
    for the three messages of every sample (``codec.attitude_of``); the caller packs (or copies)
    a sample's messages before it asks for the next one's."""
    kept = {} if kept is None else kept
    out = []
    if streams[MSG_HEARTBEAT].due(k):
        out.append(heartbeat())
    if streams[MSG_HIL_GPS].due(k):
        out.append(codec.encode_hil_gps(t_usec, m.pos_world_m, m.vel_world_m_s, home,
                                        eph_m=max(position_std_m, 0.01), epv_m=max(position_std_m, 0.01)))
    if streams[MSG_HIL_STATE_QUATERNION].due(k):
        msg = codec.encode_hil_state_quaternion(t_usec, m, home)
        if hil_state_alt == "ned-down":
            msg.alt = int(round(-1000.0 * float(m.pos_world_m[2])))  # NWU up -> NED down, mm
        out.append(msg)
    # the frames of the messages below in one compiled call, their floats in one list
    wire = codec.wire_values(m)
    if streams[MSG_ATTITUDE].due(k):
        msg = kept[MSG_ATTITUDE] = codec.attitude_of(t_usec, wire, kept.get(MSG_ATTITUDE))
        out.append(msg)
    if streams[MSG_LOCAL_POSITION_NED].due(k):
        msg = kept[MSG_LOCAL_POSITION_NED] = codec.local_position_ned_of(t_usec, wire, kept.get(MSG_LOCAL_POSITION_NED))
        out.append(msg)
    # every field is computed afresh each sample
    msg = kept[MSG_HIL_SENSOR] = codec.hil_sensor_of(t_usec, wire, sensor_extras(state, home), codec.HIL_SENSOR_ALL,
                                                     kept.get(MSG_HIL_SENSOR))
    out.append(msg)
    return out


def preload_kernels() -> None:
    """Load the kernels of ``sample_messages`` now, on throwaway arguments (see _jit.preload), as
    Simulator does its own: the bridge's real-time clock starts before the first sample."""
    preload(hil_sensor_extras, np.zeros(16), 0.0, np.empty(N_EXTRAS))
    preload(measurement_nwu_to_ned, *(np.zeros(3) for _ in range(5)), np.empty(15))


def set_interval(streams: dict[int, Stream], msg_id: int, interval_us: float, dt_us: int,
                 log: Callable[[str], None]) -> int:
    """MAV_CMD_SET_MESSAGE_INTERVAL: interval µs > 0, 0 = default rate (HIL_STATE_QUATERNION:
    every sample), -1 = off.  Takes effect from the next sample.  HIL_SENSOR and HEARTBEAT are
    not adjustable: HIL_SENSOR is the lockstep trigger of every sample.  Returns the MAV_RESULT."""
    stream = streams.get(msg_id)
    if msg_id in (MSG_HIL_SENSOR, MSG_HEARTBEAT):
        return D.MAV_RESULT_DENIED
    if stream is None or not stream.available:
        return D.MAV_RESULT_UNSUPPORTED
    if interval_us < 0:
        stream.period = None
    elif interval_us == 0:
        stream.period = stream.default
    else:
        stream.period = max(1, int(round(interval_us / dt_us)))
    log(f"{stream.name}: {'off' if stream.period is None else f'every {stream.period} sample(s)'}")
    return D.MAV_RESULT_ACCEPTED
