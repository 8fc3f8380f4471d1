"""Sensors: what the observers need, measured from the simulated state, never copied from it.

- accelerometer: specific force in the FLU body, f = R^T (a - g_vec) with g_vec = (0, 0, -g),
  so a vehicle at rest reads +g on body z (FRD: -g); white noise plus a constant bias;
- gyro: body rates (p, q, r) plus white noise and bias;
- attitude: ZYX Euler angles plus white noise (what an attitude estimator would deliver);
- position and velocity (NWU) plus white noise.
Every draw comes from the numpy Generator passed in.
Also the extra fields of HIL_SENSOR: magnetometer (gauss), barometer (hPa), temperature.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import jit
from mavdob.config import NoiseSpec
from mavdob.frames import euler_nwu_to_ned_of, flip_yz, rotation_zyx_of
from mavdob.params import (
    EARTH_FIELD_NED_GAUSS,
    ISA_LAPSE_RATE_K_M,
    ISA_SEA_LEVEL_PRESSURE_HPA,
    ISA_SEA_LEVEL_TEMPERATURE_K,
)
from mavdob.signals import Measurement


@jit
def sense(state, accel_world_m_s2, normals, std, accel_bias, gyro_bias, g, out) -> None:
    """The 15 measured values (specific force, body rates, Euler angles, position, velocity) of the
    state (see model.py) moving with acceleration a (NWU), with white noise std * normals and biases."""
    r = rotation_zyx_of(state[6], state[7], state[8])  # R[i, j] = r[3 i + j], no array
    a0, a1, a2 = accel_world_m_s2[0], accel_world_m_s2[1], accel_world_m_s2[2] + g
    for i in range(3):
        # f = R^T (a - g_vec), g_vec = (0, 0, -g); summed as matvec(R.T, a) sums (the same rounding)
        f = 0.0 + r[i] * a0
        f += r[3 + i] * a1
        f += r[6 + i] * a2
        out[i] = f + accel_bias[i] + normals[i] * std[i]
        out[3 + i] = state[9 + i] + gyro_bias[i] + normals[3 + i] * std[3 + i]
        out[6 + i] = state[6 + i] + normals[6 + i] * std[6 + i]
        out[9 + i] = state[i] + normals[9 + i] * std[9 + i]
        out[12 + i] = state[3 + i] + normals[12 + i] * std[12 + i]


class SensorModel:
    def __init__(self, noise: NoiseSpec, gravity_m_s2: float, rng: np.random.Generator):
        self.noise = noise
        self.g = float(gravity_m_s2)
        self.rng = rng
        self.accel_bias = np.array(noise.accel_bias_m_s2, dtype=float)
        self.gyro_bias = np.array(noise.gyro_bias_rad_s, dtype=float)
        # One draw of 15 normals per sample keeps the random stream's layout fixed.
        self.std = np.repeat(
            [noise.accel_std_m_s2, noise.gyro_std_rad_s, noise.attitude_std_rad, noise.position_std_m, noise.velocity_std_m_s],
            3,
        ).astype(float)

    def measure(self, t_s: float, state: np.ndarray, accel_world_m_s2: np.ndarray) -> Measurement:
        """Measurement at time t of the state (see model.py) moving with acceleration a (NWU)."""
        v = np.empty(15)
        sense(np.asarray(state, dtype=float), np.asarray(accel_world_m_s2, dtype=float), self.rng.standard_normal(15),
              self.std, self.accel_bias, self.gyro_bias, self.g, v)
        return measurement(t_s, v)


def measurement(t_s: float, values: np.ndarray) -> Measurement:
    """The Measurement of ``sense``'s 15 values (its fields are views of them)."""
    return Measurement(
        time_s=t_s,
        specific_force_body_m_s2=values[0:3],
        omega_body_rad_s=values[3:6],
        euler_rad=values[6:9],
        pos_world_m=values[9:12],
        vel_world_m_s=values[12:15],
    )


ISA_GAS_CONSTANT_J_KG_K = 287.05  # J/(kg K), dry air (ISA)
N_EXTRAS = 7  # hil_sensor_extras' values


@jit
def magnetometer_frd_of(phi_ned: float, theta_ned: float, psi_ned: float) -> tuple:
    """Earth's field (EARTH_FIELD_NED_GAUSS) seen in the FRD body of a vehicle with NED Euler
    angles: R^T b (gauss), R = rotation_zyx (FRD -> NED, the same ZYX convention), as three floats."""
    r = rotation_zyx_of(phi_ned, theta_ned, psi_ned)
    bn, be, bd = EARTH_FIELD_NED_GAUSS
    return (r[0] * bn + r[3] * be + r[6] * bd, r[1] * bn + r[4] * be + r[7] * bd, r[2] * bn + r[5] * be + r[8] * bd)


@jit
def hil_sensor_extras(state, home_alt_m: float, out) -> None:
    """HIL_SENSOR's noise-free fields of the true state (NWU/FLU: position m, velocity m/s, Euler
    angles rad at state[0:3], [3:6], [6:9]), written to out (N_EXTRAS): the magnetometer in the FRD
    body [0:3] (gauss), absolute pressure [3] (hPa, ISA at home_alt_m + z), differential pressure [4]
    (hPa, the dynamic pressure of the forward body velocity in still air), pressure altitude [5] (m)
    and temperature [6] (degC).  One call: the simulator sends them with every sample."""
    altitude = home_alt_m + state[2]  # NWU z is up
    p_hpa = isa_pressure_hpa(altitude)
    t_c = isa_temperature_c(altitude)
    rho = p_hpa * 100.0 / (ISA_GAS_CONSTANT_J_KG_K * (t_c + 273.15))
    phi, theta, psi = state[6], state[7], state[8]
    # body x velocity in still air: (R^T v)[0] = R[:, 0] . v, R[:, 0] = (cos psi cos theta,
    # sin psi cos theta, -sin theta) as frames.rotation_zyx has it
    ct = math.cos(theta)
    u_forward = math.cos(psi) * ct * state[3] + math.sin(psi) * ct * state[4] - math.sin(theta) * state[5]
    phi_ned, theta_ned, psi_ned = euler_nwu_to_ned_of(phi, theta, psi)
    out[0], out[1], out[2] = magnetometer_frd_of(phi_ned, theta_ned, psi_ned)
    out[3] = p_hpa
    out[4] = 0.5 * rho * u_forward * u_forward / 100.0
    out[5] = pressure_altitude_m(p_hpa)
    out[6] = t_c


@jit
def isa_pressure_hpa(altitude_m: float) -> float:
    """International Standard Atmosphere pressure (hPa) at a geometric altitude (troposphere)."""
    t = ISA_SEA_LEVEL_TEMPERATURE_K - ISA_LAPSE_RATE_K_M * altitude_m
    return ISA_SEA_LEVEL_PRESSURE_HPA * (t / ISA_SEA_LEVEL_TEMPERATURE_K) ** 5.25588


@jit
def isa_temperature_c(altitude_m: float) -> float:
    return ISA_SEA_LEVEL_TEMPERATURE_K - ISA_LAPSE_RATE_K_M * altitude_m - 273.15


@jit
def pressure_altitude_m(pressure_hpa: float) -> float:
    """Inverse of ``isa_pressure_hpa``."""
    return ISA_SEA_LEVEL_TEMPERATURE_K / ISA_LAPSE_RATE_K_M * (
        1.0 - (pressure_hpa / ISA_SEA_LEVEL_PRESSURE_HPA) ** (1.0 / 5.25588)
    )


__all__ = ["SensorModel", "hil_sensor_extras", "isa_pressure_hpa", "isa_temperature_c", "pressure_altitude_m", "flip_yz", "math"]
