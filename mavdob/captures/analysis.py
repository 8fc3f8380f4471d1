"""The observers run open loop on an autopilot's own flight: estimated disturbances per flight.

Input is a :class:`FlightLog`: the signals of one vehicle (:class:`mavdob.captures.telemetry.AutopilotSignals`,
from a tlog or a PX4 ULog), its parameters and its identification.  The steps, each reported:

1. the vehicle must be a quadrotor whose motor order is known (:mod:`mavdob.captures.vehicle`);
2. flights are found (:mod:`mavdob.captures.flights`); nothing flew, nothing is estimated;
3. thrust: T_i = k t_i from the motor outputs, k from the hover-thrust parameter or calibrated in
   the air only (:mod:`mavdob.captures.thrust`);
4. on each flight, a fresh AbDOB (eq. 20, 26) runs on the measured world acceleration R f + (0, 0, -g)
   against the thrust acceleration R e_z U1/m + (0, 0, -g), and a fresh VbDOB (eq. 33) on the
   measured body rates against the torque estimate (U2, U3, U4)/I, each on a uniform grid at the
   measurement's own median interval; the first :data:`SETTLE_S` of each flight (the observers'
   start-up) are left out of every figure;
5. mean, RMS and the spectrum's dominant frequencies (:mod:`mavdob.captures.spectra`) per flight and
   over all flights.

When the vehicle is not one this can analyse, or nothing flew, the result has no estimate and a
one-line ``no_estimate`` reason (``mavdob replay`` exits 3).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from mavdob.captures import clocks, spectra
from mavdob.captures.flights import LIFT_FRACTION, Flight, in_flights, segment_flights
from mavdob.captures.telemetry import AutopilotSignals
from mavdob.captures.thrust import ABOVE_IDLE_A, ThrustModel, calibrate, hover_thrust, thrust_curve, thrust_torque_map
from mavdob.captures.vehicle import VehicleId
from mavdob.config import Scenario
from mavdob.control.observers import ATTITUDE_AXES, POSITION_AXES, AccelerationDOB, VelocityDOB

AXES6 = POSITION_AXES + ATTITUDE_AXES
ESTIMATE_LABEL = {"x": "F_X", "y": "F_Y", "z": "F_Z", "phi": "tau_phi", "theta": "tau_theta", "psi": "tau_psi"}
ESTIMATE_UNIT = {"x": "m/s^2", "y": "m/s^2", "z": "m/s^2", "phi": "rad/s^2", "theta": "rad/s^2", "psi": "rad/s^2"}
# the observers' start-up left out of each flight: the slowest loop here (x/y, Q at 5 rad/s) settles to 1 %
# in about 1 s
SETTLE_S = 2.0
# an in-air mean thrust this far (relative) from the hover-thrust parameter is reported
HOVER_MISMATCH = 0.15
# a gyro stream this much faster than ATTITUDE's rates is used for the VbDOB instead (a ULog's sensor_combined)
FASTER_GYRO = 1.5


@dataclass
class FlightLog:
    """One vehicle's flight record, whatever file it came from."""

    signals: AutopilotSignals
    params: dict[str, float]
    vehicle: VehicleId
    file_format: str  # "tlog" or "ulog"
    other_system_ids: list[int] = field(default_factory=list)  # further vehicles in the capture


@dataclass
class ObserverRun:
    """Estimates of one observer on one uniform grid (times in s on the capture axis)."""

    t_s: np.ndarray
    estimate: np.ndarray  # (N, 3)
    dt_s: float


def _interp(t_new: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    return np.column_stack([np.interp(t_new, t, values[:, j]) for j in range(values.shape[1])])


def _grid(dt: float, lo: float, hi: float) -> np.ndarray:
    if not (dt > 0 and hi > lo):
        return np.empty(0)
    return lo + dt * np.arange(int(math.floor((hi - lo) / dt + 1e-9)) + 1)


def observer_spec_below_nyquist(spec, nyquist_hz: float):
    """The ObserverSpec with every proposed-bank harmonic at or above Nyquist removed (it would alias)."""
    h = spec.proposed_harmonics_hz
    kept, dropped = {}, {}
    for axis in AXES6:
        freqs = tuple(getattr(h, axis))
        kept[axis] = tuple(f for f in freqs if f < nyquist_hz)
        if len(kept[axis]) != len(freqs):
            dropped[axis] = [f for f in freqs if f >= nyquist_hz]
    return dataclasses.replace(spec, proposed_harmonics_hz=dataclasses.replace(h, **kept)), dropped


def _rotation(euler: np.ndarray) -> np.ndarray:
    from mavdob.frames import rotation_zyx

    return rotation_zyx(float(euler[0]), float(euler[1]), float(euler[2]))


def _rate(t: np.ndarray) -> float:
    dt = clocks.median_interval(t)
    return 1.0 / dt if dt > 0 else float("nan")


def stream_rates(sig: AutopilotSignals) -> dict[str, dict]:
    """Per stream: the report of the clocks, plus the real rate (vehicle clock) and its gaps."""
    times = {"attitude": sig.attitude_time_s, "position": sig.position_time_s, "imu": sig.imu_time_s,
             "servo": sig.motor_time_s}
    out = {}
    for key, rep in sig.streams.items():
        t = times.get(key, np.empty(0))
        dt = clocks.median_interval(t)
        out[key] = {**rep, "median_interval_s": dt if math.isfinite(dt) else None,
                    "rate_hz": 1.0 / dt if dt > 0 else None, "gaps": clocks.count_gaps(t, dt)}
    return out


def analyse(log: FlightLog, scenario: Scenario, scenario_label: str, observers: Sequence[str],
            rate_hz: Optional[float] = None) -> dict:
    """Run the observers on each flight of ``log``; the JSON-ready summary (see the module docstring).

    Besides the summary it holds ``_runs`` (observer -> per flight {"position"/"attitude": ObserverRun})
    and ``_signals``; :func:`mavdob.captures.summary.strip_private` removes them.
    """
    sig, params, vid = log.signals, log.params, log.vehicle
    vehicle = scenario.vehicle
    g = vehicle.gravity_m_s2
    notes: list[str] = []
    rates = stream_rates(sig)
    result: dict = {
        "kind": "autopilot", "file_format": log.file_format, "scenario": scenario.name,
        "scenario_source": scenario_label, "observers": list(observers), "system_id": sig.system_id,
        "other_system_ids": list(log.other_system_ids),
        "vehicle": vid.to_json(), "missing": list(sig.missing), "streams": rates,
        "vehicle_clock_rate": sig.vehicle_clock_rate if math.isfinite(sig.vehicle_clock_rate) else None,
        "flights": [], "flights_source": None, "thrust_model": None, "estimates": {}, "per_flight": {},
        "no_estimate": None, "notes": notes, "_runs": {}, "_signals": sig,
    }
    clock_rate = sig.vehicle_clock_rate
    if math.isfinite(clock_rate) and abs(clock_rate - 1.0) > 0.05:
        notes.append(f"the vehicle clock ran about {clock_rate:.2f}x the ground station's (a SITL speed-up): times, "
                     "rates and frequencies here are on the vehicle clock, the one its physics ran on")
    for key, s in rates.items():
        if s["dropped"] or s["re_anchored"]:
            why = ", ".join(f"{v} {k}" for k, v in s["dropped"].items())
            notes.append(f"{s['message']}: {s['used']} of {s['samples']} samples used" + (f" ({why} dropped)" if why else "")
                         + (f", {s['re_anchored']} re-anchored after a clock reset" if s["re_anchored"] else ""))
    if vid.reason:
        result["no_estimate"] = vid.reason
        return result

    # --- flights --------------------------------------------------------------------------
    curve = thrust_curve(params, sig.motor_units)
    motors = None
    if len(sig.motor_time_s):
        motors = (sig.motor_time_s, curve.command(sig.motor_raw).mean(axis=1) > ABOVE_IDLE_A)
    lift = None
    hover = hover_thrust(params)
    if hover is not None and len(sig.motor_time_s):
        lift = (sig.motor_time_s, curve.thrust_fraction(sig.motor_raw).mean(axis=1) >= LIFT_FRACTION * hover[0])
    spans = [t for t in (sig.attitude_time_s, sig.imu_time_s, sig.motor_time_s, sig.position_time_s) if len(t)]
    span = (min(t[0] for t in spans), max(t[-1] for t in spans)) if spans else (0.0, 0.0)
    flights, why = segment_flights(
        span,
        armed=(sig.armed_time_s, sig.armed) if len(sig.armed_time_s) else None,
        motors_active=motors,
        in_air=(sig.in_air_time_s, sig.in_air) if sig.in_air_source else None,
        height=(sig.position_time_s, sig.altitude_m) if len(sig.position_time_s) > 1 else None,
        lift=lift,
        labels={"armed": "HEARTBEAT" if log.file_format == "tlog" else "vehicle_status",
                "motors": sig.motor_source or "", "in_air": sig.in_air_source or "",
                "lift": hover[1].split(" ")[0] if hover else "",
                "height": "LOCAL_POSITION_NED" if log.file_format == "tlog" else "vehicle_local_position"},
    )
    result["flights"] = [f.to_json() for f in flights]
    result["flights_source"] = why
    if not flights:
        result["no_estimate"] = why
        return result

    # --- thrust, calibrated in the air -------------------------------------------------------
    torque_map = thrust_torque_map(vid.layout, vehicle.arm_length_m, vehicle.drag_factor_d / vehicle.thrust_factor_b)
    thrust: Optional[ThrustModel] = None
    if len(sig.motor_time_s) > 1:
        air = in_flights(sig.motor_time_s, flights)
        thrust = calibrate(curve, params, sig.motor_raw[air], vehicle.mass_kg * g, vid.layout, torque_map)
    if thrust is None:
        result["no_estimate"] = "no motor outputs in the air and no hover-thrust parameter: the thrust is unknown"
        return result
    air_t = curve.thrust_fraction(sig.motor_raw[in_flights(sig.motor_time_s, flights)])
    mean_t = float(np.mean(air_t)) if len(air_t) else None
    result["thrust_model"] = {"frame": thrust.frame, "curve": curve.source, "k_n": thrust.k_n,
                              "calibration": thrust.calibration, "calibration_samples": thrust.calibration_samples,
                              "in_air_mean_thrust_fraction": mean_t}
    hover = hover_thrust(params)
    if hover is not None and mean_t and abs(mean_t / hover[0] - 1.0) > HOVER_MISMATCH:
        notes.append(f"the flights average a thrust of {mean_t:.3g} per motor, {100 * (mean_t / hover[0] - 1):+.0f} % "
                     f"from {hover[1].split(' (')[0]}: the parameter is stale, or the thrust curve here leaves out what "
                     "the autopilot adds (battery-voltage scaling), or the vehicle carried a load; the mean F_Z shows it "
                     f"as about {-vehicle.gravity_m_s2 * (mean_t / hover[0] - 1):.2g} m/s^2")
    notes.append(f"thrust from {sig.motor_source}: T_i = k t_i, t_i from the {curve.source}; k = {thrust.k_n:.4g} N, "
                 f"from {thrust.calibration} -- an assumption about the motors")
    notes.append(f"vehicle: m = {vehicle.mass_kg:g} kg, I = ({', '.join(f'{v:g}' for v in vehicle.inertia_kg_m2)}) kg m^2, "
                 f"arm {vehicle.arm_length_m:g} m, d/b = {vehicle.drag_factor_d / vehicle.thrust_factor_b:.3g} m, "
                 f"from {scenario_label} (F_X..F_Z do not depend on m: the thrust is calibrated as m g)")

    _run_observers(result, sig, thrust, flights, scenario, observers, rate_hz, notes)
    return result


def _inputs(sig: AutopilotSignals) -> tuple:
    att_t = sig.attitude_time_s
    att = np.column_stack([sig.euler_rad, sig.omega_body_rad_s]) if len(att_t) else np.empty((0, 6))
    if len(att_t):
        att = att.copy()
        att[:, 2] = np.unwrap(att[:, 2])
    rate_t, rate_vals, rate_src = att_t, att[:, 3:6], "ATTITUDE rates"
    if len(sig.imu_time_s) > 1 and (len(att_t) < 2 or _rate(sig.imu_time_s) > FASTER_GYRO * _rate(att_t)):
        rate_t, rate_vals, rate_src = sig.imu_time_s, sig.imu_omega_body_rad_s, f"{sig.imu_source} gyro"
    return att_t, att, rate_t, rate_vals, rate_src


def _run_observers(result: dict, sig: AutopilotSignals, thrust: ThrustModel, flights: list[Flight],
                   scenario: Scenario, observers: Sequence[str], rate_hz: Optional[float], notes: list[str]) -> None:
    vehicle = scenario.vehicle
    g, mass = vehicle.gravity_m_s2, vehicle.mass_kg
    inertia = np.array(vehicle.inertia_kg_m2)
    att_t, att, rate_t, rate_vals, rate_src = _inputs(sig)
    imu_t, imu_f = sig.imu_time_s, sig.specific_force_body_m_s2
    mot_t, mot = sig.motor_time_s, sig.motor_raw
    loops = {}
    if len(imu_t) > 1 and len(att_t) > 1:
        dt = 1.0 / rate_hz if rate_hz else clocks.median_interval(imu_t)
        loops["position"] = {"dt_s": dt, "from": f"{sig.imu_source} median interval" if not rate_hz else "--rate",
                             "nyquist_hz": min(0.5 / dt, 0.5 * _rate(imu_t)), "measured": sig.imu_source}
    else:
        notes.append("AbDOB (F_X, F_Y, F_Z) not run: " + ("no IMU stream" if len(imu_t) < 2 else "no ATTITUDE"))
    if len(rate_t) > 1:
        dt = 1.0 / rate_hz if rate_hz else clocks.median_interval(rate_t)
        loops["attitude"] = {"dt_s": dt, "from": f"{rate_src} median interval" if not rate_hz else "--rate",
                             "nyquist_hz": min(0.5 / dt, 0.5 * _rate(rate_t)), "measured": rate_src}
    else:
        notes.append("VbDOB (tau_phi, tau_theta, tau_psi) not run: no body rates")
    mot_nyq = 0.5 * _rate(mot_t)
    for key, loop in loops.items():
        if mot_nyq < loop["nyquist_hz"]:
            notes.append(f"{key} loop: the motor outputs stream at {2 * mot_nyq:.3g} Hz, slower than the "
                         f"{loop['measured']} ({2 * loop['nyquist_hz']:.3g} Hz): between {mot_nyq:.3g} and "
                         f"{loop['nyquist_hz']:.3g} Hz the thrust is interpolated, so content there is the vehicle's "
                         "response and the disturbance together")
    result["grids"] = loops
    if loops:
        notes.append("observers discretised for each stream's median interval, not the scenario's "
                     f"{scenario.control_rate_hz:g} Hz: " + "; ".join(
                         f"{k} loop dt {v['dt_s']:.4g} s from {v['from']}, spectra below {v['nyquist_hz']:.3g} Hz"
                         for k, v in loops.items()))
    for key, t in (("imu", imu_t), ("servo", mot_t), ("attitude", att_t)):
        if key in result["streams"] and len(t) > 1:
            dt = clocks.median_interval(t)
            n = sum(clocks.points_in_gaps(_grid(loops[lp]["dt_s"], f.start_s, f.end_s), t, dt)
                    for f in flights for lp in loops)
            result["streams"][key]["interpolated"] = n
    notes.append(f"estimates over {len(flights)} flight(s) ({sum(f.duration_s for f in flights):.1f} s in the air), "
                 f"each observer started fresh at the flight's start and its first {SETTLE_S:g} s left out")

    for obs in observers:
        per_flight_runs = []
        for fl in flights:
            runs = {}
            if "position" in loops:
                runs["position"] = _abdob(obs, scenario, loops["position"]["dt_s"], fl, att_t, att, imu_t, imu_f,
                                          mot_t, mot, thrust, g, mass, notes)
            if "attitude" in loops:
                runs["attitude"] = _vbdob(obs, scenario, loops["attitude"]["dt_s"], fl, rate_t, rate_vals,
                                          mot_t, mot, thrust, inertia, notes)
            per_flight_runs.append(runs)
        result["_runs"][obs] = per_flight_runs
        result["estimates"][obs] = _summary(per_flight_runs, flights, loops)
        result["per_flight"][obs] = [_summary([r], [f], loops, brief=True) for r, f in zip(per_flight_runs, flights)]


def _observer(cls, obs, scenario, dt, lo, hi, axes, notes):
    """(uniform grid on [lo, hi], a fresh observer for it), or (empty, None) if the span is too short."""
    grid = _grid(dt, lo, hi)
    if len(grid) < 2:
        return grid, None
    spec, dropped = observer_spec_below_nyquist(scenario.observers, 0.5 / dt)
    _note_dropped(notes, obs, dropped, 0.5 / dt, axes)
    return grid, cls(obs, spec, dt)


def _abdob(obs, scenario, dt, fl, att_t, att, imu_t, imu_f, mot_t, mot, thrust, g, mass, notes) -> Optional[ObserverRun]:
    grid, dob = _observer(AccelerationDOB, obs, scenario, dt, max(fl.start_s, imu_t[0], att_t[0]),
                          min(fl.end_s, imu_t[-1], att_t[-1]), POSITION_AXES, notes)
    if dob is None:
        return None
    a = _interp(grid, att_t, att)
    f_body = _interp(grid, imu_t, imu_f)
    # the output held at t_k is what acts on the vehicle when it is measured at t_k
    w = thrust.wrench(_interp(grid, mot_t, mot)) if len(mot_t) > 1 else None
    est = np.zeros((len(grid), 3))
    for k in range(len(grid)):
        R = _rotation(a[k, 0:3])
        accel = R @ f_body[k]
        accel[2] -= g
        u1 = mass * g if w is None else w[k, 0]
        mu = R[:, 2] * (u1 / mass)
        mu[2] -= g
        est[k] = dob.update(accel, mu)
    return ObserverRun(grid, est, dt)


def _vbdob(obs, scenario, dt, fl, rate_t, rate_vals, mot_t, mot, thrust, inertia, notes) -> Optional[ObserverRun]:
    grid, dob = _observer(VelocityDOB, obs, scenario, dt, max(fl.start_s, rate_t[0]), min(fl.end_s, rate_t[-1]),
                          ATTITUDE_AXES, notes)
    if dob is None:
        return None
    omega = _interp(grid, rate_t, rate_vals)
    w = thrust.wrench(_interp(grid, mot_t, mot)) if len(mot_t) > 1 else None
    est = np.zeros((len(grid), 3))
    for k in range(len(grid)):
        est[k] = dob.update(omega[k], np.zeros(3) if w is None else w[k, 1:4] / inertia)
    return ObserverRun(grid, est, dt)


def _note_dropped(notes: list[str], obs: str, dropped: dict, nyquist_hz: float, axes) -> None:
    if obs not in ("proposed", "conventional-matched"):
        return
    parts = [f"{a}: {', '.join(f'{f:g}' for f in dropped[a])} Hz" for a in axes if a in dropped]
    note = f"'{obs}' observer: band-pass harmonics at or above Nyquist ({nyquist_hz:.3g} Hz) left out -- " + "; ".join(parts)
    if parts and note not in notes:
        notes.append(note)


def settled(run: ObserverRun, fl: Flight) -> np.ndarray:
    """Mask of a run's samples after the observers' start-up."""
    return run.t_s >= fl.start_s + SETTLE_S


def _summary(per_flight_runs: list[dict], flights: list[Flight], loops: dict, brief: bool = False) -> dict:
    """Per axis: mean, RMS, spectrum over the settled samples of the given flights."""
    out: dict = {}
    for group, axes in (("position", POSITION_AXES), ("attitude", ATTITUDE_AXES)):
        runs = [(r.get(group), f) for r, f in zip(per_flight_runs, flights)]
        runs = [(r, f) for r, f in runs if r is not None]
        if not runs:
            continue
        dt = runs[0][0].dt_s
        for j, axis in enumerate(axes):
            records = [r.estimate[settled(r, f), j] for r, f in runs]
            x = np.concatenate(records) if records else np.empty(0)
            entry = {"label": ESTIMATE_LABEL[axis], "unit": ESTIMATE_UNIT[axis], "samples": int(len(x)),
                     "mean": float(np.mean(x)) if len(x) else None,
                     "rms": float(np.sqrt(np.mean(x ** 2))) if len(x) else None}
            spec = spectra.summary(records, 1.0 / dt, loops[group]["nyquist_hz"])
            if brief:
                entry["dominant_hz"] = spec["dominant_hz"]
            else:
                entry.update({"dt_s": dt, "rms_about_mean": float(np.std(x)) if len(x) else None, **spec})
            out[axis] = entry
    return out


def format_analysis(res: dict) -> list[str]:
    """The printed report of :func:`analyse`."""
    v = res["vehicle"]
    lines = [f"kind: autopilot {'PX4 ULog' if res['file_format'] == 'ulog' else 'telemetry'} "
             "(no HIL_SENSOR): the observers run open loop on the recorded signals",
             f"vehicle: system id {res['system_id']}, {v['mav_type_name']} ({v['autopilot_name']}), frame {v['frame']}"
             f" -- from {v['source'] or 'nothing'}"
             + (f"; other system ids in the capture: {', '.join(map(str, res['other_system_ids']))} (--sysid N)"
                if res["other_system_ids"] else ""),
             "lacks: " + (", ".join(res["missing"]) if res["missing"] else "nothing")]
    if res["streams"]:
        lines.append("streams (vehicle clock): samples received / used, dropped by reason")
        for s in res["streams"].values():
            rate = f"{s['rate_hz']:.3g} Hz" if s.get("rate_hz") else "no rate"
            dropped = ", ".join(f"{k} {n}" for k, n in s["dropped"].items()) or "none dropped"
            extra = (f", {s['re_anchored']} re-anchored" if s["re_anchored"] else "") + (
                f", {s['gaps']} gaps > {clocks.GAP_FACTOR:g} intervals" if s["gaps"] else "") + (
                f", {s['interpolated']} grid points interpolated across gaps" if s.get("interpolated") else "")
            lines.append(f"  {s['message']:<22} {s['samples']:>6} / {s['used']:<6} {rate:>9} ({s['time_base']}); {dropped}{extra}")
    if res["flights"]:
        lines.append(f"flights: {len(res['flights'])} from {res['flights_source']}")
        for i, f in enumerate(res["flights"], 1):
            lines.append(f"  {i}: t = {f['start_s']:.1f} .. {f['end_s']:.1f} s ({f['duration_s']:.1f} s)")
    lines.append("assumptions and what was done without the missing data:")
    lines.extend("  - " + n for n in res["notes"])
    if res["no_estimate"]:
        lines.append(f"no estimate: {res['no_estimate']}")
        return lines
    for obs, est in res["estimates"].items():
        lines.append(f"estimated disturbance over all flights, observer '{obs}' "
                     f"(dominant: up to {spectra.N_PEAKS} Welch peaks >= {spectra.MIN_SNR_DB:g} dB above the noise floor):")
        if not est:
            lines.append("  nothing estimated (see above)")
            continue
        if obs == "none":
            lines.append("  observer 'none' estimates no disturbance (all zeros)")
            continue
        lines.append(f"  {'axis':<10} {'unit':<8} {'mean':>10} {'RMS':>10} {'std':>10}   dominant Hz (resolution, Nyquist)")
        for e in est.values():
            dom = ", ".join(f"{f:.3g}" for f in e["dominant_hz"]) or "no peak above the floor"
            res_hz = f"{e['resolution_hz']:.2g}" if e["resolution_hz"] else "-"
            lines.append(f"  {e['label']:<10} {e['unit']:<8} {e['mean']:>10.4g} {e['rms']:>10.4g} {e['rms_about_mean']:>10.4g}"
                         f"   {dom} ({res_hz}, {e['nyquist_hz']:.3g})")
        per = res["per_flight"][obs]
        if len(per) > 1 and per[0].get("z"):
            lines.append("  mean F_Z per flight (m/s^2): " + ", ".join(
                f"{p['z']['mean']:.3g}" if p.get("z") and p["z"]["mean"] is not None else "-" for p in per))
    return lines
