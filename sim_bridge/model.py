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
"""

from __future__ import annotations

import math

import numpy as np

from mavdob.airframe import allocation_matrix, spin_directions
from mavdob.params import VehicleParams

N_STATE = 16


class QuadrotorModel:
    """Right-hand side of eq. (1) and an RK4 step."""

    def __init__(self, vehicle: VehicleParams):
        self.v = vehicle
        A = allocation_matrix(vehicle)
        self.rows = [tuple(float(c) for c in A[i]) for i in range(4)]
        self.spin = tuple(float(s) for s in spin_directions(vehicle))
        self.w_min, self.w_max = vehicle.omega_min_rad_s, vehicle.omega_max_rad_s
        v = vehicle
        self.inertial = (v.mass_kg, v.gravity_m_s2, v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2, v.rotor_inertia_jt)
        self.coriolis = ((v.iyy_kg_m2 - v.izz_kg_m2) / v.ixx_kg_m2, (v.izz_kg_m2 - v.ixx_kg_m2) / v.iyy_kg_m2,
                         (v.ixx_kg_m2 - v.iyy_kg_m2) / v.izz_kg_m2)
        self.motor_lag = v.motor_lag
        self.motor_rate = 1.0 / v.motor_time_constant_s

    def hover_state(self, position_m=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0)) -> np.ndarray:
        """At rest with every rotor at hover speed."""
        s = np.zeros(N_STATE)
        s[0:3] = position_m
        s[6:9] = euler_rad
        s[12:16] = self.v.hover_omega_rad_s()
        return s

    def clip_command(self, omega_cmd_rad_s) -> list[float]:
        lo, hi = self.w_min, self.w_max
        return [min(max(float(w), lo), hi) for w in omega_cmd_rad_s]

    def generalized_forces(self, w) -> tuple[float, float, float, float, float]:
        """Eq. (10) and (8): (U1, U2, U3, U4, Omega) from rotor speeds."""
        w2 = [wi * abs(wi) for wi in w]  # signed: a reversible rotor pushes both ways
        r1, r2, r3, r4 = self.rows
        U1 = r1[0] * w2[0] + r1[1] * w2[1] + r1[2] * w2[2] + r1[3] * w2[3]
        U2 = r2[0] * w2[0] + r2[1] * w2[1] + r2[2] * w2[2] + r2[3] * w2[3]
        U3 = r3[0] * w2[0] + r3[1] * w2[1] + r3[2] * w2[2] + r3[3] * w2[3]
        U4 = r4[0] * w2[0] + r4[1] * w2[1] + r4[2] * w2[2] + r4[3] * w2[3]
        s = self.spin
        Om = s[0] * w[0] + s[1] * w[1] + s[2] * w[2] + s[3] * w[3]
        return U1, U2, U3, U4, Om

    def derivative(self, x, omega_cmd, d) -> list[float]:
        """dx/dt for state x (sequence of 16), rotor commands and disturbance accelerations d (6)."""
        return self._rhs(x, self.generalized_forces(x[12:16]), omega_cmd, d)

    def _rhs(self, x, forces, omega_cmd, d) -> list[float]:
        """dx/dt with the generalized forces (U1, U2, U3, U4, Omega) of the rotors already known."""
        m, g, Ixx, Iyy, Izz, JT = self.inertial
        kp, kq, kr = self.coriolis
        phi, theta, psi, p, q, r = x[6], x[7], x[8], x[9], x[10], x[11]
        U1, U2, U3, U4, Om = forces
        sf, cf = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        sp, cp = math.sin(psi), math.cos(psi)
        a = U1 / m
        # Eq. (21)
        xdd = (sp * sf + cp * st * cf) * a + d[0]
        ydd = (-cp * sf + sp * st * cf) * a + d[1]
        zdd = -g + ct * cf * a + d[2]
        # Eq. (38)-(40) with the gyroscopic term of eq. (7); kp = (Iyy - Izz)/Ixx etc.
        pd = kp * q * r - JT * q * Om / Ixx + U2 / Ixx + d[3]
        qd = kq * p * r + JT * p * Om / Iyy + U3 / Iyy + d[4]
        rd = kr * p * q + U4 / Izz + d[5]
        # Eq. (11)
        tt = st / ct
        phid = p + sf * tt * q + cf * tt * r
        thetad = cf * q - sf * r
        psid = (sf * q + cf * r) / ct
        if self.motor_lag:
            k = self.motor_rate
            w = x[12:16]
            wd = [k * (c - wi) for c, wi in zip(omega_cmd, w)]
        else:
            wd = [0.0, 0.0, 0.0, 0.0]
        return [x[3], x[4], x[5], xdd, ydd, zdd, phid, thetad, psid, pd, qd, rd, *wd]

    def rk4_step(self, x: np.ndarray, omega_cmd, t_s: float, h_s: float, disturbance) -> np.ndarray:
        """Advance the state by h with the rotor commands held (zero-order hold) and d(t) from ``disturbance``."""
        cmd = self.clip_command(omega_cmd)
        x0 = x.tolist()
        d0, dm, d1 = disturbance(t_s), disturbance(t_s + 0.5 * h_s), disturbance(t_s + h_s)
        if self.motor_lag:
            rhs = self.derivative
        else:
            # Rotor speeds follow their commands at once: the forces are the same in all four stages.
            x0[12:16] = cmd
            forces = self.generalized_forces(cmd)

            def rhs(x, c, d):
                return self._rhs(x, forces, c, d)

        k1 = rhs(x0, cmd, d0)
        x1 = [a + 0.5 * h_s * b for a, b in zip(x0, k1)]
        k2 = rhs(x1, cmd, dm)
        x2 = [a + 0.5 * h_s * b for a, b in zip(x0, k2)]
        k3 = rhs(x2, cmd, dm)
        x3 = [a + h_s * b for a, b in zip(x0, k3)]
        k4 = rhs(x3, cmd, d1)
        h6 = h_s / 6.0
        return np.array([a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x0, k1, k2, k3, k4)])
