"""Periodic disturbances of eq. (46)-(47) as sums of sinusoids per axis.

D(t) = scale * sum_j a_j sin(2 pi f_j t + phase_j), for x, y, z (eq. 46) and phi, theta, psi
(eq. 47).  With the paper's terms, eq. (46) is sum_{l=1..5} 2 sin(2 pi 10 l t) and eq. (47) is
sin(t) + sum_{l=1..5} 2 sin(2 pi 5 l t).
"""

from __future__ import annotations

import numpy as np

from mavdob.config import AXES, DisturbanceSpec
from mavdob.params import VehicleParams


class PeriodicDisturbance:
    """Evaluates the six disturbance channels as accelerations (m/s^2, rad/s^2).

    Where the scenario gives forces and torques (units = "force"), they are divided by the true
    mass and inertia here, so the model always adds accelerations, as eq. (21) and (38)-(40) do.
    """

    def __init__(self, spec: DisturbanceSpec, vehicle: VehicleParams):
        self.spec = spec
        divisor = {"x": 1.0, "y": 1.0, "z": 1.0, "phi": 1.0, "theta": 1.0, "psi": 1.0}
        if spec.units == "force":
            divisor = {
                "x": vehicle.mass_kg, "y": vehicle.mass_kg, "z": vehicle.mass_kg,
                "phi": vehicle.ixx_kg_m2, "theta": vehicle.iyy_kg_m2, "psi": vehicle.izz_kg_m2,
            }
        amp, omega, phase, index = [], [], [], []
        for i, axis in enumerate(AXES):
            for term in getattr(spec, axis):
                amp.append(spec.scale * term.amplitude / divisor[axis])
                omega.append(2.0 * np.pi * term.frequency_hz)
                phase.append(term.phase_rad)
                index.append(i)
        self.amp = np.array(amp)
        self.omega = np.array(omega)
        self.phase = np.array(phase)
        # (6 x terms) matrix that sums each axis's terms.
        self.summer = np.zeros((6, len(amp)))
        self.summer[index, np.arange(len(amp))] = 1.0

        self._cache: dict[float, np.ndarray] = {}

    def __call__(self, t_s: float) -> np.ndarray:
        """(F_X, F_Y, F_Z [m/s^2], tau_phi, tau_theta, tau_psi [rad/s^2]) at time t.  Read-only array.

        The simulator asks for the same instants several times (sensors, log, first RK4 stage),
        so the last few values are kept."""
        d = self._cache.get(t_s)
        if d is None:
            if len(self._cache) > 4:
                self._cache.clear()
            d = self.summer @ (self.amp * np.sin(self.omega * t_s + self.phase)) if self.amp.size else np.zeros(6)
            d.flags.writeable = False
            self._cache[t_s] = d
        return d
