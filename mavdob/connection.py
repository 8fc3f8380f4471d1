"""Transport helpers for both processes: opening pymavlink connections and reading them with a deadline.

Shared by the controller process (``mavdob.node``) and the simulator process
(``sim_bridge.bridge``), so that neither imports the other's loop.  All framing and parsing is
pymavlink's; this module only decides when to read.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import sys
from typing import Any, Iterator

from . import link


def open_link(connect: str, source_system: int, source_component: int) -> Any:
    """A pymavlink ``mavutil`` connection speaking MAVLink 2, common dialect.

    connect: a pymavlink connection string (udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT,
    tcp:HOST:PORT).  MAVLink 2 is needed: HIL_SENSOR's ``id`` is a MAVLink 2 extension field.
    """
    # mavutil picks the v1.0 or v2.0 dialect package from this variable when the connection is made.
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    if connect.startswith(("udpin:", "udp:")):
        _warn_if_udp_port_taken(connect)
    conn = mavutil.mavlink_connection(
        connect, source_system=source_system, source_component=source_component, dialect=link.DIALECT_NAME
    )
    if conn.mav.__class__.__module__ != link.DIALECT.__name__:
        raise RuntimeError(f"pymavlink gave the {conn.mav.__class__.__module__} dialect, expected {link.DIALECT.__name__}")
    return conn


def _warn_if_udp_port_taken(connect: str) -> None:
    """pymavlink binds udpin sockets with SO_REUSEADDR, so a second listener on the same port binds
    silently and the two wait for each other for ever.  Probe without it and say so."""
    try:
        host, port = connect.split(":", 1)[1].rsplit(":", 1)
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind((host, int(port)))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                print(
                    f"warning: UDP port {port} is already bound by another process; if that is the other "
                    "end of this link, one side must use udpout: instead of udpin:",
                    file=sys.stderr,
                )
        finally:
            probe.close()
    except ValueError:
        pass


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
    """Wait up to ``timeout_s`` for the socket to become readable, then yield every message pymavlink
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
