"""The controller core: one Measurement in, one RotorCommand out.  Pure computation, no I/O.

It is the same object in the in-process studies (``experiment.py``) and behind the MAVLink link
(the controller process), so both fly the same code.  Its state is explicit: the observers'
filter states, the command filter, and the commands applied during the last period.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import ObserverSpec, Scenario
from .controller import AttitudeController, PositionController
from .frames import rotation_zyx
from .mixer import Mixer
from .observers import AccelerationDOB, VelocityDOB
from .params import ControllerParams, VehicleParams
from .signals import Measurement, RotorCommand


@dataclass
class CoreTelemetry:
    """What the core computed at its last update, for logs and figures (paper frames)."""

    f_hat_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tau_hat_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler_d_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    u_demand: np.ndarray = field(default_factory=lambda: np.zeros(4))
    saturated: bool = False


class ControllerCore:
    """Observers + hierarchical controller + mixer for one vehicle and one observer kind."""

    def __init__(
        self,
        nominal: VehicleParams,
        controller: ControllerParams,
        observers: ObserverSpec,
        observer: str,
        dt_s: float,
        setpoint_m=(0.0, 0.0, 1.0),
    ):
        self.nominal = nominal
        self.observer = observer
        self.dt_s = dt_s
        self.setpoint_m = np.array(setpoint_m, dtype=float)
        self.g = nominal.gravity_m_s2
        self.inertia = np.array(nominal.inertia_kg_m2)
        self.abdob = AccelerationDOB(observer, observers, dt_s)
        self.vbdob = VelocityDOB(observer, observers, dt_s)
        self.position = PositionController(controller, nominal.mass_kg, self.g)
        self.attitude = AttitudeController(controller, nominal.inertia_kg_m2, dt_s)
        self.mixer = Mixer(nominal)
        self.mu_applied = np.zeros(3)
        self.ang_acc_applied = np.zeros(3)
        self.telemetry = CoreTelemetry()

    @classmethod
    def from_scenario(cls, scenario: Scenario, observer: str, dt_s: float | None = None) -> "ControllerCore":
        """The core a scenario describes; ``dt_s`` overrides the scenario's control period (the link's rate)."""
        return cls(
            scenario.nominal_vehicle(),
            scenario.controller,
            scenario.observers,
            observer,
            scenario.dt_s if dt_s is None else dt_s,
            scenario.reference.setpoint_m,
        )

    def update(self, m: Measurement) -> RotorCommand:
        """One control period: observers, position loop, attitude loop, mixer."""
        R = rotation_zyx(*m.euler_rad)
        # Measured world acceleration from the specific force: a = R f + (0, 0, -g).
        accel_world = R @ m.specific_force_body_m_s2
        accel_world[2] -= self.g
        f_hat = self.abdob.update(accel_world, self.mu_applied)
        tau_hat = self.vbdob.update(m.omega_body_rad_s, self.ang_acc_applied)

        zero = np.zeros(3)
        mu, u1, phi_d, theta_d = self.position.update(m.pos_world_m, m.vel_world_m_s, self.setpoint_m, zero, zero, f_hat)
        torques, euler_d = self.attitude.update(m.euler_rad, m.omega_body_rad_s, phi_d, theta_d, tau_hat)
        u_demand = np.array([u1, torques[0], torques[1], torques[2]])
        cmd = self.mixer.mix(u_demand)

        # What was really applied, for the observers' next sample: the thrust the mixer granted
        # scales mu's thrust vector; the torques it granted divided by the nominal inertia.
        thrust_ratio = cmd.u_achieved[0] / u1
        self.mu_applied = mu.copy()
        self.mu_applied[2] += self.g
        self.mu_applied *= thrust_ratio
        self.mu_applied[2] -= self.g
        self.ang_acc_applied = cmd.u_achieved[1:] / self.inertia

        t = self.telemetry
        t.f_hat_m_s2, t.tau_hat_rad_s2, t.euler_d_rad = f_hat, tau_hat, euler_d
        t.u_demand, t.saturated = u_demand, cmd.saturated
        return cmd
