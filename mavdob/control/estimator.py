"""The ``estimate`` state source: attitude, position and velocity from raw sensors alone, as PX4
builds them from HIL_SENSOR and HIL_GPS.  Pure computation, paper frames (FLU body, NWU world).

Attitude: the explicit complementary filter of Mahony, Hamel and Pflimlin, "Nonlinear
complementary filters on the special orthogonal group", IEEE TAC 53(5), 2008, eq. (32) with
quaternions (their Sec. V): the correction w_mes = sum_i k_i v_i x v_hat_i pulls the estimate
towards the measured direction of gravity (accelerometer) and the heading of the Earth's field
(magnetometer), and integrates into a gyro bias estimate, b_hat' = -k_I w_mes.  The magnetometer
enters as a heading error about the world's vertical only (PX4's attitude_estimator_q does the
same), so neither the field's inclination nor its errors can tilt the estimate.
Start-up: for the first ``init_s`` seconds the gain ramps down from ``k_init`` to k_P and the bias
is not integrated, as x-io's Fusion AHRS (imufusion) does (its initialisation: gain 10, 3 s), so a
wrong initial attitude is corrected in about a second without driving the bias estimate away.
Written here rather than taken from ``ahrs`` or ``imufusion``: it is 30 lines, it must run once per
control period beside the core, and neither library is a dependency today.

Position and velocity: a linear Kalman filter (Simon, "Optimal State Estimation", 2006, ch. 5)
with state (p, v) in the world, driven by the accelerometer rotated into the world by the
attitude estimate (a = R f + (0, 0, -g)), corrected by GPS position and velocity when a fix
arrives and by the barometric height at every sample.  The discrete model is scipy's zero-order
hold of p'' = a; the process noise is continuous white acceleration noise of spectral density
q = ``accel_process_std_m_s2``^2 (Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to
Tracking and Navigation", 2001, Sec. 6.2.2: Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]).  It stands for
what the rotated accelerometer misses, mostly the attitude error times g, so it is far above the
accelerometer's own noise (PX4's EKF2 uses 0.35 m/s^2 for EKF2_ACC_NOISE).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from mavdob.frames import rotation_zyx


@dataclass(frozen=True)
class EstimatorParams:
    """Gains and noise levels.  Mahony et al. use k_P of about 1 rad/s and k_I of k_P / 10 for a
    hovering vehicle (their Sec. VI); ours are twice that (tests/test_estimator.py); the
    measurement noise levels are the scenario's sensors'."""

    k_p_rad_s: float = 2.0
    k_i_rad_s2: float = 0.2
    k_init_rad_s: float = 10.0
    init_s: float = 3.0
    k_mag: float = 1.0  # weight of the heading error (rad) against the accelerometer's direction (1)
    accel_process_std_m_s2: float = 0.5
    gps_position_std_m: float = 0.01
    gps_velocity_std_m_s: float = 0.02
    baro_std_m: float = 0.1


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _rotation(q: np.ndarray) -> np.ndarray:
    """Body -> world rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def euler_from_rotation(R: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (phi, theta, psi) of R = Rz(psi) Ry(theta) Rx(phi) (frames.rotation_zyx)."""
    return np.array([math.atan2(R[2, 1], R[2, 2]), -math.asin(max(-1.0, min(1.0, R[2, 0]))), math.atan2(R[1, 0], R[0, 0])])


class MahonyAttitude:
    """Attitude and gyro bias from gyro (rad/s), accelerometer (specific force) and magnetometer, FLU."""

    def __init__(self, params: EstimatorParams, euler0_rad=(0.0, 0.0, 0.0)):
        self.p = params
        R0 = rotation_zyx(*euler0_rad)
        # quaternion of R0 (Shepperd's method is not needed here: R0 is a proper rotation near any attitude)
        w = math.sqrt(max(1e-12, 1.0 + R0[0, 0] + R0[1, 1] + R0[2, 2])) / 2.0
        self.q = np.array([w, (R0[2, 1] - R0[1, 2]) / (4 * w), (R0[0, 2] - R0[2, 0]) / (4 * w), (R0[1, 0] - R0[0, 1]) / (4 * w)])
        self.q /= np.linalg.norm(self.q)
        self.bias_rad_s = np.zeros(3)
        self.t_s = 0.0

    @property
    def rotation(self) -> np.ndarray:
        return _rotation(self.q)

    @property
    def euler_rad(self) -> np.ndarray:
        return euler_from_rotation(self.rotation)

    def update(self, gyro_rad_s, specific_force_m_s2, mag_body, dt_s: float) -> None:
        """One sample (eq. (32) of Mahony et al.): measured directions against the estimated ones."""
        R = self.rotation
        w_mes = np.zeros(3)
        f = np.asarray(specific_force_m_s2, dtype=float)
        if np.linalg.norm(f) > 0:
            # gravity: at rest the specific force points up, world (0, 0, 1)
            w_mes += np.cross(f / np.linalg.norm(f), R.T @ np.array([0.0, 0.0, 1.0]))
        m = np.asarray(mag_body, dtype=float)
        if np.linalg.norm(m) > 0:
            # heading only: the field's bearing in the estimated world frame, about world z (as
            # PX4's attitude_estimator_q: mag_err = atan2(h_y, h_x), corr += R^T (0, 0, -mag_err))
            h = R @ m
            w_mes += self.p.k_mag * (R.T @ np.array([0.0, 0.0, -math.atan2(h[1], h[0])]))
        p = self.p
        ramp = max(0.0, 1.0 - self.t_s / p.init_s) if p.init_s > 0 else 0.0
        k = p.k_p_rad_s + (p.k_init_rad_s - p.k_p_rad_s) * ramp
        if ramp == 0.0:
            self.bias_rad_s -= p.k_i_rad_s2 * w_mes * dt_s
        self.t_s += dt_s
        omega = np.asarray(gyro_rad_s, dtype=float) - self.bias_rad_s + k * w_mes
        angle = np.linalg.norm(omega) * dt_s
        if angle > 0:
            axis = omega / np.linalg.norm(omega)
            self.q = _quat_mul(self.q, np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis]))
            self.q /= np.linalg.norm(self.q)


class PositionFilter:
    """Kalman filter of (p, v) in the world: accelerometer in, GPS and barometer corrections."""

    def __init__(self, params: EstimatorParams, dt_s: float, pos0_m=(0.0, 0.0, 0.0), gravity_m_s2: float = 9.8):
        self.p, self.g = params, gravity_m_s2
        A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])
        B = np.vstack([np.zeros((3, 3)), np.eye(3)])
        self.F, self.B, *_ = signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 3))), dt_s, method="zoh")
        q, h = params.accel_process_std_m_s2**2, dt_s
        self.Q = q * np.kron(np.array([[h**3 / 3.0, h**2 / 2.0], [h**2 / 2.0, h]]), np.eye(3))
        self.x = np.concatenate([np.asarray(pos0_m, dtype=float), np.zeros(3)])
        self.P = np.diag([1.0] * 3 + [1.0] * 3)

    @property
    def pos_m(self) -> np.ndarray:
        return self.x[0:3]

    @property
    def vel_m_s(self) -> np.ndarray:
        return self.x[3:6]

    def predict(self, R_body_to_world: np.ndarray, specific_force_m_s2) -> None:
        a = R_body_to_world @ np.asarray(specific_force_m_s2, dtype=float)
        a[2] -= self.g
        self.x = self.F @ self.x + self.B @ a
        self.P = self.F @ self.P @ self.F.T + self.Q

    def _correct(self, H: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        S = H @ self.P @ H.T + np.diag(r)
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P

    def gps(self, pos_m, vel_m_s) -> None:
        """A fix: position and velocity in the world (NWU, m and m/s)."""
        p = self.p
        self._correct(np.eye(6), np.concatenate([pos_m, vel_m_s]),
                      np.array([p.gps_position_std_m**2] * 3 + [p.gps_velocity_std_m_s**2] * 3))

    def baro(self, height_m: float) -> None:
        """Barometric height above the same origin as the GPS's up coordinate (m)."""
        H = np.zeros((1, 6))
        H[0, 2] = 1.0
        self._correct(H, np.array([height_m]), np.array([self.p.baro_std_m**2]))


class StateEstimator:
    """Both filters, sample by sample: the state a core can fly from (paper frames)."""

    def __init__(self, params: EstimatorParams, dt_s: float, gravity_m_s2: float = 9.8,
                 euler0_rad=(0.0, 0.0, 0.0), pos0_m=(0.0, 0.0, 0.0)):
        self.dt_s = dt_s
        self.attitude = MahonyAttitude(params, euler0_rad)
        self.position = PositionFilter(params, dt_s, pos0_m, gravity_m_s2)

    def update(self, gyro_rad_s, specific_force_m_s2, mag_body, baro_height_m: float | None = None,
               gps: tuple | None = None) -> None:
        """One sample of HIL_SENSOR (FLU gyro, specific force, field; height), and a HIL_GPS fix
        (position, velocity NWU) when one arrived."""
        self.attitude.update(gyro_rad_s, specific_force_m_s2, mag_body, self.dt_s)
        self.position.predict(self.attitude.rotation, specific_force_m_s2)
        if baro_height_m is not None:
            self.position.baro(baro_height_m)
        if gps is not None:
            self.position.gps(*gps)

    def gyro_corrected(self, gyro_rad_s) -> np.ndarray:
        return np.asarray(gyro_rad_s, dtype=float) - self.attitude.bias_rad_s
