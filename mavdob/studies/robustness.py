"""Robustness of the MAVLink link: the paper scenario in real time through ``mavdob proxy``.

For each case three OS processes run on loopback UDP::

    mavdob-sim --clock realtime  --udpout-->  mavdob proxy (faults)  -->  mavdob controller (udpin)

The simulator steps on the wall clock with the newest command it has (``--clock realtime``), so a
lost or late answer is not waited for: the vehicle flies the last command.  After the simulator has
finished, the proxy and the controller are stopped (SIGTERM, then SIGKILL after a timeout), the two
records are joined with ``studies.fly.run_from_records`` and ``experiment.summarize`` gives the Table II
entries.  The processes' ``--json`` summaries give the counters: late commands and missed deadlines
(simulator), failsafe entries and link counters (controller, read from whatever keys it reports),
drops (proxy).

Status of a case: ``crashed`` when a process exited with an unexpected code (simulator: other than
0 = done or 1 = diverged; proxy and controller: other than 0, including a kill after the stop
timeout), printed a traceback, or left no output; ``diverged`` when the simulator says the vehicle
left hover; else ``ok`` (or ``saturated``, as in Table II).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mavdob.link.readiness import wait_ready
from mavdob.studies.experiment import ERROR_CHANNELS
from mavdob.studies.fly import free_udp_port

from mavdob.studies.robustness_cases import (  # noqa: F401  (the cases are part of this module's interface)
    BURST_FAULTS, CASES, DEFAULT_CASES, HOVER_MAX_LOSS, HOVER_RATIO, JITTER_FAULTS, Case, parse_cases,
)

# -- running one case ----------------------------------------------------------------------------

STOP_TIMEOUT_S = 10.0  # SIGTERM -> SIGKILL
SIM_HANG_FACTOR = 3.0  # real time: the simulator may run this much slower than the wall clock...
SIM_HANG_MARGIN_S = 60.0  # ...plus this, before we call it hung


def _stop(proc: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> tuple[int, bool]:
    """SIGTERM, then SIGKILL after ``timeout_s``; returns (exit code, whether it had to be killed)."""
    if proc.poll() is not None:
        return proc.returncode, False
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout_s), False
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait(), True


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _traceback(path: Path) -> str | None:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    i = text.find("Traceback (most recent call last)")
    if i < 0:
        return None
    lines = text[i:].strip().splitlines()
    return lines[-1] if lines else "Traceback"


def run_case(case: Case, *, scenario_arg: str, observer: str, rate_hz: float, duration_s: float, seed: int,
             out: Path, tlogs: bool = True, log=None) -> dict:
    """Fly one case; returns the paths, exit codes and crash reasons (no analysis yet)."""
    log = log or (lambda text: None)
    ctl_port, proxy_port = free_udp_port(), free_udp_port()
    while proxy_port == ctl_port:
        proxy_port = free_udp_port()
    stem = out / case.name
    p = {k: Path(f"{stem}-{k}") for k in (
        "sim.npz", "ctl.npz", "sim.json", "ctl.json", "proxy.json", "sim.tlog", "ctl.tlog",
        "sim.err", "ctl.err", "proxy.err", "ctl.ready", "proxy.ready")}
    for key in ("sim.npz", "ctl.npz", "sim.json", "ctl.json", "proxy.json", "ctl.ready", "proxy.ready"):
        p[key].unlink(missing_ok=True)  # a stale file from an earlier run must not pass for this one's
    py = sys.executable
    common = ["--scenario", scenario_arg, "--rate", f"{rate_hz:g}"]
    ctl_cmd = [py, "-m", "mavdob", "controller", "--connect", f"udpin:127.0.0.1:{ctl_port}", *common,
               "--observer", observer, "--record", str(p["ctl.npz"]), "--json", str(p["ctl.json"]),
               "--ready-file", str(p["ctl.ready"])]
    proxy_cmd = [py, "-m", "mavdob", "proxy", "--listen", f"127.0.0.1:{proxy_port}",
                 "--target", f"127.0.0.1:{ctl_port}", "--seed", str(seed), "--status-every", "0",
                 "--json", str(p["proxy.json"]), "--ready-file", str(p["proxy.ready"])]
    if case.faults:
        proxy_cmd += ["--faults", case.faults]
    sim_cmd = [py, "-m", "sim_bridge", "--connect", f"udpout:127.0.0.1:{proxy_port}", *common,
               "--clock", "realtime", "--duration", f"{duration_s:g}",
               "--record", str(p["sim.npz"]), "--json", str(p["sim.json"])]
    if tlogs:
        ctl_cmd += ["--tlog", str(p["ctl.tlog"])]
        sim_cmd += ["--tlog", str(p["sim.tlog"])]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    result = {"paths": {k: str(v) for k, v in p.items()}, "ports": {"controller": ctl_port, "proxy": proxy_port},
              "exit_codes": {}, "killed": [], "crash_reasons": []}
    procs: dict[str, subprocess.Popen] = {}
    errs = {name: open(p[f"{name}.err"], "w") for name in ("ctl", "proxy", "sim")}
    t0 = time.monotonic()
    try:
        procs["controller"] = subprocess.Popen(ctl_cmd, stderr=errs["ctl"], stdout=subprocess.DEVNULL, env=env)
        procs["proxy"] = subprocess.Popen(proxy_cmd, stderr=errs["proxy"], stdout=subprocess.DEVNULL, env=env)
        # the simulator (real time) starts only once both have said they are ready: kernels loaded, sockets open
        try:
            for name, key in (("controller", "ctl.ready"), ("proxy", "proxy.ready")):
                wait_ready(p[key], procs[name])
        except RuntimeError as exc:
            result["crash_reasons"].append(f"{name}: {exc}")
        else:
            procs["sim"] = subprocess.Popen(sim_cmd, stderr=errs["sim"], stdout=subprocess.DEVNULL, env=env)
            timeout = SIM_HANG_FACTOR * duration_s + SIM_HANG_MARGIN_S
            try:
                result["exit_codes"]["sim"] = procs["sim"].wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                result["crash_reasons"].append(f"mavdob-sim still running after {timeout:g} s")
                code, _ = _stop(procs["sim"])
                result["exit_codes"]["sim"] = code
                result["killed"].append("sim")
    finally:
        for name in ("proxy", "controller", "sim"):
            if name in procs:
                code, killed = _stop(procs[name])
                result["exit_codes"].setdefault(name, code)
                if killed:
                    result["killed"].append(name)
        for fh in errs.values():
            fh.close()
    result["wall_time_s"] = time.monotonic() - t0
    codes = result["exit_codes"]
    reasons = result["crash_reasons"]
    if codes.get("sim") not in (0, 1):
        reasons.append(f"mavdob-sim exited with {codes.get('sim')}")
    for name in ("controller", "proxy"):
        if name in result["killed"]:
            reasons.append(f"{name} did not stop on SIGTERM within {STOP_TIMEOUT_S:g} s (killed)")
        elif codes.get(name) != 0:
            reasons.append(f"{name} exited with {codes.get(name)}")
    for name, key in (("mavdob-sim", "sim.err"), ("controller", "ctl.err"), ("proxy", "proxy.err")):
        tb = _traceback(p[key])
        if tb:
            reasons.append(f"{name} traceback: {tb}")
    for key in ("sim.json", "ctl.json", "proxy.json", "sim.npz", "ctl.npz"):
        if not p[key].exists():
            reasons.append(f"no {p[key].name}")
    log(f"  {case.name}: sim exit {codes.get('sim')}, controller {codes.get('controller')}, "
        f"proxy {codes.get('proxy')}, {result['wall_time_s']:.1f} s wall")
    return result


# -- reading the counters ----------------------------------------------------------------------

SIM_KEYS = ("status", "rate_hz", "steps", "steps_planned", "replies", "stale_replies", "late_commands",
            "missed_deadlines", "late_answers", "late_answer_fraction", "timeouts", "resends", "disarmed_steps",
            "wall_time_s", "flight_time_s", "steps_per_s")
FAILSAFE_COUNT_KEYS = ("entries", "entered", "entry_count", "count", "activations", "triggered", "n")


def _flatten(d, prefix="") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def _is_count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _names_entries(key: str) -> bool:
    key = key.lower()
    return "entr" in key or "enter" in key


def failsafe_entries(ctl: dict | None) -> int | None:
    """Failsafe entries from the controller's --json, whatever form the counter has (None: absent).

    Looked for, in order: a top-level ``failsafe`` that is a count, or a dict with a count under
    one of FAILSAFE_COUNT_KEYS (or keys naming entries); a ``failsafe*entr*`` count anywhere
    (e.g. ``counters.failsafe_entries``, ``link.failsafe_entries``)."""
    if not ctl:
        return None
    fs = ctl.get("failsafe")
    if _is_count(fs):
        return fs
    if isinstance(fs, dict):
        for key in FAILSAFE_COUNT_KEYS:
            if _is_count(fs.get(key)):
                return fs[key]
        hits = [v for k, v in _flatten(fs).items() if _names_entries(k) and _is_count(v)]
        if hits:
            return sum(hits)
    flat = _flatten({k: v for k, v in ctl.items() if k != "failsafe"})
    hits = [v for k, v in flat.items() if "failsafe" in k.lower() and _names_entries(k) and _is_count(v)]
    if hits:
        return sum(hits)
    hits = [v for k, v in flat.items() if k.lower().endswith("failsafe") and _is_count(v)]
    return sum(hits) if hits else None


def controller_extras(ctl: dict | None) -> dict:
    """The controller's failsafe / link reports as it gives them, and any counter naming them."""
    if not ctl:
        return {}
    out = {k: ctl[k] for k in ctl if any(w in k.lower() for w in ("failsafe", "link", "guard"))}
    for k, v in ctl.get("counters", {}).items():
        if any(w in k.lower() for w in ("failsafe", "link", "guard", "timeout", "stale", "out_of_order", "duplicate", "rate_mismatch")):
            out[f"counters.{k}"] = v
    return out


def proxy_drops(proxy: dict | None) -> dict | None:
    if not proxy:
        return None
    out = {}
    for d in ("forward", "back"):
        s = proxy.get(d, {})
        out[d] = {"received": s.get("received", 0), "sent": s.get("sent", 0),
                  "dropped": sum(s.get(k, 0) for k in ("dropped_loss", "dropped_burst", "dropped_blackout"))}
    return out


# -- analysis ------------------------------------------------------------------------------------

RMS_KEYS = tuple(f"rms_{axis}_{unit}" for axis, unit in ERROR_CHANNELS)


def position_rms(summary: dict) -> float | None:
    """RMS of the 3-D position error (m): sqrt(rms_x^2 + rms_y^2 + rms_z^2)."""
    vals = [summary.get(k) for k in RMS_KEYS[:3]]
    if any(v is None or not math.isfinite(v) for v in vals):
        return None
    return math.sqrt(sum(v * v for v in vals))


def analyse_case(case: Case, run: dict, scenario, observer: str) -> dict:
    """Join the records and compute Table II; collect every counter."""
    import numpy as np

    from mavdob.studies.fly import run_from_records
    from mavdob.studies.experiment import summarize

    paths = {k: Path(v) for k, v in run["paths"].items()}
    sim = _read_json(paths["sim.json"])
    ctl = _read_json(paths["ctl.json"])
    proxy = _read_json(paths["proxy.json"])
    entry = {
        "faults": case.faults or "none",
        "label": case.label,
        "random_loss": case.random_loss,
        "exit_codes": run["exit_codes"],
        "wall_time_s": run["wall_time_s"],
        "crash_reasons": list(run["crash_reasons"]),
        "sim": {k: sim.get(k) for k in SIM_KEYS} if sim else None,
        "sim_counters_all": {k: v for k, v in sim.items() if _is_count(v)} if sim else None,
        "controller": {
            "exit_reason": ctl.get("exit_reason"), "rate_hz": ctl.get("rate_hz"),
            "counters": ctl.get("counters", {}), "reports": controller_extras(ctl),
        } if ctl else None,
        "failsafe_entries": failsafe_entries(ctl),
        "proxy": proxy,
        "proxy_drops": proxy_drops(proxy),
        "table2": None,
        "pos_rms_m": None,
        "paths": run["paths"],
    }
    status = "ok"
    if entry["crash_reasons"]:
        status = "crashed"
    else:
        diverged_at = None
        if sim.get("status") == "diverged":
            diverged_at = sim["steps"] * sim["dt_us"] / 1e6
        try:
            result = run_from_records(scenario, observer, paths["sim.npz"], paths["ctl.npz"], diverged_at)
        except Exception as exc:  # a record that cannot be joined is a broken run, not a result
            entry["crash_reasons"].append(f"records not readable: {type(exc).__name__}: {exc}")
            status = "crashed"
        else:
            n_sim = int(np.load(paths["sim.npz"])["t_usec"].size)
            entry["samples"] = {"sim": n_sim, "joined": int(result.t_s.size)}
            if result.t_s.size == 0 and diverged_at is None:
                entry["crash_reasons"].append("no sample of the simulator reached the controller's record")
                status = "crashed"
            else:
                table = summarize(result, scenario.settle_time_s)
                entry["table2"] = table
                entry["pos_rms_m"] = position_rms(table) if table["status"] != "diverged" else None
                status = table["status"]
    entry["status"] = status
    return entry


def add_ratios(cases: dict) -> None:
    """Position RMS of each case over the loss-free case's (None without a loss-free case)."""
    base = cases.get("loss0", {}).get("pos_rms_m")
    for entry in cases.values():
        v = entry.get("pos_rms_m")
        entry["pos_ratio"] = v / base if (v is not None and base) else None
        per_axis = {}
        base_t = cases.get("loss0", {}).get("table2") or {}
        t = entry.get("table2") or {}
        for k in RMS_KEYS[:3]:
            a, b = t.get(k), base_t.get(k)
            per_axis[k] = a / b if (a is not None and b) else None
        entry["pos_ratio_per_axis"] = per_axis


def targets(cases: dict) -> dict:
    """The issue's two targets, each {'pass': True/False/None, 'detail': str} (None: not checkable)."""
    crashed = [n for n, e in cases.items() if e["status"] == "crashed"]
    out = {"nothing_crashed": {
        "pass": not crashed,
        "detail": "no process crashed in any case" if not crashed else f"crashed: {', '.join(crashed)}",
    }}
    hover = [(n, e) for n, e in cases.items() if e["random_loss"] is not None and e["random_loss"] <= HOVER_MAX_LOSS]
    if "loss0" not in cases or cases["loss0"].get("pos_rms_m") is None:
        why = "no loss-free case run" if "loss0" not in cases else f"loss-free case {cases['loss0']['status']}"
        out["hover_within_2x_up_to_10pct"] = {"pass": False if "loss0" in cases else None, "detail": why}
        return out
    bad, good = [], []
    for n, e in hover:
        r = e.get("pos_ratio")
        if r is None or r > HOVER_RATIO:
            bad.append(f"{n} ({e['status']}" + (f", x{r:.2f})" if r is not None else ")"))
        else:
            good.append(f"{n} x{r:.2f}")
    detail = "position RMS / loss-free: " + ", ".join(good + bad)
    out["hover_within_2x_up_to_10pct"] = {"pass": not bad, "detail": detail,
                                          "cases": [n for n, _ in hover]}
    return out


# -- printing ------------------------------------------------------------------------------------


def _fmt(v, spec=".3g", none="n/a") -> str:
    if v is None:
        return none
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def format_table(report: dict) -> str:
    head = ["case", "faults (both ways)", "x (m)", "y (m)", "z (m)", "phi (deg)", "theta (deg)", "psi (deg)",
            "pos/loss0", "failsafe", "late", "missed", "drops fwd/back", "seen", "status"]
    rows = [head]
    for name, e in report["cases"].items():
        t = e.get("table2") or {}
        if e["status"] == "diverged":
            at = t.get("diverged_at_s")
            cells = [f"div@{at:.2f}s" if at is not None else "diverged"] + [""] * 5
        elif t:
            cells = [_fmt(t.get(k), ".3g", "-") for k in RMS_KEYS]
        else:
            cells = ["-"] * 6
        sim = e.get("sim") or {}
        drops = e.get("proxy_drops")
        drop_text = f"{drops['forward']['dropped']}/{drops['back']['dropped']}" if drops else "n/a"
        samples = e.get("samples")
        seen = f"{100 * samples['joined'] / samples['sim']:.0f}%" if samples and samples["sim"] else "n/a"
        ratio = e.get("pos_ratio")
        status = e["status"]
        rows.append([name, e["faults"], *cells, f"{ratio:.2f}" if ratio is not None else "n/a",
                     _fmt(e.get("failsafe_entries")), _fmt(sim.get("late_commands")),
                     _fmt(sim.get("missed_deadlines")), drop_text, seen, status])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if j in (0, 1, len(head) - 1) else c.rjust(w)
                       for j, (c, w) in enumerate(zip(r, widths))).rstrip() for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    title = (f"Robustness: scenario '{report['scenario']}', observer '{report['observer']}', real time at "
             f"{report['rate_hz']:g} Hz (controller and simulator --rate), {report['duration_s']:g} s per case, "
             f"proxy seed {report['seed']}")
    notes = [
        "RMS of e = desired - actual over the whole run (Table II convention), over the samples the controller",
        "received ('seen': joined sim/controller samples).  pos/loss0: RMS of the 3-D position error over the",
        "loss-free case's.  late: answers that came after their sample's period (the simulator flew the older",
        "command); missed: samples the simulator started more than one period late (CPU).  failsafe: entries",
        "reported in the controller's --json ('n/a': it reports none).",
    ]
    crash_lines = [f"  {n}: {'; '.join(e['crash_reasons'])}" for n, e in report["cases"].items() if e["crash_reasons"]]
    extras = []
    for n, e in report["cases"].items():
        rep = (e.get("controller") or {}).get("reports") or {}
        # Only what happened: non-zero counts (the full dicts, parameters included, are in --json).
        shown = {k: v for k, v in _flatten(rep).items()
                 if isinstance(v, int) and not isinstance(v, bool) and v and ".params." not in k and ".peer." not in k
                 and not k.startswith(("link.datagrams", "link.bytes", "link.accepted"))}
        if shown:
            extras.append(f"  {n}: " + ", ".join(f"{k}={v}" for k, v in shown.items()))
    out = [title, *lines, *notes]
    if extras:
        out += ["controller counters that are not zero (from its --json):", *extras]
    if crash_lines:
        out += ["crashes:", *crash_lines]
    for key, label in (("nothing_crashed", "nothing crashed"),
                       ("hover_within_2x_up_to_10pct", f"position RMS within {HOVER_RATIO:g}x loss-free up to "
                                                        f"{100 * HOVER_MAX_LOSS:g} % loss")):
        t = report["targets"][key]
        verdict = {True: "PASS", False: "FAIL", None: "N/A"}[t["pass"]]
        out.append(f"{verdict}  {label}: {t['detail']}")
    return "\n".join(out)


def run_all(cases, *, scenario_arg: str, scenario, observer: str, rate_hz: float, duration_s: float, seed: int,
            out: Path, tlogs: bool = True, log=None) -> dict:
    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    out.mkdir(parents=True, exist_ok=True)
    report = {
        "scenario": scenario.name, "observer": observer, "clock": "realtime", "rate_hz": rate_hz,
        "duration_s": duration_s, "seed": seed, "out": str(out), "cases": {},
    }
    for case in cases:
        log(f"case {case.name} (faults: {case.faults or 'none'}) ...")
        run = run_case(case, scenario_arg=scenario_arg, observer=observer, rate_hz=rate_hz,
                       duration_s=duration_s, seed=seed, out=out, tlogs=tlogs, log=log)
        report["cases"][case.name] = analyse_case(case, run, scenario, observer)
    add_ratios(report["cases"])
    report["targets"] = targets(report["cases"])
    return report


def scenario_for(scenario, rate_hz: float, duration_s: float):
    """The scenario as the simulator flies it: its period is round(1e6 / rate) µs, the duration given."""
    dt_us = int(round(1e6 / rate_hz))
    return dataclasses.replace(scenario, control_rate_hz=1e6 / dt_us, duration_s=duration_s)
