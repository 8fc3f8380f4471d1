"""Replaying MAVLink captures (``.tlog``): our own link, real autopilots, and playback into a live link.

Three things can be done with a capture read by :func:`mavdob.captures.reader.read_tlog` (which never
raises on damage; what it skipped is reported with every result):

own link (the capture holds HIL_SENSOR; :func:`replay_own_link`)
    A fresh controller -- the controller process's own :class:`mavdob.link.node.ControllerNode` and its
    :class:`~mavdob.control.core.ControllerCore`, on a :class:`CapturedLink` instead of a socket -- is fed
    the recorded simulator messages in recorded order: ATTITUDE, LOCAL_POSITION_NED and
    HIL_STATE_QUATERNION update the latest state, each HIL_SENSOR runs one control step and is
    answered with one HIL_ACTUATOR_CONTROLS.  Those answers are compared with the recorded ones
    matched on ``time_usec``.  With the recorded configuration the replay is bit-identical
    (max |difference| = 0.0); with another observer it is a side-by-side summary (RMS and max
    difference per rotor, and of the estimated disturbances against the replay of the recorded
    configuration).

real autopilot (no HIL_SENSOR; :func:`analyse_autopilot`)
    ArduPilot/PX4 telemetry (ATTITUDE, RAW_IMU/SCALED_IMU*, SERVO_OUTPUT_RAW) is converted to the
    paper's frames (:func:`mavdob.captures.reader.autopilot_signals`), resampled on a uniform grid at the
    measurement's own median interval, and the observers are run open loop on it: the AbDOB on the
    measured world acceleration minus the thrust acceleration, the VbDOB on the measured body rates
    and the torque estimate.  Neither thrust nor torque is in such a capture: they are estimated
    from the PWM outputs with T_i proportional to ((pwm - pwm_min) / (pwm_max - pwm_min))^2,
    scaled so that the mean total thrust while the motors run equals m g.  Every such assumption is
    listed in the result's ``notes``.  The estimates' spectra (Welch) and their three largest peaks
    per axis are reported, all below the Nyquist frequency of the grid.

playback (:func:`play_capture`)
    Every good packet's bytes (``msg.get_msgbuf()``, exactly as recorded) are written to a pymavlink
    connection with the recorded inter-packet timing, optionally sped up, as MAVProxy's playback.

Times in the autopilot analysis are the vehicle's own clock (``time_boot_ms`` / ``time_usec``),
the clock the physics ran on (a SITL may run faster than the wall clock the tlog records).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from mavdob.captures.reader import Capture, autopilot_signals
from mavdob.config import SCENARIO_DIR, Scenario, load_scenario
from mavdob.control.observers import ATTITUDE_AXES, POSITION_AXES, AccelerationDOB, VelocityDOB

AXES6 = POSITION_AXES + ATTITUDE_AXES
ESTIMATE_LABEL = {
    "x": "F_X", "y": "F_Y", "z": "F_Z", "phi": "tau_phi", "theta": "tau_theta", "psi": "tau_psi",
}
ESTIMATE_UNIT = {"x": "m/s^2", "y": "m/s^2", "z": "m/s^2", "phi": "rad/s^2", "theta": "rad/s^2", "psi": "rad/s^2"}
OWN_LINK_DEFAULT_SCENARIO = "paper"
AUTOPILOT_DEFAULT_SCENARIO = "px4x"
DEFAULT_OBSERVER = "proposed"
N_PEAKS = 3
# a gap in a stream longer than this many median intervals is reported (interpolated across)
GAP_FACTOR = 3.0


# --------------------------------------------------------------------------------------------
# What is in a capture


def overview(cap: Capture) -> dict:
    """Counts, duration, MAVLink versions and the reader's skip counters: JSON-ready."""
    return {
        "file": str(cap.path),
        "size_bytes": cap.size_bytes,
        "records": len(cap.records),
        "duration_s": cap.duration_s,
        "mavlink_versions": sorted(cap.versions),
        "counts": dict(sorted(cap.counts.items(), key=lambda kv: (-kv[1], kv[0]))),
        "skipped": dict(cap.skipped),
        "skipped_bytes": dict(cap.skipped_bytes),
        "unknown_msgids": {str(k): v for k, v in sorted(cap.unknown_ids.items())},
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
        items = [f"{k} {v}" for k, v in counts.items()]
        lines.append("  messages: " + _wrap(items, 96, "            "))
    else:
        lines.append("  messages: none decoded")
    if ov["skipped"]:
        parts = [f"{k} {v} ({ov['skipped_bytes'].get(k, 0)} bytes)" for k, v in sorted(ov["skipped"].items())]
        lines.append("  skipped (damage): " + ", ".join(parts))
        if ov["unknown_msgids"]:
            lines.append("  unknown message ids: " + ", ".join(f"{k} x{v}" for k, v in ov["unknown_msgids"].items()))
    else:
        lines.append("  skipped (damage): nothing")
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


def _stats(diff: np.ndarray) -> tuple[float, float]:
    """(RMS, max |.|) over the rows of a 1-D array; (nan, nan) if empty."""
    if diff.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(diff**2))), float(np.max(np.abs(diff)))


def _json_float(x: float) -> Optional[float]:
    return float(x) if math.isfinite(x) else None


# --------------------------------------------------------------------------------------------
# Real autopilot captures

# ArduCopter's "+" quad (FRAME_TYPE 0), AP_MotorsMatrix: motor 1 right CCW, 2 left CCW, 3 front CW,
# 4 back CW.  Its "X" quad (FRAME_TYPE 1) is airframe.py's "x" layout.  Positions FLU, unit arm.
ARDUPILOT_PLUS_LAYOUT = (np.array([(0.0, -1.0), (0.0, 1.0), (1.0, 0.0), (-1.0, 0.0)]), np.array([1.0, 1.0, -1.0, -1.0]))
ARDUPILOT_FRAME_TYPES = {0: "plus", 1: "x"}


@dataclass
class ThrustModel:
    """Rotor thrusts from PWM outputs: T_i = k c_i^2, c_i = (pwm_i - pwm_min) / (pwm_max - pwm_min) in [0, 1].

    torque_map: 4x4, (U1 [N], U2, U3, U4 [N m]) = torque_map @ T, for the frame's rotor layout.
    k_n: thrust (N) at full command, from the calibration mean(sum T_i) = m g over ``calibration``.
    """

    frame: str
    pwm_min: float
    pwm_max: float
    torque_map: np.ndarray
    k_n: float
    calibration_samples: int
    source: str

    def thrusts(self, pwm_us: np.ndarray) -> np.ndarray:
        c = np.clip((np.asarray(pwm_us, dtype=float) - self.pwm_min) / (self.pwm_max - self.pwm_min), 0.0, 1.0)
        return self.k_n * c**2

    def wrench(self, pwm_us: np.ndarray) -> np.ndarray:
        """(N, 4) PWM -> (N, 4) rows (U1, U2, U3, U4)."""
        return self.thrusts(pwm_us) @ self.torque_map.T


def thrust_torque_map(frame: str, arm_length_m: float, drag_to_thrust_m: float) -> np.ndarray:
    """(U1, U2, U3, U4) = M @ (T_1..T_4) for rotors of thrust T_i: rows 1, y_i, -x_i, -s_i d/b (airframe.py)."""
    if frame == "plus":
        pos, spin = ARDUPILOT_PLUS_LAYOUT
        pos = pos * arm_length_m
    else:
        from mavdob.airframe import rotor_layout

        pos, spin = rotor_layout("x", arm_length_m)
    return np.vstack([np.ones(4), pos[:, 1], -pos[:, 0], -drag_to_thrust_m * spin])


def autopilot_params(cap: Capture) -> dict[str, float]:
    """The last value of each PARAM_VALUE in the capture (ArduPilot sends its parameters on request)."""
    out: dict[str, float] = {}
    for m in cap.messages("PARAM_VALUE"):
        name = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else str(m.param_id)
        name = name.rstrip("\x00")
        if math.isfinite(m.param_value):
            out[name] = float(m.param_value)
    return out


def _median_interval(t: np.ndarray) -> float:
    d = np.diff(np.asarray(t, dtype=float))
    d = d[d > 0]
    return float(np.median(d)) if d.size else float("nan")


def _count_gaps(t: np.ndarray, dt: float) -> int:
    return int(np.sum(np.diff(t) > GAP_FACTOR * dt)) if len(t) > 1 and dt > 0 else 0


def _interp(t_new: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    return np.column_stack([np.interp(t_new, t, values[:, j]) for j in range(values.shape[1])])


def _monotonic(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the samples with strictly increasing times (np.interp needs them)."""
    if len(t) == 0:
        return t, values
    keep = np.concatenate([[True], np.diff(t) > 0])
    # a time going backwards after a good one: drop until it exceeds the running maximum
    running = np.maximum.accumulate(t)
    keep &= t >= running
    return t[keep], values[keep]


def _grid(dt: float, *spans: tuple[float, float]) -> np.ndarray:
    lo = max(s[0] for s in spans)
    hi = min(s[1] for s in spans)
    if not (dt > 0 and hi > lo):
        return np.empty(0)
    n = int(math.floor((hi - lo) / dt + 1e-9)) + 1
    return lo + dt * np.arange(n)


def observer_spec_below_nyquist(spec, nyquist_hz: float):
    """The ObserverSpec with every proposed-bank harmonic at or above Nyquist removed (it would alias)."""
    h = spec.proposed_harmonics_hz
    kept, dropped = {}, {}
    for axis in AXES6:
        freqs = tuple(getattr(h, axis))
        kept[axis] = tuple(f for f in freqs if f < nyquist_hz)
        if len(kept[axis]) != len(freqs):
            dropped[axis] = [f for f in freqs if f >= nyquist_hz]
    new = dataclasses.replace(spec, proposed_harmonics_hz=dataclasses.replace(h, **kept))
    return new, dropped


def spectrum(x: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (Welch, Hann window, mean removed) of a uniformly sampled signal."""
    from scipy.signal import welch

    n = len(x)
    nperseg = min(256, n)
    return welch(np.asarray(x, dtype=float), fs=fs_hz, nperseg=nperseg, detrend="constant")


def dominant_peaks(f: np.ndarray, p: np.ndarray, n: int = N_PEAKS) -> list[tuple[float, float]]:
    """The n largest local maxima of a PSD (find_peaks; the DC and Nyquist bins never qualify)."""
    from scipy.signal import find_peaks

    if len(p) < 3 or not np.any(p > 0):
        return []
    idx, _ = find_peaks(p)
    idx = [i for i in idx if f[i] > 0 and p[i] > 0]
    idx.sort(key=lambda i: -p[i])
    return [(float(f[i]), float(p[i])) for i in idx[:n]]


@dataclass
class ObserverRun:
    """Estimates of one observer on one uniform grid (times in s, vehicle clock from capture start)."""

    t_s: np.ndarray
    estimate: np.ndarray  # (N, 3)
    dt_s: float


def analyse_autopilot(
    cap: Capture,
    scenario: Scenario,
    scenario_label: str,
    observers: Sequence[str],
    rate_hz: Optional[float] = None,
    frame: str = "auto",
) -> dict:
    """Run the observers open loop on autopilot telemetry; returns the JSON-ready summary.

    Besides the summary keys it holds ``_runs`` (observer -> {"position"/"attitude": ObserverRun})
    and ``_signals`` for the figures; :func:`strip_private` removes them.
    """
    sig = autopilot_signals(cap)
    params = autopilot_params(cap)
    # the scenario's vehicle as stated (its uncertainty factors model a simulated controller's error)
    vehicle = scenario.vehicle
    g = vehicle.gravity_m_s2
    notes: list[str] = []
    missing = list(sig.missing)

    # --- sample intervals (vehicle clock) and the grids ------------------------------------
    dt_imu = _median_interval(sig.imu_time_s)
    dt_att = _median_interval(sig.attitude_time_s)
    dt_servo = _median_interval(sig.servo_time_s)
    rates = {}
    for key, label, t, dt in (
        ("attitude", "ATTITUDE", sig.attitude_time_s, dt_att),
        ("imu", sig.imu_source or "IMU", sig.imu_time_s, dt_imu),
        ("servo", "SERVO_OUTPUT_RAW", sig.servo_time_s, dt_servo),
        ("position", "LOCAL_POSITION_NED", sig.position_time_s, _median_interval(sig.position_time_s)),
    ):
        if len(t) > 1 and math.isfinite(dt):
            stamps = [u for u, _ in cap.timed_messages(label)]
            span = (stamps[-1] - stamps[0]) * 1e-6 if len(stamps) > 1 else 0.0
            rates[key] = {"message": label, "samples": int(len(t)), "median_interval_s": dt, "rate_hz": 1.0 / dt,
                          "tlog_mean_rate_hz": (len(stamps) - 1) / span if span > 0 else None,
                          "gaps": _count_gaps(t, dt), "time_base": sig.time_base.get(key, "")}
    clock_rate = sig.vehicle_clock_rate
    if math.isfinite(clock_rate) and abs(clock_rate - 1.0) > 0.05:
        notes.append(
            f"the vehicle clock ran about {clock_rate:.2f}x the tlog's wall clock (a SITL speed-up; slope of a fit): "
            "times, rates and frequencies here are on the vehicle clock, the one its physics ran on"
        )

    # --- thrust and torque from the PWM outputs ----------------------------------------------
    frame_used, frame_why = _frame_choice(frame, params)
    notes.append(f"allocation: {frame_why}")
    thrust: Optional[ThrustModel] = None
    servo_t, servo_pwm = _monotonic(sig.servo_time_s, sig.servo_pwm_us)
    window = None
    if len(servo_t) > 1:
        pwm_min = params.get("MOT_PWM_MIN", 0.0) or 1000.0
        pwm_max = params.get("MOT_PWM_MAX", 0.0) or 2000.0
        src = "MOT_PWM_MIN/MAX from the capture's parameters" if "MOT_PWM_MIN" in params and "MOT_PWM_MAX" in params else "assumed 1000-2000 µs"
        if not pwm_max > pwm_min:
            pwm_min, pwm_max, src = 1000.0, 2000.0, "assumed 1000-2000 µs (the capture's MOT_PWM_MIN/MAX are unusable)"
        c2 = np.clip((servo_pwm - pwm_min) / (pwm_max - pwm_min), 0.0, 1.0) ** 2
        running = c2.sum(axis=1) > 0
        mass = vehicle.mass_kg
        if running.any():
            k = mass * g / float(np.mean(c2[running].sum(axis=1)))
            window = (float(servo_t[running][0]), float(servo_t[running][-1]))
        else:
            k = 0.0
        torque_map = thrust_torque_map(frame_used, vehicle.arm_length_m, vehicle.drag_factor_d / vehicle.thrust_factor_b)
        thrust = ThrustModel(frame_used, pwm_min, pwm_max, torque_map, k, int(running.sum()), src)
        if k > 0:
            notes.append(
                f"thrust estimated from SERVO_OUTPUT_RAW: T_i = k c_i^2, c_i = (pwm_i - {pwm_min:g}) / {pwm_max - pwm_min:g} ({src}); "
                f"k = {k:.3f} N, calibrated so that the mean total thrust over the {int(running.sum())} samples with a motor "
                f"running (t = {window[0]:.1f} .. {window[1]:.1f} s) equals m g = {mass * g:.3f} N -- an assumption"
            )
            if "MOT_THST_EXPO" in params:
                notes.append(
                    f"the autopilot linearises its thrust with MOT_THST_EXPO = {params['MOT_THST_EXPO']:.2f} "
                    "(thrust ~ (1-e) c + e c^2); the c^2 model is used regardless"
                )
        else:
            notes.append("SERVO_OUTPUT_RAW never leaves the minimum PWM: no motor ran, thrust and torques taken as 0")
    else:
        notes.append("no SERVO_OUTPUT_RAW: thrust taken as m g along body z and the torques as 0 -- an assumption")
    notes.append(
        f"vehicle: m = {vehicle.mass_kg:g} kg, I = ({', '.join(f'{v:g}' for v in vehicle.inertia_kg_m2)}) kg m^2, "
        f"arm {vehicle.arm_length_m:g} m, d/b = {vehicle.drag_factor_d / vehicle.thrust_factor_b:.3g} m, from {scenario_label}"
    )

    result: dict = {
        "kind": "autopilot",
        "scenario": scenario.name,
        "scenario_source": scenario_label,
        "observers": list(observers),
        "frame": frame_used,
        "missing": missing,
        "streams": rates,
        "vehicle_clock_rate": _json_float(clock_rate),
        "thrust_model": None if thrust is None else {
            "frame": thrust.frame, "pwm_min_us": thrust.pwm_min, "pwm_max_us": thrust.pwm_max,
            "k_n": thrust.k_n, "calibration_samples": thrust.calibration_samples,
        },
        "analysis_window_s": list(window) if window else None,
        "estimates": {},
        "notes": notes,
        "_runs": {},
        "_signals": sig,
    }

    def wrench_at(t_grid: np.ndarray) -> Optional[np.ndarray]:
        if thrust is None or len(servo_t) < 2:
            return None
        # the output held at t_k is what acts on the vehicle when it is measured at t_k
        return thrust.wrench(_interp(t_grid, servo_t, servo_pwm))

    att_t, att_vals = _monotonic(sig.attitude_time_s, np.column_stack([sig.euler_rad, sig.omega_body_rad_s]) if len(sig.attitude_time_s) else np.empty((0, 6)))
    if len(att_t):
        att_vals = att_vals.copy()
        att_vals[:, 2] = np.unwrap(att_vals[:, 2])
    imu_t, imu_vals = _monotonic(sig.imu_time_s, sig.specific_force_body_m_s2)

    # --- AbDOB grid: the IMU's median interval ---------------------------------------------
    grids: dict[str, dict] = {}
    pos_grid = np.empty(0)
    if len(imu_t) > 1 and len(att_t) > 1:
        dt = 1.0 / rate_hz if rate_hz else dt_imu
        spans = [(imu_t[0], imu_t[-1]), (att_t[0], att_t[-1])]
        if len(servo_t) > 1:
            spans.append((servo_t[0], servo_t[-1]))
        pos_grid = _grid(dt, *spans)
        grids["position"] = {"dt_s": dt, "samples": int(len(pos_grid)), "nyquist_hz": 0.5 / dt,
                             "from": f"{sig.imu_source} median interval" if not rate_hz else "--rate"}
    else:
        reason = "no IMU stream" if len(imu_t) < 2 else "no ATTITUDE (no rotation to the world frame)"
        notes.append(f"AbDOB (F_X, F_Y, F_Z) not run: {reason}")

    # --- VbDOB grid: the attitude's median interval ------------------------------------------
    att_grid = np.empty(0)
    rate_t, rate_vals, rate_src = att_t, att_vals[:, 3:6] if len(att_t) else np.empty((0, 3)), "ATTITUDE rollspeed/pitchspeed/yawspeed"
    if len(rate_t) < 2 and len(imu_t) > 1:
        rate_t, rate_vals = _monotonic(sig.imu_time_s, sig.imu_omega_body_rad_s)
        rate_src = f"{sig.imu_source} gyro"
    if len(rate_t) > 1:
        dt = 1.0 / rate_hz if rate_hz else _median_interval(rate_t)
        spans = [(rate_t[0], rate_t[-1])]
        if len(servo_t) > 1:
            spans.append((servo_t[0], servo_t[-1]))
        att_grid = _grid(dt, *spans)
        grids["attitude"] = {"dt_s": dt, "samples": int(len(att_grid)), "nyquist_hz": 0.5 / dt,
                             "from": f"{rate_src.split()[0]} median interval" if not rate_hz else "--rate"}
    else:
        notes.append("VbDOB (tau_phi, tau_theta, tau_psi) not run: no body rates (no ATTITUDE, no IMU)")
    result["grids"] = grids

    if len(pos_grid):
        notes.append(
            "AbDOB input: measured world acceleration R f + (0, 0, -g) (f: " + f"{sig.imu_source} specific force, R: ATTITUDE) "
            "minus the thrust acceleration R e_z U1/m + (0, 0, -g)"
        )
    if len(att_grid):
        notes.append(f"VbDOB input: measured body rates ({rate_src}) and the torque estimate (U2, U3, U4)/I from the PWM outputs")
    if grids:
        parts = [f"{k} loop dt = {v['dt_s']:.4g} s (Nyquist {v['nyquist_hz']:.3g} Hz)" for k, v in grids.items()]
        notes.append(
            "observers discretised for the capture's median sample interval, not the scenario's "
            f"{scenario.control_rate_hz:g} Hz: " + "; ".join(parts)
            + ". Disturbance content above the Nyquist frequency aliases into the estimates; the SITL/autopilot ran "
            "its own loop far faster, but this capture only shows it at the telemetry rate"
        )
        if "servo" in rates and "position" in grids and rates["servo"]["median_interval_s"] > grids["position"]["dt_s"] * 1.01:
            notes.append("SERVO_OUTPUT_RAW is slower than the IMU: the thrust estimate is interpolated between its samples")

    for obs in observers:
        runs = {}
        if len(pos_grid):
            dt = grids["position"]["dt_s"]
            spec, dropped = observer_spec_below_nyquist(scenario.observers, 0.5 / dt)
            _note_dropped(notes, obs, dropped, 0.5 / dt, POSITION_AXES)
            dob = AccelerationDOB(obs, spec, dt)
            a = _interp(pos_grid, att_t, att_vals)
            f_body = _interp(pos_grid, imu_t, imu_vals)
            w = wrench_at(pos_grid)
            est = np.zeros((len(pos_grid), 3))
            for k in range(len(pos_grid)):
                R = _rotation(a[k, 0:3])
                accel = R @ f_body[k]
                accel[2] -= g
                u1 = vehicle.mass_kg * g if w is None else w[k, 0]
                mu = R[:, 2] * (u1 / vehicle.mass_kg)
                mu[2] -= g
                est[k] = dob.update(accel, mu)
            runs["position"] = ObserverRun(pos_grid, est, dt)
        if len(att_grid):
            dt = grids["attitude"]["dt_s"]
            spec, dropped = observer_spec_below_nyquist(scenario.observers, 0.5 / dt)
            _note_dropped(notes, obs, dropped, 0.5 / dt, ATTITUDE_AXES)
            dob = VelocityDOB(obs, spec, dt)
            omega = _interp(att_grid, rate_t, rate_vals)
            w = wrench_at(att_grid)
            inertia = np.array(vehicle.inertia_kg_m2)
            est = np.zeros((len(att_grid), 3))
            for k in range(len(att_grid)):
                ang_acc = np.zeros(3) if w is None else w[k, 1:4] / inertia
                est[k] = dob.update(omega[k], ang_acc)
            runs["attitude"] = ObserverRun(att_grid, est, dt)
        result["_runs"][obs] = runs
        result["estimates"][obs] = _estimate_summary(runs, window)
    if window:
        notes.append(
            f"RMS and spectra over the motors-running window t = {window[0]:.1f} .. {window[1]:.1f} s "
            "(the observers run over the whole capture, so their start-up transient is outside it)"
        )
    return result


def _note_dropped(notes: list[str], obs: str, dropped: dict, nyquist_hz: float, axes) -> None:
    if obs not in ("proposed", "conventional-matched"):
        return
    parts = [f"{a}: {', '.join(f'{f:g}' for f in dropped[a])} Hz" for a in axes if a in dropped]
    if parts:
        note = f"'{obs}' observer: band-pass harmonics at or above Nyquist ({nyquist_hz:.3g} Hz) left out -- " + "; ".join(parts)
        if note not in notes:
            notes.append(note)


def _rotation(euler: np.ndarray) -> np.ndarray:
    from mavdob.frames import rotation_zyx

    return rotation_zyx(float(euler[0]), float(euler[1]), float(euler[2]))


def _frame_choice(frame: str, params: dict[str, float]) -> tuple[str, str]:
    ftype = params.get("FRAME_TYPE")
    fclass = params.get("FRAME_CLASS")
    seen = ""
    if ftype is not None:
        seen = f"the capture's FRAME_CLASS = {fclass:g}, FRAME_TYPE = {ftype:g}" if fclass is not None else f"the capture's FRAME_TYPE = {ftype:g}"
    if frame in ("x", "plus"):
        return frame, f"ArduCopter/PX4 quad-{'X' if frame == 'x' else '+'} motor order (--frame {frame})" + (f"; {seen}" if seen else "")
    if ftype is not None and int(ftype) in ARDUPILOT_FRAME_TYPES and (fclass is None or int(fclass) == 1):
        chosen = ARDUPILOT_FRAME_TYPES[int(ftype)]
        layout = "quad-X (motors 1 front-right, 2 rear-left CCW; 3 front-left, 4 rear-right CW)" if chosen == "x" else \
            "ArduCopter quad-+ (motors 1 right, 2 left CCW; 3 front, 4 back CW)"
        return chosen, f"{layout}, from {seen}"
    why = f"{seen} not a quad '+'/'X'" if seen else "no FRAME_TYPE parameter in the capture"
    return "x", f"quad-X (ArduCopter/PX4 motor order) assumed: {why}"


def _estimate_summary(runs: dict, window: Optional[tuple[float, float]]) -> dict:
    out: dict = {}
    for group, axes in (("position", POSITION_AXES), ("attitude", ATTITUDE_AXES)):
        run = runs.get(group)
        if run is None:
            continue
        sel = np.ones(len(run.t_s), dtype=bool)
        if window:
            sel = (run.t_s >= window[0]) & (run.t_s <= window[1])
            if sel.sum() < 8:
                sel = np.ones(len(run.t_s), dtype=bool)
        fs = 1.0 / run.dt_s
        for j, axis in enumerate(axes):
            x = run.estimate[sel, j]
            entry = {
                "label": ESTIMATE_LABEL[axis], "unit": ESTIMATE_UNIT[axis], "samples": int(len(x)),
                "dt_s": run.dt_s, "nyquist_hz": 0.5 * fs,
                "mean": float(np.mean(x)) if len(x) else None,
                "rms": float(np.sqrt(np.mean(x**2))) if len(x) else None,
                "rms_about_mean": float(np.std(x)) if len(x) else None,
                "dominant_hz": [], "peak_psd": [],
            }
            if len(x) >= 8:
                f, p = spectrum(x, fs)
                peaks = dominant_peaks(f, p)
                entry["dominant_hz"] = [pk[0] for pk in peaks]
                entry["peak_psd"] = [pk[1] for pk in peaks]
            out[axis] = entry
    return out


def format_autopilot(res: dict) -> list[str]:
    lines = ["kind: autopilot telemetry (no HIL_SENSOR): the observers run open loop on the recorded signals"]
    lines.append("lacks: " + (", ".join(res["missing"]) if res["missing"] else "nothing"))
    if res["streams"]:
        lines.append("streams (vehicle clock):")
        for key, s in res["streams"].items():
            gaps = f", {s['gaps']} gaps > {GAP_FACTOR:g} intervals" if s["gaps"] else ""
            wr = s.get("tlog_mean_rate_hz")
            wall = f"; {wr:.3g} Hz on average of tlog time" if wr and abs(wr - s["rate_hz"]) > 0.05 * s["rate_hz"] else ""
            lines.append(f"  {s['message']:<20} {s['samples']:>6} samples, median interval {s['median_interval_s']:.4g} s "
                         f"({s['rate_hz']:.3g} Hz{wall}){gaps}")
    lines.append("assumptions and what was done without the missing data:")
    for n in res["notes"]:
        lines.append("  - " + n)
    for obs, est in res["estimates"].items():
        lines.append(f"estimated disturbance, observer '{obs}' (dominant frequencies: top {N_PEAKS} PSD peaks, Welch):")
        if not est:
            lines.append("  nothing estimated (see above)")
            continue
        if obs == "none":
            lines.append("  observer 'none' estimates no disturbance (all zeros)")
            continue
        lines.append(f"  {'axis':<10} {'unit':<8} {'mean':>10} {'RMS':>10} {'std':>10}   dominant Hz (Nyquist)")
        for axis, e in est.items():
            dom = ", ".join(f"{f:.3f}" for f in e["dominant_hz"]) or "no peak"
            lines.append(
                f"  {e['label']:<10} {e['unit']:<8} {e['mean']:>10.4g} {e['rms']:>10.4g} {e['rms_about_mean']:>10.4g}   {dom} ({e['nyquist_hz']:.3g})"
            )
    return lines


# --------------------------------------------------------------------------------------------
# Captures of our own link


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
    median = _median_interval(sensor_t * 1e-6)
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
            rotors.append({"rotor": j + 1, "rms": _json_float(rms), "max_abs": _json_float(mx),
                           "rms_rad_s": _json_float(rms * omega_max), "max_abs_rad_s": _json_float(mx * omega_max)})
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
            "max_abs_difference": _json_float(max_abs),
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
                    est[axis] = {"label": ESTIMATE_LABEL[axis], "unit": ESTIMATE_UNIT[axis], "rms": _json_float(rms), "max_abs": _json_float(mx)}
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


# --------------------------------------------------------------------------------------------
# Playback into a live link


def play_capture(
    cap: Capture,
    connection: str,
    speed: float = 1.0,
    *,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    conn: Any = None,
) -> dict:
    """Send every good packet's recorded bytes to ``connection`` with the recorded timing / ``speed``.

    speed: 1 = recorded speed, 2 = twice as fast; 0 = as fast as possible.  The timing follows the
    tlog record timestamps (the capturing station's clock), as MAVProxy's playback does.  ``conn``:
    an open pymavlink connection to use instead of opening ``connection`` (it is then not closed).
    Returns {"sent": n, "counts": {type: n}, "elapsed_s": s, "capture_span_s": s}.
    """
    if speed < 0 or not math.isfinite(speed):
        raise ValueError(f"speed must be a finite number >= 0, got {speed}")
    own = conn is None
    if own:
        from pymavlink import mavutil

        # no dialect: the bytes are written as recorded, nothing is parsed or packed here
        conn = mavutil.mavlink_connection(connection, source_system=255, input=False)
    counts: Counter = Counter()
    sent = 0
    start = clock()
    try:
        if cap.records:
            t0 = cap.records[0][0]
            for t_usec, msg in cap.records:
                if speed > 0:
                    delay = start + (t_usec - t0) * 1e-6 / speed - clock()
                    if delay > 0:
                        sleep(delay)
                conn.write(msg.get_msgbuf())
                counts[msg.get_type()] += 1
                sent += 1
    finally:
        if own:
            conn.close()
    return {"sent": sent, "counts": dict(counts), "elapsed_s": clock() - start, "capture_span_s": cap.duration_s}


def strip_private(d: Any) -> Any:
    """A copy without the keys that start with "_" (arrays for figures), for JSON."""
    if isinstance(d, dict):
        return {k: strip_private(v) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, (list, tuple)):
        return [strip_private(v) for v in d]
    return d


# --------------------------------------------------------------------------------------------
# Figures (matplotlib, Agg canvas, never pyplot)


def write_replay_figures(res: dict, folder) -> list[Path]:
    """PNG figures of a replay result; returns their paths.  Needs matplotlib."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig, name):
        path = folder / name
        fig.savefig(path, dpi=110)
        paths.append(path)

    if res["kind"] == "autopilot":
        for obs, runs in res["_runs"].items():
            if not runs:
                continue
            fig = Figure(figsize=(11, 12), layout="constrained")
            FigureCanvasAgg(fig)
            spec_fig = Figure(figsize=(11, 12), layout="constrained")
            FigureCanvasAgg(spec_fig)
            axs = fig.subplots(6, 1, sharex=True)
            saxs = spec_fig.subplots(6, 1, sharex=True)
            for row, axis in enumerate(AXES6):
                group, j = ("position", row) if row < 3 else ("attitude", row - 3)
                run = runs.get(group)
                ax, sax = axs[row], saxs[row]
                ax.set_ylabel(f"{ESTIMATE_LABEL[axis]}\n[{ESTIMATE_UNIT[axis]}]")
                sax.set_ylabel(f"PSD {ESTIMATE_LABEL[axis]}")
                if run is None:
                    ax.text(0.5, 0.5, "not estimated", transform=ax.transAxes, ha="center")
                    continue
                ax.plot(run.t_s, run.estimate[:, j], lw=0.8, color="tab:red")
                if res.get("analysis_window_s"):
                    ax.axvspan(*res["analysis_window_s"], color="0.9", zorder=0)
                e = res["estimates"][obs].get(axis, {})
                x = run.estimate[:, j]
                if res.get("analysis_window_s"):
                    lo, hi = res["analysis_window_s"]
                    sel = (run.t_s >= lo) & (run.t_s <= hi)
                    if sel.sum() >= 8:
                        x = x[sel]
                if len(x) >= 8:
                    f, p = spectrum(x, 1.0 / run.dt_s)
                    sax.semilogy(f[1:], np.maximum(p[1:], 1e-300), lw=0.8)
                    for fk, pk in zip(e.get("dominant_hz", []), e.get("peak_psd", [])):
                        sax.plot(fk, pk, "v", color="tab:red")
                        sax.annotate(f"{fk:.3g} Hz", (fk, pk), textcoords="offset points", xytext=(3, 3), fontsize=7)
                    sax.axvline(0.5 / run.dt_s, color="0.5", ls="--", lw=0.8)
            axs[-1].set_xlabel("time [s, vehicle clock from capture start]")
            saxs[-1].set_xlabel("frequency [Hz]  (dashed: Nyquist)")
            fig.suptitle(f"{Path(res.get('file', '')).name}: disturbance estimates, observer '{obs}' (shaded: motors running)")
            spec_fig.suptitle(f"{Path(res.get('file', '')).name}: Welch PSD of the estimates, observer '{obs}'")
            save(fig, f"estimate_{obs}.png")
            save(spec_fig, f"spectrum_{obs}.png")
    else:
        recorded = res["_recorded"]
        for obs, rp in res["_replays"].items():
            if not len(rp.time_usec):
                continue
            t = (rp.time_usec - rp.time_usec[0]) * 1e-6
            fig = Figure(figsize=(11, 9), layout="constrained")
            FigureCanvasAgg(fig)
            axs = fig.subplots(4, 1, sharex=True)
            rec = np.array([recorded.get(int(u), np.full(4, np.nan)) for u in rp.time_usec])
            for j in range(4):
                axs[j].plot(t, rec[:, j], lw=1.6, color="tab:blue", label="recorded")
                axs[j].plot(t, rp.controls[:, j], lw=0.8, color="tab:red", label=f"replay '{obs}'")
                axs[j].set_ylabel(f"rotor {j + 1}\ncontrol")
            axs[0].legend(loc="upper right")
            axs[-1].set_xlabel("time [s from the first reply]")
            fig.suptitle(f"{Path(res.get('file', '')).name}: HIL_ACTUATOR_CONTROLS recorded vs replayed")
            save(fig, f"rotors_{obs}.png")
            fig = Figure(figsize=(11, 12), layout="constrained")
            FigureCanvasAgg(fig)
            axs = fig.subplots(6, 1, sharex=True)
            est = np.hstack([rp.f_hat, rp.tau_hat])
            for j, axis in enumerate(AXES6):
                axs[j].plot(t, est[:, j], lw=0.8, color="tab:red")
                axs[j].set_ylabel(f"{ESTIMATE_LABEL[axis]}\n[{ESTIMATE_UNIT[axis]}]")
            axs[-1].set_xlabel("time [s from the first reply]")
            fig.suptitle(f"disturbance estimates of the replay, observer '{obs}'")
            save(fig, f"estimate_{obs}.png")
    return paths
