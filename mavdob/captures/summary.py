"""What is in a capture, said before anything is done with it; the scenario to use; JSON helpers."""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

from mavdob.captures.reader import Capture
from mavdob.config import SCENARIO_DIR, Scenario, load_scenario

OWN_LINK_DEFAULT_SCENARIO = "paper"
AUTOPILOT_DEFAULT_SCENARIO = "px4x"
DEFAULT_OBSERVER = "proposed"


def overview(cap: Capture) -> dict:
    """Counts, duration, MAVLink versions and the reader's skip counters: JSON-ready."""
    return {
        "file": str(cap.path),
        "file_format": "tlog",
        "size_bytes": cap.size_bytes,
        "records": len(cap.records),
        "duration_s": cap.duration_s,
        "mavlink_versions": sorted(cap.versions),
        "counts": dict(sorted(cap.counts.items(), key=lambda kv: (-kv[1], kv[0]))),
        "skipped": dict(cap.skipped),
        "skipped_bytes": dict(cap.skipped_bytes),
        "unknown_msgids": {str(k): v for k, v in sorted(cap.unknown_ids.items())},
        "repaired_timestamps": cap.repaired_timestamps,
    }


def capture_kind(cap: Capture) -> str:
    """"own-link" when the capture holds our simulator's HIL_SENSOR, else "autopilot"."""
    return "own-link" if cap.counts.get("HIL_SENSOR") else "autopilot"


def format_overview(ov: dict) -> list[str]:
    versions = " and ".join(str(v) for v in ov["mavlink_versions"]) or "none"
    lines = [
        f"capture: {ov['file']}",
        f"  {ov['size_bytes']} bytes, {ov['records']} good packets over {ov['duration_s']:.2f} s (tlog clock), MAVLink {versions}",
    ]
    counts = ov["counts"]
    if counts:
        lines.append("  messages: " + _wrap([f"{k} {v}" for k, v in counts.items()], 96, "            "))
    else:
        lines.append("  messages: none decoded")
    if ov["skipped"]:
        parts = [f"{k} {v} ({ov['skipped_bytes'].get(k, 0)} bytes)" for k, v in sorted(ov["skipped"].items())]
        lines.append("  skipped (damage): " + ", ".join(parts))
        if ov["unknown_msgids"]:
            lines.append("  unknown message ids: " + ", ".join(f"{k} x{v}" for k, v in ov["unknown_msgids"].items()))
    else:
        lines.append("  skipped (damage): nothing")
    if ov.get("repaired_timestamps"):
        lines.append(f"  tlog timestamps repaired: {ov['repaired_timestamps']} lone outliers (a record's time off the "
                     "clock and back), each set to the previous record's")
    return lines


def _wrap(items: Sequence[str], width: int, indent: str) -> str:
    out, line = [], ""
    for it in items:
        piece = it if not line else ", " + it
        if line and len(line) + len(piece) > width:
            out.append(line + ",")
            line = it
        else:
            line += piece
    if line:
        out.append(line)
    return ("\n" + indent).join(out)


def resolve_scenario(arg: Optional[str], kind: str) -> tuple[Scenario, str]:
    """The scenario to use and how it was chosen.  Raises ConfigError for a bad name or file."""
    if arg:
        return load_scenario(arg), f"scenario '{arg}' (given)"
    if kind == "own-link":
        return load_scenario(OWN_LINK_DEFAULT_SCENARIO), f"scenario '{OWN_LINK_DEFAULT_SCENARIO}' (default for own-link captures)"
    if (SCENARIO_DIR / f"{AUTOPILOT_DEFAULT_SCENARIO}.toml").exists():
        return load_scenario(AUTOPILOT_DEFAULT_SCENARIO), f"scenario '{AUTOPILOT_DEFAULT_SCENARIO}' (default for autopilot captures)"
    return Scenario(), f"the default Scenario (no built-in '{AUTOPILOT_DEFAULT_SCENARIO}' scenario)"


def json_float(x: float) -> Optional[float]:
    return float(x) if math.isfinite(x) else None


def strip_private(d: Any) -> Any:
    """A copy without the keys that start with "_" (arrays for figures), for JSON."""
    if isinstance(d, dict):
        return {k: strip_private(v) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, (list, tuple)):
        return [strip_private(v) for v in d]
    return d
