"""The inbound guard: what each process lets in from its MAVLink link (the feed/check pipeline).

Both processes (``mavdob controller`` and ``mavdob-sim``) pass every datagram through one
``InboundGuard`` before a handler sees it.  The single dispatch point is
``connection.Receiver``: bytes -> ``InboundGuard.feed`` -> accepted messages -> the process's
``handle``.  A fuzzer that calls ``feed`` therefore tests exactly what the processes run.

    guard = InboundGuard(CONTROLLER, AllowList.parse("1:200"))        # or SIMULATOR
    accepted = guard.feed(datagram_bytes, time.monotonic())           # list of pymavlink messages
    guard.counters.dropped["bad_crc"]                                 # drops by reason
    guard.summary()                                                   # JSON-ready, for --json "link"

The parts: the drop reasons (``reasons.py``), what each process takes (``profiles.py``), the
header checks of the cheap path (``wire.py``), the per-message sanity limits with their sources
(``limits.py``), the time and session checks and the peer's liveness (``sessions.py``), the audit
of pymavlink's signature checks (``signing.py``); this module holds the pipeline and the counters.

A bounded cost per hostile datagram.  A genuine datagram holds whole MAVLink 2 frames, back to
back: one (the controller's answer) or a sample's few (the simulator sends ATTITUDE,
LOCAL_POSITION_NED, HIL_SENSOR ... in one datagram).  With ``datagram=True`` (UDP) the guard first
reads only the datagram's length, and then each frame's header bytes, and drops without decoding
anything (``unread`` drops):
  0. oversized (a datagram longer than wire.MAX_DATAGRAM_BYTES, 1472); multiple_frames (the bytes
     after wire.MAX_FRAMES_PER_DATAGRAM frames); per frame: garbage (no frame marker where a frame
     should start: the rest of the datagram); truncated (the frame ends after the datagram does);
     mavlink1 (a v1 marker); unknown_msgid; unsigned (signing on, the header's signed flag clear);
     wrong_sender (the header's system/component ids are not in the allow-list); unexpected_type
     (a message id this process does not take).
Only then does pymavlink decode that frame and check its CRC and signature.  A frame dropped for
any reason loses only itself: the walk goes on at the end its header gives (a damaged length
byte is the exception: it moves the next frame's start, which then reads as garbage or a bad CRC).
So a flood of 64 KB datagrams, or of small frames from a stranger, costs a length test and a few
byte reads each, and is counted: ``dropped_bytes`` and ``drop_time_s`` (the time feed spent on
datagrams from which nothing was accepted) are in the summary.  With ``datagram=False`` (TCP)
bytes are a stream and are parsed frame by frame, and each message is checked from step 1 on.

``feed(data, now_s, datagram=True)`` parses with a pymavlink ``MAVLink`` parser (robust_parsing,
MAVLink 2 ``common`` dialect, signing set up as the process's own, see ``mavdob/link/signing.py``).
Every message parsed then goes through ``check(msg, now_s) -> bool``.  False means the message
is dropped, counted under exactly one reason, and ``last_reason`` says which.  Neither method
raises.  An unexpected exception inside the guard is counted as ``guard_error`` (a fuzzer should
find none) and the data is dropped.

Checks of a parsed message, in this order (the first that fails names the reason):
  1. framing (pymavlink's BAD_DATA, classified from its reason): garbage, bad_framing, bad_crc,
     truncated; signing (when a key is set): unsigned, bad_signature, replayed_signature;
  2. unknown_msgid; mavlink1; unsigned (for messages given to ``check`` directly);
  3. wrong_sender: the (system id, component id) is not in the allow-list;
  4. unexpected_type: not a message this process takes from its peer (the profile's list).  So
     FILE_TRANSFER_PROTOCOL, LOG_REQUEST_*, PARAM_*, MISSION_* ... never reach a handler, and no
     handler of ours opens a file;
  5. refused_command: a COMMAND_LONG other than MAV_CMD_SET_MESSAGE_INTERVAL, or one for a
     message id the simulator does not stream;
  6. not_finite, absurd_value (``limits.py``);
  7. time (``sessions.py``): time_backwards, time_jump, unexpected_reply (an HIL_ACTUATOR_CONTROLS
     answering a sensor sample that was never sent).

Accepted, but counted under ``notes``: time_repeated, new_session, time_resync (``sessions.py``).
The peer: up / lost / back (``sessions.PeerWatch``): ``tick(now_s)`` declares it lost after
``peer_lost_s`` (2 s) of silence, and the next accepted message brings it back.

Signing and pymavlink.  A new signing stream whose first timestamp is older than this process's
start is replayed_signature (``signing.py`` says why).  pymavlink's ``check_signature`` stores a stream's new timestamp *before*
it compares the signature.  A forged packet with a far-future timestamp would then make every
genuine packet of that stream look replayed.  The guard wraps the parser's ``check_signature`` (``signing.audit_signatures``)
(pymavlink still does the check) and restores the stream timestamps whenever the check fails.
It also uses the state pymavlink leaves behind to tell a replayed or stale timestamp
(replayed_signature) from a wrong key or a damaged signature (bad_signature).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from mavdob.link import codec, signing
from mavdob.link.identity import DEFAULT_CONTROLLER_ALLOW, DEFAULT_SIMULATOR_ALLOW, AllowList  # noqa: F401
from mavdob.link.limits import VALIDATORS
from mavdob.link.status import StatusTicker, guard_status_text, guard_summary  # noqa: F401  (StatusTicker: part of this module's interface)
from mavdob.link.reasons import *  # noqa: F401,F403  (the reason names are part of this module's interface)
from mavdob.link.reasons import (
    BAD_CRC, BAD_FRAMING, BAD_SIGNATURE, DROP_REASONS, GARBAGE, GUARD_ERROR, MAVLINK1, MULTIPLE_FRAMES, NOTES,
    REPLAYED_SIGNATURE,
    TRUNCATED, UNEXPECTED_TYPE, UNKNOWN_MSGID, UNSIGNED, WRONG_ADDRESS, WRONG_SENDER,
)
from mavdob.link.profiles import CONTROLLER, SIMULATOR, Profile  # noqa: F401  (part of this module's interface)
from mavdob.link.wire import (  # noqa: F401  (part of this module's interface)
    MAX_DATAGRAM_BYTES, MAX_FRAME_BYTES, MAX_FRAMES_PER_DATAGRAM, V1_MAGIC, V2_HEADER_BYTES, datagram_reason, describe_raw,
    frame_reason,
)
from mavdob.link.sessions import (  # noqa: F401  (part of this module's interface)
    MAX_TIME_JUMP_US, PEER_LOST_S, SENSOR_TIME_FIELDS, SESSION_GAP_S, SESSION_START_WINDOW_US, PeerStatus, PeerWatch,
    TimeChecks,
)

D = codec.DIALECT
LOG_FIRST = 3  # drops of each reason logged in full; later ones are only counted

# --------------------------------------------------------------------------------------------
# Counters


@dataclass
class GuardCounters:
    datagrams: int = 0  # datagrams (UDP) or chunks (TCP) fed
    bytes: int = 0
    accepted: int = 0  # messages let through
    decoded: int = 0  # datagrams (UDP) handed to pymavlink's parser: the others were dropped unread
    unread_drops: int = 0  # datagrams dropped from their length and header bytes alone
    dropped_bytes: int = 0  # bytes of the datagrams (chunks) from which nothing was accepted
    drop_time_s: float = 0.0  # time feed spent on those datagrams (perf_counter)
    dropped: dict = field(default_factory=lambda: {r: 0 for r in DROP_REASONS})
    notes: dict = field(default_factory=lambda: {n: 0 for n in NOTES})

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


# --------------------------------------------------------------------------------------------
# The guard


class InboundGuard:
    """Checks every datagram and message a process receives; see the module docstring.

    profile: CONTROLLER or SIMULATOR (what this process takes from its peer).
    allow: the AllowList of peer (system, component) ids.
    signing: a pymavlink ``MAVLinkSigning`` to share (the connection's ``conn.mav.signing``, after
        ``signing.enable(conn, ...)``), so that the parser checks with the process's own key and
        stream state; or signing_key: a 32-byte key for a stand-alone guard (a fuzzer's).  If
        neither is given, signing is off and signatures are not checked.
    reply_expected: SIMULATOR profile: ``f(time_usec) -> bool``, whether that sample was sent.
    peer_lost_s, session_gap_s: see sessions.PEER_LOST_S, sessions.SESSION_GAP_S.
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
        self.log = log or (lambda text: print(text, file=sys.stderr))
        self.counters = GuardCounters()
        self.peer = PeerStatus()
        self.times = TimeChecks(self.counters.notes, self.peer, lambda text: self.log(text), session_gap_s)
        self.watch = PeerWatch(self.peer, lambda text: self.log(text), peer_lost_s)
        self.last_reason: str | None = None
        self.on_drop: Callable[[str, Any, str], None] | None = None  # called as on_drop(reason, msg or None, detail)
        self._type_ids = frozenset(getattr(D, f"MAVLINK_MSG_ID_{name}") for name in profile.accepted_types)
        # per message id taken: (type, its validator or None, its sensor time field or None, that
        # field's factor to µs), what _walk checks a decoded frame with
        self._takes = {getattr(D, f"MAVLINK_MSG_ID_{name}"): (name, VALIDATORS.get(name), *_time_spec(profile, name))
                       for name in profile.accepted_types}
        self._sig_event: str | None = None
        self._drops = 0  # drops so far (all reasons): feed tells from it whether a datagram was dropped
        self.parser = D.MAVLink(None, srcSystem=0, srcComponent=0)
        self.parser.robust_parsing = True
        if signing is not None and signing_key is not None:
            raise ValueError("give signing (a shared pymavlink MAVLinkSigning) or signing_key, not both")
        if signing is not None:
            self.parser.signing = signing
        elif signing_key is not None:
            from mavdob.link.signing import enable_on_parser

            enable_on_parser(self.parser, signing_key, wall_clock=True)
        self.signing_enabled = self.parser.signing.secret_key is not None
        self._sign_batch = None  # (begin, end) of a WallClockSigning's one clock read per datagram
        if self.signing_enabled:
            self._audit_signatures()
            s = self.parser.signing
            if hasattr(s, "begin_batch"):
                self._sign_batch = (s.begin_batch, s.end_batch)

    @property
    def peer_lost_s(self) -> float:
        return self.watch.peer_lost_s

    @property
    def session_gap_s(self) -> float:
        return self.times.session_gap_s

    @classmethod
    def for_connection(cls, profile: Profile, conn: Any, allow: AllowList, **kwargs) -> "InboundGuard":
        """A guard that checks signatures the way ``conn`` signs (if ``signing.enable`` was called on it)."""
        signing = getattr(getattr(conn, "mav", None), "signing", None)
        if signing is not None and signing.secret_key is None:
            signing = None
        return cls(profile, allow, signing=signing, **kwargs)

    # -- signing ---------------------------------------------------------------------------------
    def _audit_signatures(self) -> None:
        """pymavlink still checks every signature; ``signing.audit_signatures`` classifies its
        failures into _sig_event, undoes what a failure stored, and refuses a new stream signed
        before this process started."""
        signing.audit_signatures(self.parser, self._signature_event)

    def _signature_event(self, reason: str) -> None:
        self._sig_event = reason

    # -- raw input -------------------------------------------------------------------------------
    def feed(self, data: bytes | memoryview, now_s: float, datagram: bool = True, size: int | None = None) -> list:
        """Parse ``data`` (one UDP datagram, or a chunk of a TCP stream) and return the accepted
        messages in order.  Never raises.  ``data`` may be a view of the caller's receive buffer:
        nothing keeps a reference to it after the call.  ``size``: the datagram's real length when
        only its first bytes were read (``connection.Receiver`` reads at most MAX_DATAGRAM_BYTES + 1)."""
        t0 = time.perf_counter()
        c = self.counters
        c.datagrams += 1
        size = len(data) if size is None else size
        c.bytes += size
        drops = self._drops
        out: list = []
        try:
            if not datagram:
                out = self._parse(data, now_s)
            elif size > MAX_DATAGRAM_BYTES:
                c.unread_drops += 1
                self._drop(datagram_reason(size), None, raw=data, size=size)
            else:
                out = self._walk(data, now_s)
        except Exception as exc:  # the guard must never take the process down
            self._drop(GUARD_ERROR, None, f"{type(exc).__name__}: {exc}")
            self._reset_parser()
        if self._drops != drops and not out:
            c.dropped_bytes += size
            c.drop_time_s += time.perf_counter() - t0
        return out

    def _walk(self, data, now_s: float) -> list:
        """The frames of one datagram, in order: each is dropped from its header bytes, or decoded
        by pymavlink and checked; a frame dropped costs only itself (module docstring).

        A genuine frame is decoded and checked here, in one loop with what it needs looked up
        once per datagram (this runs for every frame either process receives); a frame whose
        header says drop goes to ``wire.frame_reason`` for the reason.  With signing on, the
        stream clock is read once per datagram (``signing.WallClockSigning.begin_batch``)
        instead of twice per frame in pymavlink's ``check_signature``."""
        c = self.counters
        out = []
        n = len(data)
        start = frames = 0
        signing_enabled, allow, type_ids, takes = self.signing_enabled, self.allow, self._type_ids, self._takes
        decode = self.parser.decode
        batch = self._sign_batch
        if batch is not None:
            batch[0]()
        try:
            while start < n:
                if frames == MAX_FRAMES_PER_DATAGRAM:
                    c.unread_drops += 1
                    self._drop(MULTIPLE_FRAMES, None, f"{n - start} byte(s) after {frames} frames in one datagram")
                    break
                frames += 1
                reason, end = frame_reason(data, start, signing_enabled, allow, type_ids)
                if reason is not None:
                    c.unread_drops += 1
                    self._drop(reason, None, raw=data[start:end], size=end - start)
                    start = end
                    continue
                c.decoded += 1
                frame = bytearray(data[start:end])
                start = end
                # pymavlink decodes the frame (header, CRC, signature) as its parse_char would, without
                # the stream buffer; then the content checks
                self._sig_event = None
                try:
                    if frame[2] & _NOT_SIGNED_FLAG:
                        raise D.MAVError(f"invalid incompat_flags 0x{frame[2]:x}")  # as pymavlink's __parse_char_legacy
                    m = decode(frame)
                except D.MAVError as exc:
                    m = D.MAVLink_bad_data(frame, exc.message)
                    self._drop(self._bad_data_reason(m), m, str(m.reason))
                    continue
                kind, validate, time_field, factor = takes[frame[7] | frame[8] << 8 | frame[9] << 16]
                ids = (frame[5], frame[6])  # the header's sender, which pymavlink's decode read too
                try:
                    reason = None if validate is None else validate(self, m)
                    if reason is None and time_field is not None:
                        reason = self.times.check(m, ids, kind, int(getattr(m, time_field)) * factor, now_s)
                except Exception as exc:  # a message of a shape we did not foresee
                    self._drop(GUARD_ERROR, m, f"{type(exc).__name__}: {exc}")
                    continue
                if reason is not None:
                    self._drop(reason, m)
                    continue
                self.last_reason = None
                c.accepted += 1
                self.watch.seen(m, now_s, kind, ids)
                out.append(m)
        finally:
            if batch is not None:
                batch[1]()
        return out

    def _parse(self, data: bytes, now_s: float) -> list:
        """A chunk of a TCP stream: pymavlink's parser keeps what is left of a frame for the next chunk."""
        out = []
        parser = self.parser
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
        return self._accept(msg, now_s, self._classify)

    def _accept(self, msg: Any, now_s: float, classify) -> bool:
        try:
            reason = classify(msg, now_s)
        except Exception as exc:  # a message of a shape we did not foresee
            reason = GUARD_ERROR
            self._drop(reason, msg, f"{type(exc).__name__}: {exc}")
            return False
        if reason is not None:
            self._drop(reason, msg)
            return False
        self.last_reason = None
        self.counters.accepted += 1
        self.watch.seen(msg, now_s)
        return True

    def drop(self, reason: str, detail: str = "", msg: Any = None) -> bool:
        """Count a drop decided outside the guard (the transport's wrong_address: a datagram that
        is not fed, but counted as one); returns False."""
        if reason == WRONG_ADDRESS:
            self.counters.datagrams += 1
        self._drop(reason, msg, detail)
        return False

    def _drop(self, reason: str, msg: Any, detail: str = "", raw=None, size: int = 0) -> None:
        c = self.counters
        self._drops += 1
        n = c.dropped[reason] = c.dropped.get(reason, 0) + 1
        self.last_reason = reason
        if n <= LOG_FIRST:
            what = detail or (describe_raw(raw, size) if raw is not None else _describe(msg))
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
        if buf and buf[0] == V1_MAGIC:
            return MAVLINK1
        if self.signing_enabled and not msg.get_signed():
            return UNSIGNED
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if ids not in self.allow:
            return WRONG_SENDER
        if kind not in self.profile.accepted_types:
            return UNEXPECTED_TYPE
        return self._content_reason(msg, now_s, kind, ids)

    def _content_reason(self, msg: Any, now_s: float, kind: str | None = None, ids: tuple | None = None) -> str | None:
        """Steps 5-7 (the header's checks are done): values, commands, time."""
        if kind is None:
            kind = msg.get_type()
            ids = (msg.get_srcSystem(), msg.get_srcComponent())
        validate = VALIDATORS.get(kind)
        if validate is not None:
            reason = validate(self, msg)
            if reason is not None:
                return reason
        if self.profile.sensor_times:
            spec = SENSOR_TIME_FIELDS.get(kind)
            if spec is not None:
                return self.times.check(msg, ids, kind, int(getattr(msg, spec[0])) * spec[1], now_s)
        return None

    def is_session_start(self, msg: Any) -> bool:
        """Whether ``msg`` (accepted) started a new session of its sender, or took its stream back
        after a forged time stamp (``sessions.py``): the process should reset what it holds from
        before handling it.  Answers once per message."""
        return self.times.is_session_start(msg)

    # -- the peer ----------------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Wall-clock duties: declare the peer lost after ``peer_lost_s`` without an accepted message."""
        self.watch.tick(now_s)

    def silence_s(self, now_s: float) -> float | None:
        """Seconds since the last accepted message (None: never heard)."""
        return None if self.peer.last_seen_s is None else now_s - self.peer.last_seen_s

    # -- reports (mavdob/link/status.py) -----------------------------------------------------------
    def status_text(self) -> str:
        """One line: accepted, drops by reason (non-zero ones), their cost, the peer's state."""
        return guard_status_text(self)

    def summary(self) -> dict:
        """JSON-ready: the "link" key of the processes' --json."""
        return guard_summary(self)


_NOT_SIGNED_FLAG = ~D.MAVLINK_IFLAG_SIGNED  # incompat flags other than signed: pymavlink's parser refuses them


def _time_spec(profile: Profile, kind: str) -> tuple[str | None, int]:
    """(sensor time field, factor to µs) of a message type the profile checks the time of, else (None, 1)."""
    spec = SENSOR_TIME_FIELDS.get(kind) if profile.sensor_times else None
    return (None, 1) if spec is None else spec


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
__all__ = [
    "ABSURD_VALUE", "BAD_CRC", "BAD_FRAMING", "BAD_SIGNATURE", "CONTROLLER", "DEFAULT_CONTROLLER_ALLOW",
    "DEFAULT_SIMULATOR_ALLOW", "DROP_REASONS", "GARBAGE", "GUARD_ERROR", "MAVLINK1", "MAX_DATAGRAM_BYTES", "MAX_FRAME_BYTES",
    "MAX_FRAMES_PER_DATAGRAM",
    "MULTIPLE_FRAMES", "NEW_SESSION", "NOTES", "NOT_FINITE", "OVERSIZED", "REASONS", "REFUSED_COMMAND",
    "REPLAYED_SIGNATURE", "SIMULATOR", "TIME_BACKWARDS", "TIME_JUMP", "TIME_REPEATED", "TIME_RESYNC", "TRUNCATED",
    "UNEXPECTED_REPLY", "UNEXPECTED_TYPE", "UNKNOWN_MSGID", "UNSIGNED", "WRONG_ADDRESS", "WRONG_SENDER", "AllowList",
    "GuardCounters", "InboundGuard", "PeerStatus", "Profile", "StatusTicker",
]
