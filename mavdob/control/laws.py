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
  and likewise U3, U4.  phi_d, theta_d and their first two derivatives come from a third-order
  command filter (strictly proper in phi_d'', so that noise in mu does not reach the torques with
  gain w^2): without them the cascades are unstable with Table I gains (ERRATA.md).  The filter
  starts at the vehicle's attitude.  When the tilt bound holds, U1 keeps the vertical thrust.
  Euler-angle rates are measured through eq. (11): Gamma_dot = E(Theta) eta.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import jit
from mavdob.control import design_cache
from mavdob.frames import wrap_pi
from mavdob.params import ControllerParams


@jit
def euler_rates(euler_rad: np.ndarray, omega_body_rad_s: np.ndarray) -> np.ndarray:
    """Eq. (11): Euler-angle rates (phi_dot, theta_dot, psi_dot) from body rates (p, q, r).

    (ERRATA.md: eq. (12) prints the relation the wrong way round.)"""
    return np.array(euler_rates_of(euler_rad[0], euler_rad[1], omega_body_rad_s[0], omega_body_rad_s[1],
                                   omega_body_rad_s[2]))


@jit
def euler_rates_of(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """``euler_rates`` as a tuple of floats (no array: the attitude law calls it every sample)."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    return p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct


@jit
def command_filter_step(u, y0, coeffs, state, initialise, out) -> None:
    """One sample of the command filter per channel j of u (see CommandFilter).

    coeffs: (Ad row-major (9), Bd (3)).  state (3, channels): y, y', y'', advanced in place; when
    ``initialise`` it is set first to (y0, 0, 0), the attitude the vehicle has, so that a command
    far from it is approached through the filter instead of being the first desired angle.
    out (3, channels): y, y', y'' before the update (y'' is a state: no feed-through of u)."""
    for j in range(u.size):
        if initialise:
            state[0, j], state[1, j], state[2, j] = y0[j], 0.0, 0.0
        y, yd, ydd = state[0, j], state[1, j], state[2, j]
        out[0, j], out[1, j], out[2, j] = y, yd, ydd
        state[0, j] = coeffs[0] * y + coeffs[1] * yd + coeffs[2] * ydd + coeffs[9] * u[j]
        state[1, j] = coeffs[3] * y + coeffs[4] * yd + coeffs[5] * ydd + coeffs[10] * u[j]
        state[2, j] = coeffs[6] * y + coeffs[7] * yd + coeffs[8] * ydd + coeffs[11] * u[j]


class CommandFilter:
    """Desired angles -> (y, y', y''), Y/U = w^2 p / ((s^2 + 2 zeta w s + w^2)(s + p)), per channel.

    A second-order filter y'' = w^2 (u - y) - 2 zeta w y' has a direct path u -> y'' of gain w^2,
    which carried the position and velocity noise in phi_d, theta_d into the torques with that
    gain (issue 7: U2 noise 1.47 N m std at w = 40 rad/s in the paper scenario).  The third pole p
    (a prefilter p/(s + p) on the raw command) makes y'' strictly proper: it rolls off as
    w^2 p / s above p, and y, y', y'' stay consistent derivatives of one signal.  The pole adds lag
    to the desired angle, which the x-theta and y-phi cascades feel: at p = w (a triple pole) the
    realistic scenario's proposed DOB diverged.  p = ``pole_ratio`` w = 4 w (params) is our choice:
    at 2 w a fresh core started mid-flight on that vehicle (a restarted controller process)
    diverged at 2 of 25 start times, at 4 w at none; the noise passed grows with p (realistic,
    proposed DOB: the mixer cuts the demand on 0.8 % of steps at 2 w, 1.15 % at 4 w, 5.4 % with
    the second-order filter).  Discretised exactly (zero-order hold on u)
    by scipy.signal.cont2discrete (kept on disk: control/design_cache.py); ``state`` is updated in place.
    """

    def __init__(self, omega_rad_s: float, zeta: float, dt_s: float, channels: int, pole_ratio: float = 4.0):
        w, p = omega_rad_s, pole_ratio * omega_rad_s
        # (s^2 + 2 zeta w s + w^2)(s + p) = s^3 + a2 s^2 + a1 s + w^2 p
        a2, a1 = 2.0 * zeta * w + p, w * w + 2.0 * zeta * w * p
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-w * w * p, -a1, -a2]])
        B = np.array([[0.0], [0.0], [w * w * p]])
        Ad, Bd, *_ = design_cache.cont2discrete((A, B, np.eye(3), np.zeros((3, 1))), dt_s, method="zoh")
        self.A, self.Ad, self.Bd = A, Ad, Bd[:, 0]
        self.coeffs = np.array([*Ad.ravel(), *self.Bd])
        self.state = np.zeros((3, channels))
        self.initialised = False

    def step(self, u: np.ndarray, y0=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One sample; ``y0`` (default u): where the filter starts, read at the first call only."""
        u = np.asarray(u, dtype=float)
        out = np.empty((3, self.state.shape[1]))
        command_filter_step(u, u if y0 is None else np.asarray(y0, dtype=float), self.coeffs, self.state,
                            not self.initialised, out)
        self.initialised = True
        return out[0], out[1], out[2]


@jit
def position_law(pos_m, vel_m_s, pos_d_m, vel_d_m_s, acc_d_m_s2, f_hat_m_s2, c, mu) -> tuple[float, float, float]:
    """Eq. (28)-(32) with the bounds of the module docstring; returns (U1 [N], phi_d, theta_d [rad]).

    Writes to mu [m/s^2] the acceleration that (U1, phi_d, theta_d, psi*) give by eq. (21): mu of
    eq. (28)-(29) after the bounds, so what the observer is told was applied.  When the tilt bound
    holds an angle, U1 is recomputed to keep the vertical component m (mu_Z + g) (altitude before
    horizontal acceleration, as PX4's tilt limit does); U1 = m |mu| would climb with the unused
    horizontal demand.  c: PositionController.constants."""
    m, g, mu_zg_min, mu_zg_max, lim, psi = c[6], c[7], c[8], c[9], c[10], c[11]
    for i in range(3):  # kp = c[0:3], kd = c[3:6]; numpy's order of evaluation, without temporaries
        mu[i] = acc_d_m_s2[i] + c[3 + i] * (vel_d_m_s[i] - vel_m_s[i]) + c[i] * (pos_d_m[i] - pos_m[i]) - f_hat_m_s2[i]
    mu_zg = min(max(mu[2] + g, mu_zg_min), mu_zg_max)
    mu[2] = mu_zg - g
    u1 = m * math.sqrt(mu[0] ** 2 + mu[1] ** 2 + mu_zg**2)
    cp, sp = math.cos(psi), math.sin(psi)
    a_phi = m * (sp * mu[0] - cp * mu[1]) / u1
    phi_d = math.asin(min(max(a_phi, -lim), lim))
    a_theta = m * (cp * mu[0] + sp * mu[1]) / (u1 * math.cos(phi_d))
    theta_d = math.asin(min(max(a_theta, -lim), lim))
    if abs(a_phi) > lim or abs(a_theta) > lim:
        sf, cf, st, ct = math.sin(phi_d), math.cos(phi_d), math.sin(theta_d), math.cos(theta_d)
        u1 = m * mu_zg / (cf * ct)
        a = u1 / m
        mu[0] = (sp * sf + cp * st * cf) * a  # eq. (21) with the angles the bound left
        mu[1] = (-cp * sf + sp * st * cf) * a
    return u1, phi_d, theta_d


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
        # The order position_law reads them in.
        self.constants = np.array([*self.kp, *self.kd, mass_kg, gravity_m_s2, params.mu_z_plus_g_min_m_s2,
                                   params.mu_z_plus_g_max_m_s2, self.sin_max_tilt, params.yaw_setpoint_rad,
                                   1.0 if params.abdob_input == "attitude" else 0.0])

    def update(self, pos_m, vel_m_s, pos_d_m, vel_d_m_s, acc_d_m_s2, f_hat_m_s2):
        """Returns (mu [m/s^2] after bounds, U1 [N], phi_d, theta_d [rad])."""
        mu = np.empty(3)
        args = (np.asarray(a, dtype=float) for a in (pos_m, vel_m_s, pos_d_m, vel_d_m_s, acc_d_m_s2, f_hat_m_s2))
        u1, phi_d, theta_d = position_law(*args, self.constants, mu)
        return mu, u1, phi_d, theta_d


@jit
def attitude_law(euler_rad, omega_body_rad_s, desired, tau_hat_rad_s2, c, euler_d, u) -> None:
    """Eq. (42)-(45): U = I (Theta_d'' + Kd e' + Kp e - tau_hat), e = Theta_d - Theta (yaw wrapped).

    desired (3, 2): command-filtered (phi_d, theta_d), their rates and accelerations; psi_d = c[9]
    is held, so its rate and acceleration are 0.  c: AttitudeController.constants.  Writes the
    desired angles to euler_d and (U2, U3, U4) [N m] to u."""
    kp, kd, inertia, psi_d = c[0:3], c[3:6], c[6:9], c[9]
    euler_d[0], euler_d[1], euler_d[2] = desired[0, 0], desired[0, 1], psi_d
    rates = euler_rates_of(euler_rad[0], euler_rad[1], omega_body_rad_s[0], omega_body_rad_s[1], omega_body_rad_s[2])
    for i in range(3):  # per axis, in numpy's order of evaluation, without temporaries
        rate_d, acc_d = (desired[1, i], desired[2, i]) if i < 2 else (0.0, 0.0)
        e = euler_d[i] - euler_rad[i]
        if i == 2:
            e = wrap_pi(e)
        e_dot = rate_d - rates[i]
        u[i] = inertia[i] * (acc_d + kd[i] * e_dot + kp[i] * e - tau_hat_rad_s2[i])


class AttitudeController:
    """Eq. (42)-(45): PD + feed-forward of the desired-angle derivatives - VbDOB estimate."""

    def __init__(self, params: ControllerParams, inertia_kg_m2, dt_s: float):
        g = params.gains
        self.kp = np.array(g.kp_attitude())
        self.kd = np.array(g.kd_attitude())
        self.inertia = np.array(inertia_kg_m2)
        self.yaw_d = params.yaw_setpoint_rad
        self.command_filter = CommandFilter(params.command_filter_omega_rad_s, params.command_filter_zeta, dt_s, 2,
                                            params.command_filter_pole_ratio)
        # The order attitude_law reads them in.
        self.constants = np.array([*self.kp, *self.kd, *self.inertia, self.yaw_d], dtype=float)

    def update(self, euler_rad, omega_body_rad_s, phi_d_raw, theta_d_raw, tau_hat_rad_s2):
        """Returns ((U2, U3, U4) [N m], filtered desired angles (phi_d, theta_d, psi_d))."""
        desired = np.array(self.command_filter.step(np.array([phi_d_raw, theta_d_raw]), euler_rad[0:2]))
        u, euler_d = np.empty(3), np.empty(3)
        attitude_law(np.asarray(euler_rad, dtype=float), np.asarray(omega_body_rad_s, dtype=float), desired,
                     np.asarray(tau_hat_rad_s2, dtype=float), self.constants, euler_d, u)
        return u, euler_d
