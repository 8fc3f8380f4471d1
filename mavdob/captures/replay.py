"""Replay of our own link: the recorded sensor messages fed to a fresh controller node.

When a capture holds HIL_SENSOR (our simulator's), a fresh controller -- the controller process's own
:class:`mavdob.link.node.ControllerNode` and its :class:`~mavdob.control.core.ControllerCore`, on a
:class:`CapturedLink` instead of a socket -- is fed the recorded simulator messages in recorded
order: ATTITUDE, LOCAL_POSITION_NED and HIL_STATE_QUATERNION update the latest state, each
HIL_SENSOR runs one control step and is answered with one HIL_ACTUATOR_CONTROLS.  Those answers are
compared with the recorded ones matched on ``time_usec``.  With the recorded configuration the
replay is bit-identical (max |difference| = 0.0); with another observer it is a side-by-side
summary (RMS and max difference per rotor, and of the estimated disturbances against the replay of
the recorded configuration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np

from mavdob.captures.analysis import AXES6, ESTIMATE_LABEL, ESTIMATE_UNIT
from mavdob.captures.clocks import median_interval
from mavdob.captures.reader import Capture
from mavdob.captures.summary import json_float
from mavdob.config import Scenario


def _stats(diff: np.ndarray) -> tuple[float, float]:
    """(RMS, max |.|) over the rows of a 1-D array; (nan, nan) if empty."""
    if diff.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(diff**2))), float(np.max(np.abs(diff)))




class _NullFile:
    def write(self, data: bytes) -> None:
        pass


class CapturedLink:
    """A stand-in for a pymavlink connection that keeps what is sent instead of writing it anywhere.

    ``mav`` is a real pymavlink ``MAVLink`` packer of the link's dialect, so a
    :class:`mavdob.link.node.ControllerNode` on it packs every message exactly as on a socket;
    ``sent`` collects the messages (``get_msgbuf()`` holds the packed bytes).
    """

    def __init__(self, source_system: int = 1, source_component: int = 1):
        from mavdob.link import codec
        self.sent: list = []
        self.mav = codec.DIALECT.MAVLink(_NullFile(), srcSystem=source_system, srcComponent=source_component)
        self.mav.set_send_callback(self.sent.append)


# what the controller process takes from the simulator; everything else in a capture is ignored
NODE_INPUTS = ("HIL_SENSOR", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION")


@dataclass
class CoreReplay:
    """One replay of a capture's sensor stream through a fresh controller node."""

    observer: str
    time_usec: np.ndarray  # (N,) the HIL_SENSOR each reply answers (first reply per sample)
    controls: np.ndarray  # (N, 4) HIL_ACTUATOR_CONTROLS.controls[0:4] as they go on the wire (float32)
    f_hat: np.ndarray  # (N, 3) per distinct sample, zeros where the core did not run
    tau_hat: np.ndarray  # (N, 3)
    counters: dict = field(default_factory=dict)
    dt_us: Optional[int] = None


def replay_core(
    cap: Capture, scenario: Scenario, observer: str, rate_hz: Optional[float],
    state_source: str = "auto", home: Any = None,
) -> CoreReplay:
    """Feed the capture's simulator messages, in recorded order, to a fresh ControllerNode.

    The node (``mavdob.link.node.ControllerNode``, the controller process's own message handling) runs
    on a :class:`CapturedLink` instead of a socket; its HIL_ACTUATOR_CONTROLS are collected.
    rate_hz, state_source, home: as ``mavdob controller --rate/--state-source/--home`` (rate None:
    the period of the first two samples; home None: ``codec.DEFAULT_HOME``).
    """
    from mavdob.link import codec
    from mavdob.link.node import CONTROLLER_COMPONENT_ID, CONTROLLER_SYSTEM_ID, ControllerNode

    conn = CapturedLink(CONTROLLER_SYSTEM_ID, CONTROLLER_COMPONENT_ID)
    logs: list[str] = []
    node = ControllerNode(conn, scenario, observer, rate_hz=rate_hz, state_source=state_source,
                          home=codec.DEFAULT_HOME if home is None else home, log=logs.append)
    for _, msg in cap.records:
        if msg.get_type() in NODE_INPUTS:
            node.handle(msg)
    first: dict[int, np.ndarray] = {}
    for reply in conn.sent:
        if reply.get_type() == "HIL_ACTUATOR_CONTROLS":
            # float32: what packing puts on the wire, so that a recorded reply compares exactly
            first.setdefault(int(reply.time_usec), np.asarray(reply.controls[0:4], dtype=np.float32).astype(float))
    rec = node.record_arrays()
    t = rec["t_usec"]
    controls = np.array([first[int(u)] for u in t], dtype=float).reshape(-1, 4)
    counters = {k: v for k, v in vars(node.counters).items() if isinstance(v, int)}
    return CoreReplay(observer, t, controls, rec["f_hat"], rec["tau_hat"], counters, node.dt_us)


def recorded_replies(cap: Capture) -> dict[int, np.ndarray]:
    """time_usec -> recorded controls[0:4] of the first HIL_ACTUATOR_CONTROLS answering it."""
    out: dict[int, np.ndarray] = {}
    for m in cap.messages("HIL_ACTUATOR_CONTROLS"):
        out.setdefault(int(m.time_usec), np.array(m.controls[0:4], dtype=float))
    return out


def _reproduces(rp: CoreReplay, recorded: dict[int, np.ndarray]) -> bool:
    pairs = [(rp.controls[i], recorded[int(t)]) for i, t in enumerate(rp.time_usec) if int(t) in recorded]
    return bool(pairs) and all(np.array_equal(a, b) for a, b in pairs)


def replay_own_link(
    cap: Capture,
    scenario: Scenario,
    scenario_label: str,
    recorded_observer: str,
    observers: Sequence[str],
    rate_hz: Any = None,
    state_source: str = "auto",
    home: Any = None,
) -> dict:
    """Replay an own-link capture with the recorded configuration and each observer asked for.

    rate_hz: the controller's --rate (Hz); "samples" for a controller run without --rate (period
    from the first two samples); None: the scenario's control rate (what ``mavdob fly`` passes),
    and, if that does not reproduce the recorded replies, "samples" when that does.
    Returns the JSON-ready summary, plus ``_replays`` (observer -> CoreReplay) and ``_recorded``.
    """
    notes: list[str] = []
    missing = [f"no {n}" for n in ("HIL_ACTUATOR_CONTROLS", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION") if not cap.counts.get(n)]
    if not cap.counts.get("HIL_STATE_QUATERNION") and cap.counts.get("ATTITUDE") and cap.counts.get("LOCAL_POSITION_NED"):
        missing.remove("no HIL_STATE_QUATERNION")  # ATTITUDE + LOCAL_POSITION_NED give the same state
    if cap.counts.get("HIL_STATE_QUATERNION") and "no ATTITUDE" in missing and "no LOCAL_POSITION_NED" in missing:
        missing = [m for m in missing if m not in ("no ATTITUDE", "no LOCAL_POSITION_NED")]
    sensor_t = np.array([m.time_usec for m in cap.messages("HIL_SENSOR")], dtype=float)
    recorded = recorded_replies(cap)
    if not recorded:
        notes.append("no HIL_ACTUATOR_CONTROLS in the capture: the replay's outputs cannot be compared with recorded ones")
    # samples the controller answered whose HIL_SENSOR the capture lost (damage)
    sensor_set = {int(u) for u in sensor_t}
    lost = sorted(u for u in recorded if u not in sensor_set)
    if lost:
        notes.append(
            f"{len(lost)} recorded HIL_ACTUATOR_CONTROLS answer a HIL_SENSOR the capture lost (first: time_usec {lost[0]}); "
            "the replayed controller misses those samples, so its state departs from the recorded one there"
        )

    # the recorded configuration first; the rate may be tried two ways (see the docstring)
    if rate_hz is None:
        candidates = [scenario.control_rate_hz, None]
    else:
        candidates = [None if rate_hz == "samples" else float(rate_hz)]
    tried = []
    for rate in candidates:
        rp = replay_core(cap, scenario, recorded_observer, rate, state_source, home)
        tried.append((rate, rp))
        if _reproduces(rp, recorded):
            break
    rate, ref = next(((r, p) for r, p in tried if _reproduces(p, recorded)), tried[0])
    if rate_hz is None and rate is None:
        notes.append(
            f"the scenario's {scenario.control_rate_hz:g} Hz did not reproduce the recorded replies; the period of the "
            "first two HIL_SENSOR (a controller run without --rate, first sample answered with hover) does: used"
        )
    dt_us = ref.dt_us
    rate_text = (f"{rate:g} Hz" if rate is not None else f"period of the first two samples ({dt_us} µs)")
    median = median_interval(sensor_t * 1e-6)
    if dt_us and math.isfinite(median) and abs(median - dt_us * 1e-6) > 0.01 * dt_us * 1e-6:
        notes.append(
            f"HIL_SENSOR median interval {median * 1e3:.4g} ms differs from the control period {dt_us * 1e-3:.4g} ms used here: "
            "if the controller ran with another --rate, pass the same --rate"
        )
    wanted = [recorded_observer] + [o for o in observers if o != recorded_observer]
    replays = {recorded_observer: ref}
    for obs in wanted[1:]:
        replays[obs] = replay_core(cap, scenario, obs, rate, state_source, home)
    omega_max = scenario.nominal_vehicle().omega_max_rad_s
    ref = replays[recorded_observer]

    runs: dict = {}
    for obs in wanted:
        rp = replays[obs]
        matched = [i for i, t in enumerate(rp.time_usec) if int(t) in recorded]
        ours = rp.controls[matched] if matched else np.empty((0, 4))
        theirs = np.array([recorded[int(rp.time_usec[i])] for i in matched]).reshape(-1, 4)
        diff = ours - theirs
        rotors = []
        for j in range(4):
            rms, mx = _stats(diff[:, j])
            rotors.append({"rotor": j + 1, "rms": json_float(rms), "max_abs": json_float(mx),
                           "rms_rad_s": json_float(rms * omega_max), "max_abs_rad_s": json_float(mx * omega_max)})
        max_abs = float(np.max(np.abs(diff))) if diff.size else float("nan")
        matched_t = rp.time_usec[matched] if matched else np.empty(0, dtype=np.int64)
        nonzero = np.flatnonzero(np.any(diff != 0.0, axis=1)) if diff.size else np.empty(0, dtype=int)
        first_diff = int(matched_t[nonzero[0]]) if nonzero.size else None
        before_loss = None
        if lost and matched:
            sel = matched_t < lost[0]
            before_loss = bool(sel.any()) and not np.any(diff[sel] != 0.0)
        entry = {
            "observer": obs,
            "is_recorded_config": obs == recorded_observer,
            "steps": int(len(rp.time_usec)),
            "hil_sensor": int(cap.counts.get("HIL_SENSOR", 0)),
            "hover_replies": rp.counters.get("hover_replies_no_state", 0) + rp.counters.get("hover_replies_no_rate", 0),
            "resent_hil_sensor": rp.counters.get("duplicates", 0),
            "recorded_replies": len(recorded),
            "matched": len(matched),
            "max_abs_difference": json_float(max_abs),
            "identical": bool(matched) and max_abs == 0.0,
            "first_difference_time_usec": first_diff,
            "identical_before_first_lost_sample": before_loss,
            "rotors": rotors,
        }
        if obs != recorded_observer:
            n = min(len(rp.time_usec), len(ref.time_usec))
            same_steps = n > 0 and np.array_equal(rp.time_usec[:n], ref.time_usec[:n])
            est = {}
            if same_steps:
                d6 = np.hstack([rp.f_hat[:n] - ref.f_hat[:n], rp.tau_hat[:n] - ref.tau_hat[:n]])
                for j, axis in enumerate(AXES6):
                    rms, mx = _stats(d6[:, j])
                    est[axis] = {"label": ESTIMATE_LABEL[axis], "unit": ESTIMATE_UNIT[axis], "rms": json_float(rms), "max_abs": json_float(mx)}
            entry["estimates_vs_recorded_config"] = est
        runs[obs] = entry
    return {
        "kind": "own-link",
        "scenario": scenario.name,
        "scenario_source": scenario_label,
        "recorded_observer": recorded_observer,
        "observers": wanted,
        "control_rate_hz": rate if rate is not None else (1e6 / dt_us if dt_us else None),
        "rate_from_samples": rate is None,
        "dt_us": dt_us,
        "state_source": state_source,
        "omega_max_rad_s": omega_max,
        "missing": missing,
        "lost_samples": len(lost),
        "first_lost_sample_time_usec": lost[0] if lost else None,
        "notes": notes,
        "runs": runs,
        "_replays": replays,
        "_rate_text": rate_text,
        "_recorded": recorded,
    }


def format_own_link(res: dict) -> list[str]:
    lines = [
        "kind: own link (HIL_SENSOR present): a fresh controller (ControllerNode + ControllerCore) re-run on the recorded sensor messages",
        f"recorded config (as given or default): {res['scenario_source']}, observer '{res['recorded_observer']}', "
        f"control rate {res['_rate_text']}, state source {res['state_source']}",
        "lacks: " + (", ".join(res["missing"]) if res["missing"] else "nothing"),
    ]
    for n in res["notes"]:
        lines.append("  - " + n)
    for obs, r in res["runs"].items():
        head = f"replay '{obs}'" + (" (the recorded config)" if r["is_recorded_config"] else "")
        lines.append(
            f"{head}: {r['steps']} control steps for {r['hil_sensor']} HIL_SENSOR"
            + (f" ({r['hover_replies']} answered with hover: no period or no state yet)" if r["hover_replies"] else "")
            + (f" ({r['resent_hil_sensor']} re-sent samples)" if r["resent_hil_sensor"] else "")
            + f"; {r['matched']} of {r['recorded_replies']} recorded HIL_ACTUATOR_CONTROLS matched on time_usec"
        )
        if not r["matched"]:
            lines.append("  nothing to compare")
            continue
        if r["is_recorded_config"]:
            if r["identical"]:
                verdict = "identical"
            elif r["identical_before_first_lost_sample"]:
                verdict = (f"identical up to the first sample the capture lost (time_usec {res['first_lost_sample_time_usec']}), "
                           "different after it, as expected")
            else:
                verdict = (f"DIFFERS from time_usec {r['first_difference_time_usec']}: not the recorded config "
                           "(--scenario/--observer/--rate), a damaged capture, or the controller changed since")
            lines.append(f"  max |difference| of the rotor commands: {r['max_abs_difference']!r} -> {verdict}")
            if r["identical"]:
                continue
        lines.append(f"  rotor commands vs recorded ({'normalised controls'}; rad/s at omega_max {res['omega_max_rad_s']:g}):")
        lines.append(f"    {'rotor':<6} {'RMS':>11} {'max':>11} {'RMS rad/s':>11} {'max rad/s':>11}")
        for ro in r["rotors"]:
            lines.append(f"    {ro['rotor']:<6} {ro['rms']:>11.4g} {ro['max_abs']:>11.4g} {ro['rms_rad_s']:>11.4g} {ro['max_abs_rad_s']:>11.4g}")
        est = r.get("estimates_vs_recorded_config")
        if est:
            lines.append(f"  estimated disturbances vs the recorded config's ('{res['recorded_observer']}'):")
            lines.append(f"    {'axis':<10} {'unit':<8} {'RMS':>11} {'max':>11}")
            for e in est.values():
                lines.append(f"    {e['label']:<10} {e['unit']:<8} {e['rms']:>11.4g} {e['max_abs']:>11.4g}")
    return lines
