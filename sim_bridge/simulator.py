"""The simulated vehicle: model + disturbances + sensors + clock, one control period at a time.

Used in-process by the Table II study and behind the MAVLink bridge by ``mavdob-sim``.
The rotor commands are held over each control period (zero-order hold); the physics step is the
control period divided by ``physics_substeps``.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import assign, jit, preload
from mavdob.airframe import omega_from_control
from mavdob.config import Scenario
from mavdob.signals import Measurement

from .disturbances import PeriodicDisturbance, periodic
from .link_delay import LinkDelay, advance_delayed, link_generator, no_link
from .model import N_STATE, QuadrotorModel, clip, derivative, rk4_step_with
from .sensors import SensorModel, measurement, sense


@jit
def advance(x, omega_cmd, t0_s, h_s, substeps, lo, hi, c, alloc, spin, waves, gains, omega_held, out) -> bool:
    """One control period: the commands clipped to [lo, hi] (written to omega_held) and held over
    ``substeps`` RK4 steps of h, the disturbance of eq. (46)-(47) evaluated at each stage.
    Writes the new state to out; returns False if it is not finite."""
    d = np.empty((3, 6))
    periodic(t0_s, waves, gains, d[0])
    advance_from(x, omega_cmd, t0_s, h_s, substeps, lo, hi, c, alloc, spin, waves, gains, d, np.empty((6, N_STATE)),
                 omega_held, out)
    return all_finite(out)


@jit
def advance_from(x, omega_cmd, t0_s, h_s, substeps, lo, hi, c, alloc, spin, waves, gains, d, scratch, omega_held,
                 out) -> float:
    """``advance`` without the finiteness check, given d[0] = D(t0) (the sensors' sample at t0 has
    evaluated it): d (3, 6) holds D at t, t + h/2 and t + h of the RK4 step being flown.  The
    disturbance is evaluated once per distinct time: RK4's stages 2 and 3 share t + h/2, and a step's
    t + h is the next step's t when the two floats are equal (not always: t0 + i h rounds).  Returns
    the period's end time t_end, with d[2] = D(t_end) on exit, for the caller's next period.
    scratch (6, N_STATE): RK4's stages (``rk4_step_with``)."""
    clip(omega_cmd, lo, hi, omega_held)
    d0, dm, d1 = d[0], d[1], d[2]
    assign(out, x)
    t_end = t0_s
    for i in range(substeps):
        t = t0_s + i * h_s
        if i > 0:
            if t == t_end:
                assign(d0, d1)
            else:
                periodic(t, waves, gains, d0)
        t_end = t + h_s
        periodic(t + 0.5 * h_s, waves, gains, dm)
        periodic(t_end, waves, gains, d1)
        rk4_step_with(out, omega_held, d0, dm, d1, h_s, c, alloc, spin, scratch, out)
    return t_end


@jit
def all_finite(x) -> bool:
    """No NaN or infinity in x."""
    for i in range(x.size):
        if not math.isfinite(x[i]):
            return False
    return True


@jit
def sample(x, omega_cmd, t_s, c, alloc, spin, waves, gains, normals, std, accel_bias, gyro_bias, g, d, out) -> None:
    """Simulator.measure in one call: d = D(t) of eq. (46)-(47), the true acceleration with the
    rotors as they spin now, and from it the 15 sensor values of ``sense`` (written to out)."""
    periodic(t_s, waves, gains, d)
    sample_with(x, omega_cmd, c, alloc, spin, normals, std, accel_bias, gyro_bias, g, d, np.empty(N_STATE), out)


@jit
def sample_with(x, omega_cmd, c, alloc, spin, normals, std, accel_bias, gyro_bias, g, d, dx, out) -> None:
    """``sample`` given d = D(t) already evaluated (the compiled loop carries it from the last period),
    dx (N_STATE) the caller's scratch for the state's derivative."""
    derivative(x, omega_cmd, d, c, alloc, spin, dx)
    sense(x, dx[3:6], normals, std, accel_bias, gyro_bias, g, out)


class Simulator:
    def __init__(self, scenario: Scenario, rng: np.random.Generator):
        self.scenario = scenario
        self.model = QuadrotorModel(scenario.vehicle, scenario.ground)
        self.disturbance = PeriodicDisturbance(scenario.disturbance, scenario.vehicle)
        self.sensors = SensorModel(scenario.noise, scenario.vehicle.gravity_m_s2, rng)
        self.dt_s = scenario.dt_s
        self.substeps = scenario.physics_substeps
        self.step_count = 0
        ref = scenario.reference
        self.state = self.model.initial_state(ref.initial_position_m, ref.initial_euler_rad)
        self.omega_cmd = self.state[12:16].copy()
        self.h_s = self.dt_s / self.substeps  # the RK4 step
        self._normals: np.ndarray | None = None  # the next sample's noise, when drawn ahead (draw_noise)
        # The scenario's [link_delay], drawn from a child of rng (the sensor noise stream stays the same)
        self.link = (LinkDelay(scenario.link_delay, self.dt_s, scenario.steps, link_generator(rng))
                     if scenario.link_delay.enabled else None)
        self._preload()

    def link_arrays(self) -> tuple:
        """The link's arrays for the compiled loop (``LinkDelay.arrays``; zero messages without delay)."""
        return self.link.arrays() if self.link is not None else no_link()

    def _preload(self) -> None:
        """Load the kernels of measure() and step() now, on throwaway arguments (see _jit.preload):
        the MAVLink bridge starts its real-time clock before the first step.  No random draw."""
        m, d, s = self.model, self.disturbance, self.sensors
        x, w = self.state.copy(), self.omega_cmd.copy()
        preload(sample, x, w, 0.0, m.constants, m.alloc, m.spin, d.waves, d.gains, np.zeros(15), s.std,
                s.accel_bias, s.gyro_bias, s.g, np.empty(6), np.empty(15))
        preload(advance, x, w, 0.0, self.dt_s / self.substeps, self.substeps, float(m.w_min), float(m.w_max),
                m.constants, m.alloc, m.spin, d.waves, d.gains, np.empty(4), np.empty(N_STATE))
        if self.link is not None:  # on copies: the link's own arrays are its state
            delays, link, pend_t, pend_k, pend_cmd = (a.copy() for a in self.link.arrays())
            preload(advance_delayed, x, 0.0, self.dt_s / self.substeps, self.substeps, float(m.w_min), float(m.w_max),
                    m.constants, m.alloc, m.spin, d.waves, d.gains, link, pend_t, pend_k, pend_cmd, w.copy(),
                    np.empty(N_STATE))

    @property
    def t_s(self) -> float:
        # Integer step count: the clock never drifts by accumulated rounding.
        return self.step_count * self.dt_s

    def acceleration_world(self) -> np.ndarray:
        """True linear acceleration now (NWU, m/s^2), with the rotors as they spin now."""
        m = self.model
        dx = np.empty(N_STATE)
        d = np.array(self.disturbance(self.t_s))  # a writable copy: one compiled signature
        derivative(self.state, self.omega_cmd, d, m.constants, m.alloc, m.spin, dx)
        return dx[3:6]

    def draw_noise(self) -> None:
        """Draw the next sample's sensor noise now (15 normals), for the next ``measure``: the same
        draws in the same order as ``measure`` alone makes, ahead of time.  The MAVLink bridge calls
        it after a sample's send, while the controller works, so that the draw is off the lockstep
        chain.  Idempotent until the next ``measure``."""
        if self._normals is None:
            self._normals = self.sensors.rng.standard_normal(15)

    def measure(self) -> Measurement:
        """What the sensors read now (``SensorModel.measure`` of ``acceleration_world``, in one call)."""
        t, m, s = self.step_count * self.dt_s, self.model, self.sensors  # t_s, inline
        normals = self._normals
        if normals is None:
            normals = s.rng.standard_normal(15)
        else:
            self._normals = None
        d, values = np.empty(6), np.empty(15)
        sample(self.state, self.omega_cmd, t, m.constants, m.alloc, m.spin, self.disturbance.waves,
               self.disturbance.gains, normals, s.std, s.accel_bias, s.gyro_bias, s.g, d, values)
        self.disturbance.keep(t, d)  # the log asks for D(t) next
        return measurement(t, values)

    def step_controls(self, controls) -> None:
        """Hold normalised commands c (HIL_ACTUATOR_CONTROLS) for one control period, turned into
        rotor speeds by this vehicle's actuator map, which may be a peer's convention (airframe.py)."""
        self.step(omega_from_control(controls, self.scenario.vehicle))

    def step(self, omega_cmd_rad_s) -> None:
        """Hold the rotor commands for one control period (the simulator's own disturbance).  With a
        [link_delay], the command computed from this period's sample goes onto the link instead, and
        the period flies the commands that arrive in it (``link_delay.py``).  ``omega_cmd`` (the
        commands as held, after the clamp) is a new array each period: a caller may keep it."""
        m, d = self.model, self.disturbance
        cmd, state = np.asarray(omega_cmd_rad_s, dtype=float), np.empty(N_STATE)
        t_s, h_s, lo, hi = self.step_count * self.dt_s, self.h_s, float(m.w_min), float(m.w_max)
        if self.link is None:
            self.omega_cmd = held = np.empty(4)
            finite = advance(self.state, cmd, t_s, h_s, self.substeps, lo, hi, m.constants, m.alloc, m.spin,
                             d.waves, d.gains, held, state)
        else:
            self.link.send(self.step_count, t_s, cmd)
            self.omega_cmd = self.omega_cmd.copy()  # the held command carries over
            _, link, pend_t, pend_k, pend_cmd = self.link.arrays()
            finite = advance_delayed(self.state, t_s, h_s, self.substeps, lo, hi, m.constants, m.alloc, m.spin,
                                     d.waves, d.gains, link, pend_t, pend_k, pend_cmd, self.omega_cmd, state)
        self.state = state
        self.step_count += 1
        if not finite:
            raise FloatingPointError(f"simulation diverged at t = {self.t_s:.3f} s")
