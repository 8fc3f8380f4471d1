"""The whole closed loop in compiled code: many control periods, and many vehicles, per call.

``experiment.run_inprocess`` calls from Python, once per control period, ``Simulator.measure``,
``ControllerCore.update`` and ``Simulator.step``.  Here one numba kernel (``fly``) runs those same
kernels (``simulator.sample``, ``core.core_step``, ``simulator.advance``, split where the loop
shares the disturbance between them: a period's D(t + h) is the next sample's D(t) when the two
times are the same float) in a loop over the periods, and ``fly_vehicles`` runs ``fly`` over a
list of vehicles.  No equation is written twice: the
loop only moves arrays between the kernels, in the order run_inprocess calls them, so it flies the
same IEEE arithmetic and the same numbers (tests/test_batch.py compares them step by step).

One vehicle is described by three things (``vehicle``):
  - ``sim``: the plant, disturbance and sensor constants (``sim_tuple``), and the true state and
    held rotor command, advanced in place;
  - ``core``: the controller core's ``ControllerCore._kernel_args``, whatever that tuple holds: the
    loop passes it on to ``core_step`` as one argument, so an observer or a law that adds arguments
    there needs no change here (the layout core_step must keep: the five measured vectors first,
    then ``_kernel_args``, then the command filter's "initialise" flag, then the seven outputs);
  - ``noise``: the sensors' standard normals, (steps, 15), drawn before the run from the same numpy
    Generator in the same order as ``Simulator.measure`` draws them (one row of 15 per sample:
    ``rng.standard_normal((n, 15))`` is the same stream as n draws of 15).

How a new observer plugs in: nothing changes here or in sweep.py.  Name it in
config.OBSERVER_NAMES and build its filters in ControllerCore as the others are (each DOB one
``DiscreteFilter``: M its (nnz, 3) C-ordered entries, x a 1-D float64 array, as
``observers.filter_arrays`` returns them).  Keep the tuples of every observer of the same numba types
(the same kinds of arrays, number of dimensions and layout, in the same places, whatever their
sizes): then ``fly`` has one compiled signature, loaded once from the cache.  (Checked with the "type2" and
"internal-model" observers of a parallel branch: their compiled runs equal run_inprocess bit for
bit, and a batch of all six observers flies.)  If core_step needs a new argument, add it to
``_kernel_args`` and to core_step's unpacking of it: the loop passes the tuple on unchanged.

The loop can stop and resume (steps ``k0`` to ``k1``): every state lives in arrays.  It records the
time series (for Table II and its figures) or only the sums that the Table II metrics need
(``METRIC_*``), so a sweep keeps no series.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import assign, borrowed, jit, keep_alive, without_preload
from mavdob.control.core import ControllerCore, core_step
from mavdob.config import Scenario
from sim_bridge.model import N_STATE
from sim_bridge.link_delay import advance_delayed, send
from sim_bridge.disturbances import periodic
from sim_bridge.simulator import Simulator, advance_from, all_finite, sample_with

# Where a run has left hover for good (experiment.run_inprocess uses these too): a position error
# past DIVERGED_POSITION_M or a roll or pitch angle past DIVERGED_ANGLE_RAD.
DIVERGED_POSITION_M = 100.0
DIVERGED_ANGLE_RAD = math.pi / 2

# Layout of one vehicle's metric accumulator (``fly``'s ``acc``): per error channel
# (e_x, e_y, e_z [m], e_phi, e_theta, e_psi [deg]) the sum of squares and the largest |e|, over the
# whole run and over t >= settle time; then the sample counts and the saturated-step count.
METRIC_SUMSQ, METRIC_MAX, METRIC_SUMSQ_SETTLED, METRIC_MAX_SETTLED = 0, 6, 12, 18
METRIC_STEPS, METRIC_STEPS_SETTLED, METRIC_SATURATED = 24, 25, 26
METRIC_SIZE = 27

# Divergence codes (``fly``'s return value)
FLYING, LEFT_HOVER, NOT_FINITE = 0, 1, 2


@jit
def fly(sim, state, omega_held, core, noise, setpoint, k0, k1, settle_step, acc, rec_state, rec_euler_d, rec_dist,
        rec_est, rec_omega, rec_sat, rec_u, rec_pos_d) -> tuple[int, int]:
    """Steps k0 .. k1-1 of one vehicle, exactly as run_inprocess flies them.

    sim = (dt_s, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, std, accel_bias, gyro_bias, g, delays,
    link, pend_t, pend_k, pend_cmd) (``sim_tuple``; the last five: the [link_delay]'s, advanced in place,
    zero delays without one); state (16) and omega_held (4) are the simulator's, advanced in place; core is
    ``ControllerCore._kernel_args``, advanced in place; noise row k is sample k's 15 normals.
    acc (METRIC_SIZE) accumulates the metrics; rec_* (rows per step, or 0 rows: not recorded) take
    the run_inprocess series (rec_u: the (U1..U4) the mixer granted; rec_pos_d: the reference flown,
    against which the position errors are measured).  Returns (steps done so far, divergence code); on divergence at step k
    that step is recorded and counted, as run_inprocess does, and the run must not be resumed."""
    # Every array as a borrowed alias (_jit.borrowed): the views and kernel arguments of a step then
    # count no references (the arguments' owners are held by the caller, the scratch's below).
    sim, core, noise, setpoint, acc = borrowed(sim), borrowed(core), borrowed(noise), borrowed(setpoint), borrowed(acc)
    state, omega_held = borrowed(state), borrowed(omega_held)
    rec_state, rec_euler_d, rec_dist = borrowed(rec_state), borrowed(rec_euler_d), borrowed(rec_dist)
    rec_est, rec_omega, rec_sat = borrowed(rec_est), borrowed(rec_omega), borrowed(rec_sat)
    rec_u, rec_pos_d = borrowed(rec_u), borrowed(rec_pos_d)
    (dt_s, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, std, accel_bias, gyro_bias, g, delays, link, pend_t,
     pend_k, pend_cmd) = sim
    delayed = delays.shape[0] > 0
    record = rec_state.shape[0] > 0
    # The loop's scratch, owned here and kept alive to the end (keep_alive), flown through aliases:
    # D at t, t + h/2, t + h of the RK4 step flown (d = dist[0] is D(t) of the sample), the sensor
    # values, the new state, RK4's stages (and the sample's state derivative), core_step's outputs
    # (f_hat, tau_hat, euler_d, pos_d: 3 each; u_demand, omega_cmd, u_achieved: 4 each), the errors.
    owned = (np.empty((3, 6)), np.empty(15), np.empty(N_STATE), np.empty((6, N_STATE)), np.empty(3), np.empty(3),
             np.empty(3), np.empty(4), np.empty(4), np.empty(4), np.empty(3), np.empty(6))
    (dist, values, new_state, stages, f_hat, tau_hat, euler_d, u_demand, omega_cmd, u_achieved, pos_d,
     e) = borrowed(owned)
    d, t_end = dist[0], -1.0
    done, code = k1, FLYING
    rad_to_deg = 180.0 / math.pi
    for k in range(k0, k1):
        t = k * dt_s
        if t == t_end:  # the last period ended at this sample's time, bit for bit: D(t) is known
            assign(d, dist[2])
        else:
            periodic(t, waves, gains, d)
        sample_with(state, omega_held, c, alloc, spin, noise[k], std, accel_bias, gyro_bias, g, d, stages[0],
                    values)
        saturated = core_step(values[0:3], values[3:6], values[6:9], values[9:12], values[12:15], core, k == 0,
                              f_hat, tau_hat, euler_d, u_demand, omega_cmd, u_achieved, pos_d)
        if record:
            assign(rec_state[k], state)
            assign(rec_euler_d[k], euler_d)
            assign(rec_dist[k], d)
            assign(rec_est[k, 0:3], f_hat)
            assign(rec_est[k, 3:6], tau_hat)
            assign(rec_omega[k], omega_cmd)
            rec_sat[k] = saturated
            assign(rec_u[k], u_achieved)
            assign(rec_pos_d[k], pos_d)
        # Errors of eq. (22) and (34) against the reference flown, as experiment.error_vector computes them
        for i in range(3):
            e[i] = pos_d[i] - state[i]
            e[3 + i] = euler_d[i] - state[6 + i]
        e[5] = (e[5] + math.pi) % (2 * math.pi) - math.pi
        for i in range(3, 6):
            e[i] *= rad_to_deg
        settled = k >= settle_step
        for i in range(6):
            sq, mag = e[i] * e[i], abs(e[i])
            acc[METRIC_SUMSQ + i] += sq
            acc[METRIC_MAX + i] = max(acc[METRIC_MAX + i], mag)
            if settled:
                acc[METRIC_SUMSQ_SETTLED + i] += sq
                acc[METRIC_MAX_SETTLED + i] = max(acc[METRIC_MAX_SETTLED + i], mag)
        acc[METRIC_STEPS] += 1.0
        acc[METRIC_STEPS_SETTLED] += 1.0 if settled else 0.0
        acc[METRIC_SATURATED] += 1.0 if saturated else 0.0
        if (abs(setpoint[0] - state[0]) > DIVERGED_POSITION_M or abs(setpoint[1] - state[1]) > DIVERGED_POSITION_M
                or abs(setpoint[2] - state[2]) > DIVERGED_POSITION_M or abs(state[6]) > DIVERGED_ANGLE_RAD
                or abs(state[7]) > DIVERGED_ANGLE_RAD):
            done, code = k + 1, LEFT_HOVER
            break
        if delayed:  # as Simulator.step with a [link_delay]
            send(k, t, delays[k, 0], delays[k, 1], omega_cmd, link, pend_t, pend_k, pend_cmd)
            finite = advance_delayed(state, t, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, link, pend_t,
                                     pend_k, pend_cmd, omega_held, new_state)
        else:  # dist[0] = D(t) from the sample; D(t_end) comes back in dist[2]
            t_end = advance_from(state, omega_cmd, t, h_s, substeps, w_lo, w_hi, c, alloc, spin, waves, gains, dist,
                                 stages, omega_held, new_state)
            finite = all_finite(new_state)
        assign(state, new_state)
        if not finite:
            done, code = k + 1, NOT_FINITE
            break
    keep_alive(owned)
    return done, code


def sim_tuple(sim: Simulator) -> tuple:
    """The constants ``fly`` reads from a Simulator, in its order (what Simulator.measure and .step pass)."""
    m, d, s = sim.model, sim.disturbance, sim.sensors
    return (float(sim.dt_s), sim.dt_s / sim.substeps, int(sim.substeps), float(m.w_min), float(m.w_max), m.constants,
            m.alloc, m.spin, d.waves, d.gains, s.std, s.accel_bias, s.gyro_bias, float(s.g)) + sim.link_arrays()


class Vehicle:
    """One vehicle of a compiled run: a Simulator and a ControllerCore, and the arrays ``fly`` advances.

    ``rng`` is used as run_inprocess uses it: the simulator is built with it (no draw), then all the
    sensor normals of ``steps`` samples are drawn at once (or pass ``noise`` drawn elsewhere)."""

    def __init__(self, scenario: Scenario, observer: str, rng: np.random.Generator | None = None,
                 noise: np.ndarray | None = None):
        self.scenario, self.observer = scenario, observer
        with without_preload():  # their kernels run inside fly, not from Python
            self.sim = Simulator(scenario, rng if rng is not None else np.random.default_rng(0))
            self.core = ControllerCore.from_scenario(scenario, observer)
        self.noise = noise if noise is not None else draw_noise(self.sim.sensors.rng, scenario.steps)
        self.sim_args = sim_tuple(self.sim)
        self.state = self.sim.state.copy()
        self.omega_held = self.sim.omega_cmd.copy()
        self.setpoint = np.array(scenario.reference.setpoint_m, dtype=float)
        self.settle_step = settle_step(scenario)


def draw_noise(rng: np.random.Generator, steps: int) -> np.ndarray:
    """The sensor normals of ``steps`` samples, in Simulator.measure's order (one row of 15 per sample)."""
    return rng.standard_normal((steps, 15))


def settle_step(scenario: Scenario) -> int:
    """The first step k with t = k dt >= settle_time_s (as experiment.error_metrics selects them)."""
    k = int(math.floor(scenario.settle_time_s / scenario.dt_s))
    while k * scenario.dt_s < scenario.settle_time_s:
        k += 1
    while k > 0 and (k - 1) * scenario.dt_s >= scenario.settle_time_s:
        k -= 1
    return k


def metrics_from_acc(acc: np.ndarray) -> tuple[dict, dict]:
    """(whole-run, settled) Table II metrics from a ``fly`` accumulator, keyed as experiment.error_metrics."""
    names = ("x_m", "y_m", "z_m", "phi_deg", "theta_deg", "psi_deg")
    n, n_settled = acc[METRIC_STEPS], acc[METRIC_STEPS_SETTLED]
    whole, settled = {}, {}
    for i, name in enumerate(names):
        whole[f"rms_{name}"] = math.sqrt(acc[METRIC_SUMSQ + i] / n) if n else None
        whole[f"max_{name}"] = float(acc[METRIC_MAX + i]) if n else None
        settled[f"rms_{name}"] = math.sqrt(acc[METRIC_SUMSQ_SETTLED + i] / n_settled) if n_settled else None
        settled[f"max_{name}"] = float(acc[METRIC_MAX_SETTLED + i]) if n_settled else None
    return whole, settled


def fly_vehicles(vehicles: list[Vehicle], noises: np.ndarray, noise_index, chunks=None):
    """Fly vehicles side by side; returns (accumulators (B, METRIC_SIZE), steps flown (B), divergence
    codes (B)).  noises (S, n, 15), noise_index[b] = vehicle b's row (vehicles flying the same sample
    with different observers share one draw); ``chunks`` = [(k0, k1), ...] to fly in pieces
    (default: the whole run in one call).  Vehicles that have diverged are left alone.

    The loop over the vehicles is Python's: one compiled call (``fly``) per vehicle and chunk.  That
    call costs about 20 us of argument conversion against milliseconds of flight, while a compiled
    loop over vehicles needs a numba typed List of their tuples, whose methods numba compiles
    afresh in every process (it cannot cache them): 0.74 s, more than a 4 s sweep sample flies."""
    b = len(vehicles)
    accs = np.zeros((b, METRIC_SIZE))
    steps, codes = np.zeros(b, dtype=np.int64), np.zeros(b, dtype=np.int64)
    index = [int(i) for i in noise_index]
    rec = _not_recorded()
    for k0, k1 in chunks or [(0, noises.shape[1])]:
        for i, v in enumerate(vehicles):
            if codes[i] == FLYING:
                steps[i], codes[i] = fly(v.sim_args, v.state, v.omega_held, v.core._kernel_args, noises[index[i]],
                                         v.setpoint, k0, k1, v.settle_step, accs[i], *rec)
    return accs, steps, codes


def _not_recorded() -> tuple[np.ndarray, ...]:
    """Zero-row series for ``fly``: nothing recorded (the layout of experiment._series)."""
    r16, r3, r6, r4 = np.empty((0, N_STATE)), np.empty((0, 3)), np.empty((0, 6)), np.empty((0, 4))
    return r16, r3, r6, r6, r4, np.empty(0, dtype=np.bool_), r4, r3
