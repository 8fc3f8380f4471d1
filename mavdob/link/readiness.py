"""Readiness of the two processes: said once, when a process can answer, and waited for by its starters.

A process that is still loading or compiling its numba kernels has its socket but does not answer,
so "the port is bound" or "some seconds have passed" are no sign that it is ready.  Each process
loads every kernel it will call, opens its link, and then ``announce_ready``: one line on stderr,
``PROG: ready, listening on udpin:127.0.0.1:14560 (kernels loaded in 0.42 s)``, and, with
``--ready-file PATH``, that file, created atomically (written beside it, then renamed) with a small
JSON body (pid, connect, kernels_s).  Whoever starts a process waits for the file with
``wait_ready``: with an overall timeout that only a real hang reaches, never a time that a busy
machine could exceed.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path
from typing import Callable

READY_TIMEOUT_S = 120.0  # only a hang takes this long: a cold compile on a loaded 2-core machine takes ~30 s


def ready_text(prog: str, connect: str, kernels_s: float | None) -> str:
    """The ready line; kernels_s None for a process without kernels (the proxy)."""
    scheme = connect.split(":", 1)[0]
    verb = "listening on" if scheme in ("udpin", "tcpin") else "speaking to"
    kernels = "" if kernels_s is None else f" (kernels loaded in {kernels_s:.2f} s)"
    return f"{prog}: ready, {verb} {connect}{kernels}"


def write_ready_file(path: Path, body: dict) -> None:
    """Create ``path`` atomically: a reader sees no file or the whole file, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(body))
    os.replace(tmp, path)


def announce_ready(prog: str, connect: str, kernels_s: float | None, ready_file: Path | None,
                   write: Callable[[str], None]) -> None:
    """Say that the process can answer now: ``write`` the ready line, then create ``ready_file``."""
    write(ready_text(prog, connect, kernels_s))
    if ready_file is not None:
        write_ready_file(ready_file, {"pid": os.getpid(), "connect": connect,
                                     "kernels_s": None if kernels_s is None else round(kernels_s, 4)})


def wait_ready(ready_file: Path, proc: subprocess.Popen | None, timeout_s: float = READY_TIMEOUT_S,
               log: Path | None = None) -> dict:
    """Wait until ``proc`` has created ``ready_file`` (returns its JSON body).  Raises RuntimeError
    when the process exits first (with its ``log``, if given) or after ``timeout_s`` (a hang).
    proc None: a process started by someone else (only the timeout applies)."""
    deadline = time.monotonic() + timeout_s
    ready_file = Path(ready_file)
    while True:
        if ready_file.exists():
            return json.loads(ready_file.read_text())
        if proc is not None and proc.poll() is not None:
            text = log.read_text(errors="replace") if log is not None and log.exists() else ""
            raise RuntimeError(f"process exited with {proc.returncode} before it was ready: {text[-2000:]}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"process not ready after {timeout_s:g} s (no {ready_file})")
        time.sleep(0.02)
