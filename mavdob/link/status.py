"""The periodic status line of the processes (``mavdob controller``, ``mavdob-sim``): when to emit it."""

from __future__ import annotations

from typing import Callable


class StatusTicker:
    """Calls ``emit(line_fn())`` every ``every_s`` seconds of wall time (0 or None: never)."""

    def __init__(self, every_s: float | None, emit: Callable[[str], None], line_fn: Callable[[], str]):
        self.every_s = every_s if every_s and every_s > 0 else None
        self.emit = emit
        self.line_fn = line_fn
        self.next_s: float | None = None

    def maybe(self, now_s: float) -> None:
        if self.every_s is None:
            return
        if self.next_s is None:
            self.next_s = now_s + self.every_s
            return
        if now_s >= self.next_s:
            self.emit(self.line_fn())
            self.next_s = max(self.next_s + self.every_s, now_s)
