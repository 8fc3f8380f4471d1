"""The MAVLink 2 frame layout as the guard reads it from a datagram's first bytes (its cheap path).

A genuine datagram holds exactly one frame of at most MAX_FRAME_BYTES (280).  ``header_reason``
gives the drop reason that the datagram's length and its header bytes alone show (oversized,
garbage, multiple_frames, truncated, mavlink1, unknown_msgid, unsigned, wrong_sender,
unexpected_type), or None when pymavlink should decode it.  Nothing here decodes a frame, checks
a CRC or a signature: that is pymavlink's.
"""

from __future__ import annotations

from mavdob.link import codec
from mavdob.link.reasons import (
    GARBAGE, MAVLINK1, MULTIPLE_FRAMES, OVERSIZED, TRUNCATED, UNEXPECTED_TYPE, UNKNOWN_MSGID, UNSIGNED, WRONG_SENDER,
)

D = codec.DIALECT

# MAVLink 2 frame layout (mavlink.io/en/guide/serialization.html): magic, len, incompat flags,
# compat flags, seq, sysid, compid, msgid (3 bytes, little-endian), payload, CRC (2), signature (13)
V2_MAGIC, V1_MAGIC = 0xFD, 0xFE
V2_HEADER_BYTES, CRC_BYTES, SIGNATURE_BYTES = 10, 2, 13
V1_HEADER_BYTES = 6
MAX_FRAME_BYTES = V2_HEADER_BYTES + 255 + CRC_BYTES + SIGNATURE_BYTES  # 280: the longest MAVLink 2 frame
KNOWN_MSGIDS = frozenset(D.mavlink_map)


def header_reason(data, size: int, signing_enabled: bool, allow, type_ids: frozenset) -> str | None:
    """The drop reason a datagram's length (``size``) and header bytes give, or None: decode it.
    Reads at most 10 bytes of ``data``.  allow: the AllowList; type_ids: the message ids taken."""
    if size > MAX_FRAME_BYTES:
        return OVERSIZED
    n = len(data)
    if n == 0:
        return None
    magic = data[0]
    if magic == V2_MAGIC:
        if n < V2_HEADER_BYTES:
            return TRUNCATED
        flags = data[2]
        frame = V2_HEADER_BYTES + data[1] + CRC_BYTES + (SIGNATURE_BYTES if flags & D.MAVLINK_IFLAG_SIGNED else 0)
        if n > frame:
            return MULTIPLE_FRAMES
        if n < frame:
            return TRUNCATED
        msgid = data[7] | data[8] << 8 | data[9] << 16
        if msgid not in KNOWN_MSGIDS:
            return UNKNOWN_MSGID
        if signing_enabled and not flags & D.MAVLINK_IFLAG_SIGNED:
            return UNSIGNED
        if (data[5], data[6]) not in allow:
            return WRONG_SENDER
        if msgid not in type_ids:
            return UNEXPECTED_TYPE
        return None
    if magic == V1_MAGIC:
        if n < V1_HEADER_BYTES:
            return TRUNCATED
        frame = V1_HEADER_BYTES + data[1] + CRC_BYTES
        return MULTIPLE_FRAMES if n > frame else TRUNCATED if n < frame else MAVLINK1
    return GARBAGE


def describe_raw(data, size: int) -> str:
    """A datagram dropped unread, for the log: its length and what its header says."""
    if len(data) >= V2_HEADER_BYTES and data[0] == V2_MAGIC:
        msgid = data[7] | data[8] << 8 | data[9] << 16
        return f"a {size}-byte datagram, header: msgid {msgid} from {data[5]}:{data[6]}"
    return f"a {size}-byte datagram starting {bytes(data[:4]).hex() or '(empty)'}"
