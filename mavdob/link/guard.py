"""The inbound guard: what each process lets in from its MAVLink link.

Both processes (``mavdob controller`` and ``mavdob-sim``) pass every datagram through one
``InboundGuard`` before a handler sees it.  The single dispatch point is
``connection.Receiver``: bytes -> ``InboundGuard.feed`` -> accepted messages -> the process's
``handle``.  A fuzzer that calls ``feed`` therefore tests exactly what the processes run.

    guard = InboundGuard(CONTROLLER, AllowList.parse("1:200"))        # or SIMULATOR
    accepted = guard.feed(datagram_bytes, time.monotonic())           # list of pymavlink messages
    guard.counters.dropped["bad_crc"]                                 # drops by reason
    guard.summary()                                                   # JSON-ready, for --json "link"

``feed(data, now_s, datagram=True)`` parses with a pymavlink ``MAVLink`` parser (robust_parsing,
MAVLink 2 ``common`` dialect, signing set up as the process's own, see ``mavdob/link/signing.py``).
Every message parsed then goes through ``check(msg, now_s) -> bool``.  False means the message
is dropped, counted under exactly one reason, and ``last_reason`` says which.  With
``datagram=True`` (UDP) bytes left over at the end of a datagram are a truncated frame: they are
dropped and the parser starts clean on the next datagram.  With ``datagram=False`` (TCP) they wait
for the rest of the stream.  Neither method raises.  An unexpected exception inside the guard is
counted as ``guard_error`` (a fuzzer should find none) and the data is dropped.

Checks, in this order (the first that fails names the reason):
  1. framing (pymavlink's BAD_DATA, classified from its reason): garbage, bad_framing, bad_crc,
     truncated; signing (when a key is set): unsigned, bad_signature, replayed_signature;
  2. unknown_msgid (a message id the common dialect does not define); mavlink1 (a v1 frame: both
     ends speak MAVLink 2); unsigned (signing on and the message not signed, for messages given
     to ``check`` directly);
  3. wrong_sender: the (system id, component id) is not in the allow-list;
  4. unexpected_type: not a message this process takes from its peer (the profile's list).  So
     FILE_TRANSFER_PROTOCOL, LOG_REQUEST_*, PARAM_*, MISSION_* ... never reach a handler, and no
     handler of ours opens a file;
  5. refused_command: a COMMAND_LONG other than MAV_CMD_SET_MESSAGE_INTERVAL, or one for a
     message id the simulator does not stream;
  6. not_finite (NaN or Inf in a field), absurd_value (outside the physical limits below);
  7. time: time_backwards, time_jump (more than MAX_TIME_JUMP_US ahead: such a message would make
     every later one look old), unexpected_reply (an HIL_ACTUATOR_CONTROLS answering a sensor
     sample that was never sent).

Accepted, but counted under ``notes``:
  * time_repeated: an HIL_SENSOR whose time_usec equals the newest one.  It is a re-sent sample
    (lockstep loss recovery) or a duplicate from the link.  The controller answers it again with
    the answer it already gave and does not fly it again.
  * new_session: the peer restarted.  A sensor time stamp that goes back to at most
    SESSION_START_WINDOW_US (1 s), after at least ``session_gap_s`` (0.5 s) with no time-stamped
    message from that peer, starts a new session: the time checks start again from it, and
    ``is_session_start(msg)`` tells the process to reset (the controller makes a fresh core).
    A time going back in any other case is time_backwards.  A live simulator never goes quiet
    for 0.5 s: in lockstep it re-sends every --resend-interval (0.2 s), and in real time it
    sends every period.  A restarted one takes seconds to start.
  * The peer: up / lost / back.  Any accepted message is a sign of life, HEARTBEAT included.
    ``tick(now_s)`` declares the peer lost after ``peer_lost_s`` (2 s) of silence, and the next
    accepted message brings it back.  Both are logged and counted.

Signing and pymavlink.  pymavlink's ``check_signature`` stores a stream's new timestamp *before*
it compares the signature.  A forged packet with a far-future timestamp would then make every
genuine packet of that stream look replayed.  The guard wraps the parser's ``check_signature``
(pymavlink still does the check) and restores the stream timestamps whenever the check fails.
It also uses the state pymavlink leaves behind to tell a replayed or stale timestamp
(replayed_signature) from a wrong key or a damaged signature (bad_signature).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from typing import Any, Callable

from mavdob.link import codec
from mavdob.link.identity import DEFAULT_CONTROLLER_ALLOW, DEFAULT_SIMULATOR_ALLOW, AllowList  # noqa: F401
D = codec.DIALECT

# --------------------------------------------------------------------------------------------
# Drop reasons (a datagram or message dropped is counted under exactly one)

GARBAGE = "garbage"
BAD_FRAMING = "bad_framing"
TRUNCATED = "truncated"
BAD_CRC = "bad_crc"
UNKNOWN_MSGID = "unknown_msgid"
MAVLINK1 = "mavlink1"
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REPLAYED_SIGNATURE = "replayed_signature"
WRONG_ADDRESS = "wrong_address"
WRONG_SENDER = "wrong_sender"
UNEXPECTED_TYPE = "unexpected_type"
REFUSED_COMMAND = "refused_command"
NOT_FINITE = "not_finite"
ABSURD_VALUE = "absurd_value"
TIME_BACKWARDS = "time_backwards"
TIME_JUMP = "time_jump"
UNEXPECTED_REPLY = "unexpected_reply"
GUARD_ERROR = "guard_error"

REASONS: dict[str, str] = {
    GARBAGE: "bytes that do not start a MAVLink frame (pymavlink 'Bad prefix')",
    BAD_FRAMING: "a frame whose header, flags, length or payload cannot be decoded",
    TRUNCATED: "a datagram that ends inside a frame",
    BAD_CRC: "a complete frame whose CRC does not match",
    UNKNOWN_MSGID: "a message id the MAVLink 2 common dialect does not define",
    MAVLINK1: "a MAVLink 1 frame: both processes speak MAVLink 2 only",
    UNSIGNED: "signing is on and the message is not signed",
    BAD_SIGNATURE: "signed with another key, or the signature is damaged",
    REPLAYED_SIGNATURE: "a signing timestamp not above the stream's last one (a replay), or a new stream more than 1 min behind",
    WRONG_ADDRESS: "udpout: a datagram from an address other than the peer's",
    WRONG_SENDER: "the system/component id is not in the allow-list",
    UNEXPECTED_TYPE: "a message type this process does not take from its peer",
    REFUSED_COMMAND: "a COMMAND_LONG this process does not honour",
    NOT_FINITE: "NaN or Inf in a field",
    ABSURD_VALUE: "a field outside its physical limits (see the *_MAX constants)",
    TIME_BACKWARDS: "a sensor time stamp older than the newest one from the same sender",
    TIME_JUMP: "a sensor time stamp more than MAX_TIME_JUMP_US ahead of the newest one",
    UNEXPECTED_REPLY: "an actuator reply for a sensor sample that was never sent",
    GUARD_ERROR: "an exception inside the guard (a bug: should stay 0)",
}
DROP_REASONS = tuple(REASONS)

# Accepted, and counted
TIME_REPEATED = "time_repeated"
NEW_SESSION = "new_session"
NOTES: dict[str, str] = {
    TIME_REPEATED: "an HIL_SENSOR with the newest time_usec again: answered again, not flown again",
    NEW_SESSION: "the peer restarted: its sensor time went back to the start after a silence",
}

# --------------------------------------------------------------------------------------------
# Physical limits (inclusive).  Anything beyond is absurd_value.

G = codec.STANDARD_GRAVITY_M_S2
ACCEL_MAX_M_S2 = 16.0 * G  # per axis: +-16 g, the largest full-scale range of the MPU-6000 / ICM-20689 class of flight-controller IMUs
GYRO_MAX_RAD_S = 35.0  # per axis: +-2000 deg/s = 34.9 rad/s, the largest full-scale range of the same IMUs
MAG_MAX_GAUSS = 16.0  # per axis: +-16 gauss, the LIS3MDL's largest range; Earth's field is below 0.7 gauss
PRESSURE_MIN_HPA, PRESSURE_MAX_HPA = 300.0, 1100.0  # the BMP280 barometer's operating range (MS5611: 10-1200)
DIFF_PRESSURE_MAX_HPA = 100.0  # dynamic pressure at about 130 m/s; an MS4525DO airspeed sensor reads +-69 hPa
PRESSURE_ALT_MIN_M, PRESSURE_ALT_MAX_M = -1000.0, 10000.0  # ISA altitudes of 1100 hPa (-700 m) and 300 hPa (9160 m), with a margin
TEMPERATURE_MIN_C, TEMPERATURE_MAX_C = -40.0, 85.0  # the operating range of MEMS barometers and IMUs
POSITION_MAX_M = 1.0e5  # per axis, local NED: 100 km; float32 still resolves 8 mm there
VELOCITY_MAX_M_S = 150.0  # per axis: above the quadrotor speed record (about 133 m/s, 480 km/h)
ANGLE_TOLERANCE_RAD = 1.0e-3  # float32 rounding of pi, with a margin
QUATERNION_NORM_TOLERANCE = 0.1  # |q| in [0.9, 1.1]: a unit quaternion sent as float32 is within 1e-6 of 1
LAT_MAX_DEGE7, LON_MAX_DEGE7 = 90 * 10**7, 180 * 10**7  # the definition of latitude and longitude
GEO_ALT_MIN_M, GEO_ALT_MAX_M = -1000.0, 1.0e5  # MSL: below the Dead Sea shore (-430 m); above any multicopter ceiling
CONTROL_MAX = 1.0 + 1e-6  # HIL_ACTUATOR_CONTROLS.controls: -1 .. 1 (common.xml)
SET_INTERVAL_MAX_US = 1.0e8  # MAV_CMD_SET_MESSAGE_INTERVAL: -1 (off), 0 (default), up to 100 s

# Time
MAX_TIME_JUMP_US = 60_000_000  # 60 s: far more than any pause of a live link
SESSION_START_WINDOW_US = 1_000_000  # a new session's first sensor time stamps are in its first second
SESSION_GAP_S = 0.5  # ...and come after this much silence (wall clock) from that peer
PEER_LOST_S = 2.0  # no accepted message for this long (wall clock): the peer is lost (2 missed 1 Hz HEARTBEATs)
LOG_FIRST = 3  # drops of each reason logged in full; later ones are only counted

# Sensor time stamps the controller checks: message type -> (field, factor to µs)
SENSOR_TIME_FIELDS: dict[str, tuple[str, int]] = {
    "HIL_SENSOR": ("time_usec", 1),
    "HIL_STATE_QUATERNION": ("time_usec", 1),
    "HIL_GPS": ("time_usec", 1),
    "ATTITUDE": ("time_boot_ms", 1000),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1000),
}


# --------------------------------------------------------------------------------------------
# Profiles and the allow-list


@dataclass(frozen=True)
class Profile:
    """What one process takes from its peer.

    accepted_types: message types let through (everything else is unexpected_type);
    commands: COMMAND_LONG commands honoured (others: refused_command);
    interval_msgids: MAV_CMD_SET_MESSAGE_INTERVAL's param1 values honoured (others: refused_command);
    sensor_times: whether sensor time stamps are checked (SENSOR_TIME_FIELDS);
    replies: whether HIL_ACTUATOR_CONTROLS must answer a sample that was sent (``reply_expected``).
    """

    name: str
    accepted_types: frozenset
    commands: frozenset = frozenset()
    interval_msgids: frozenset = frozenset()
    sensor_times: bool = False
    replies: bool = False


CONTROLLER = Profile(
    "controller",
    frozenset({"HIL_SENSOR", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "HIL_GPS", "HEARTBEAT", "COMMAND_ACK"}),
    sensor_times=True,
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
)
"""The simulator takes actuator commands, HEARTBEAT and SET_MESSAGE_INTERVAL from its controller."""


# --------------------------------------------------------------------------------------------
# Counters


@dataclass
class GuardCounters:
    datagrams: int = 0  # datagrams (UDP) or chunks (TCP) fed
    bytes: int = 0
    accepted: int = 0  # messages let through
    dropped: dict = field(default_factory=lambda: {r: 0 for r in DROP_REASONS})
    notes: dict = field(default_factory=lambda: {n: 0 for n in NOTES})

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


@dataclass
class PeerStatus:
    """The peer as the guard sees it: state waiting (never heard) / up / lost."""

    state: str = "waiting"
    ids: tuple | None = None  # (system, component) of the last accepted message
    first_seen_s: float | None = None
    last_seen_s: float | None = None
    last_heartbeat_s: float | None = None
    heartbeats: int = 0
    lost: int = 0  # times declared lost
    back: int = 0  # times heard again after being lost
    sessions: int = 0  # 1 once heard, +1 per new_session
    longest_silence_s: float = 0.0  # longest gap between two accepted messages


# --------------------------------------------------------------------------------------------
# The guard


def _finite(*values) -> bool:
    isfinite = math.isfinite
    for v in values:
        if not isfinite(v):
            return False
    return True


def _max_abs(*values) -> float:
    return max(abs(v) for v in values)


class InboundGuard:
    """Checks every datagram and message a process receives; see the module docstring.

    profile: CONTROLLER or SIMULATOR (what this process takes from its peer).
    allow: the AllowList of peer (system, component) ids.
    signing: a pymavlink ``MAVLinkSigning`` to share (the connection's ``conn.mav.signing``, after
        ``signing.enable(conn, ...)``), so that the parser checks with the process's own key and
        stream state; or signing_key: a 32-byte key for a stand-alone guard (a fuzzer's).  If
        neither is given, signing is off and signatures are not checked.
    reply_expected: SIMULATOR profile: ``f(time_usec) -> bool``, whether that sample was sent.
    peer_lost_s, session_gap_s: see PEER_LOST_S, SESSION_GAP_S.
    log: one line of text per event (default: stderr).
    """

    def __init__(
        self,
        profile: Profile,
        allow: AllowList,
        *,
        signing: Any = None,
        signing_key: bytes | None = None,
        reply_expected: Callable[[int], bool] | None = None,
        peer_lost_s: float = PEER_LOST_S,
        session_gap_s: float = SESSION_GAP_S,
        log: Callable[[str], None] | None = None,
    ):
        self.profile = profile
        self.allow = allow
        self.reply_expected = reply_expected
        self.peer_lost_s = peer_lost_s
        self.session_gap_s = session_gap_s
        self.log = log or (lambda text: print(text, file=sys.stderr))
        self.counters = GuardCounters()
        self.peer = PeerStatus()
        self.last_reason: str | None = None
        self.on_drop: Callable[[str, Any, str], None] | None = None  # called as on_drop(reason, msg or None, detail)
        self._times: dict[tuple, int] = {}  # (sys, comp, type) -> newest sensor time stamp (µs)
        self._last_timed_s: dict[tuple, float] = {}  # (sys, comp) -> wall time of its last accepted time-stamped message
        self._session_starts: set[int] = set()  # id() of messages that started a new session (until asked)
        self._sig_event: str | None = None
        self.parser = D.MAVLink(None, srcSystem=0, srcComponent=0)
        self.parser.robust_parsing = True
        if signing is not None and signing_key is not None:
            raise ValueError("give signing (a shared pymavlink MAVLinkSigning) or signing_key, not both")
        if signing is not None:
            self.parser.signing = signing
        elif signing_key is not None:
            from mavdob.link.signing import enable_on_parser

            enable_on_parser(self.parser, signing_key)
        self.signing_enabled = self.parser.signing.secret_key is not None
        if self.signing_enabled:
            self._audit_signatures()

    @classmethod
    def for_connection(cls, profile: Profile, conn: Any, allow: AllowList, **kwargs) -> "InboundGuard":
        """A guard that checks signatures the way ``conn`` signs (if ``signing.enable`` was called on it)."""
        signing = getattr(getattr(conn, "mav", None), "signing", None)
        if signing is not None and signing.secret_key is None:
            signing = None
        return cls(profile, allow, signing=signing, **kwargs)

    # -- signing ---------------------------------------------------------------------------------
    def _audit_signatures(self) -> None:
        """Wrap pymavlink's check_signature: classify failures, and undo what a failure stored."""
        check = self.parser.check_signature
        signing = self.parser.signing

        def audited(msgbuf, src_system, src_component):
            saved = dict(signing.stream_timestamps)
            key = (msgbuf[-13], src_system, src_component)
            ok = check(msgbuf, src_system, src_component)
            if not ok:
                after = signing.stream_timestamps.get(key)
                # pymavlink stores the timestamp only once it has passed the replay check
                self._sig_event = BAD_SIGNATURE if after is not None and after != saved.get(key) else REPLAYED_SIGNATURE
                signing.stream_timestamps.clear()
                signing.stream_timestamps.update(saved)
            return ok

        self.parser.check_signature = audited

    # -- raw input -------------------------------------------------------------------------------
    def feed(self, data: bytes, now_s: float, datagram: bool = True) -> list:
        """Parse ``data`` (one UDP datagram, or a chunk of a TCP stream) and return the accepted
        messages in order.  Never raises."""
        c = self.counters
        c.datagrams += 1
        c.bytes += len(data)
        out = []
        parser = self.parser
        try:
            self._sig_event = None
            limit = len(data) + parser.buf_len() + 2  # each parse consumes a frame or at least one byte
            m = parser.parse_char(data)
            for _ in range(limit):
                if m is None:
                    break
                if m.get_type() == "BAD_DATA":
                    self._drop(self._bad_data_reason(m), m, str(getattr(m, "reason", "")))
                elif self.check(m, now_s):
                    out.append(m)
                self._sig_event = None
                m = parser.parse_char(b"")
            if datagram and parser.buf_len() > 0:
                self._drop(TRUNCATED, None, f"{parser.buf_len()} byte(s) of an incomplete frame at the end of a datagram")
                self._reset_parser()
        except Exception as exc:  # the guard must never take the process down
            self._drop(GUARD_ERROR, None, f"{type(exc).__name__}: {exc}")
            self._reset_parser()
        return out

    def _reset_parser(self) -> None:
        p = self.parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = D.HEADER_LEN_V1 + 2

    def _bad_data_reason(self, m) -> str:
        text = str(getattr(m, "reason", ""))
        data = bytes(getattr(m, "data", b"") or b"")
        if text.startswith("Bad prefix") or text.startswith("invalid MAVLink prefix"):
            return GARBAGE
        if text.startswith("invalid MAVLink CRC"):
            return BAD_CRC
        if text.startswith("Invalid signature"):
            if data[:1] == b"\xfe":
                return MAVLINK1
            if len(data) >= 3 and not data[2] & D.MAVLINK_IFLAG_SIGNED:
                return UNSIGNED
            return self._sig_event or BAD_SIGNATURE
        return BAD_FRAMING

    # -- messages --------------------------------------------------------------------------------
    def check(self, msg: Any, now_s: float) -> bool:
        """True: let ``msg`` through (it is counted as accepted and as a sign of the peer's life).
        False: drop it; it is counted under ``last_reason``."""
        try:
            reason = self._classify(msg, now_s)
        except Exception as exc:  # a message of a shape we did not foresee
            reason = GUARD_ERROR
            self._drop(reason, msg, f"{type(exc).__name__}: {exc}")
            return False
        if reason is not None:
            self._drop(reason, msg)
            return False
        self.last_reason = None
        self.counters.accepted += 1
        self._seen(msg, now_s)
        return True

    def drop(self, reason: str, detail: str = "", msg: Any = None) -> bool:
        """Count a drop decided outside the guard (the transport's wrong_address: a datagram that
        is not fed, but counted as one); returns False."""
        if reason == WRONG_ADDRESS:
            self.counters.datagrams += 1
        self._drop(reason, msg, detail)
        return False

    def _drop(self, reason: str, msg: Any, detail: str = "") -> None:
        c = self.counters
        c.dropped[reason] = c.dropped.get(reason, 0) + 1
        self.last_reason = reason
        n = c.dropped[reason]
        if n <= LOG_FIRST:
            what = detail or _describe(msg)
            more = " (further drops of this kind are only counted)" if n == LOG_FIRST else ""
            self.log(f"dropped ({reason}): {what}{more}")
        if self.on_drop is not None:
            try:
                self.on_drop(reason, msg, detail)
            except Exception as exc:  # a hook must not break the guard either
                self.log(f"on_drop hook failed: {type(exc).__name__}: {exc}")

    def _classify(self, msg: Any, now_s: float) -> str | None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return self._bad_data_reason(msg)
        if msg.get_msgId() < 0 or kind.startswith("UNKNOWN"):
            return UNKNOWN_MSGID
        buf = msg.get_msgbuf()
        if buf and buf[0] == 0xFE:
            return MAVLINK1
        if self.signing_enabled and not msg.get_signed():
            return UNSIGNED
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if ids not in self.allow:
            return WRONG_SENDER
        if kind not in self.profile.accepted_types:
            return UNEXPECTED_TYPE
        validate = _VALIDATORS.get(kind)
        if validate is not None:
            reason = validate(self, msg)
            if reason is not None:
                return reason
        if self.profile.sensor_times:
            spec = SENSOR_TIME_FIELDS.get(kind)
            if spec is not None:
                return self._check_time(msg, ids, kind, int(getattr(msg, spec[0])) * spec[1], now_s)
        return None

    def _check_time(self, msg, ids, kind: str, t_us: int, now_s: float) -> str | None:
        key = (ids[0], ids[1], kind)
        last = self._times.get(key)
        if last is not None:
            if t_us < last:
                quiet = now_s - self._last_timed_s.get(ids, now_s)
                if t_us <= SESSION_START_WINDOW_US and quiet >= self.session_gap_s:
                    self._new_session(msg, ids, kind, last, t_us, quiet)
                else:
                    return TIME_BACKWARDS
            elif t_us == last:
                if kind == "HIL_SENSOR":
                    self.counters.notes[TIME_REPEATED] += 1
            elif t_us - last > MAX_TIME_JUMP_US:
                return TIME_JUMP
        self._times[key] = t_us
        self._last_timed_s[ids] = now_s
        return None

    def _new_session(self, msg, ids, kind, last_us, t_us, quiet_s) -> None:
        for key in [k for k in self._times if k[:2] == ids]:
            del self._times[key]
        self.counters.notes[NEW_SESSION] += 1
        self.peer.sessions += 1
        self._session_starts.add(id(msg))
        self.log(
            f"peer {ids[0]}:{ids[1]} started a new session: {kind} time went back from {last_us} µs to {t_us} µs "
            f"after {quiet_s:.1f} s of silence"
        )

    def is_session_start(self, msg: Any) -> bool:
        """Whether ``msg`` (accepted) started a new session of its sender: the process should reset
        what it holds from the previous session before handling it.  Answers once per message."""
        if not self._session_starts:
            return False
        try:
            self._session_starts.remove(id(msg))
            return True
        except KeyError:
            return False

    # -- the peer ----------------------------------------------------------------------------------
    def _seen(self, msg: Any, now_s: float) -> None:
        p = self.peer
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if p.state == "waiting":
            p.first_seen_s = now_s
            p.sessions = max(p.sessions, 1)
            self.log(f"peer {ids[0]}:{ids[1]} heard")
        elif p.state == "lost":
            p.back += 1
            self.log(f"peer {ids[0]}:{ids[1]} back after {now_s - p.last_seen_s:.1f} s of silence")
        if p.last_seen_s is not None:
            p.longest_silence_s = max(p.longest_silence_s, now_s - p.last_seen_s)
        p.state = "up"
        p.ids = ids
        p.last_seen_s = now_s
        if msg.get_type() == "HEARTBEAT":
            p.heartbeats += 1
            p.last_heartbeat_s = now_s

    def tick(self, now_s: float) -> None:
        """Wall-clock duties: declare the peer lost after ``peer_lost_s`` without an accepted message."""
        p = self.peer
        if p.state == "up" and now_s - p.last_seen_s >= self.peer_lost_s:
            p.state = "lost"
            p.lost += 1
            hb = "never" if p.last_heartbeat_s is None else f"{now_s - p.last_heartbeat_s:.1f} s ago"
            self.log(f"peer {p.ids[0]}:{p.ids[1]} lost: nothing accepted for {now_s - p.last_seen_s:.1f} s "
                     f"(last HEARTBEAT {hb})")

    def silence_s(self, now_s: float) -> float | None:
        """Seconds since the last accepted message (None: never heard)."""
        return None if self.peer.last_seen_s is None else now_s - self.peer.last_seen_s

    # -- reports -----------------------------------------------------------------------------------
    def status_text(self) -> str:
        """One line: accepted, drops by reason (non-zero ones), the peer's state."""
        c, p = self.counters, self.peer
        drops = ", ".join(f"{r} {n}" for r, n in c.dropped.items() if n)
        notes = ", ".join(f"{r} {n}" for r, n in c.notes.items() if n)
        who = "" if p.ids is None else f" {p.ids[0]}:{p.ids[1]}"
        text = f"link: {c.accepted} accepted, {c.dropped_total} dropped" + (f" ({drops})" if drops else "")
        if notes:
            text += f"; {notes}"
        return text + f"; peer{who} {p.state}"

    def _peer_summary(self) -> dict:
        p = self.peer
        out = {k: v for k, v in dataclasses.asdict(p).items() if k not in ("first_seen_s", "last_seen_s", "last_heartbeat_s")}
        # the guard's clock is the caller's (monotonic): only differences of it mean anything outside
        out["heard_for_s"] = None if p.first_seen_s is None else p.last_seen_s - p.first_seen_s
        return out

    def summary(self) -> dict:
        """JSON-ready: the "link" key of the processes' --json."""
        c = self.counters
        s = self.parser.signing
        return {
            "profile": self.profile.name,
            "allow": str(self.allow),
            "datagrams": c.datagrams,
            "bytes": c.bytes,
            "accepted": c.accepted,
            "dropped_total": c.dropped_total,
            "dropped": dict(c.dropped),
            "notes": dict(c.notes),
            "peer": self._peer_summary(),
            "signing": {
                "enabled": self.signing_enabled,
                # pymavlink's own counters (MAVLinkSigning)
                "good_signatures": s.goodsig_count,
                "bad_signatures": s.badsig_count,
                "rejected": s.reject_count,
            },
        }


def _describe(msg: Any) -> str:
    if msg is None:
        return "(no message)"
    try:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return f"BAD_DATA {getattr(msg, 'reason', '')}"
        return f"{kind} from {msg.get_srcSystem()}:{msg.get_srcComponent()}"
    except Exception:
        return repr(msg)[:80]


# --------------------------------------------------------------------------------------------
# Field validators: message -> reason or None


def _v_hil_sensor(g: InboundGuard, m) -> str | None:
    acc = (m.xacc, m.yacc, m.zacc)
    gyro = (m.xgyro, m.ygyro, m.zgyro)
    mag = (m.xmag, m.ymag, m.zmag)
    if not _finite(*acc, *gyro, *mag, m.abs_pressure, m.diff_pressure, m.pressure_alt, m.temperature):
        return NOT_FINITE
    if m.time_usec <= 0:  # 0 is MAVLink's "no time stamp": a sample needs one to be answered
        return ABSURD_VALUE
    if _max_abs(*acc) > ACCEL_MAX_M_S2 or _max_abs(*gyro) > GYRO_MAX_RAD_S:
        return ABSURD_VALUE
    bits = m.fields_updated
    if bits & codec.HIL_SENSOR_MAG and _max_abs(*mag) > MAG_MAX_GAUSS:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_ABS_PRESSURE and not PRESSURE_MIN_HPA <= m.abs_pressure <= PRESSURE_MAX_HPA:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_DIFF_PRESSURE and abs(m.diff_pressure) > DIFF_PRESSURE_MAX_HPA:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_PRESSURE_ALT and not PRESSURE_ALT_MIN_M <= m.pressure_alt <= PRESSURE_ALT_MAX_M:
        return ABSURD_VALUE
    if bits & D.HIL_SENSOR_UPDATED_TEMPERATURE and not TEMPERATURE_MIN_C <= m.temperature <= TEMPERATURE_MAX_C:
        return ABSURD_VALUE
    return None


def _v_attitude(g: InboundGuard, m) -> str | None:
    if not _finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed):
        return NOT_FINITE
    tol = ANGLE_TOLERANCE_RAD
    if abs(m.roll) > math.pi + tol or abs(m.pitch) > math.pi / 2 + tol or abs(m.yaw) > math.pi + tol:
        return ABSURD_VALUE
    if _max_abs(m.rollspeed, m.pitchspeed, m.yawspeed) > GYRO_MAX_RAD_S:
        return ABSURD_VALUE
    return None


def _v_local_position(g: InboundGuard, m) -> str | None:
    if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
        return NOT_FINITE
    if _max_abs(m.x, m.y, m.z) > POSITION_MAX_M or _max_abs(m.vx, m.vy, m.vz) > VELOCITY_MAX_M_S:
        return ABSURD_VALUE
    return None


def _geo_ok(lat: int, lon: int, alt_mm: int) -> bool:
    return abs(lat) <= LAT_MAX_DEGE7 and abs(lon) <= LON_MAX_DEGE7 and GEO_ALT_MIN_M <= alt_mm * 1e-3 <= GEO_ALT_MAX_M


def _v_hil_state(g: InboundGuard, m) -> str | None:
    q = m.attitude_quaternion
    if not _finite(*q, m.rollspeed, m.pitchspeed, m.yawspeed):
        return NOT_FINITE
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return ABSURD_VALUE
    if _max_abs(m.rollspeed, m.pitchspeed, m.yawspeed) > GYRO_MAX_RAD_S or not _geo_ok(m.lat, m.lon, m.alt):
        return ABSURD_VALUE
    v_max = VELOCITY_MAX_M_S * 100.0
    if _max_abs(m.vx, m.vy, m.vz) > v_max or max(m.ind_airspeed, m.true_airspeed) > v_max:
        return ABSURD_VALUE
    if _max_abs(m.xacc, m.yacc, m.zacc) > 16000:  # mG: the 16 g of ACCEL_MAX_M_S2
        return ABSURD_VALUE
    return None


def _v_hil_gps(g: InboundGuard, m) -> str | None:
    v_max = VELOCITY_MAX_M_S * 100.0
    if not _geo_ok(m.lat, m.lon, m.alt) or _max_abs(m.vn, m.ve, m.vd) > v_max:
        return ABSURD_VALUE
    if m.vel != 65535 and m.vel > v_max:  # UINT16_MAX: unknown
        return ABSURD_VALUE
    return None


def _v_actuators(g: InboundGuard, m) -> str | None:
    controls = m.controls
    if not _finite(*controls):
        return NOT_FINITE
    if _max_abs(*controls) > CONTROL_MAX:
        return ABSURD_VALUE
    if g.profile.replies and g.reply_expected is not None and not g.reply_expected(int(m.time_usec)):
        return UNEXPECTED_REPLY
    return None


def _v_command_long(g: InboundGuard, m) -> str | None:
    if m.command not in g.profile.commands:
        return REFUSED_COMMAND
    if m.command == D.MAV_CMD_SET_MESSAGE_INTERVAL:
        if not _finite(m.param1, m.param2):
            return NOT_FINITE
        if m.param1 != int(m.param1) or int(m.param1) not in g.profile.interval_msgids:
            return REFUSED_COMMAND
        if not -1.0 <= m.param2 <= SET_INTERVAL_MAX_US:
            return ABSURD_VALUE
    return None


_VALIDATORS: dict[str, Callable[[InboundGuard, Any], str | None]] = {
    "HIL_SENSOR": _v_hil_sensor,
    "ATTITUDE": _v_attitude,
    "LOCAL_POSITION_NED": _v_local_position,
    "HIL_STATE_QUATERNION": _v_hil_state,
    "HIL_GPS": _v_hil_gps,
    "HIL_ACTUATOR_CONTROLS": _v_actuators,
    "COMMAND_LONG": _v_command_long,
}


# --------------------------------------------------------------------------------------------
# Periodic status line


class StatusTicker:
    """Calls ``emit(line_fn())`` every ``every_s`` seconds of wall time (0 or None: never)."""

    def __init__(self, every_s: float | None, emit: Callable[[str], None], line_fn: Callable[[], str]):
        self.every_s = every_s if every_s and every_s > 0 else None
        self.emit = emit
        self.line_fn = line_fn
        self.next_s: float | None = None

    def maybe(self, now_s: float) -> None:
        if self.every_s is None:
            return
        if self.next_s is None:
            self.next_s = now_s + self.every_s
            return
        if now_s >= self.next_s:
            self.emit(self.line_fn())
            self.next_s = max(self.next_s + self.every_s, now_s)




__all__ = [
    "ABSURD_VALUE", "BAD_CRC", "BAD_FRAMING", "BAD_SIGNATURE", "CONTROLLER", "DEFAULT_CONTROLLER_ALLOW",
    "DEFAULT_SIMULATOR_ALLOW", "DROP_REASONS", "GARBAGE", "GUARD_ERROR", "MAVLINK1", "NEW_SESSION", "NOTES",
    "NOT_FINITE", "REASONS", "REFUSED_COMMAND", "REPLAYED_SIGNATURE", "SIMULATOR", "TIME_BACKWARDS", "TIME_JUMP",
    "TIME_REPEATED", "TRUNCATED", "UNEXPECTED_REPLY", "UNEXPECTED_TYPE", "UNKNOWN_MSGID", "UNSIGNED",
    "WRONG_ADDRESS", "WRONG_SENDER", "AllowList", "GuardCounters", "InboundGuard", "PeerStatus", "Profile",
    "StatusTicker",
]
