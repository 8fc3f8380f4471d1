"""The front door: open a capture (tlog or PX4 ULog) and make one vehicle's :class:`FlightLog` of it."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Union

from mavdob.captures.analysis import FlightLog
from mavdob.captures.reader import Capture
from mavdob.captures.telemetry import autopilot_params, autopilot_signals, choose_vehicle, vehicle_ids
from mavdob.captures.vehicle import heartbeat_type, identify

ULOG_SUFFIXES = (".ulg", ".ulog")
ULOG_MAGIC = b"ULog\x01\x12\x35"


def is_ulog(path: Union[str, os.PathLike]) -> bool:
    """A ULog by its header (or, for a file too short to tell, its suffix)."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            head = fh.read(len(ULOG_MAGIC))
    except OSError:
        return p.suffix.lower() in ULOG_SUFFIXES
    return head == ULOG_MAGIC or (len(head) < len(ULOG_MAGIC) and p.suffix.lower() in ULOG_SUFFIXES)


def tlog_flight_log(cap: Capture, system_id: Optional[int] = None, frame: str = "auto") -> FlightLog:
    """One vehicle of a tlog: its signals, its own parameters and what it is.

    Raises ValueError when ``system_id`` sent no telemetry.
    """
    chosen = choose_vehicle(cap, system_id)
    sysid = chosen[0] if chosen else system_id
    sig = autopilot_signals(cap, sysid)
    params = autopilot_params(cap, sysid)
    mav_type, autopilot = heartbeat_type(cap, sysid)
    vid = identify(sysid, mav_type, autopilot, params, "HEARTBEAT", frame)
    return FlightLog(sig, params, vid, "tlog", sorted(k for k in vehicle_ids(cap) if k != sysid))
