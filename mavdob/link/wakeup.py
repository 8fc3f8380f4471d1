"""How fast an idle CPU answers a wake-up: a Linux PM QoS request held while two processes fly lockstep.

Lockstep is a strict chain: the simulator sends a sample and sleeps in ``select`` until the
controller answers, and the controller sleeps until the next sample.  Each message therefore wakes
a process that is asleep, on a CPU that has gone idle meanwhile.  On this project's 2-core VM the
idle driver is ``haltpoll``: an idle CPU halts, and waking it is an inter-processor interrupt
through the hypervisor.  ``tools/bench_lockstep.py`` measured what that costs: a bare UDP round
trip between two processes takes 80-95 us when the machine is otherwise idle, against 9-15 us
when both processes share one CPU (no cross-CPU wake-up) or when the idle CPUs are kept from
halting; the two-process lockstep flies 1300-2100 steps/s idle, 4230-4280 with the request below.

The kernel's interface for this is the PM QoS CPU latency request (Documentation/power/pm_qos_interface.rst,
"CPU latency QoS"): a process opens ``/dev/cpu_dma_latency``, writes the largest wake-up latency
it accepts as a 32-bit integer (microseconds), and keeps the file open; the idle governor then
avoids idle states that take longer to leave (0: poll instead of halt).  Closing the file, or the
process ending, drops the request.  Latency measurements hold it the same way (rt-tests'
``cyclictest`` writes 0 there by default).  It costs power while held (idle CPUs spin), which is
why it is held only for the flights and only by ``mavdob fly`` (``--cpu-wakeup as-is``: not at all).

The device is root-only on most systems: without permission the request is simply not granted,
and says why.
"""

from __future__ import annotations

import errno
import os
import struct
from pathlib import Path

DEVICE = Path("/dev/cpu_dma_latency")


def current_limit_us(device: Path = DEVICE) -> int | None:
    """The latency limit now in force (the smallest held request; 2,000,000,000 when none), or None
    when the device cannot be read.  Each read needs a fresh open: a second read returns nothing."""
    try:
        fd = os.open(device, os.O_RDONLY)
    except OSError:
        return None
    try:
        raw = os.read(fd, 4)
    finally:
        os.close(fd)
    return struct.unpack("i", raw)[0] if len(raw) == 4 else None


class CpuLatencyRequest:
    """Hold a PM QoS CPU latency request of ``limit_us`` (>= 0) from ``__enter__`` to ``__exit__``.

    ``granted`` says whether the kernel took it, ``reason`` why not (no such device, not permitted);
    ``describe()`` is the line the commands print.  Never raises for a refused request: the flight
    goes on, only slower on an idle machine."""

    def __init__(self, limit_us: int = 0, device: Path = DEVICE):
        if not isinstance(limit_us, int) or limit_us < 0:
            raise ValueError(f"limit_us: a whole number of microseconds >= 0, got {limit_us!r}")
        self.limit_us = limit_us
        self.device = device
        self.granted = False
        self.reason = ""
        self._fd: int | None = None

    def __enter__(self) -> "CpuLatencyRequest":
        try:
            fd = os.open(self.device, os.O_WRONLY)
        except OSError as exc:
            self.reason = _why(exc, self.device)
            return self
        try:
            os.write(fd, struct.pack("i", self.limit_us))
        except OSError as exc:
            os.close(fd)
            self.reason = _why(exc, self.device)
            return self
        self._fd, self.granted = fd, True
        return self

    def __exit__(self, *exc_info) -> None:
        if self._fd is not None:
            os.close(self._fd)  # the kernel drops the request with the file
            self._fd = None

    def describe(self) -> str:
        if self.granted:
            return (f"CPU wake-up latency: held at {self.limit_us} us during the flights (Linux PM QoS, "
                    f"{self.device}): idle CPUs answer lockstep's wake-ups at once")
        return (f"CPU wake-up latency: not requested ({self.reason}); on an otherwise idle machine "
                f"lockstep is then slower (see README, Speed)")


def _why(exc: OSError, device: Path) -> str:
    if exc.errno == errno.ENOENT:
        return f"{device} does not exist (not Linux, or no PM QoS)"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"{device} is not writable by this user (root only on most systems)"
    return f"{device}: {exc.strerror or exc}"
