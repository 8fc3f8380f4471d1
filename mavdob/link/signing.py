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

Timestamps.  pymavlink's initial timestamp is the wall-clock time since 1 January 2015 in
10 µs units, and it adds one for each message signed.  A process that restarts therefore signs
with timestamps above those of its previous run, and its peer accepts it again without being
restarted, as long as the previous run did not send more than 100 000 messages a second on
average.  Ours send about 5 000 a second (5 messages per sample at 1 kHz).  pymavlink rejects a
timestamp that is not above the last one accepted on the same stream (link id, system id,
component id).  It also rejects a new stream that starts more than one minute behind our own
clock: the two machines' clocks must agree to within a minute.
"""

from __future__ import annotations

import hashlib
import os
import stat
import sys
from pathlib import Path
from typing import Any

KEY_LENGTH = 32  # MAVLink 2 signing uses a 32-byte secret key (SHA-256)
CONTROLLER_LINK_ID = 1  # our link id when we sign (one link per process): the controller's...
SIMULATOR_LINK_ID = 2  # ...and the simulator's, so that a tlog tells the two streams apart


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
    own initial timestamp."""
    if len(key) != KEY_LENGTH:
        raise ValueError(f"a MAVLink signing key has {KEY_LENGTH} bytes, got {len(key)}")
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=refuse_unsigned, link_id=link_id)


def enable_on_parser(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = False) -> None:
    """The same set-up on a bare pymavlink ``MAVLink`` object (a parser with no connection, e.g. a
    fuzzer's ``InboundGuard``).  It runs pymavlink's ``mavfile.setup_signing`` on a stand-in that
    holds only ``mav``, so the initial timestamp is computed exactly as ``enable`` computes it."""
    if len(key) != KEY_LENGTH:
        raise ValueError(f"a MAVLink signing key has {KEY_LENGTH} bytes, got {len(key)}")

    class _Holder:
        pass

    holder = _Holder()
    holder.mav = mav
    _mavutil().mavfile.setup_signing(
        holder, key, sign_outgoing=sign_outgoing, allow_unsigned_callback=refuse_unsigned, link_id=link_id
    )


__all__ = [
    "CONTROLLER_LINK_ID",
    "KEY_LENGTH",
    "KeyFileError",
    "SIMULATOR_LINK_ID",
    "enable",
    "enable_on_parser",
    "key_from_bytes",
    "key_id",
    "load_key",
    "passphrase_key",
    "refuse_unsigned",
]
