"""Mixer: the inverse of eq. (10), with rotor-speed saturation and a documented priority.

w^2 = A^-1 (U1, U2, U3, U4), A from ``airframe.allocation_matrix``.  When some rotor would leave
[w_min^2, w_max^2], the demand is served in this order of priority (as PX4's multicopter mixer
does, and for the reason ERRATA.md gives: a thrust that the observer drives towards 0 must not
take roll and pitch authority with it):
  1. roll and pitch torques U2, U3: kept whole if the rotors' range can hold their differential
     at all, else scaled together towards 0 (direction kept);
  2. total thrust U1: moved, if it must, to the nearest value that leaves room for 1;
  3. yaw torque U4: scaled towards 0 to fit the margin left (rotor drag gives little yaw
     authority, and yaw matters least for holding position).
Every w_i^2 is affine in U1 and in each scale factor, so each step is solved exactly.

The rotor speeds are equivalent speeds (thrust b w|w|) whatever the vehicle's actuator map;
``Mixer.controls`` inverts the map to the commands c that the peer is sent (airframe.py).
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import jit, matvec_into
from mavdob.airframe import allocation_matrix, control_from_omega
from mavdob.params import VehicleParams
from mavdob.signals import RotorCommand


@jit
def _largest_scale(base: np.ndarray, direction: np.ndarray, lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= base + s*direction <= hi for every rotor (0 if none)."""
    s = 1.0
    for b0, d in zip(base, direction):
        if d > 0 and b0 + d > hi:
            s = min(s, (hi - b0) / d)
        elif d < 0 and b0 + d < lo:
            s = min(s, (lo - b0) / d)
    return max(0.0, s)


@jit
def mix(u: np.ndarray, A: np.ndarray, A_inv: np.ndarray, lo: float, hi: float, omega: np.ndarray,
        u_achieved: np.ndarray) -> bool:
    """Rotor speeds for a demanded (U1, U2, U3, U4), with the priority of the module docstring.

    lo, hi: bounds on the signed squares w|w|.  Writes omega (rad/s) and the (U1..U4) they achieve,
    eq. (10); returns True when the demand had to be cut."""
    cols = A_inv
    w2 = omega  # the squares first, in omega's own storage (no array a sample); omega[i] last
    matvec_into(cols, u, w2)
    saturated = False
    for i in range(w2.size):
        saturated = saturated or w2[i] < lo or w2[i] > hi
    if saturated:
        c0 = cols[0, 0]  # every rotor carries U1/(4b): the first column of A^-1 is uniform
        d_rp = cols[:, 1] * u[1] + cols[:, 2] * u[2]
        span = d_rp.max() - d_rp.min()
        if span > hi - lo:
            d_rp = d_rp * ((hi - lo) / span)
        u1 = min(max(u[0], (lo - d_rp.min()) / c0), (hi - d_rp.max()) / c0)
        w2_rp = c0 * u1 + d_rp
        d_y = cols[:, 3] * u[3]
        w2 = np.minimum(np.maximum(w2_rp + _largest_scale(w2_rp, d_y, lo, hi) * d_y, lo), hi)
    for i in range(A.shape[0]):  # A @ w2, summed in matvec's order (before omega overwrites w2)
        acc = 0.0
        for j in range(w2.size):
            acc += A[i, j] * w2[j]
        u_achieved[i] = acc
    for i in range(w2.size):  # element by element: w2 may be omega itself
        omega[i] = np.sign(w2[i]) * math.sqrt(abs(w2[i]))
    return saturated


class Mixer:
    """(U1 [N], U2, U3, U4 [N m]) -> rotor speeds (rad/s) for one airframe."""

    def __init__(self, vehicle: VehicleParams):
        self.vehicle = vehicle
        self.A = allocation_matrix(vehicle)
        self.A_inv = np.ascontiguousarray(np.linalg.inv(self.A))
        # Signed squares: omega_min < 0 means reversible rotors (thrust b w |w|).
        self.w2_min = vehicle.omega_min_rad_s * abs(vehicle.omega_min_rad_s)
        self.w2_max = vehicle.omega_max_rad_s**2

    def forward(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """Eq. (10): rotor speeds -> (U1, U2, U3, U4)."""
        w = np.asarray(omega_rad_s, dtype=float)
        return self.A @ (w * np.abs(w))

    def mix(self, u: np.ndarray) -> RotorCommand:
        """Rotor speeds for a demanded (U1, U2, U3, U4), with the priority of the module docstring."""
        omega, u_achieved = np.empty(4), np.empty(4)
        saturated = mix(np.asarray(u, dtype=float), self.A, self.A_inv, self.w2_min, self.w2_max, omega, u_achieved)
        return RotorCommand(omega_rad_s=omega, u_achieved=u_achieved, saturated=saturated)

    def controls(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """The commands c (HIL_ACTUATOR_CONTROLS) that give these rotor speeds on a peer with the
        vehicle's actuator map: the map inverted (``airframe.control_from_omega``)."""
        return control_from_omega(omega_rad_s, self.vehicle)
