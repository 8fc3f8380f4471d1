"""Transport helpers for both processes: opening pymavlink connections and reading them with a deadline.

Shared by the controller process (``mavdob.link.node``) and the simulator process
(``sim_bridge.bridge``), so that neither imports the other's loop.  All framing and parsing is
pymavlink's; this module only decides when to read, and what gets in.

``--connect`` is validated (``parse_connect``) before pymavlink sees it.  Only
``udpin:``/``udpout:``/``tcpin:``/``tcp:`` with a numeric IPv4 address (or ``localhost``) and a
port are accepted.  A pymavlink connection string can also name a serial device, a log file to
read or write, an executable to run, a UDP broadcast or a websocket, and none of those gets
through.

A listening end (udpin:, tcpin:) owns its port: it is bound without SO_REUSEADDR (UDP) and never
with SO_REUSEPORT, so no other socket, of any local user, can bind the same port and take its
datagrams; and a port already taken is refused at start-up (``PortInUse``).

``Receiver`` is each process's single way in.  It reads raw datagrams (UDP) or stream chunks (TCP)
from the connection's socket and passes them through the process's ``guard.InboundGuard``.
Only accepted messages come out, and each is posted to the connection's ``message_hooks`` (our
--tlog hook), in the order received: at once, or, with ``defer_posts``, when the process says so
(``post``), so that the controller writes its tlog after its answer is out, not before.  pymavlink's
``mavfile.post_message`` is not called: its bookkeeping (per-system message tables, packet-loss
counts, flight modes, parameters) serves mavutil's own readers, and nothing of ours reads it.  It
also decides which address a listening (udpin:) end answers: the sender
of the last *accepted* message of the types that steer it (``guard.Profile.answer_to``).
pymavlink alone would add every sender to its client list and
send to all of them.  A udpout: end takes datagrams only from the address it was told to use
(anything else is wrong_address).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import os
import re
import select
import socket
import sys
import time
from typing import Any, Callable, Iterator

from mavdob.link import codec
from mavdob.link.wire import MAX_DATAGRAM_BYTES
from mavdob.link.args import (  # noqa: F401  (part of this module's interface)
    CONNECT_SCHEMES, ConnectError, add_link_arguments, allow_arg, connect_arg, non_negative_arg, parse_connect,
)
def open_link(connect: str, source_system: int, source_component: int) -> Any:
    """A pymavlink ``mavutil`` connection speaking MAVLink 2, common dialect.

    connect: udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT or tcp:HOST:PORT, checked by
    ``parse_connect`` (ConnectError, a ValueError, otherwise).  MAVLink 2 is needed: HIL_SENSOR's
    ``id`` is a MAVLink 2 extension field.
    """
    scheme, host, port = parse_connect(connect)
    connect = f"{scheme}:{host}:{port}"
    # mavutil picks the v1.0 or v2.0 dialect package from this variable when the connection is made.
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    with _exclusive_binds(mavutil):
        try:
            conn = mavutil.mavlink_connection(
                connect, source_system=source_system, source_component=source_component, dialect=codec.DIALECT_NAME
            )
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(scheme, host, port) from None
            raise
    if conn.mav.__class__.__module__ != codec.DIALECT.__name__:
        raise RuntimeError(f"pymavlink gave the {conn.mav.__class__.__module__} dialect, expected {codec.DIALECT.__name__}")
    return conn


def send_frames(conn: Any, msgs: list, one_per_datagram: bool = False) -> None:
    """Send ``msgs`` in ONE write: a single UDP datagram (one sendto), its frames back to back.

    Each message is packed by pymavlink (``msg.pack(conn.mav)``: framing, CRC, sequence number,
    signature); MAVLink over UDP allows several frames per datagram, and pymavlink's
    ``parse_buffer``, PX4's simulator_mavlink and our guard read every one.  pymavlink's own
    bookkeeping of ``MAVLink.send`` is kept (sequence, packet and byte totals), and its send
    callback (the --tlog hook) runs once the datagram is out: after the send, not before it.
    one_per_datagram: ``conn.mav.send`` per message instead, one datagram each, for a peer that
    takes only one frame per datagram."""
    if one_per_datagram:
        for msg in msgs:
            conn.mav.send(msg)
        return
    write_frames(conn, msgs)
    sent(conn, msgs)


def write_frames(conn: Any, msgs: list) -> None:
    """``send_frames`` up to the write: pack (pymavlink: framing, CRC, sequence, signature), one
    write, pymavlink's sequence and totals; the send callback is left to ``sent``, to be run when
    the caller has nothing more urgent to do (the controller: once its answer is out)."""
    mav = conn.mav
    batch = getattr(mav.signing, "begin_batch", None)  # signing.WallClockSigning: one clock read per datagram
    if batch is not None:
        batch()
    try:
        if len(msgs) == 1:  # the controller's answer: no join
            buf = msgs[0].pack(mav)
            mav.seq = (mav.seq + 1) % 256
        else:
            frames = []
            for msg in msgs:
                frames.append(msg.pack(mav))
                mav.seq = (mav.seq + 1) % 256
            buf = b"".join(frames)
    finally:
        if batch is not None:
            mav.signing.end_batch()
    mav.file.write(buf)  # as MAVLink.send writes: the connection itself (mavutil), or a capture's stand-in
    mav.total_packets_sent += len(msgs)
    mav.total_bytes_sent += len(buf)


def sent(conn: Any, msgs: list) -> None:
    """pymavlink's send callback (the --tlog hook) for messages written with ``write_frames``, as
    ``MAVLink.send`` runs it after its write."""
    mav = conn.mav
    callback = mav.send_callback
    if callback is not None and mav.send_callback_args is not None and mav.send_callback_kwargs is not None:
        for msg in msgs:
            callback(msg, *mav.send_callback_args, **mav.send_callback_kwargs)


class PortInUse(OSError):
    """The port a udpin:/tcpin: end would listen on is already bound by another socket."""

    def __init__(self, scheme: str, host: str, port: int):
        proto = "UDP" if scheme == "udpin" else "TCP"
        super().__init__(errno.EADDRINUSE, f"{proto} port {host}:{port} is already in use by another socket; "
                                           "refusing to share it (if that is the other end of this link, one "
                                           "side must use udpout:/tcp: instead)")
        self.scheme, self.host, self.port = scheme, host, port

    def __str__(self) -> str:
        return self.strerror


class _ExclusiveSocket(socket.socket):
    """A socket that never turns on SO_REUSEADDR for UDP, nor SO_REUSEPORT at all.

    pymavlink's mavudp sets SO_REUSEADDR before it binds a udpin socket.  On Linux that lets any
    later socket that also sets it bind the same address and port, by any local user, and take
    the datagrams (issue 12, item 1).  Without it, a second bind fails with EADDRINUSE whatever
    options the second socket sets.  SO_REUSEPORT would share the port the same way.
    TCP keeps SO_REUSEADDR: on Linux it never lets a second socket bind a port that is
    listening (tests/test_sockets.py checks it), and it lets a restarted tcpin: end bind while
    connections of its previous run are still in TIME_WAIT."""

    def setsockopt(self, level, option, value, *rest):
        if level == socket.SOL_SOCKET:
            if option == getattr(socket, "SO_REUSEPORT", None):
                return None
            if option == socket.SO_REUSEADDR and self.type == socket.SOCK_DGRAM:
                return None
        return super().setsockopt(level, option, value, *rest)


class _SocketModule:
    """``socket`` as mavutil sees it while a connection is made: the same, but socket() is _ExclusiveSocket."""

    def __init__(self):
        self.socket = _ExclusiveSocket

    def __getattr__(self, name):
        return getattr(socket, name)


@contextlib.contextmanager
def _exclusive_binds(mavutil):
    """mavutil's sockets are made as _ExclusiveSocket for the duration (one thread makes connections)."""
    saved = mavutil.socket
    mavutil.socket = _SocketModule()
    try:
        yield
    finally:
        mavutil.socket = saved


def peer_known(conn: Any) -> bool:
    """Whether the connection can send yet: a udpin/tcpin end learns its peer from the first packet
    or connection; udpout/tcp ends know it from the start."""
    if getattr(conn, "udp_server", False):
        return bool(getattr(conn, "clients", None)) or getattr(conn, "last_address", None) is not None
    if hasattr(conn, "listen"):  # mavtcpin
        return getattr(conn, "port", None) is not None
    return True


class LinkClosed(ConnectionError):
    """The TCP peer closed the connection."""


def _stream_socket(conn: Any):
    """The connected TCP socket of a tcp:/tcpin: connection (None for UDP, or before accept)."""
    if hasattr(conn, "udp_server"):
        return None
    sock = getattr(conn, "port", None)
    return sock if isinstance(sock, socket.socket) else None


def _check_eof(conn: Any) -> None:
    """A readable TCP socket with nothing to read is closed.  pymavlink's mavtcp would print
    "EOF on TCP socket" and return b"" for ever (select keeps reporting it readable), so look first."""
    sock = _stream_socket(conn)
    if sock is None or sock.fileno() != conn.fd:
        return
    try:
        peeked = sock.recv(1, socket.MSG_PEEK)
    except (BlockingIOError, InterruptedError):
        return
    except OSError:
        peeked = b""
    if peeked == b"":
        if hasattr(conn, "listen"):  # tcpin: back to listening, as pymavlink does on errors
            sock.close()
            conn.port = None
            conn.fd = conn.listen.fileno()
        raise LinkClosed(f"{conn.address}: the peer closed the connection")


def poll(conn: Any, timeout_s: float) -> Iterator[Any]:
    """Unguarded reading, kept for tools: the two processes read through ``Receiver`` instead.

    Wait up to ``timeout_s`` for the socket to become readable, then yield every message pymavlink
    can parse from what has arrived (BAD_DATA skipped).  Never blocks longer than ``timeout_s``.
    Raises LinkClosed when a TCP peer has closed the connection."""
    fd = conn.fd  # re-read each time: mavtcpin switches from the listening socket to the accepted one
    # Bytes pymavlink has read but not parsed yet are invisible to select: do not wait on them.
    buffered = getattr(conn.mav, "buf_len", lambda: 0)() > 0
    try:
        ready, _, _ = select.select([fd], [], [], 0.0 if buffered else max(0.0, timeout_s))
    except (OSError, ValueError):
        ready = [fd]  # a closed or replaced socket: let recv_msg sort it out
    if not ready and not buffered:
        return
    if ready:
        _check_eof(conn)
    for _ in range(10_000):  # bounded: one burst of messages, then back to the caller's clock
        msg = conn.recv_msg()
        if msg is None:
            return
        if msg.get_type() == "BAD_DATA":
            continue
        yield msg


# --------------------------------------------------------------------------------------------
# The guarded way in


MAX_DATAGRAM = 65535
READS_PER_POLL = 2000  # datagrams (or TCP chunks) read per poll at most, then back to the caller's clock
READ_CAP = MAX_DATAGRAM_BYTES + 1  # bytes copied out of a datagram: the longest one the guard takes, and a byte
TRUNCATING_READS = sys.platform.startswith("linux") and hasattr(socket, "MSG_TRUNC")  # recv returns the full length
LOG_FIRST_DETAILS = 3  # wrong_address drops whose text is built (the guard logs only its first few of a kind)


class Receiver:
    """The one way messages get into a process: socket -> ``guard.feed`` -> accepted messages.

    ``poll(timeout_s)`` waits up to ``timeout_s`` for the socket, then yields the accepted messages
    of what has arrived, in order.  It never blocks longer than ``timeout_s`` (plus the time to
    read one burst).  Messages not consumed (the caller stopped iterating) are kept for the next
    poll.  It raises LinkClosed when a TCP peer has closed the connection.
    """

    def __init__(self, conn: Any, guard: Any, clock=time.monotonic, defer_posts: bool = False):
        self.conn = conn
        self.guard = guard
        self.clock = clock
        self.pending: collections.deque = collections.deque()
        self.defer_posts = defer_posts
        self.unposted: list = []  # defer_posts: accepted messages whose hooks have not run yet, in order
        self.udp = hasattr(conn, "udp_server")
        self.listening = bool(getattr(conn, "udp_server", False))
        self.peer_address: tuple | None = None  # udpin: where answers go (see _adopt)
        self.answer_to = getattr(getattr(guard, "profile", None), "answer_to", frozenset())
        self._buf: bytearray | None = None  # UDP: the one receive buffer (and a memoryview of it)
        self._view: memoryview | None = None

    def poll(self, timeout_s: float) -> Iterator[Any]:
        if not self.pending:
            self._read(timeout_s)
        while self.pending:
            yield self.pending.popleft()

    def post(self, upto: Any = None) -> None:
        """defer_posts: run the message hooks of the accepted messages not posted yet, in the order
        received: all of them, or those up to and including ``upto`` (a message this Receiver gave)."""
        msgs = self.unposted
        if not msgs:
            return
        n = len(msgs)
        if upto is not None:
            for i, m in enumerate(msgs):
                if m is upto:
                    n = i + 1
                    break
        done = msgs[:n]
        del msgs[:n]
        _post(self.conn, done)

    def _accepted(self, msgs: list) -> None:
        if self.defer_posts:
            self.unposted.extend(msgs)
        else:
            _post(self.conn, msgs)
        self.pending.extend(msgs)

    def _read(self, timeout_s: float) -> None:
        conn = self.conn
        fd = conn.fd  # re-read each time: mavtcpin switches from the listening socket to the accepted one
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            ready = [fd]
        if not ready:
            return
        if self.udp:
            self._read_udp()
        else:
            _check_eof(conn)
            self._read_tcp()

    def _read_udp(self) -> None:
        """Each datagram is read into one buffer kept for the purpose (no 64 KB allocation per read),
        at most READ_CAP bytes of it on Linux, and handed to the guard as a view of it, with its real
        length: a datagram dropped from its length or its headers is never copied again."""
        conn, guard = self.conn, self.guard
        sock = conn.port
        if self._buf is None:
            self._buf = bytearray(MAX_DATAGRAM)
            self._view = memoryview(self._buf)
        buf, view = self._buf, self._view
        # Linux: copy out at most the longest datagram taken and a byte; MSG_TRUNC still returns the
        # datagram's real length, so a 64 KB datagram costs a 1473-byte copy and is dropped as oversized.
        cap, flags = (READ_CAP, socket.MSG_TRUNC) if TRUNCATING_READS else (MAX_DATAGRAM, 0)
        for _ in range(READS_PER_POLL):
            try:
                n, addr = sock.recvfrom_into(buf, cap, flags)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # an ICMP "port unreachable" for something we sent
                continue
            except OSError:
                return
            now = self.clock()
            if not self.listening and addr != conn.destination_addr:
                logged = guard.counters.dropped["wrong_address"] < LOG_FIRST_DETAILS
                guard.drop("wrong_address", f"a datagram from {addr[0]}:{addr[1]}, not from the peer "
                                            f"{conn.destination_addr[0]}:{conn.destination_addr[1]}" if logged else "")
                continue
            msgs = guard.feed(view[:min(n, cap)], now, datagram=True, size=n)
            if msgs:
                if self.listening and (self.peer_address is None or msgs[-1].get_type() in self.answer_to):
                    self._adopt(addr)
                self._accepted(msgs)
                # Hand them over now: in lockstep this datagram is the one the process waits for, and
                # another read would only find the socket empty (a syscall and an exception).  What
                # else has arrived is read at the next poll, whose select returns at once.
                return

    def _adopt(self, addr: tuple) -> None:
        """udpin: answer this address, and only it: the sender of the first accepted message, then of
        the last accepted one of the profile's ``answer_to`` types (the controller: HIL_SENSOR)."""
        conn = self.conn
        if self.peer_address != addr:
            if self.peer_address is not None:
                self.guard.log(f"peer address changed from {self.peer_address[0]}:{self.peer_address[1]} "
                               f"to {addr[0]}:{addr[1]}")
            self.peer_address = addr
        if conn.clients != {addr}:
            conn.clients = {addr}
            conn.clients_last_alive = {addr: time.time()}
        conn.last_address = addr

    def _read_tcp(self) -> None:
        conn, guard = self.conn, self.guard
        for _ in range(READS_PER_POLL):
            try:
                data = conn.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                raise LinkClosed(f"{conn.address}: {exc}") from None
            if not data:
                return
            if isinstance(data, str):  # mavtcpin returns '' before a connection is accepted
                data = data.encode("latin-1")
            msgs = guard.feed(bytes(data), self.clock(), datagram=False)
            self._accepted(msgs)
            if _stream_socket(conn) is None:
                return


def _post(conn: Any, msgs: list) -> None:
    """The connection's message hooks (``conn.message_hooks``: the --tlog recorder), per message."""
    hooks = conn.message_hooks
    if hooks:
        for m in msgs:
            for hook in hooks:
                hook(conn, m)


def load_link_key(args, log) -> bytes | None:
    """The --signing-key file's key (None without the option).  Raises signing.KeyFileError.
    Called before the connection is opened, so a bad key file opens no socket."""
    from mavdob.link import signing
    return None if args.signing_key is None else signing.load_key(args.signing_key, warn=log)


def link_setup(key: bytes | None, conn: Any, allow, profile, link_id: int, log) -> Any:
    """Signing on ``conn`` (if a key is given) and the process's InboundGuard, sharing its signing."""
    from mavdob.link import signing
    from mavdob.link.guard import InboundGuard

    if key is not None:
        signing.enable(conn, key, link_id)
        log(f"MAVLink 2 signing on (key id {signing.key_id(key)}, link id {link_id}): unsigned and "
            "wrongly signed messages are dropped")
    return InboundGuard.for_connection(profile, conn, allow, log=log)


def open_process_link(args, system_id: int, component_id: int, profile, link_id: int, log, prog: str):
    """A process's link from its --signing-key, --connect and --allow-peer: (conn, guard), or None
    after saying why on stderr.  The key file is read before any socket is opened."""
    from mavdob.link.signing import KeyFileError

    try:
        key = load_link_key(args, log)
    except KeyFileError as exc:
        log(str(exc))
        return None
    try:
        conn = open_link(args.connect, system_id, component_id)
    except (OSError, ValueError) as exc:
        print(f"{prog}: cannot open {args.connect}: {exc}", file=sys.stderr)
        return None
    return conn, link_setup(key, conn, args.allow_peer, profile, link_id, log)


def serve(conn: Any, process: Any, run: Callable[[], Any], tlog=None, json_path=None, record_path=None) -> tuple[Any, dict]:
    """Run a process loop on its connection, the same way for both processes.

    SIGTERM and SIGINT ask ``process`` to stop (``process.stop_requested``); ``tlog`` records every
    message sent and received; afterwards ``json_path`` gets ``process.summary()`` and
    ``record_path`` the arrays of ``process.record_arrays()``.  Once the outputs are written, late
    signals are ignored: Python restores the default handlers while it shuts down, and a SIGTERM
    then would turn a clean exit into a kill.  Returns (what ``run`` returned, the summary).
    """
    import json
    import signal

    def _stop(signum, frame):
        process.stop_requested = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    writer = None
    if tlog:
        from mavdob.captures.tlog import TlogWriter, record_connection

        tlog.parent.mkdir(parents=True, exist_ok=True)
        writer = TlogWriter(tlog)
        record_connection(conn, writer)
    try:
        result = run()
    finally:
        if writer is not None:
            writer.close()
        conn.close()
    summary = process.summary()
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(summary, indent=2))
    if record_path:
        import numpy as np

        record_path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(record_path, **process.record_arrays())
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return result, summary
