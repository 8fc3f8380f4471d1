"""Reading MAVLink telemetry captures (``.tlog``) robustly, and extracting signals in the paper's frames.

:func:`read_tlog` walks the tlog records (8-byte big-endian µs timestamp + one MAVLink packet,
see :mod:`mavdob.captures.tlog`) itself, because the record boundaries are what lets it resynchronise
after damage, and hands every packet to pymavlink's own parser (a ``MAVLink`` object of the
chosen v2.0 dialect module, which decodes MAVLink 1 and 2 frames alike, with
``robust_parsing=True``): framing, CRC-extra checks and payload decoding are all pymavlink's.

Damage never raises.  What is skipped is counted by reason:

  bad_crc            a packet whose checksum fails (pymavlink: "invalid MAVLink CRC ...")
  unknown_msgid      a packet whose message id the dialect does not define (pymavlink returns
                     ``MAVLink_unknown`` for it *without* checking its CRC: it has no CRC_EXTRA)
  bad_timestamp      a valid packet whose tlog timestamp jumps by more than ``max_time_jump_s``
                     from the previous good record (the same 3-day rule as mavutil's reader)
  garbage_bytes      bytes that are not a record: the reader scans forward byte by byte to the
                     next position holding a plausible timestamp and a packet that decodes
  zero_fill          runs of zero bytes (a pre-allocated, never-written file tail)
  truncated_tail     a last record cut short by the end of the file (or by its zero fill)
  bad_incompat_flags a MAVLink 2 packet with incompatibility flags other than "signed"
  bad_<other>        other pymavlink decode errors (bad_payload, bad_signature, bad_data)

A *lone* bad time stamp (a run of at most three records that leaves the record clock and comes
back to it, e.g. one record moved by two days or stepped back once, see
:func:`mavdob.captures.clocks.lone_outliers`) is not damage to the packet, whose CRC passed: the
record is kept and its time set to the previous record's (``Capture.repaired_timestamps``).

Packets whose message id the dialect does not know are kept as bytes (``Capture.unknown_records``)
so that playback can forward them, as MAVProxy's does.

``Capture.skipped`` counts occurrences (one per packet for packet-level reasons, one per
contiguous run for byte-level ones); ``Capture.skipped_bytes`` counts the bytes, so that the
good records' bytes plus all skipped bytes add up to the file size.  A damaged packet is skipped
on its own only when a plausible record follows it; otherwise the reader resynchronises.  The
file is read whole into memory (captures are a few MB).  MAVLink's 16-bit CRC lets about one
random frame in 65536 through; the timestamp test rejects nearly all of those in real captures.
"""

from __future__ import annotations

import importlib
import os
import re
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from mavdob.captures.clocks import lone_outliers

_MARKER_V1 = 0xFE
_MARKER_V2 = 0xFD
_TS = struct.Struct(">Q")
_TS_LEN = 8
# longest MAVLink frame: v2 header 10 + payload 255 + CRC 2 + signature 13
_MAX_FRAME = 280
_MARKER_RE = re.compile(b"[\xfd\xfe]")
_DEFAULT_MAX_JUMP_S = 3 * 24 * 3600.0


# --------------------------------------------------------------------------------------------
# Reading


@dataclass
class Capture:
    """A decoded tlog.

    records: (time_usec from the tlog record header, pymavlink message), in file order; each
        message also gets ``_timestamp`` (s), as mavutil's tlog reader sets it.
    counts: number of good messages per type name.
    skipped / skipped_bytes: what the reader dropped, by reason (see module docstring).
    versions: MAVLink versions seen among the good packets ({1}, {2} or {1, 2}).
    unknown_ids: message id -> count for the ``unknown_msgid`` packets.
    unknown_records: (index into records it came before, time_usec, raw bytes) of those packets.
    repaired_timestamps: records whose lone outlying tlog time was set to the previous record's.
    """

    path: Path
    records: list[tuple[int, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    skipped_bytes: dict[str, int] = field(default_factory=dict)
    versions: set[int] = field(default_factory=set)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    unknown_records: list[tuple[int, int, bytes]] = field(default_factory=list)
    repaired_timestamps: int = 0
    size_bytes: int = 0

    @property
    def start_usec(self) -> Optional[int]:
        """Tlog timestamp of the first good record (µs), or None for an empty capture."""
        return self.records[0][0] if self.records else None

    @property
    def duration_s(self) -> float:
        """Span of the good records' tlog timestamps, in seconds (0 with fewer than two)."""
        if len(self.records) < 2:
            return 0.0
        return (self.records[-1][0] - self.records[0][0]) * 1e-6

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())

    def messages(self, msg_type: str) -> list[Any]:
        """All good messages of one type (e.g. "ATTITUDE"), in file order."""
        return [m for _, m in self.records if m.get_type() == msg_type]

    def timed_messages(self, msg_type: str) -> list[tuple[int, Any]]:
        """(tlog time_usec, message) pairs of one type."""
        return [(t, m) for t, m in self.records if m.get_type() == msg_type]

    def arrays(self, msg_type: str, fields: Optional[Sequence[str]] = None) -> dict[str, np.ndarray]:
        """Fields of one message type as numpy arrays, plus ``tlog_time_s`` (s from capture start).

        fields: names to extract; default every numeric field.  Array fields become 2-D arrays;
        string fields become object arrays.  Values are as sent (MAVLink units and NED/FRD frames).
        """
        timed = self.timed_messages(msg_type)
        t0 = self.start_usec or 0
        out: dict[str, np.ndarray] = {"tlog_time_s": np.array([(t - t0) * 1e-6 for t, _ in timed], dtype=float)}
        if not timed:
            for name in fields or ():
                out[name] = np.empty(0)
            return out
        names = list(fields) if fields is not None else list(timed[0][1].get_fieldnames())
        for name in names:
            values = [getattr(m, name, None) for _, m in timed]
            first = values[0]
            if isinstance(first, (bytes, str)) or first is None:
                if fields is None:
                    continue
                out[name] = np.array(values, dtype=object)
            else:
                out[name] = np.array(values, dtype=float)
        return out


def read_tlog(
    path: Union[str, os.PathLike],
    dialect: str = "ardupilotmega",
    max_time_jump_s: float = _DEFAULT_MAX_JUMP_S,
) -> Capture:
    """Read a tlog, skipping and counting damage instead of raising.

    dialect: a pymavlink v2.0 dialect module name ("ardupilotmega", "common", ...); the v2.0
        modules decode MAVLink 1 frames too.
    max_time_jump_s: a record whose timestamp differs from the previous good one by more than this
        is treated as damaged (``bad_timestamp``, or as part of a garbage run while resynchronising).

    Raises FileNotFoundError if the file is missing, ValueError if it cannot be read or the dialect
    does not exist; nothing in the file's contents makes it raise.  Note: pymavlink skips CRC checks
    altogether when the environment variable MAV_IGNORE_CRC is set.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"tlog not found: {p}")
    if not p.is_file():
        raise ValueError(f"tlog path is not a regular file: {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read tlog {p}: {exc}") from exc
    cap = _TlogWalker(data, _dialect_module(dialect), max_time_jump_s).walk(Capture(path=p, size_bytes=len(data)))
    repair_lone_timestamps(cap)
    return cap


# a record more than this after the previous one is out of line; one less than this before it is jitter
_RECORD_STEP_LIMIT_S = 1.0


def repair_lone_timestamps(cap: Capture) -> int:
    """Set the tlog time of each lone outlying record to the previous record's; returns how many.

    The ground station's clock only moves forward (equal stamps are allowed): a short run of
    records off that line which comes back to it has damaged headers, and a playback or an analysis
    taking them at their word would sleep for days or cut a stream in two.
    """
    if len(cap.records) < 3:
        return 0
    t = np.array([u for u, _ in cap.records], dtype=float) * 1e-6
    bad = lone_outliers(t, _RECORD_STEP_LIMIT_S, slack=_RECORD_STEP_LIMIT_S)
    for i in np.flatnonzero(bad):
        prev = cap.records[i - 1][0] if i > 0 else next(u for (u, _), b in zip(cap.records, bad) if not b)
        msg = cap.records[i][1]
        msg._timestamp = prev * 1e-6
        cap.records[i] = (prev, msg)
    cap.repaired_timestamps = int(bad.sum())
    return cap.repaired_timestamps


def _dialect_module(dialect: str) -> Any:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", dialect or ""):
        raise ValueError(f"invalid MAVLink dialect name {dialect!r}")
    try:
        return importlib.import_module(f"pymavlink.dialects.v20.{dialect}")
    except ImportError as exc:
        raise ValueError(f"unknown MAVLink dialect {dialect!r}: {exc}") from exc


def _reason_for(bad_data_reason: str) -> str:
    text = str(bad_data_reason)
    if "CRC" in text:
        return "bad_crc"
    if "incompat_flags" in text:
        return "bad_incompat_flags"
    if "signature" in text:
        return "bad_signature"
    if "length" in text:
        return "bad_length"
    if "payload" in text or "instantiate" in text:
        return "bad_payload"
    if "prefix" in text:
        return "garbage_bytes"
    return "bad_data"


class _TlogWalker:
    """Record-by-record walk with resynchronisation; one instance per file."""

    # outcomes of decoding the record at an offset
    OK, UNKNOWN, BAD, SHORT, NO_MARKER = range(5)

    def __init__(self, data: bytes, mod: Any, max_time_jump_s: float) -> None:
        self.data = data
        self.n = len(data)
        self.mod = mod
        self.max_jump_usec = max_time_jump_s * 1e6
        # everything from here on is zeros (== n when the file does not end in zeros)
        self.zero_tail = len(data.rstrip(b"\x00"))
        self.last_usec: Optional[int] = None

    # -- decoding one record ---------------------------------------------------------------

    def decode_at(self, ofs: int) -> tuple[int, Optional[int], Any, int]:
        """(outcome, time_usec, message or reason, frame length) for a record starting at ofs."""
        data = self.data
        if ofs + _TS_LEN >= self.n or data[ofs + _TS_LEN] not in (_MARKER_V1, _MARKER_V2):
            return self.NO_MARKER, None, None, 0
        (t_usec,) = _TS.unpack_from(data, ofs)
        frame_start = ofs + _TS_LEN
        # a fresh parser per packet: its internal buffer never carries bytes across records
        mav = self.mod.MAVLink(None)
        mav.robust_parsing = True
        try:
            msg = mav.parse_char(data[frame_start : frame_start + _MAX_FRAME])
        except Exception as exc:  # robust_parsing should prevent this; never let bad data escape
            return self.BAD, t_usec, f"parser error: {exc}", 1
        if msg is None:
            return self.SHORT, t_usec, None, mav.expected_length
        frame_len = len(msg.get_msgbuf())
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return self.BAD, t_usec, msg.reason, frame_len
        if kind.startswith("UNKNOWN_"):
            return self.UNKNOWN, t_usec, msg, frame_len
        return self.OK, t_usec, msg, frame_len

    def plausible(self, t_usec: Optional[int]) -> bool:
        return t_usec is not None and (self.last_usec is None or abs(t_usec - self.last_usec) <= self.max_jump_usec)

    def looks_like_record(self, ofs: int) -> bool:
        """Cheap check that ofs starts a record: end of data, or a plausible timestamp then a marker."""
        if ofs >= self.zero_tail:
            return True
        if ofs + _TS_LEN >= self.n or self.data[ofs + _TS_LEN] not in (_MARKER_V1, _MARKER_V2):
            return False
        return self.plausible(_TS.unpack_from(self.data, ofs)[0])

    def next_good_start(self, ofs: int) -> Optional[int]:
        """First offset after ofs where a record with a plausible timestamp decodes cleanly."""
        for m in _MARKER_RE.finditer(self.data, ofs + 1 + _TS_LEN, self.zero_tail):
            start = m.start() - _TS_LEN
            # the timestamp test is cheap and rejects nearly all false markers before decoding
            if not self.plausible(_TS.unpack_from(self.data, start)[0]):
                continue
            outcome, t_usec, _, _ = self.decode_at(start)
            if outcome == self.OK and self.plausible(t_usec):
                return start
        return None

    def reference_usec(self, n_records: int = 5) -> Optional[int]:
        """Median timestamp of the first few clean records: the anchor of the plausibility test,
        so that one damaged timestamp at the start of the file is not taken as the reference."""
        stamps: list[int] = []
        ofs = -1
        while len(stamps) < n_records:
            start = self.next_good_start(ofs)
            if start is None:
                break
            _, t_usec, _, frame_len = self.decode_at(start)
            stamps.append(t_usec)
            ofs = start + _TS_LEN + frame_len - 1
        return int(np.median(stamps)) if stamps else None

    # -- the walk --------------------------------------------------------------------------

    def walk(self, cap: Capture) -> Capture:
        skipped: Counter = Counter()
        skipped_bytes: Counter = Counter()
        counts: Counter = Counter()
        unknown: Counter = Counter()

        def skip(reason: str, nbytes: int) -> None:
            skipped[reason] += 1
            skipped_bytes[reason] += nbytes

        def skip_run(start: int, stop: int) -> None:
            if stop > start:
                skip("zero_fill" if not self.data[start:stop].strip(b"\x00") else "garbage_bytes", stop - start)

        self.last_usec = self.reference_usec()

        ofs = 0
        while ofs < self.n:
            if ofs >= self.zero_tail:
                skip("zero_fill", self.n - ofs)
                break
            outcome, t_usec, payload, frame_len = self.decode_at(ofs)
            end = ofs + _TS_LEN + frame_len

            if outcome == self.OK:
                if self.plausible(t_usec):
                    # as mavutil's tlog reader does, so code written for mavutil keeps working
                    payload._timestamp = t_usec * 1e-6
                    cap.records.append((t_usec, payload))
                    counts[payload.get_type()] += 1
                    cap.versions.add(2 if payload.get_msgbuf()[0] == _MARKER_V2 else 1)
                    self.last_usec = t_usec
                    ofs = end
                    continue
                if self.looks_like_record(end):
                    skip("bad_timestamp", end - ofs)
                    ofs = end
                    continue
            elif outcome in (self.BAD, self.UNKNOWN) and self.plausible(t_usec):
                if outcome == self.BAD and end > self.zero_tail:
                    # the last packet was cut and the rest of the file zero-filled
                    skip("truncated_tail", self.zero_tail - ofs)
                    ofs = self.zero_tail
                    continue
                if self.looks_like_record(end):
                    if outcome == self.UNKNOWN:
                        skip("unknown_msgid", end - ofs)
                        unknown[_unknown_id(payload)] += 1
                        cap.unknown_records.append((len(cap.records), t_usec, bytes(payload.get_msgbuf())))
                    else:
                        skip(_reason_for(payload), end - ofs)
                    ofs = end
                    continue
            elif outcome == self.SHORT and self.plausible(t_usec) and end > self.n:
                skip("truncated_tail", self.n - ofs)
                break

            # out of step with the records: scan to the next clean record
            nxt = self.next_good_start(ofs)
            stop = nxt if nxt is not None else self.zero_tail
            if nxt is None and self.zero_tail - ofs < _TS_LEN + _MAX_FRAME and self._partial_record(ofs):
                skip("truncated_tail", stop - ofs)
            else:
                skip_run(ofs, stop)
            ofs = stop

        cap.counts = dict(counts)
        cap.skipped = dict(skipped)
        cap.skipped_bytes = dict(skipped_bytes)
        cap.unknown_ids = dict(unknown)
        return cap

    def _partial_record(self, ofs: int) -> bool:
        """True if the bytes from ofs to the end look like the start of a record cut short."""
        if ofs + _TS_LEN > self.n:
            # not even a whole timestamp left: a record if its leading bytes agree with the last one
            head = self.data[ofs:]
            unresolved = 1 << (8 * (_TS_LEN - len(head)))
            value = int.from_bytes(head, "big") * unresolved
            return self.last_usec is not None and abs(value + unresolved // 2 - self.last_usec) <= self.max_jump_usec + unresolved
        return self.looks_like_record(ofs)


def _unknown_id(msg: Any) -> int:
    buf = msg.get_msgbuf()
    if buf[0] == _MARKER_V2:
        return buf[7] | (buf[8] << 8) | (buf[9] << 16)
    return buf[5]
