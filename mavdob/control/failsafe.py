"""The failsafe's numerics: dead reckoning on the IMU, the failsafe law, the set point's return.

Pure computation on plain arrays, in the paper's frames (NWU world, FLU body), SI units.  The mode
machine that decides when these run is ``mavdob/control/supervisor.py``; the parameters are
``FailsafeParams`` below.

Dead reckoning (``DeadReckoning``): from the last fresh state, the attitude is integrated with the
gyro through eq. (11) (Euler-angle rates from body rates, kept away from the theta = +-90 deg
singularity), and the vertical speed with the accelerometer, a_up = (R f)_z - g with R of eq. (9).
Without any state yet it starts level at the yaw set point and at rest (the simulator starts so).

Failsafe law (``FailsafeLaw``), U = (U1, U2, U3, U4) through the nominal vehicle's mixer:
  * attitude: a PD to the wanted roll and pitch, critically damped at attitude_bandwidth_rad_s on
    the nominal inertia, U2 = Ixx (wn^2 (phi_d - phi) - 2 wn p), likewise U3; yaw rate damped,
    U4 = -Izz 2 wn r;
  * vertical: a PI on the vertical speed, a = g + kp e + ki int(e), e = vz_target - vz, the integral
    term bounded to vertical_integral_max_m_s2 (anti-windup); U1 = m a / (cos phi cos theta)
    (the tilt factor floored at 0.5), bounded to [thrust_min_fraction, thrust_max_fraction] nominal
    hover thrusts;
  * without a fresh state: level (phi_d = theta_d = 0), vz_target = -descent_rate_m_s;
  * with a fresh state (waiting to hand back): brake on the measured velocity, a_xy = -k v_xy,
    through the small-angle inverse of the thrust direction R e3 for yaw psi, tilting at most
    brake_tilt_max_rad, vz_target = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavdob.control.mixer import Mixer
from mavdob.frames import rotation_zyx
from mavdob.params import VehicleParams


@dataclass(frozen=True)
class FailsafeParams:
    """The controller's stale-state behaviour (``mavdob/control/supervisor.py``).  Times in s of the
    sample clock; the failsafe command's gains in SI units."""

    state_timeout_s: float = 0.05  # a state older than this is stale (set it above the state's period)
    hold_s: float = 0.2  # then the last command is held this long before the failsafe
    recover_s: float = 0.05  # fresh state for this long ends the failsafe
    descent_rate_m_s: float = 0.5  # failsafe: descend at this vertical speed
    vertical_kp_1_s: float = 6.0  # failsafe vertical-speed PI: (m/s^2) per (m/s) of error...
    vertical_ki_1_s2: float = 9.0  # ...and per m of its integral (double pole at 3 rad/s), which takes up the mass error
    vertical_integral_max_m_s2: float = 3.0  # anti-windup bound on the integral term
    attitude_bandwidth_rad_s: float = 10.0  # failsafe: level-attitude PD, critically damped
    thrust_min_fraction: float = 0.5  # failsafe thrust bounds, in nominal hover thrusts
    thrust_max_fraction: float = 1.2
    max_dead_reckoning_step_s: float = 0.1  # a longer sample gap is integrated as this much
    return_speed_m_s: float = 0.05  # after a failsafe, the set point moves back from where the vehicle was at this speed
    brake_gain_1_s: float = 2.0  # failsafe with fresh state again: horizontal (m/s^2) per (m/s), to stop the drift...
    brake_tilt_max_rad: float = 0.2  # ...tilting at most this much
    recover_speed_m_s: float = 0.1  # ...and the core takes over below this speed (and level: takeover_tilt_rad)
    # Taking over (the first fresh state of a session, e.g. a controller restarted mid-flight): a fresh
    # core at the scenario's set point only when the vehicle is this close to it and this slow, else
    # the brake-and-recapture path.  Why: with Table I's gains and the proposed observer (realistic,
    # in process) fresh cores diverged when started 0.5 m off in x and y, 1 m low and 0.3 m to the
    # side, 0.2 m to the side while descending at 0.2 m/s, and 0.1 m off in x moving at 0.15 m/s
    # (while 0.1 m off at 0.1 m/s, or 0.1 m low at 0.2 m/s, converged: a Simulator started in that
    # state and a fresh ControllerCore, 5 s in process).  So 0.1 m (10x the realistic position
    # noise) and 0.1 m/s, the speed the recovery hands over at.  The periodic disturbance moves a
    # hovering realistic vehicle at up to 0.13 m/s, so a restart mid-hover may brake first: the
    # safe side.
    takeover_offset_m: float = 0.1
    takeover_speed_m_s: float = 0.1
    # ...and this close to level (tilt = acos(cos phi cos theta)), which the recovery also waits for
    # (speed and tilt for recover_s on end).  A fresh core's observers know no disturbance yet, so
    # it commands the attitude of an undisturbed hover at once; a vehicle the old controller held
    # tilted against the disturbance gets a step, and the proposed VbDOB, whose model lacks the
    # 20 ms motor lag, and the rotors the old controller left spread, drive the mixer into its
    # bounds.  Measured on realistic in lockstep, a fresh controller taking over at sample K of a
    # flight (mavdob-sim's noise seed), the vehicle 0.02 m from the set point at 0.01 m/s and rolled
    # 4.9 deg, pitched -4.5 deg by the first controller's start-up transient: for every K in
    # 402-421 the fresh core was 0.5-1.1 m off 1.5 s later (in process), and over the link every
    # third K there was 1 m off within 1.0-1.7 s.  With this rule (braked level first where tilted),
    # 0.08 m at most for the K sampled from 230 to 1000 (tests/test_failsafe.py).  A realistic vehicle hovering past its start-up tilts up to
    # about 2 deg: 0.05 rad (2.9 deg).
    takeover_tilt_rad: float = 0.05
    # The recovery waits for level at most this long once the vehicle is slow: a vehicle that must
    # tilt to stay put (a steady wind or gust, a drifting disturbance's mean) would otherwise never
    # be handed back.  The braked realistic vehicle of the case above is level 0.7-0.9 s after the
    # recapture starts, so 1 s keeps that fix and bounds the wait (tests/test_supervisor.py).
    recover_level_wait_s: float = 1.0

    def __post_init__(self):
        for name in ("state_timeout_s", "recover_s", "attitude_bandwidth_rad_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FailsafeParams.{name} must be > 0")
        for name in ("hold_s", "takeover_offset_m", "takeover_speed_m_s", "takeover_tilt_rad", "recover_level_wait_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"FailsafeParams.{name} must be >= 0")


class DeadReckoning:
    """Attitude (rad, ZYX of FLU in NWU) and vertical speed (m/s, NWU up) from the last fresh state,
    carried on with the gyro and the accelerometer (module docstring)."""

    def __init__(self, params: FailsafeParams, gravity_m_s2: float, yaw_setpoint_rad: float):
        self.params = params
        self.gravity_m_s2 = gravity_m_s2
        self.yaw_setpoint_rad = yaw_setpoint_rad
        self.reset()

    def reset(self) -> None:
        self.euler_rad: np.ndarray | None = None
        self.vz_m_s = 0.0
        self.t_usec: int | None = None
        self.dt_s = 0.0  # the last step, which the failsafe law's integrator uses

    def update(self, t_usec: int, omega_body_rad_s, specific_force_body_m_s2,
               fresh_euler_rad=None, fresh_vz_m_s: float = 0.0) -> None:
        """Advance to sample time t_usec; with a fresh state (``fresh_euler_rad`` not None) restart from it."""
        dt = 0.0 if self.t_usec is None else min(max((t_usec - self.t_usec) * 1e-6, 0.0), self.params.max_dead_reckoning_step_s)
        self.t_usec = t_usec
        self.dt_s = dt
        if fresh_euler_rad is not None:
            self.euler_rad = np.array(fresh_euler_rad, dtype=float)
            self.vz_m_s = float(fresh_vz_m_s)
            return
        if self.euler_rad is None:
            # never had a state: start level, at rest (the simulator starts at rest, level)
            self.euler_rad = np.array([0.0, 0.0, self.yaw_setpoint_rad])
            self.vz_m_s = 0.0
            return
        phi, theta, _ = self.euler_rad
        p, q, r = (float(v) for v in omega_body_rad_s)
        ct = math.cos(theta)
        ct = math.copysign(max(abs(ct), 0.1), ct)  # keep away from the Euler singularity
        sf, cf, tt = math.sin(phi), math.cos(phi), math.sin(theta) / ct
        self.euler_rad = self.euler_rad + dt * np.array([p + (sf * q + cf * r) * tt, cf * q - sf * r, (sf * q + cf * r) / ct])
        accel_up = float((rotation_zyx(*self.euler_rad) @ np.asarray(specific_force_body_m_s2, dtype=float))[2])
        self.vz_m_s += dt * (accel_up - self.gravity_m_s2)


class FailsafeLaw:
    """The failsafe command (module docstring) for one nominal vehicle; its one state is the
    vertical PI's integral term (m/s^2)."""

    def __init__(self, params: FailsafeParams, vehicle: VehicleParams):
        self.params = params
        self.vehicle = vehicle
        self.mixer = Mixer(vehicle)
        self.integral_m_s2 = 0.0

    def reset(self) -> None:
        self.integral_m_s2 = 0.0

    def demand(self, euler_rad, vz_m_s: float, omega_body_rad_s, dt_s: float, fresh_vel_world_m_s=None) -> np.ndarray:
        """(U1 [N], U2, U3, U4 [N m]) for the attitude ``euler_rad`` and vertical speed ``vz_m_s``
        (dead-reckoned, or fresh), advancing the integral by ``dt_s``.  ``fresh_vel_world_m_s``
        (NWU, m/s) given: brake on it and hold the height; None: level, descending."""
        fs, v = self.params, self.vehicle
        phi, theta, psi = euler_rad
        p, q, r = (float(x) for x in omega_body_rad_s)
        g = v.gravity_m_s2
        phi_d = theta_d = 0.0
        vz_target = -fs.descent_rate_m_s
        if fresh_vel_world_m_s is not None:
            vz_target = 0.0
            vx, vy = (float(x) for x in fresh_vel_world_m_s[:2])
            ax, ay = -fs.brake_gain_1_s * vx, -fs.brake_gain_1_s * vy
            # small-angle inverse of the thrust direction R e3 (frames.rotation_zyx) for yaw psi:
            # a_x = g (c theta + s phi), a_y = g (s theta - c phi)
            c, s_ = math.cos(psi), math.sin(psi)
            lim = fs.brake_tilt_max_rad
            theta_d = min(max((c * ax + s_ * ay) / g, -lim), lim)
            phi_d = min(max((s_ * ax - c * ay) / g, -lim), lim)
        wn = fs.attitude_bandwidth_rad_s
        kp, kd = wn * wn, 2.0 * wn
        ixx, iyy, izz = v.inertia_kg_m2
        torques = (ixx * (kp * (phi_d - phi) - kd * p), iyy * (kp * (theta_d - theta) - kd * q), izz * (-kd * r))
        error = vz_target - vz_m_s
        bound = fs.vertical_integral_max_m_s2
        self.integral_m_s2 = min(max(self.integral_m_s2 + fs.vertical_ki_1_s2 * error * dt_s, -bound), bound)
        accel = g + fs.vertical_kp_1_s * error + self.integral_m_s2
        tilt = max(math.cos(phi) * math.cos(theta), 0.5)
        hover_thrust = v.mass_kg * g
        u1 = min(max(v.mass_kg * accel / tilt, fs.thrust_min_fraction * hover_thrust), fs.thrust_max_fraction * hover_thrust)
        return np.array([u1, *torques])

    def omega(self, euler_rad, vz_m_s: float, omega_body_rad_s, dt_s: float, fresh_vel_world_m_s=None) -> np.ndarray:
        """The rotor speeds (rad/s, airframe order) of ``demand``, through the nominal vehicle's mixer."""
        return self.mixer.mix(self.demand(euler_rad, vz_m_s, omega_body_rad_s, dt_s, fresh_vel_world_m_s)).omega_rad_s


def setpoint_toward(setpoint_m, target_m, step_m: float) -> np.ndarray:
    """The set point moved towards ``target_m`` by at most ``step_m`` (m, NWU): after a failsafe the
    core's set point returns from where the vehicle was to the scenario's, return_speed_m_s times
    the period per sample."""
    target = np.asarray(target_m, dtype=float)
    sp = np.asarray(setpoint_m, dtype=float)
    if sp.tolist() == target.tolist():  # there already (every sample but a return's): no arithmetic
        return sp
    gap = target - sp
    dist = math.sqrt(float(gap @ gap))  # np.linalg.norm costs more than the rest: this runs every sample
    if dist == 0.0:
        return sp
    return target.copy() if dist <= step_m else sp + gap * (step_m / dist)
