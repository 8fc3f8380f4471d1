"""The report side of the link benchmarks (tools/benchlib.py re-exports it): tables, the run's
header and footer (the machine, the code as git sees it, the load average at start and end), the
JSON file, the command-line parsers the scripts share, and the work directory."""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def loadavg() -> list[float] | None:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def table(rows, head) -> str:
    cells = [head] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if j == 0 else c.rjust(w) for j, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def _load_text(m: dict | None) -> str:
    if not m:
        return "?"
    la0, la1 = m.get("loadavg_start"), m.get("loadavg_end")
    s = f"load {la0[0]:.2f}->{la1[0]:.2f}" if la0 and la1 else "load ?"
    if "others_cores" in m:
        s += f", others {m['others_cores']:.2f} cores"
    return s


def log(text: str) -> None:
    print(f"... {text}", file=sys.stderr, flush=True)


def parse_rates(text: str) -> list[float]:
    try:
        rates = [float(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rate {text!r}: comma-separated numbers, e.g. 1000 or 1000,500") from None
    if not rates or any(not 10.0 <= r <= 20000.0 for r in rates):
        raise argparse.ArgumentTypeError("--rate: each in [10, 20000] Hz")
    return rates


def parse_affinity(text: str) -> list[str]:
    modes = [m.strip() for m in text.split(",") if m.strip()]
    if not modes or any(m not in ("none", "same", "split") for m in modes):
        raise argparse.ArgumentTypeError("--affinity: comma-separated none, same, split")
    return modes


def git_state() -> str:
    """HEAD and the files that differ from it (read-only git commands): the code the processes ran."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True,
                               text=True, timeout=10).stdout.split("\n")
        changed = [line[3:] for line in dirty if line.strip()]
        return f"git {head}" + (f" + uncommitted changes in {', '.join(changed)}" if changed else " (clean)")
    except (OSError, subprocess.SubprocessError):
        return "git: unknown"


def _dist_version(name: str) -> str | None:
    try:
        import importlib.metadata

        return importlib.metadata.version(name)
    except Exception:  # noqa: BLE001
        return None


def run_header(title: str, workdir: Path) -> tuple[dict, list[str]]:
    """The machine, the code and the load at the start: a result dict to fill, and the lines to print."""
    import pymavlink

    res = {
        "command": [sys.executable, *sys.argv],
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "pymavlink": getattr(pymavlink, "__version__", None) or _dist_version("pymavlink"),
                    "cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "loadavg_start": loadavg()},
        "workdir": str(workdir),
        "git": git_state(),
    }
    head = [f"{title}: Python {res['machine']['python']}, pymavlink {res['machine']['pymavlink']}, "
            f"numpy {np.__version__}, {res['machine']['cpus']} CPUs, load average at start "
            + (" ".join(f"{v:.2f}" for v in res["machine"]["loadavg_start"]) if res["machine"]["loadavg_start"] else "?"),
            f"code: {res['git']}; logs: {workdir}", ""]
    return res, head


def run_footer(res: dict, json_path: Path | None) -> None:
    """The load and the code at the end; ``json_path`` gets every number."""
    res["machine"]["loadavg_end"] = loadavg()
    res["git_end"] = git_state()
    if res["git_end"] != res["git"]:
        print(f"note: the code changed during the run: at the end {res['git_end']}")
    print(f"load average at the end: {' '.join(f'{v:.2f}' for v in res['machine']['loadavg_end'] or [])}")
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(res, indent=2, default=float))


def make_workdir(path: Path | None, prefix: str) -> Path:
    workdir = path or Path(tempfile.mkdtemp(prefix=prefix))
    workdir.mkdir(parents=True, exist_ok=True)
    return workdir
