"""Signals exchanged between the vehicle (simulated or real) and the controller core.

Shared vocabulary: the simulator produces :class:`Measurement`, the controller core consumes it
and returns :class:`RotorCommand`; the supervisor reads
:class:`StateEstimate`.  Everything is in the paper's frames: world North-West-Up,
body Forward-Left-Up (``frames.py``); the MAVLink link converts to and from NED/FRD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Measurement:
    """One sensor sample, as the controller sees it.

    time_s: sample time (the simulation clock, or the link's ``time_usec`` / 1e6).
    specific_force_body_m_s2: accelerometer, FLU body, specific force (reads +g on z at rest).
    omega_body_rad_s: gyro, FLU body rates (p, q, r).
    euler_rad: (phi, theta, psi), ZYX angles of the FLU body in the NWU world.
    pos_world_m, vel_world_m_s: position and velocity in the NWU world.
    """

    time_s: float
    specific_force_body_m_s2: np.ndarray
    omega_body_rad_s: np.ndarray
    euler_rad: np.ndarray
    pos_world_m: np.ndarray
    vel_world_m_s: np.ndarray


@dataclass
class StateEstimate:
    """Where the vehicle is, as a state message (or an estimator) gives it: no IMU.

    euler_rad: (phi, theta, psi), ZYX angles of the FLU body in the NWU world.
    pos_world_m, vel_world_m_s: position and velocity in the NWU world.
    """

    euler_rad: np.ndarray
    pos_world_m: np.ndarray
    vel_world_m_s: np.ndarray


@dataclass
class RotorCommand:
    """The controller's answer: rotor speeds in the airframe's motor order, and what they achieve.

    omega_rad_s: rotor speed commands (rad/s), inside the vehicle's limits.
    u_achieved: (U1 [N], U2, U3, U4 [N m]) that these speeds give on the nominal vehicle, eq. (10).
    saturated: True when the mixer had to give up part of the demanded (U1..U4).
    """

    omega_rad_s: np.ndarray
    u_achieved: np.ndarray
    saturated: bool = False


def interpolate(a: Measurement, b: Measurement, s: float) -> Measurement:
    """The measurement a fraction s in [0, 1] of the way from a to b (yaw taken the short way round)."""
    de = np.asarray(b.euler_rad, dtype=float) - a.euler_rad
    de[2] = (de[2] + np.pi) % (2.0 * np.pi) - np.pi

    def lerp(x, y):
        return np.asarray(x, dtype=float) + s * (np.asarray(y, dtype=float) - x)

    return Measurement(
        time_s=a.time_s + s * (b.time_s - a.time_s),
        specific_force_body_m_s2=lerp(a.specific_force_body_m_s2, b.specific_force_body_m_s2),
        omega_body_rad_s=lerp(a.omega_body_rad_s, b.omega_body_rad_s),
        euler_rad=np.asarray(a.euler_rad, dtype=float) + s * de,
        pos_world_m=lerp(a.pos_world_m, b.pos_world_m),
        vel_world_m_s=lerp(a.vel_world_m_s, b.vel_world_m_s),
    )


def omega_to_unit_command(omega_rad_s, omega_max_rad_s: float) -> np.ndarray:
    """Rotor speed -> normalised command in [0, 1] for HIL_ACTUATOR_CONTROLS: c = omega / omega_max."""
    return np.clip(np.asarray(omega_rad_s, dtype=float) / omega_max_rad_s, 0.0, 1.0)


def unit_command_to_omega(command, omega_max_rad_s: float) -> np.ndarray:
    """Normalised command in [0, 1] -> rotor speed (rad/s): the inverse of ``omega_to_unit_command``."""
    return np.clip(np.asarray(command, dtype=float), 0.0, 1.0) * omega_max_rad_s
