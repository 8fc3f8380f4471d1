"""The simulated vehicle: model + disturbances + sensors + clock, one control period at a time.

Used in-process by the Table II study and behind the MAVLink bridge by ``mavdob-sim``.
The rotor commands are held over each control period (zero-order hold); the physics step is the
control period divided by ``physics_substeps``.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob.config import Scenario
from mavdob.signals import Measurement

from .disturbances import PeriodicDisturbance
from .model import QuadrotorModel
from .sensors import SensorModel


class Simulator:
    def __init__(self, scenario: Scenario, rng: np.random.Generator):
        self.scenario = scenario
        self.model = QuadrotorModel(scenario.vehicle)
        self.disturbance = PeriodicDisturbance(scenario.disturbance, scenario.vehicle)
        self.sensors = SensorModel(scenario.noise, scenario.vehicle.gravity_m_s2, rng)
        self.dt_s = scenario.dt_s
        self.substeps = scenario.physics_substeps
        self.step_count = 0
        ref = scenario.reference
        self.state = self.model.hover_state(ref.initial_position_m, ref.initial_euler_rad)
        self.omega_cmd = self.state[12:16].copy()

    @property
    def t_s(self) -> float:
        # Integer step count: the clock never drifts by accumulated rounding.
        return self.step_count * self.dt_s

    def acceleration_world(self) -> np.ndarray:
        """True linear acceleration now (NWU, m/s^2), with the rotors as they spin now."""
        return np.array(self.model.derivative(self.state.tolist(), self.omega_cmd, self.disturbance(self.t_s))[3:6])

    def measure(self) -> Measurement:
        return self.sensors.measure(self.t_s, self.state, self.acceleration_world())

    def step(self, omega_cmd_rad_s) -> None:
        """Hold the rotor commands for one control period."""
        self.omega_cmd = np.asarray(self.model.clip_command(omega_cmd_rad_s))
        h = self.dt_s / self.substeps
        t0 = self.t_s
        for i in range(self.substeps):
            self.state = self.model.rk4_step(self.state, self.omega_cmd, t0 + i * h, h, self.disturbance)
        self.step_count += 1
        if not all(map(math.isfinite, self.state)):
            raise FloatingPointError(f"simulation diverged at t = {self.t_s:.3f} s")
