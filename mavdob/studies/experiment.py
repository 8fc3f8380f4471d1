"""The paper's experiment in one process: fly a scenario with each observer, compute Table II.

This module drives both the simulator and the controller core, so it sits on top of both.
Errors follow eq. (22) and (34): e = desired - actual, with the true state of the simulator and
the (command-filtered) desired angles the controller used at that sample.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numpy as np

from sim_bridge.simulator import Simulator

from mavdob.config import Scenario
from mavdob.control.core import ControllerCore
from mavdob.studies import batch

# Table II of the paper (conventional DOB, proposed DOB): whole-run values.
PAPER_TABLE2 = {
    "conventional": {
        "rms_x_m": 0.4298, "max_x_m": 0.7683, "rms_y_m": 0.4821, "max_y_m": 0.9,
        "rms_z_m": 0.3074, "max_z_m": 0.6220, "rms_phi_deg": 3.05, "max_phi_deg": 9.33,
        "rms_theta_deg": 3.21, "max_theta_deg": 17.67, "rms_psi_deg": 0.22, "max_psi_deg": 1.89,
    },
    "proposed": {
        "rms_x_m": 0.145, "max_x_m": 0.2677, "rms_y_m": 0.2487, "max_y_m": 0.4419,
        "rms_z_m": 0.1865, "max_z_m": 0.6290, "rms_phi_deg": 1.293, "max_phi_deg": 2.944,
        "rms_theta_deg": 0.64, "max_theta_deg": 2.29, "rms_psi_deg": 0.1042, "max_psi_deg": 0.97,
    },
}
ERROR_CHANNELS = (("x", "m"), ("y", "m"), ("z", "m"), ("phi", "deg"), ("theta", "deg"), ("psi", "deg"))
# The disturbance estimates: F_hat (m/s^2) and tau_hat (rad/s^2), the columns of RunResult.estimate.
ESTIMATE_CHANNELS = (("x", "m_s2"), ("y", "m_s2"), ("z", "m_s2"), ("phi", "rad_s2"), ("theta", "rad_s2"),
                     ("psi", "rad_s2"))
METRIC_KEYS = tuple(f"{kind}_{axis}_{unit}" for axis, unit in ERROR_CHANNELS for kind in ("rms", "max"))
# A run whose position error passes this, or whose attitude passes 90 deg, has left hover for good.
DIVERGED_POSITION_M = batch.DIVERGED_POSITION_M
DIVERGED_ANGLE_RAD = batch.DIVERGED_ANGLE_RAD
# "Saturates most of the time": the mixer cut the demand on more than this fraction of steps.
SATURATED_FRACTION = 0.5


@dataclass
class RunResult:
    """Time series of one run (paper frames, SI units; angles in rad)."""

    scenario: str
    observer: str
    dt_s: float
    t_s: np.ndarray
    error: np.ndarray  # (N, 6): e_x, e_y, e_z [m], e_phi, e_theta, e_psi [rad]
    position_m: np.ndarray  # (N, 3) true
    euler_rad: np.ndarray  # (N, 3) true
    euler_d_rad: np.ndarray  # (N, 3) desired, as used
    disturbance: np.ndarray  # (N, 6) true, as accelerations
    estimate: np.ndarray  # (N, 6) F_hat, tau_hat
    omega_rad_s: np.ndarray  # (N, 4) rotor commands
    saturated: np.ndarray  # (N,) bool
    u_n: np.ndarray | None = None  # (N, 4) (U1 [N], U2..U4 [N m]) the rotor commands give, eq. (10)
    diverged_at_s: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def saturated_fraction(self) -> float:
        return float(self.saturated.mean()) if self.saturated.size else 0.0


def error_vector(setpoint_m, state, euler_d_rad) -> np.ndarray:
    """Eq. (22) and (34): (X_d - X, ..., phi_d - phi, ...), yaw wrapped.

    Also for a series: states (N, 16) and euler_d_rad (N, 3) give errors (N, 6)."""
    state, euler_d_rad = np.asarray(state), np.asarray(euler_d_rad)
    e = np.empty(state.shape[:-1] + (6,))
    e[..., 0:3] = np.asarray(setpoint_m) - state[..., 0:3]
    e[..., 3:6] = euler_d_rad - state[..., 6:9]
    e[..., 5] = (e[..., 5] + math.pi) % (2 * math.pi) - math.pi
    return e


def left_hover(setpoint_m, state) -> bool:
    """The position error or the roll or pitch angle is past the DIVERGED_* bounds (plain floats:
    this runs every step)."""
    x, y, z = setpoint_m
    s = state.tolist()
    return (abs(x - s[0]) > DIVERGED_POSITION_M or abs(y - s[1]) > DIVERGED_POSITION_M
            or abs(z - s[2]) > DIVERGED_POSITION_M or abs(s[6]) > DIVERGED_ANGLE_RAD or abs(s[7]) > DIVERGED_ANGLE_RAD)


def run_inprocess(scenario: Scenario, observer: str, seed: int | None = None,
                  command_delay_steps: int = 0) -> RunResult:
    """Fly ``scenario`` with one observer, simulator and controller in this process, Python calling
    the simulator and the core once per control period (the reference for ``run_compiled``).

    ``command_delay_steps``: each rotor command reaches the rotors that many control periods late
    (the first ones hold the first command), while the controller believes it applied at once: an
    extra delay in the loop at the actuator, where ``studies.analysis`` breaks it for the margins."""
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    sim = Simulator(scenario, rng)
    core = ControllerCore.from_scenario(scenario, observer)
    n = scenario.steps
    # One row per sample; the errors are computed from the states after the run.
    rec = _series(n)
    states, euler_d, dist, est, omega, sat, u, pos_d = rec
    setpoint = tuple(float(c) for c in scenario.reference.setpoint_m)
    diverged = None
    pending: list = []
    k = 0
    for k in range(n):
        t = sim.t_s
        cmd = core.update(sim.measure())
        if command_delay_steps:
            pending.append(cmd)
            cmd = pending[max(0, len(pending) - 1 - command_delay_steps)]
            if len(pending) > command_delay_steps:
                pending.pop(0)
        tel = core.telemetry
        state = sim.state
        states[k], euler_d[k], dist[k] = state, tel.euler_d_rad, sim.disturbance(t)
        est[k, 0:3], est[k, 3:6] = tel.f_hat_m_s2, tel.tau_hat_rad_s2
        omega[k], sat[k], u[k], pos_d[k] = cmd.omega_rad_s, cmd.saturated, cmd.u_achieved, tel.pos_d_m
        if left_hover(setpoint, state):
            diverged = t
            break
        try:
            sim.step(cmd.omega_rad_s)
        except FloatingPointError:
            diverged = t
            break
    return _result(scenario, observer, rec, k + 1, diverged)


def run_compiled(scenario: Scenario, observer: str, seed: int | None = None,
                 noise: np.ndarray | None = None) -> RunResult:
    """``run_inprocess`` in one compiled call (``batch.fly``): the same numbers, step by step
    (tests/test_batch.py), without Python in the loop.  ``noise``: the sensor normals this seed
    gives (``shared_noise``), drawn once for flights that share the seed."""
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    v = batch.Vehicle(scenario, observer, rng, noise=noise)
    rec = _series(scenario.steps)
    acc = np.zeros(batch.METRIC_SIZE)
    m, code = batch.fly(v.sim_args, v.state, v.omega_held, v.core._kernel_args, v.noise, v.setpoint, 0,
                        scenario.steps, v.settle_step, acc, *rec)
    # The time of the last sample flown, computed as Simulator.t_s computes it
    diverged = None if code == batch.FLYING else (m - 1) * scenario.dt_s
    return _result(scenario, observer, rec, m, diverged)


def shared_noise(scenario: Scenario, seed: int | None = None) -> np.ndarray:
    """The sensor normals ``run_compiled(scenario, any observer, seed)`` draws: the simulator's
    Generator gives them before any other draw (the link's delays come from a child of it), so
    they depend on the seed and the number of steps only (tests/test_table2.py checks the rows)."""
    return batch.draw_noise(np.random.default_rng(scenario.seed if seed is None else seed), scenario.steps)


def _series(n: int) -> tuple[np.ndarray, ...]:
    """Empty run records: states (n, 16), desired angles (n, 3), disturbance (n, 6), estimates (n, 6),
    rotor commands (n, 4), saturated (n), (U1..U4) granted (n, 4), the reference flown (n, 3)."""
    return (np.zeros((n, 16)), np.zeros((n, 3)), np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 4)),
            np.zeros(n, dtype=bool), np.zeros((n, 4)), np.zeros((n, 3)))


def _result(scenario: Scenario, observer: str, rec, m: int, diverged: float | None) -> RunResult:
    """The RunResult of the first m samples of the records ``rec`` (see ``_series``)."""
    states, euler_d, dist, est, omega, sat, u, pos_d = rec
    return RunResult(
        scenario=scenario.name,
        observer=observer,
        dt_s=scenario.dt_s,
        t_s=np.arange(m) * scenario.dt_s,
        error=error_vector(pos_d[:m], states[:m], euler_d[:m]),  # against the reference as flown
        position_m=states[:m, 0:3],
        euler_rad=states[:m, 6:9],
        euler_d_rad=euler_d[:m],
        disturbance=dist[:m],
        estimate=est[:m],
        omega_rad_s=omega[:m],
        saturated=sat[:m],
        u_n=u[:m],
        diverged_at_s=diverged,
    )


def error_metrics(t_s: np.ndarray, error: np.ndarray, since_s: float = 0.0) -> dict[str, float | None]:
    """RMS and max |e| per channel (m and deg), over samples with t >= since_s (None if there are none)."""
    sel = t_s >= since_s
    e = error[sel]
    out = {}
    for i, (axis, unit) in enumerate(ERROR_CHANNELS):
        col = e[:, i] if unit == "m" else np.degrees(e[:, i])
        out[f"rms_{axis}_{unit}"] = float(np.sqrt(np.mean(col**2))) if col.size else None
        out[f"max_{axis}_{unit}"] = float(np.max(np.abs(col))) if col.size else None
    return out


def summarize_errors(t_s, error, saturated, settle_time_s: float, diverged_at_s: float | None = None) -> dict:
    """Table II entries from an error series: whole-run metrics under the plain keys, settled ones
    (t >= settle_time_s) under the same keys with '_settled'; a status instead when the run diverged."""
    sat_fraction = float(np.mean(saturated)) if len(saturated) else 0.0
    out: dict = {"status": "ok", "saturated_fraction": sat_fraction}
    if diverged_at_s is not None:
        out["status"] = "diverged"
        out["diverged_at_s"] = diverged_at_s
        return out
    if sat_fraction > SATURATED_FRACTION:
        out["status"] = "saturated"
    out.update(error_metrics(t_s, error))
    out.update({f"{k}_settled": v for k, v in error_metrics(t_s, error, settle_time_s).items()})
    return out


def effort_metrics(omega_rad_s: np.ndarray, u_n: np.ndarray | None) -> dict[str, float]:
    """Actuator cost over the run: the rotor speed range commanded (rad/s) and the RMS of each of
    U1 [N], U2..U4 [N m] about zero (the paper's argument for its DOB is noise and actuator cost)."""
    out = {"omega_min_rad_s": float(omega_rad_s.min()), "omega_max_rad_s": float(omega_rad_s.max())}
    if u_n is not None:
        rms = np.sqrt(np.mean(u_n**2, axis=0))
        out.update(rms_u1_n=float(rms[0]), rms_u2_nm=float(rms[1]), rms_u3_nm=float(rms[2]), rms_u4_nm=float(rms[3]))
    return out


EFFORT_KEYS = ("omega_min_rad_s", "omega_max_rad_s", "rms_u1_n", "rms_u2_nm", "rms_u3_nm", "rms_u4_nm")


def summarize(result: RunResult, settle_time_s: float, quiet: RunResult | None = None) -> dict:
    """Table II entries of one in-process run (see ``summarize_errors``), and the RMS of the attitude
    angles themselves after the settling time (rms_<angle>_motion_deg_settled).  With ``quiet``, the same
    scenario and seed flown without the disturbance, also the noise of each disturbance estimate:
    its standard deviation there over t >= settle_time_s, under noise_<axis>_<unit> (the sensor
    noise the observer feeds into the control; with the disturbance on, the estimate also holds
    the couplings' responses, which are not noise).  And the effort columns (``effort_metrics``)
    beside saturated_fraction."""
    out = summarize_errors(result.t_s, result.error, result.saturated, settle_time_s, result.diverged_at_s)
    if result.omega_rad_s.size:
        out.update(effort_metrics(result.omega_rad_s, result.u_n))
    if out["status"] != "diverged":
        # How much the vehicle itself moves (the error rows measure tracking of the desired angles).
        sel = result.t_s >= settle_time_s
        for i, axis in enumerate(("phi", "theta", "psi")):
            angle = np.degrees(result.euler_rad[sel, i])
            out[f"rms_{axis}_motion_deg_settled"] = float(np.sqrt(np.mean(angle**2))) if angle.size else None
    if quiet is not None and quiet.diverged_at_s is None:
        sel = quiet.t_s >= settle_time_s
        for i, (axis, unit) in enumerate(ESTIMATE_CHANNELS):
            out[f"noise_{axis}_{unit}"] = float(np.std(quiet.estimate[sel, i])) if sel.any() else None
    return out


def without_disturbance(scenario: Scenario) -> Scenario:
    """The same scenario (vehicle, noise, seed) with every disturbance scaled to zero."""
    return dataclasses.replace(scenario, disturbance=dataclasses.replace(scenario.disturbance, scale=0.0))


def table2(scenario: Scenario, observers, runner=run_compiled, estimate_noise: bool = False) -> dict:
    """Run every observer on the same scenario (same seed: the same noise) -> the Table II JSON.

    ``estimate_noise``: also fly each observer without the disturbance, for the estimates' noise
    rows (``summarize``)."""
    if runner is run_compiled:  # every flight here draws the same sensor noise: draw it once
        runner = functools.partial(run_compiled, noise=shared_noise(scenario))
    results = {obs: runner(scenario, obs) for obs in observers}
    quiet = {obs: runner(without_disturbance(scenario), obs) if estimate_noise else None for obs in observers}
    return {
        "scenario": scenario.name,
        "settle_time_s": scenario.settle_time_s,
        "observers": {obs: summarize(r, scenario.settle_time_s, quiet[obs]) for obs, r in results.items()},
    }, results


def _cell(summary: dict, key: str) -> str:
    if summary["status"] == "diverged":
        return f"div@{summary['diverged_at_s']:.1f}s"
    if summary["status"] == "saturated":
        return f"sat {100 * summary['saturated_fraction']:.0f}%"
    return "-" if summary[key] is None else f"{summary[key]:.4g}"


def format_table2(table: dict, paper: bool = True) -> str:
    """Table II's layout: one row per criterion, the paper's numbers beside ours."""
    observers = list(table["observers"])
    labels = {"none": "none", "conventional": "conv", "proposed": "prop", "conventional-matched": "conv-match",
              "internal-model": "int-model"}
    head = ["criterion"] + (["paper DOB", "paper prop"] if paper else [])
    head += [labels.get(o, o) for o in observers] + [f"{labels.get(o, o)} t>{table['settle_time_s']:g}s" for o in observers]
    rows = [head]
    for key in METRIC_KEYS:
        kind, axis, unit = key.split("_")
        name = f"{'RMS' if kind == 'rms' else 'max'}|e_{axis}| ({unit})"
        row = [name]
        if paper:
            row += [f"{PAPER_TABLE2['conventional'][key]:.4g}", f"{PAPER_TABLE2['proposed'][key]:.4g}"]
        row += [_cell(table["observers"][o], key) for o in observers]
        row += [_cell(table["observers"][o], key + "_settled") for o in observers]
        rows.append(row)
    for key in EFFORT_KEYS + ("saturated_fraction",):
        cells = [f"{table['observers'][o][key]:.4g}" if key in table["observers"][o] else "-" for o in observers]
        rows.append([key] + (["", ""] if paper else []) + cells + [""] * len(observers))
    # Settled-only rows, in the settled columns: the attitude motion and the estimates' noise.
    settled_rows = [(f"rms_{a}_motion_deg_settled", f"RMS {a} itself (deg)") for a in ("phi", "theta", "psi")]
    settled_rows += [(f"noise_{axis}_{unit}", f"noise {'F' if unit == 'm_s2' else 'tau'}_hat_{axis} "
                      f"({unit.replace('_s2', '/s^2')})") for axis, unit in ESTIMATE_CHANNELS]
    for key, label in settled_rows:
        if not any(key in s for s in table["observers"].values()):
            continue
        row = [label]
        row += [""] * ((2 if paper else 0) + len(observers))
        row += ["-" if key not in table["observers"][o] else _cell(table["observers"][o], key) for o in observers]
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    title = f"Table II, scenario '{table['scenario']}' (errors e = desired - actual; paper: whole run)"
    notes = [
        f"  {labels.get(o, o)}: saturated on {100 * s['saturated_fraction']:.1f}% of steps"
        for o, s in table["observers"].items()
        if s.get("saturated_fraction", 0) > 0
    ]
    return "\n".join([title, *lines, *notes])
