"""What the processes (``mavdob controller``, ``mavdob-sim``) report of their link: the periodic
status line (when to emit it) and the guard's counters as a line and as the --json "link" key."""

from __future__ import annotations

import dataclasses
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


def guard_status_text(guard) -> str:
    """An InboundGuard's one line: accepted, drops by reason (non-zero ones), their cost, the peer's state."""
    c, p = guard.counters, guard.peer
    drops = ", ".join(f"{r} {n}" for r, n in c.dropped.items() if n)
    notes = ", ".join(f"{r} {n}" for r, n in c.notes.items() if n)
    who = "" if p.ids is None else f" {p.ids[0]}:{p.ids[1]}"
    text = f"link: {c.accepted} accepted, {c.dropped_total} dropped" + (f" ({drops})" if drops else "")
    if c.dropped_bytes:
        text += f", {c.dropped_bytes / 1e6:.1f} MB in {c.drop_time_s * 1e3:.0f} ms"
    if notes:
        text += f"; {notes}"
    return text + f"; peer{who} {p.state}"


def _peer_summary(guard) -> dict:
    p = guard.peer
    out = {k: v for k, v in dataclasses.asdict(p).items() if k not in ("first_seen_s", "last_seen_s", "last_heartbeat_s")}
    # the guard's clock is the caller's (monotonic): only differences of it mean anything outside
    out["heard_for_s"] = None if p.first_seen_s is None else p.last_seen_s - p.first_seen_s
    return out


def guard_summary(guard) -> dict:
    """An InboundGuard's counters, JSON-ready: the "link" key of the processes' --json."""
    c = guard.counters
    s = guard.parser.signing
    return {
        "profile": guard.profile.name,
        "allow": str(guard.allow),
        "datagrams": c.datagrams,
        "bytes": c.bytes,
        "accepted": c.accepted,
        "dropped_total": c.dropped_total,
        "dropped": dict(c.dropped),
        "notes": dict(c.notes),
        "drop_cost": {
            "decoded": c.decoded,
            "unread_drops": c.unread_drops,
            "dropped_bytes": c.dropped_bytes,
            "drop_time_s": c.drop_time_s,
            "us_per_dropped_datagram": (1e6 * c.drop_time_s / max(1, c.unread_drops + c.decoded - c.accepted)
                                        if c.dropped_bytes else 0.0),
        },
        "peer": _peer_summary(guard),
        "signing": {
            "enabled": guard.signing_enabled,
            # pymavlink's own counters (MAVLinkSigning)
            "good_signatures": s.goodsig_count,
            "bad_signatures": s.badsig_count,
            "rejected": s.reject_count,
        },
    }
