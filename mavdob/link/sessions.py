"""The guard's time and session checks, and the peer's liveness (``guard.py``, step 7).

``TimeChecks`` holds, per sender and message type, the newest sensor time stamp accepted, and
decides for each new one:
  * older than the newest: ``time_backwards``, except in two cases where it is accepted and the
    checks start again from it (``is_session_start(msg)`` then tells the process to forget what
    it holds):
      - a new session: a time at most SESSION_START_WINDOW_US (1 s) after at least
        ``session_gap_s`` (0.5 s) of silence from that peer (the peer restarted);
      - a resynchronisation: RESYNC_SAMPLES (3) messages in a row from that sender, each more
        than RESYNC_MIN_LEAD_US (20 ms) older than the newest but none older than the one before,
        with nothing of that type accepted in between.  The newest time was then not the peer's own: a forged or damaged message
        with a time stamp ahead (inside MAX_TIME_JUMP_US) was accepted once, and the genuine
        stream keeps arriving behind it.  Without this, one unsigned forged HIL_SENSOR 59 s
        ahead would lock the controller out (issue 12, item 7).  A live simulator sends
        a new sample every period, or re-sends the current one every --resend-interval, so it
        is taken back within 3 periods (real time) or 3 re-sends (lockstep: 0.6 s).  A forged
        time stamp less than 20 ms ahead is not resynchronised: the genuine stream catches up
        with it within 20 ms of sim time (in lockstep, 20 samples, each after a reply timeout).
  * equal: accepted (HIL_SENSOR: counted as time_repeated, a re-sent sample);
  * more than MAX_TIME_JUMP_US ahead: ``time_jump``.

``PeerWatch`` keeps the peer's state: waiting (never heard) / up / lost, from the accepted
messages and the wall clock (``tick``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from mavdob.link.reasons import NEW_SESSION, TIME_BACKWARDS, TIME_JUMP, TIME_REPEATED, TIME_RESYNC

MAX_TIME_JUMP_US = 60_000_000  # 60 s: far more than any pause of a live link
SESSION_START_WINDOW_US = 1_000_000  # a new session's first sensor time stamps are in its first second
SESSION_GAP_S = 0.5  # ...and come after this much silence (wall clock) from that peer
RESYNC_SAMPLES = 3  # messages in a row behind a forged newest time stamp that take the stream back
RESYNC_MIN_LEAD_US = 20_000  # ...when the newest is this far ahead of them: 4x the 5 ms by which the proxy's reorder fault holds a datagram back
PEER_LOST_S = 2.0  # no accepted message for this long (wall clock): the peer is lost (2 missed 1 Hz HEARTBEATs)

# Sensor time stamps the controller checks: message type -> (field, factor to µs)
SENSOR_TIME_FIELDS: dict[str, tuple[str, int]] = {
    "HIL_SENSOR": ("time_usec", 1),
    "HIL_STATE_QUATERNION": ("time_usec", 1),
    "HIL_GPS": ("time_usec", 1),
    "ATTITUDE": ("time_boot_ms", 1000),
    "LOCAL_POSITION_NED": ("time_boot_ms", 1000),
}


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


class TimeChecks:
    """The sensor time stamps of each sender and message type; see the module docstring.

    notes: the guard's notes counters (time_repeated, new_session, time_resync are added to it);
    peer: the guard's PeerStatus (its ``sessions`` count); log: one line per event."""

    def __init__(self, notes: dict, peer: PeerStatus, log: Callable[[str], None], session_gap_s: float = SESSION_GAP_S):
        self.notes = notes
        self.peer = peer
        self.log = log
        self.session_gap_s = session_gap_s
        self._times: dict[tuple, int] = {}  # (sys, comp, type) -> newest sensor time stamp (µs)
        self._last_timed_s: dict[tuple, float] = {}  # (sys, comp) -> wall time of its last accepted time-stamped message
        self._behind: dict[tuple, tuple[int, int]] = {}  # (sys, comp, type) -> (last time behind, how many in a row)
        self._session_starts: set[int] = set()  # id() of messages that started a new session (until asked)

    def check(self, msg: Any, ids: tuple, kind: str, t_us: int, now_s: float) -> str | None:
        """None: accept ``msg`` (its time stamp becomes the newest), else the drop reason."""
        key = (ids[0], ids[1], kind)
        last = self._times.get(key)
        if last is not None:
            if t_us < last:
                quiet = now_s - self._last_timed_s.get(ids, now_s)
                if t_us <= SESSION_START_WINDOW_US and quiet >= self.session_gap_s:
                    self._new_session(msg, ids, kind, last, t_us, quiet)
                elif not self._resync(msg, key, last, t_us):
                    return TIME_BACKWARDS
            elif t_us - last > MAX_TIME_JUMP_US:
                return TIME_JUMP
            elif t_us == last and kind == "HIL_SENSOR":
                self.notes[TIME_REPEATED] += 1
        self._behind.pop(key, None)
        self._times[key] = t_us
        self._last_timed_s[ids] = now_s
        return None

    def _resync(self, msg: Any, key: tuple, last_us: int, t_us: int) -> bool:
        if last_us - t_us <= RESYNC_MIN_LEAD_US:
            return False  # within what a live link reorders: an ordinary late message
        previous = self._behind.get(key)
        run = previous[1] + 1 if previous is not None and previous[0] <= t_us else 1
        self._behind[key] = (t_us, run)
        if run < RESYNC_SAMPLES:
            return False
        self.notes[TIME_RESYNC] += 1
        self._session_starts.add(id(msg))
        self.log(f"peer {key[0]}:{key[1]}: {key[2]} stream behind the newest time stamp ({last_us} µs) for "
                 f"{run} messages in a row: that one was not the peer's; taking the stream back at {t_us} µs")
        return True

    def _new_session(self, msg, ids, kind, last_us, t_us, quiet_s) -> None:
        for key in [k for k in self._times if k[:2] == ids]:
            del self._times[key]
        self.notes[NEW_SESSION] += 1
        self.peer.sessions += 1
        self._session_starts.add(id(msg))
        self.log(
            f"peer {ids[0]}:{ids[1]} started a new session: {kind} time went back from {last_us} µs to {t_us} µs "
            f"after {quiet_s:.1f} s of silence"
        )

    def is_session_start(self, msg: Any) -> bool:
        """Whether ``msg`` (accepted) started a new session of its sender, or took its stream back
        (a resync): the process should reset what it holds from before.  Answers once per message."""
        if not self._session_starts:
            return False
        try:
            self._session_starts.remove(id(msg))
            return True
        except KeyError:
            return False


class PeerWatch:
    """The peer's liveness from the accepted messages (``seen``) and the wall clock (``tick``)."""

    def __init__(self, peer: PeerStatus, log: Callable[[str], None], peer_lost_s: float = PEER_LOST_S):
        self.peer = peer
        self.log = log
        self.peer_lost_s = peer_lost_s

    def seen(self, msg: Any, now_s: float, kind: str | None = None, ids: tuple | None = None) -> None:
        """An accepted message; kind and ids (its type and sender), when the caller has them already."""
        p = self.peer
        if ids is None:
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
        if (kind or msg.get_type()) == "HEARTBEAT":
            p.heartbeats += 1
            p.last_heartbeat_s = now_s

    def tick(self, now_s: float) -> None:
        """Declare the peer lost after ``peer_lost_s`` without an accepted message."""
        p = self.peer
        if p.state == "up" and now_s - p.last_seen_s >= self.peer_lost_s:
            p.state = "lost"
            p.lost += 1
            hb = "never" if p.last_heartbeat_s is None else f"{now_s - p.last_heartbeat_s:.1f} s ago"
            self.log(f"peer {p.ids[0]}:{p.ids[1]} lost: nothing accepted for {now_s - p.last_seen_s:.1f} s "
                     f"(last HEARTBEAT {hb})")
