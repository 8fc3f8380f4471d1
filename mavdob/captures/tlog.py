"""Writing telemetry logs (``.tlog``), the capture format of MAVProxy and QGroundControl.

A tlog is a plain concatenation of records, each an 8-byte big-endian unsigned timestamp in
microseconds (wall clock, or the simulation clock when we write it from the simulator) followed by
one raw MAVLink 1 or 2 packet exactly as it went over the wire.  pymavlink's
``mavutil.mavlink_connection(path)`` reads it back and sets ``msg._timestamp`` (seconds) from
the record header.

All MAVLink framing and checksums come from pymavlink; this module only adds the timestamps.
Reading (robustly, with damage accounting) lives in :mod:`mavdob.captures.reader`.
"""

from __future__ import annotations

import importlib
import os
import struct
import time
from pathlib import Path
from typing import Any, Callable, Optional, Union

Clock = Callable[[], float]
"""A clock returns the current time in microseconds (int or float)."""

_TIMESTAMP = struct.Struct(">Q")
_MAX_USEC = 2**64 - 1


def wall_clock_usec() -> int:
    """Wall-clock time in microseconds since the Unix epoch: the tlog default."""
    return int(time.time() * 1e6)


class TlogWriter:
    """Append timestamped MAVLink packets to a tlog file.

    path: file to create (truncated) or, with ``append=True``, to extend.
    clock: callable returning microseconds, used when ``write`` gets no ``time_usec``;
        default wall clock (``time.time() * 1e6``).  Pass the simulation clock to get sim-time logs.
    src_system, src_component: used only to pack messages that were built but never sent.
    """

    def __init__(
        self,
        path: Union[str, os.PathLike],
        clock: Optional[Clock] = None,
        *,
        append: bool = False,
        src_system: int = 255,
        src_component: int = 0,
    ) -> None:
        self.path = Path(path)
        self._clock: Clock = clock if clock is not None else wall_clock_usec
        self._src = (src_system, src_component)
        # one packer per dialect module, so a writer can mix messages of several dialects
        self._packers: dict[str, Any] = {}
        self._file = open(self.path, "ab" if append else "wb")
        self.records_written = 0

    @property
    def closed(self) -> bool:
        return self._file.closed

    def write(self, msg_or_bytes: Any, time_usec: Optional[float] = None) -> int:
        """Append one record; return the timestamp written (µs).

        msg_or_bytes: a pymavlink ``MAVLink_message`` (its ``get_msgbuf()`` bytes are written:
            the packet as received or sent, with its original sequence number, ids and CRC; a message
            that was only encoded and never packed is packed here), or the raw bytes of one packet,
            written as they are (not validated, so damaged test captures can be made with it).
        time_usec: record timestamp in microseconds; default ``clock()``.
        """
        if self._file.closed:
            raise ValueError(f"TlogWriter for {self.path} is closed")
        packet = self._packet_bytes(msg_or_bytes)
        t = self._clock() if time_usec is None else time_usec
        t_int = int(round(t))
        if not 0 <= t_int <= _MAX_USEC:
            raise ValueError(f"tlog timestamp {t!r} µs does not fit an unsigned 64-bit field")
        self._file.write(_TIMESTAMP.pack(t_int) + packet)
        self.records_written += 1
        return t_int

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        """Flush and close; closing twice is harmless."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _packet_bytes(self, msg_or_bytes: Any) -> bytes:
        if isinstance(msg_or_bytes, (bytes, bytearray, memoryview)):
            return bytes(msg_or_bytes)
        get_msgbuf = getattr(msg_or_bytes, "get_msgbuf", None)
        if get_msgbuf is None:
            raise TypeError(f"expected a pymavlink MAVLink_message or bytes, got {type(msg_or_bytes).__name__}")
        if msg_or_bytes.get_type() == "BAD_DATA":
            raise ValueError("refusing to log a BAD_DATA pseudo-message: it is not a MAVLink packet")
        buf = get_msgbuf()
        if not buf:
            # built with *_encode but never sent: pymavlink only fills _msgbuf when packing
            buf = msg_or_bytes.pack(self._packer_for(msg_or_bytes))
        return bytes(buf)

    def _packer_for(self, msg: Any) -> Any:
        modname = type(msg).__module__
        mav = self._packers.get(modname)
        if mav is None:
            mod = importlib.import_module(modname)
            mav = mod.MAVLink(None, srcSystem=self._src[0], srcComponent=self._src[1])
            self._packers[modname] = mav
        else:
            mav.seq = (mav.seq + 1) % 256
        return mav


class ConnectionRecorder:
    """Handle returned by :func:`record_connection`; ``detach()`` removes the hooks."""

    def __init__(self, conn: Any, writer: TlogWriter, clock: Clock) -> None:
        self.conn = conn
        self.writer = writer
        self.clock = clock
        self.received = 0
        self.sent = 0
        self._prev_send: Optional[tuple] = None
        self._attached = False

    def _on_receive(self, conn: Any, msg: Any) -> None:
        # BAD_DATA is pymavlink's wrapper for bytes that did not parse; it has no packet to log
        if msg.get_type() == "BAD_DATA" or self.writer.closed:
            return
        self.writer.write(msg, self.clock())
        self.received += 1

    def _on_send(self, msg: Any, *args: Any, **kwargs: Any) -> None:
        if not self.writer.closed:
            self.writer.write(msg, self.clock())
            self.sent += 1
        if self._prev_send is not None:
            cb, cb_args, cb_kwargs = self._prev_send
            cb(msg, *cb_args, **cb_kwargs)

    def attach(self) -> "ConnectionRecorder":
        mav = self.conn.mav
        if mav.send_callback is not None:
            self._prev_send = (mav.send_callback, mav.send_callback_args or (), mav.send_callback_kwargs or {})
        mav.set_send_callback(self._on_send)
        self.conn.message_hooks.append(self._on_receive)
        self._attached = True
        return self

    def detach(self) -> None:
        """Remove both hooks and restore any send callback that was there before."""
        if not self._attached:
            return
        if self._on_receive in self.conn.message_hooks:
            self.conn.message_hooks.remove(self._on_receive)
        mav = self.conn.mav
        if self._prev_send is not None:
            cb, cb_args, cb_kwargs = self._prev_send
            mav.set_send_callback(cb, *cb_args, **cb_kwargs)
        else:
            mav.send_callback = None
            mav.send_callback_args = None
            mav.send_callback_kwargs = None
        self._attached = False


def record_connection(conn: Any, writer: TlogWriter, clock: Optional[Clock] = None) -> ConnectionRecorder:
    """Log every message a pymavlink ``mavutil`` connection sends or receives to ``writer``.

    Hooks used (pymavlink 2.4.x):
      * received: ``conn.message_hooks`` -- ``mavfile.post_message`` calls each hook as
        ``hook(conn, msg)`` for every parsed message; BAD_DATA pseudo-messages are not logged.
        The packet logged is ``msg.get_msgbuf()``, the bytes as received.
      * sent: ``conn.mav.set_send_callback`` -- ``MAVLink.send`` calls it after packing, so
        ``msg.get_msgbuf()`` holds the packet exactly as written to the link.  It must be set
        through ``set_send_callback``: assigning ``mav.send_callback`` alone is silently ignored,
        because ``send`` also requires ``send_callback_args``/``kwargs`` to be non-None.
        A callback already installed is chained, not replaced.  ``mavutil`` copies the send
        callback when it swaps ``conn.mav`` on switching to MAVLink 2, so the hook survives that.
        Bytes written with ``conn.write(raw)`` bypass ``MAVLink.send`` and are not logged.

    clock: microseconds for the record timestamps; default the writer's clock.
    """
    return ConnectionRecorder(conn, writer, clock if clock is not None else writer._clock).attach()
