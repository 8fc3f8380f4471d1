"""Hierarchical PD control with feed-forward and disturbance compensation (Section IV).

Position (high level, NWU world), eq. (22)-(32):
    mu    = p_dd_d + Kd (v_d - v) + Kp (p_d - p) - F_hat                      eq. (28)-(29)
    U1    = m sqrt(mu_X^2 + mu_Y^2 + (mu_Z + g)^2)                            eq. (30)
    phi_d = arcsin(m (s_psi mu_X - c_psi mu_Y) / U1)                         eq. (31), psi = psi*
    theta_d = arcsin(m (c_psi mu_X + s_psi mu_Y) / (U1 cos phi_d))           eq. (32)
  With psi* = 0 these are the printed -arcsin(mu_Y/U1) and arcsin(mu_X/(U1 cos phi_d)), with the
  mass that ERRATA.md restores.  mu_Z + g is bounded below so that U1 keeps its sign (ERRATA.md),
  and the arcsin arguments are bounded by sin(max_tilt).
Attitude (low level, body), eq. (42)-(45), with the -tau_hat that eq. (42) requires:
    U2 = Ixx (phi_dd_d + Kd e_phi_dot + Kp e_phi - tau_hat_phi)               eq. (43)
  and likewise U3, U4.  phi_d, theta_d and their first two derivatives come from a second-order
  command filter: without them the cascades are unstable with Table I gains (ERRATA.md).
  Euler-angle rates are measured through eq. (11): Gamma_dot = E(Theta) eta.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from .frames import wrap_pi
from .params import ControllerParams


def euler_rates(euler_rad: np.ndarray, omega_body_rad_s: np.ndarray) -> np.ndarray:
    """Eq. (11): Euler-angle rates (phi_dot, theta_dot, psi_dot) from body rates (p, q, r).

    (ERRATA.md: eq. (12) prints the relation the wrong way round.)"""
    phi, theta = euler_rad[0], euler_rad[1]
    p, q, r = omega_body_rad_s
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    return np.array([p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct])


class CommandFilter:
    """Critically damped second-order filter y'' = w^2 (u - y) - 2 zeta w y', per channel.

    Discretised exactly (zero-order hold on u) by scipy.signal.cont2discrete.  ``step`` returns
    the filtered command and its first and second derivatives.
    """

    def __init__(self, omega_rad_s: float, zeta: float, dt_s: float, channels: int):
        w = omega_rad_s
        A = np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]])
        B = np.array([[0.0], [w * w]])
        Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt_s, method="zoh")
        self.A, self.Ad, self.Bd = A, Ad, Bd[:, 0]
        self.B = B[:, 0]
        self.state = np.zeros((2, channels))
        self.initialised = False

    def step(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.initialised:
            self.state[0] = u
            self.initialised = True
        y, yd = self.state
        ydd = self.A[1, 0] * y + self.A[1, 1] * yd + self.B[1] * u
        out = (y.copy(), yd.copy(), ydd)
        self.state = self.Ad @ self.state + np.outer(self.Bd, u)
        return out


class PositionController:
    """Eq. (22)-(32): PD + feed-forward + AbDOB compensation -> thrust U1 and desired angles."""

    def __init__(self, params: ControllerParams, mass_kg: float, gravity_m_s2: float):
        g = params.gains
        self.kp = np.array(g.kp_position())
        self.kd = np.array(g.kd_position())
        self.params = params
        self.m = mass_kg
        self.g = gravity_m_s2
        self.sin_max_tilt = math.sin(params.max_tilt_rad)

    def update(self, pos_m, vel_m_s, pos_d_m, vel_d_m_s, acc_d_m_s2, f_hat_m_s2):
        """Returns (mu [m/s^2] after bounds, U1 [N], phi_d, theta_d [rad])."""
        mu = acc_d_m_s2 + self.kd * (vel_d_m_s - vel_m_s) + self.kp * (pos_d_m - pos_m) - f_hat_m_s2
        p = self.params
        mu[2] = min(max(mu[2] + self.g, p.mu_z_plus_g_min_m_s2), p.mu_z_plus_g_max_m_s2) - self.g
        u1 = self.m * math.sqrt(mu[0] ** 2 + mu[1] ** 2 + (mu[2] + self.g) ** 2)
        psi = p.yaw_setpoint_rad
        cp, sp = math.cos(psi), math.sin(psi)
        lim = self.sin_max_tilt
        a_phi = self.m * (sp * mu[0] - cp * mu[1]) / u1
        phi_d = math.asin(min(max(a_phi, -lim), lim))
        a_theta = self.m * (cp * mu[0] + sp * mu[1]) / (u1 * math.cos(phi_d))
        theta_d = math.asin(min(max(a_theta, -lim), lim))
        return mu, u1, phi_d, theta_d


class AttitudeController:
    """Eq. (42)-(45): PD + feed-forward of the desired-angle derivatives - VbDOB estimate."""

    def __init__(self, params: ControllerParams, inertia_kg_m2, dt_s: float):
        g = params.gains
        self.kp = np.array(g.kp_attitude())
        self.kd = np.array(g.kd_attitude())
        self.inertia = np.array(inertia_kg_m2)
        self.yaw_d = params.yaw_setpoint_rad
        self.command_filter = CommandFilter(params.command_filter_omega_rad_s, params.command_filter_zeta, dt_s, 2)

    def update(self, euler_rad, omega_body_rad_s, phi_d_raw, theta_d_raw, tau_hat_rad_s2):
        """Returns ((U2, U3, U4) [N m], filtered desired angles (phi_d, theta_d, psi_d))."""
        ang_d, rate_d, acc_d = self.command_filter.step(np.array([phi_d_raw, theta_d_raw]))
        euler_d = np.array([ang_d[0], ang_d[1], self.yaw_d])
        rates_d = np.array([rate_d[0], rate_d[1], 0.0])
        accs_d = np.array([acc_d[0], acc_d[1], 0.0])
        e = euler_d - euler_rad
        e[2] = wrap_pi(e[2])
        e_dot = rates_d - euler_rates(euler_rad, omega_body_rad_s)
        u = self.inertia * (accs_d + self.kd * e_dot + self.kp * e - tau_hat_rad_s2)
        return u, euler_d
