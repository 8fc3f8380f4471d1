"""A listening end's port cannot be shared (issue 12, item 1).

pymavlink binds udpin: sockets with SO_REUSEADDR, so any local user could bind the same address
and port and take the datagrams.  ``connection.open_link`` binds without it (and never with
SO_REUSEPORT): a second bind, whatever options it sets, fails; and a process whose port is
already taken refuses to start, naming the port.
"""

from __future__ import annotations

import errno
import socket
import sys

import pytest

from mavdob.link.connection import PortInUse, open_link
from link_harness import free_udp_port, spawn, spawn_ready, stop

OPTION_SETS = {
    "SO_REUSEADDR": [socket.SO_REUSEADDR],
    "SO_REUSEPORT": [socket.SO_REUSEPORT],
    "both": [socket.SO_REUSEADDR, socket.SO_REUSEPORT],
}


def _second_bind(kind: int, port: int, options: list[int]) -> None:
    """Bind 127.0.0.1:port as an attacker would: with the sharing options set first."""
    s = socket.socket(socket.AF_INET, kind)
    try:
        for option in options:
            s.setsockopt(socket.SOL_SOCKET, option, 1)
        s.bind(("127.0.0.1", port))
        if kind == socket.SOCK_STREAM:
            s.listen(1)
    finally:
        s.close()


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_pymavlink_alone_would_share_a_udpin_port():
    """The attack is real: the same second bind succeeds against pymavlink's own socket."""
    from pymavlink import mavutil

    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    try:
        _second_bind(socket.SOCK_DGRAM, port, [socket.SO_REUSEADDR])  # no error: the port is shared
    finally:
        conn.close()


@pytest.mark.parametrize("options", list(OPTION_SETS))
@pytest.mark.parametrize("scheme, kind", [("udpin", socket.SOCK_DGRAM), ("tcpin", socket.SOCK_STREAM)])
def test_second_bind_of_a_listening_end_fails(scheme, kind, options):
    port = free_udp_port() if kind == socket.SOCK_DGRAM else _free_tcp_port()
    conn = open_link(f"{scheme}:127.0.0.1:{port}", 1, 1)
    try:
        sock = conn.port if scheme == "udpin" else conn.listen
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT) == 0
        if scheme == "udpin":
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR) == 0
        with pytest.raises(OSError) as err:
            _second_bind(kind, port, OPTION_SETS[options])
        assert err.value.errno == errno.EADDRINUSE
    finally:
        conn.close()


def test_open_link_on_a_taken_port_raises_port_in_use_naming_it():
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", port))
        with pytest.raises(PortInUse) as err:
            open_link(f"udpin:127.0.0.1:{port}", 1, 1)
    assert f"127.0.0.1:{port}" in str(err.value) and "already in use" in str(err.value)


def test_a_running_controller_process_port_cannot_be_bound_again(tmp_path):
    port = free_udp_port()
    log = tmp_path / "controller.log"
    proc = spawn_ready(["-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "paper"], log)
    try:
        for options in OPTION_SETS.values():
            with pytest.raises(OSError) as err:
                _second_bind(socket.SOCK_DGRAM, port, options)
            assert err.value.errno == errno.EADDRINUSE
    finally:
        stop(proc)


@pytest.mark.parametrize("argv", [["-m", "mavdob", "controller"], ["-m", "sim_bridge"]])
def test_a_process_refuses_to_start_on_a_taken_port(argv, tmp_path):
    port = free_udp_port()
    log = tmp_path / "proc.log"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # even a sharing-minded first owner
        taken.bind(("127.0.0.1", port))
        proc = spawn([*argv, "--connect", f"udpin:127.0.0.1:{port}"], log)
        code = proc.wait(timeout=120)
    text = log.read_text()
    assert code == 2, text
    assert f"127.0.0.1:{port}" in text and "already in use" in text, text
