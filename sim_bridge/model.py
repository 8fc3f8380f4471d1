"""The quadrotor's nonlinear rigid-body model, eq. (1)-(13), integrated by fixed-step RK4.

World frame Z-up (North-West-Up), body frame Forward-Left-Up, ZYX Euler angles (see
``mavdob/frames.py``).  The state is

    [X, Y, Z, Xdot, Ydot, Zdot, phi, theta, psi, p, q, r, w1, w2, w3, w4]

(m, m/s, rad, rad/s, rotor speeds rad/s).  Written out term by term as the paper does, with the
misprints of ERRATA.md corrected:

  translational, eq. (21):   Xddot = (s_psi s_phi + c_psi s_theta c_phi) U1/m + F_X
                             Yddot = (-c_psi s_phi + s_psi s_theta c_phi) U1/m + F_Y
                             Zddot = -g + c_theta c_phi U1/m + F_Z
  rotational, eq. (38)-(40) from M, C, O of eq. (4)-(7):
                             pdot = (Iyy-Izz)/Ixx q r - JT q Omega/Ixx + U2/Ixx + tau_phi
                             qdot = (Izz-Ixx)/Iyy p r + JT p Omega/Iyy + U3/Iyy + tau_theta
                             rdot = (Ixx-Iyy)/Izz p q + U4/Izz + tau_psi
  kinematics, eq. (11):      Gamma_dot = E(Theta) eta
  rotors, eq. (10):          U = A w^2;  Omega = sum_i s_i w_i (eq. 8; ERRATA.md: we take the
                             directions that U4 implies, so Omega = w1 - w2 + w3 - w4 on the plus
                             frame, the net rotor speed about body +z)
  motors:                    w_i follows its command at once, or through a first-order lag.
                             A negative w_i (allowed when omega_min < 0: reversible rotors, the
                             paper's limit-free actuators) gives the thrust b w_i |w_i|.
  ground (a scenario's [ground], off by default): a plane at Z = h.  Contact is the one of
                             jMAVSim (src/me/drton/jmavsim/DynamicObject.java, update(): "On ground",
                             when z >= ground and the velocity would point down, position.z = ground
                             and acceleration, velocity and rotation rate are set to zero): perfectly
                             inelastic (restitution 0) and sticking (no sliding, no turning), so a
                             resting vehicle has zero acceleration and its accelerometer reads +g
                             up (FRD: -g).  In the derivative the contact holds while the free
                             vertical acceleration is <= 0 at Z <= h with Zdot <= 0; after each RK4
                             step a state below the plane or moving into it is put back on it with
                             zero velocity and body rates.  It lets go once the thrust exceeds the
                             weight.  The ground does not level a vehicle that lands tilted.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import assign, jit
from mavdob.airframe import allocation_matrix, spin_directions
from mavdob.config import GroundSpec
from mavdob.params import VehicleParams

N_STATE = 16


@jit
def generalized_forces(w, alloc, spin) -> tuple[float, float, float, float, float]:
    """Eq. (10) and (8): (U1, U2, U3, U4, Omega) from rotor speeds w; alloc = A of eq. (10), spin = s_i."""
    return generalized_forces_of(w[0], w[1], w[2], w[3], alloc, spin)


@jit
def generalized_forces_of(w0, w1, w2, w3, alloc, spin) -> tuple[float, float, float, float, float]:
    """``generalized_forces`` of four rotor speeds given as floats (the derivative passes its state's,
    without the view of x[12:16] that costs two reference counts at each of its five calls a step)."""
    # signed squares: a reversible rotor pushes both ways (scalars: no temporary array)
    s0, s1, s2, s3 = w0 * abs(w0), w1 * abs(w1), w2 * abs(w2), w3 * abs(w3)
    U1 = alloc[0, 0] * s0 + alloc[0, 1] * s1 + alloc[0, 2] * s2 + alloc[0, 3] * s3
    U2 = alloc[1, 0] * s0 + alloc[1, 1] * s1 + alloc[1, 2] * s2 + alloc[1, 3] * s3
    U3 = alloc[2, 0] * s0 + alloc[2, 1] * s1 + alloc[2, 2] * s2 + alloc[2, 3] * s3
    U4 = alloc[3, 0] * s0 + alloc[3, 1] * s1 + alloc[3, 2] * s2 + alloc[3, 3] * s3
    Om = spin[0] * w0 + spin[1] * w1 + spin[2] * w2 + spin[3] * w3
    return U1, U2, U3, U4, Om


@jit
def derivative(x, omega_cmd, d, c, alloc, spin, out) -> None:
    """dx/dt (written to out) for state x, rotor commands and disturbance accelerations d (6).

    c: QuadrotorModel.constants = (m, g, Ixx, Iyy, Izz, JT, 1/T_motor or 0 without motor lag,
    1 with a ground or 0, the ground's height Z = h)."""
    m, g, Ixx, Iyy, Izz, JT, k_motor = c[0], c[1], c[2], c[3], c[4], c[5], c[6]
    phi, theta, psi, p, q, r = x[6], x[7], x[8], x[9], x[10], x[11]
    U1, U2, U3, U4, Om = generalized_forces_of(x[12], x[13], x[14], x[15], alloc, spin)
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    a = U1 / m
    out[0], out[1], out[2] = x[3], x[4], x[5]
    # Eq. (21)
    out[3] = (sp * sf + cp * st * cf) * a + d[0]
    out[4] = (-cp * sf + sp * st * cf) * a + d[1]
    out[5] = -g + ct * cf * a + d[2]
    # Eq. (11)
    tt = st / ct
    out[6] = p + sf * tt * q + cf * tt * r
    out[7] = cf * q - sf * r
    out[8] = (sf * q + cf * r) / ct
    # Eq. (38)-(40) with the gyroscopic term of eq. (7)
    out[9] = (Iyy - Izz) / Ixx * q * r - JT * q * Om / Ixx + U2 / Ixx + d[3]
    out[10] = (Izz - Ixx) / Iyy * p * r + JT * p * Om / Iyy + U3 / Iyy + d[4]
    out[11] = (Ixx - Iyy) / Izz * p * q + U4 / Izz + d[5]
    if on_ground(x, out[5], c):
        out[3:12] = 0.0  # resting contact: the ground carries the rest of the weight, stick friction
    # Motors: a first-order lag, or (k_motor = 0) rotor speeds that are their commands
    for i in range(4):
        out[12 + i] = k_motor * (omega_cmd[i] - x[12 + i]) if k_motor > 0.0 else 0.0


@jit
def on_ground(x, z_acc_free, c) -> bool:
    """Resting contact (see the module docstring): a ground, Z <= h, Zdot <= 0 and a free vertical
    acceleration that is not upwards."""
    return c[7] > 0.0 and x[2] <= c[8] and x[5] <= 0.0 and z_acc_free <= 0.0


@jit
def ground_contact(x, c) -> None:
    """After a step: a state below the ground plane or moving into it is put on it, at rest (restitution 0,
    sticking)."""
    if c[7] > 0.0 and x[2] <= c[8] and x[5] <= 0.0:
        x[2] = c[8]
        x[3:6] = 0.0
        x[9:12] = 0.0


@jit
def rk4_step(x, omega_cmd, d0, dm, d1, h_s, c, alloc, spin, out) -> None:
    """Classical RK4 over h with the (clipped) rotor commands held and d = d0, dm, d1 at t, t + h/2, t + h.

    Writes the new state to out (which may be x itself).  One scratch array for the stages, the
    element-wise sums written out in numpy's order of evaluation (so the same rounding)."""
    rk4_step_with(x, omega_cmd, d0, dm, d1, h_s, c, alloc, spin, np.empty((6, N_STATE)), out)


@jit
def rk4_step_with(x, omega_cmd, d0, dm, d1, h_s, c, alloc, spin, scratch, out) -> None:
    """``rk4_step`` in a scratch array (6, N_STATE) of the caller's (the compiled loop allocates it
    once per flight, not once per step)."""
    x0, xs, k1, k2, k3, k4 = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4], scratch[5]
    assign(x0, x)
    if not c[6] > 0.0:
        assign(x0[12:16], omega_cmd)  # no motor lag: the rotors follow their commands at once
    derivative(x0, omega_cmd, d0, c, alloc, spin, k1)
    for i in range(N_STATE):
        xs[i] = x0[i] + 0.5 * h_s * k1[i]
    derivative(xs, omega_cmd, dm, c, alloc, spin, k2)
    for i in range(N_STATE):
        xs[i] = x0[i] + 0.5 * h_s * k2[i]
    derivative(xs, omega_cmd, dm, c, alloc, spin, k3)
    for i in range(N_STATE):
        xs[i] = x0[i] + h_s * k3[i]
    derivative(xs, omega_cmd, d1, c, alloc, spin, k4)
    for i in range(N_STATE):
        out[i] = x0[i] + h_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    ground_contact(out, c)


@jit
def clip(omega_cmd, lo, hi, out) -> None:
    """Rotor commands held inside [lo, hi] (rad/s)."""
    for i in range(omega_cmd.size):
        out[i] = min(max(omega_cmd[i], lo), hi)


class QuadrotorModel:
    """Right-hand side of eq. (1) and an RK4 step (the kernels above, with this vehicle's constants)."""

    def __init__(self, vehicle: VehicleParams, ground: GroundSpec = GroundSpec()):
        self.v = vehicle
        self.ground = ground
        self.alloc = np.ascontiguousarray(allocation_matrix(vehicle), dtype=float)
        self.spin = np.array(spin_directions(vehicle), dtype=float)
        self.w_min, self.w_max = vehicle.omega_min_rad_s, vehicle.omega_max_rad_s  # read at every step
        v = vehicle
        self.motor_lag = v.motor_lag
        self.motor_rate = 1.0 / v.motor_time_constant_s
        # The order the kernels read them in.
        self.constants = np.array([v.mass_kg, v.gravity_m_s2, v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2,
                                   v.rotor_inertia_jt, self.motor_rate if v.motor_lag else 0.0,
                                   1.0 if ground.enabled else 0.0, ground.height_m])

    def hover_state(self, position_m=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0)) -> np.ndarray:
        """At rest with every rotor at hover speed."""
        s = np.zeros(N_STATE)
        s[0:3] = position_m
        s[6:9] = euler_rad
        s[12:16] = self.v.hover_omega_rad_s()
        return s

    def initial_state(self, position_m, euler_rad) -> np.ndarray:
        """At rest at a position: hovering (``hover_state``), or on the ground with the rotors at
        idle (omega_min, or stopped for reversible rotors) when the position is on or below it."""
        s = self.hover_state(position_m, euler_rad)
        if self.ground.enabled and s[2] <= self.ground.height_m:
            s[2] = self.ground.height_m
            s[12:16] = max(self.v.omega_min_rad_s, 0.0)
        return s

    def clip_command(self, omega_cmd_rad_s) -> list[float]:
        out = np.empty(4)
        clip(np.asarray(omega_cmd_rad_s, dtype=float), float(self.w_min), float(self.w_max), out)
        return out.tolist()

    def generalized_forces(self, w) -> tuple[float, float, float, float, float]:
        """Eq. (10) and (8): (U1, U2, U3, U4, Omega) from rotor speeds."""
        return generalized_forces(np.asarray(w, dtype=float), self.alloc, self.spin)

    def derivative(self, x, omega_cmd, d) -> list[float]:
        """dx/dt for state x (sequence of 16), rotor commands and disturbance accelerations d (6)."""
        out = np.empty(N_STATE)
        f64 = np.array  # writable float64 copies: one compiled signature
        derivative(f64(x, dtype=float), f64(omega_cmd, dtype=float), f64(d, dtype=float), self.constants,
                   self.alloc, self.spin, out)
        return out.tolist()

    def rk4_step(self, x: np.ndarray, omega_cmd, t_s: float, h_s: float, disturbance) -> np.ndarray:
        """Advance the state by h with the rotor commands held (zero-order hold) and d(t) from ``disturbance``."""
        cmd = np.array(self.clip_command(omega_cmd))
        d0, dm, d1 = (np.array(disturbance(t), dtype=float) for t in (t_s, t_s + 0.5 * h_s, t_s + h_s))
        out = np.empty(N_STATE)
        rk4_step(np.array(x, dtype=float), cmd, d0, dm, d1, float(h_s), self.constants, self.alloc, self.spin, out)
        return out
