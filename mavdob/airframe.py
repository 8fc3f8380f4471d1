"""Rotor geometry and the allocation of eq. (9)-(10): rotor speeds squared -> (U1, U2, U3, U4).

Shared vocabulary: the simulator uses the forward map, the mixer its inverse.

Each rotor i sits at (x_i, y_i) in the FLU body frame and spins with s_i = +1 (counter-clockwise
seen from above) or -1.  Its thrust is b w_i^2 along +z; it gives the roll torque y_i b w_i^2, the
pitch torque -x_i b w_i^2 and the reaction (yaw) torque -s_i d w_i^2.

plus (the paper, eq. 10): rotor 1 front, 2 right, 3 back, 4 left; 1 and 3 counter-clockwise, which
gives U2 = l b (w4^2 - w2^2), U3 = l b (w3^2 - w1^2), U4 = d (-w1^2 + w2^2 - w3^2 + w4^2).
x (PX4 quad-X motor order): 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob.params import VehicleParams


def rotor_layout(frame: str, arm_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions (4x2, FLU, m) and spin directions (4,) of a frame."""
    l = arm_length_m
    if frame == "plus":
        pos = [(l, 0.0), (0.0, -l), (-l, 0.0), (0.0, l)]
        spin = [1.0, -1.0, 1.0, -1.0]
    elif frame == "x":
        a = l / math.sqrt(2.0)
        pos = [(a, -a), (-a, a), (a, a), (-a, -a)]
        spin = [1.0, 1.0, -1.0, -1.0]
    else:
        raise ValueError(f"unknown frame {frame!r} (allowed: 'plus', 'x')")
    return np.array(pos), np.array(spin)


def allocation_matrix(vehicle: VehicleParams) -> np.ndarray:
    """4x4 matrix A with (U1, U2, U3, U4) = A @ w^2, eq. (10) for the plus frame."""
    pos, spin = rotor_layout(vehicle.frame, vehicle.arm_length_m)
    b, d = vehicle.thrust_factor_b, vehicle.drag_factor_d
    return np.vstack([b * np.ones(4), b * pos[:, 1], -b * pos[:, 0], -d * spin])


def spin_directions(vehicle: VehicleParams) -> np.ndarray:
    """s_i, so that Omega = sum(s_i w_i) is the net rotor speed about body +z (eq. 7-8)."""
    return rotor_layout(vehicle.frame, vehicle.arm_length_m)[1]
