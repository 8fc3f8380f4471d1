"""MAVLink 2 message signing for both processes, done by pymavlink.

Every signature is made and checked by pymavlink: ``conn.setup_signing`` (``mavutil.mavfile``)
sets the key, the link id and the initial timestamp, and ``MAVLink.check_signature`` checks what
arrives.  This module only loads the key and passes it on.  It never writes a signature itself.

Key file (``--signing-key FILE``).  The key is never given on the command line, where other users
can read it in the process list.  The file is read once, at start-up:

  * exactly 32 bytes: the key itself (raw bytes), e.g. ``head -c 32 /dev/urandom > link.key``;
  * otherwise, once surrounding white space is stripped, 64 hexadecimal digits: the key in hex;
  * otherwise, the stripped text (UTF-8) is a passphrase, and the key is ``sha256(passphrase)``.
    MAVProxy's ``signing setup PASSPHRASE`` and QGroundControl derive their keys the same way.

Caution: a passphrase of exactly 32 bytes with no newline after it is read as a raw key.  Either
way both processes read the file the same way.  An empty file is an error.  A file that other
users can read only gets a warning.

Timestamps (issue 12, items 3 and 4).  pymavlink's initial timestamp is the wall-clock time since
1 January 2015 in 10 µs units, and it adds one for each message signed, and it rejects a new stream
that starts more than one minute behind its own timestamp.  At 5 000 messages a second a stream
then falls behind the wall clock by 0.95 s every second, so a peer that starts a minute later
never accepts it.  Here the timestamp a message is signed with is max(next tick, wall clock)
(``WallClockSigning``): it still increases by at least one per message, as the protocol asks, and
never falls behind the wall clock.

Replays into a restarted process.  pymavlink's stream table (the last timestamp per link id,
system id, component id) starts empty in a new process, so anything captured in the minute before
would be accepted again.  We chose the start-up rule over keeping the table in a file: a new
stream whose first timestamp is older than this process's start (``not_before``) is refused as
replayed_signature (``guard.py``).  Since every genuine message is now signed at or after the wall
clock of its sending, nothing genuine is older than a process that receives it; a datagram signed
before the process started is a replay.  The rule needs no state on disk (nothing to write per
message, nothing lost to a kill -9, nothing to corrupt or to protect besides the key), at one
cost: a peer on another host whose clock is d seconds behind ours is accepted d seconds after
we start (on one host, d = 0).
"""

from __future__ import annotations

import hashlib
import os
import stat
import sys
import time
from pathlib import Path
from typing import Any, Callable

KEY_LENGTH = 32  # MAVLink 2 signing uses a 32-byte secret key (SHA-256)
CONTROLLER_LINK_ID = 1  # our link id when we sign (one link per process): the controller's...
SIMULATOR_LINK_ID = 2  # ...and the simulator's, so that a tlog tells the two streams apart


SIGNING_EPOCH_S = 1_420_070_400  # 1 January 2015 00:00 UTC: the MAVLink 2 signing timestamp's origin
TICKS_PER_S = 100_000  # the signing timestamp counts 10 µs units
START_BEHIND_ENV = "MAVDOB_TEST_SIGNING_START_BEHIND_S"  # tests only: start the tick counter this far behind the wall clock


def wall_ticks(now_s: float | None = None) -> int:
    """The wall clock (``time.time()`` unless given) as a signing timestamp: 10 µs units since 2015."""
    now_s = time.time() if now_s is None else now_s
    return int((max(now_s, SIGNING_EPOCH_S) - SIGNING_EPOCH_S) * TICKS_PER_S)


class WallClockSigning:
    """pymavlink's ``MAVLinkSigning`` state, whose ``timestamp`` never falls behind the wall clock.

    pymavlink signs with ``mav.signing.timestamp`` and then adds one (``sign_packet``), and compares
    a new stream with it (``check_signature``).  Reading ``timestamp`` here gives max(the stored
    tick, the wall clock now), so each message is signed with max(next tick, wall clock); the frames
    of one datagram read the clock once (``begin_batch``).  Every
    other attribute is the one pymavlink set up.  ``not_before``: the wall clock when signing was
    set up (the process's start), for the guard's start-up rule (module docstring)."""

    def __init__(self, base, clock=time.time):
        self.__dict__.update({k: v for k, v in vars(base).items() if k != "timestamp"})
        self._ticks = int(base.timestamp)
        self._clock = clock
        self._batch = False
        self.not_before = wall_ticks(clock())

    def begin_batch(self) -> None:
        """The messages signed until ``end_batch`` (one datagram's frames, ``connection.send_frames``)
        take the wall clock read once, now: the first is signed with max(next tick, wall clock) and
        each next one with one tick more.  pymavlink reads the timestamp twice per message signed;
        the frames of a datagram are signed within microseconds of each other."""
        now = int((self._clock() - SIGNING_EPOCH_S) * TICKS_PER_S)
        if now > self._ticks:
            self._ticks = now
        self._batch = True

    def end_batch(self) -> None:
        self._batch = False

    @property
    def timestamp(self) -> int:
        if self._batch:
            return self._ticks
        now = int((self._clock() - SIGNING_EPOCH_S) * TICKS_PER_S)  # wall_ticks, inline: read twice per message
        return self._ticks if self._ticks > now else now

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._ticks = int(value)


class KeyFileError(ValueError):
    """The --signing-key file cannot be read or holds no usable key."""


def key_from_bytes(data: bytes) -> bytes:
    """The 32-byte key a key file's contents stand for (see the module docstring)."""
    if len(data) == KEY_LENGTH:
        return bytes(data)
    text = data.strip()
    if not text:
        raise KeyFileError("the key file is empty")
    if len(text) == 2 * KEY_LENGTH:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    return hashlib.sha256(text).digest()


def passphrase_key(passphrase: str) -> bytes:
    """sha256 of a passphrase: the key MAVProxy ('signing setup') and QGroundControl derive."""
    return hashlib.sha256(passphrase.strip().encode("utf-8")).digest()


def load_key(path: str | os.PathLike, warn=None) -> bytes:
    """Read the key file ``path`` (and no other file).  Raises KeyFileError with the reason."""
    p = Path(path)
    try:
        # O_NONBLOCK: a FIFO or a device given as the key file must not hang the start-up
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise KeyFileError(f"cannot read the signing key file {p}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"the signing key file {p} is not a regular file")
        data = os.read(fd, 1 << 16)  # a key file is small
    except OSError as exc:
        raise KeyFileError(f"cannot read the signing key file {p}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if st.st_mode & (stat.S_IRGRP | stat.S_IROTH):
        (warn or (lambda text: print(text, file=sys.stderr)))(
            f"warning: the signing key file {p} can be read by other users (chmod 600 it)"
        )
    try:
        return key_from_bytes(data)
    except KeyFileError as exc:
        raise KeyFileError(f"{p}: {exc}") from None


def key_id(key: bytes) -> str:
    """A short fingerprint of a key for logs and summaries (the first 8 hex digits of sha256(key));
    the key itself is never printed."""
    return hashlib.sha256(b"mavdob key id:" + key).hexdigest()[:8]


def refuse_unsigned(mav: Any, msg_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``.  With signing on, every unsigned message is
    refused, HEARTBEAT included.  pymavlink also calls it for a message whose signature failed,
    and refuses that one too."""
    return False


def _mavutil():
    os.environ["MAVLINK20"] = "1"  # as connection.open_link: mavutil must pick the MAVLink 2 dialects
    from pymavlink import mavutil

    return mavutil


def enable(conn: Any, key: bytes, link_id: int) -> None:
    """Sign everything ``conn`` sends and require valid signatures on what it receives.  Calls
    pymavlink's ``conn.setup_signing`` with our refusing ``allow_unsigned_callback`` and pymavlink's
    own initial timestamp, then keeps its timestamp at or above the wall clock (WallClockSigning).
    The environment variable MAVDOB_TEST_SIGNING_START_BEHIND_S (tests only) starts the tick
    counter that many seconds behind the wall clock, as a process signing with stock pymavlink
    would be after running a while."""
    if len(key) != KEY_LENGTH:
        raise ValueError(f"a MAVLink signing key has {KEY_LENGTH} bytes, got {len(key)}")
    behind_s = float(os.environ.get(START_BEHIND_ENV, "0") or 0)
    initial = wall_ticks(time.time() - behind_s) if behind_s else None
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=refuse_unsigned, link_id=link_id,
                       initial_timestamp=initial)
    conn.mav.signing = WallClockSigning(conn.mav.signing)


def enable_on_parser(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = False, wall_clock: bool = False) -> None:
    """The same set-up on a bare pymavlink ``MAVLink`` object (a parser with no connection, e.g. a
    fuzzer's ``InboundGuard``).  It runs pymavlink's ``mavfile.setup_signing`` on a stand-in that
    holds only ``mav``, so the initial timestamp is computed exactly as ``enable`` computes it.
    wall_clock: keep the timestamp at or above the wall clock, as ``enable`` does (without it, the
    stock pymavlink tick counter: what tests use to play a stock sender)."""
    if len(key) != KEY_LENGTH:
        raise ValueError(f"a MAVLink signing key has {KEY_LENGTH} bytes, got {len(key)}")

    class _Holder:
        pass

    holder = _Holder()
    holder.mav = mav
    _mavutil().mavfile.setup_signing(
        holder, key, sign_outgoing=sign_outgoing, allow_unsigned_callback=refuse_unsigned, link_id=link_id
    )
    if wall_clock:
        mav.signing = WallClockSigning(mav.signing)


def audit_signatures(parser: Any, on_event: Callable[[str], None]) -> None:
    """Wrap a parser's ``check_signature`` (pymavlink still does every check) for the inbound guard
    (``guard.py``, "Signing and pymavlink"): a failure is named to ``on_event`` as bad_signature
    (a wrong key or a damaged signature: pymavlink had stored the stream's new timestamp) or
    replayed_signature (a stale timestamp), and the stream timestamp the failure stored is undone,
    so that a forged far-future timestamp cannot lock the genuine stream out.  A new stream signed
    before this process started is replayed_signature without a check ("Replays" above)."""
    from mavdob.link.reasons import BAD_SIGNATURE, REPLAYED_SIGNATURE

    check = parser.check_signature
    signing = parser.signing
    not_before = getattr(signing, "not_before", None)

    def audited(msgbuf, src_system, src_component):
        # pymavlink's check touches one entry of the table, this stream's: only that one is
        # kept for the undo (not a copy of the whole table per message)
        stamps = signing.stream_timestamps
        key = (msgbuf[-13], src_system, src_component)
        before = stamps.get(key)
        if not_before is not None and before is None and _signed_at(msgbuf) < not_before:
            on_event(REPLAYED_SIGNATURE)  # a new stream signed before this process started
            return False
        ok = check(msgbuf, src_system, src_component)
        if not ok:
            after = stamps.get(key)
            # pymavlink stores the timestamp only once it has passed the replay check
            on_event(BAD_SIGNATURE if after is not None and after != before else REPLAYED_SIGNATURE)
            if before is None:
                stamps.pop(key, None)
            else:
                stamps[key] = before
        return ok

    parser.check_signature = audited


def _signed_at(msgbuf) -> int:
    """The signing timestamp of a signed frame (its 6 bytes before the 6-byte signature)."""
    return int.from_bytes(bytes(msgbuf[-12:-6]), "little")


__all__ = [
    "CONTROLLER_LINK_ID",
    "KEY_LENGTH",
    "KeyFileError",
    "SIMULATOR_LINK_ID",
    "WallClockSigning",
    "audit_signatures",
    "enable",
    "enable_on_parser",
    "key_from_bytes",
    "key_id",
    "load_key",
    "passphrase_key",
    "refuse_unsigned",
    "wall_ticks",
]
