"""Rotor thrusts and the body wrench from an autopilot's motor outputs, calibrated in the air.

A telemetry capture holds motor outputs (PWM in µs, or PX4's normalised ``actuator_motors``), never
thrust.  The thrust of motor i is modelled as T_i = k t_i with t_i in [0, 1] the autopilot's own
normalised thrust (its thrust curve inverted, :class:`ThrustCurve`), and k the thrust at full
output.  k comes, in order of preference, from

1. the autopilot's hover thrust, ``MOT_THST_HOVER`` (ArduCopter, learned in flight) or
   ``MPC_THR_HOVER`` (PX4): n k t_hover = m g, so U1/m = g sum(t_i) / (n t_hover) whatever m is;
2. a calibration in the air only: the mean total thrust over the flights equals m g (the vehicle's
   mean vertical acceleration over a flight is nearly zero).

Never on the ground: idling motors there would make k several times too large.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

N_MOTORS = 4
# ArduCopter's "+" quad (FRAME_TYPE 0), AP_MotorsMatrix: motor 1 right CCW, 2 left CCW, 3 front CW,
# 4 back CW.  Its "X" quad (FRAME_TYPE 1) is airframe.py's "x" layout.  Positions FLU, unit arm.
ARDUPILOT_PLUS_LAYOUT = (np.array([(0.0, -1.0), (0.0, 1.0), (1.0, 0.0), (-1.0, 0.0)]), np.array([1.0, 1.0, -1.0, -1.0]))
# ArduCopter defaults (ardupilot.org Copter parameter list): MOT_SPIN_MIN 0.15, MOT_SPIN_MAX 0.95,
# MOT_THST_EXPO 0.65, MOT_SPIN_ARM 0.10
ARDUCOPTER_DEFAULTS = {"MOT_SPIN_MIN": 0.15, "MOT_SPIN_MAX": 0.95, "MOT_THST_EXPO": 0.65}
# a motor is above idle when its normalised command a exceeds this (ArduCopter: a = 0 at MOT_SPIN_MIN,
# and the armed idle MOT_SPIN_ARM is below it; PX4: a = 0 at PWM_MIN, the armed idle)
ABOVE_IDLE_A = 0.05


@dataclass
class ThrustCurve:
    """Normalised thrust of one motor from its output: c = (raw - out_min) / (out_max - out_min),
    a = (c - spin_min) / (spin_max - spin_min) clipped to [0, 1], t = (1 - expo) a + expo a^2.

    ArduCopter's curve (AP_MotorsMulticopter: MOT_PWM_MIN/MAX, MOT_SPIN_MIN/MAX, MOT_THST_EXPO) and
    PX4's (PWM_MIN/MAX, THR_MDL_FAC) are both of this form; battery-voltage compensation is left out.
    """

    out_min: float
    out_max: float
    spin_min: float
    spin_max: float
    expo: float
    source: str

    def command(self, raw: np.ndarray) -> np.ndarray:
        """a in [0, 1]: 0 at idle, 1 at full output."""
        c = (np.asarray(raw, dtype=float) - self.out_min) / (self.out_max - self.out_min)
        return np.clip((c - self.spin_min) / (self.spin_max - self.spin_min), 0.0, 1.0)

    def thrust_fraction(self, raw: np.ndarray) -> np.ndarray:
        a = self.command(raw)
        return (1.0 - self.expo) * a + self.expo * a * a


def thrust_curve(params: dict[str, float], units: str = "pwm_us") -> ThrustCurve:
    """The capture's thrust curve from its parameters (ArduCopter or PX4), or the stated default."""
    if units == "normalised":
        # PX4 actuator_motors: already thrust in [0, 1] (the thrust model acts after it)
        return ThrustCurve(0.0, 1.0, 0.0, 1.0, 0.0, "actuator_motors: normalised thrust 0..1")
    if any(k in params for k in ("MOT_THST_EXPO", "MOT_SPIN_MIN", "MOT_PWM_MIN")):
        lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
        src = "MOT_PWM_MIN/MAX"
        if not hi > lo > 0:
            # ArduCopter takes the throttle channel's range when MOT_PWM_MIN/MAX are 0
            lo, hi, src = params.get("RC3_MIN", 1000.0), params.get("RC3_MAX", 2000.0), "RC3_MIN/MAX (MOT_PWM_MIN/MAX unset)"
        if not hi > lo:
            lo, hi, src = 1000.0, 2000.0, "assumed 1000-2000 µs"
        d = {k: params.get(k, v) for k, v in ARDUCOPTER_DEFAULTS.items()}
        spin_min, spin_max = d["MOT_SPIN_MIN"], d["MOT_SPIN_MAX"]
        if not 0 <= spin_min < spin_max <= 1:
            spin_min, spin_max = ARDUCOPTER_DEFAULTS["MOT_SPIN_MIN"], ARDUCOPTER_DEFAULTS["MOT_SPIN_MAX"]
        expo = min(max(d["MOT_THST_EXPO"], 0.0), 1.0)
        return ThrustCurve(lo, hi, spin_min, spin_max, expo,
                           f"ArduCopter thrust curve: PWM {lo:g}-{hi:g} µs ({src}), MOT_SPIN_MIN {spin_min:.3g}, "
                           f"MOT_SPIN_MAX {spin_max:.3g}, MOT_THST_EXPO {expo:.3g}")
    if any(k in params for k in ("PWM_MIN", "PWM_MAIN_MIN1", "THR_MDL_FAC")):
        lo = params.get("PWM_MAIN_MIN1", params.get("PWM_MIN", 1000.0))
        hi = params.get("PWM_MAIN_MAX1", params.get("PWM_MAX", 2000.0))
        if not hi > lo > 0:
            lo, hi = 1000.0, 2000.0
        fac = min(max(params.get("THR_MDL_FAC", 0.0), 0.0), 1.0)
        return ThrustCurve(lo, hi, 0.0, 1.0, fac, f"PX4 thrust model: PWM {lo:g}-{hi:g} µs, THR_MDL_FAC {fac:.3g}")
    return ThrustCurve(1000.0, 2000.0, 0.0, 1.0, 1.0,
                       "assumed: PWM 1000-2000 µs, thrust proportional to the command squared (no motor parameters)")


def hover_thrust(params: dict[str, float]) -> Optional[tuple[float, str]]:
    """(t_hover, its name) from MOT_THST_HOVER or MPC_THR_HOVER, if the capture holds a usable one."""
    for name, what in (("MOT_THST_HOVER", "ArduCopter's learned hover thrust"), ("MPC_THR_HOVER", "PX4's hover thrust")):
        v = params.get(name)
        if v is not None and 0.05 < v < 0.95:
            return v, f"{name} = {v:.4g} ({what})"
    return None


def thrust_torque_map(frame: str, arm_length_m: float, drag_to_thrust_m: float) -> np.ndarray:
    """(U1, U2, U3, U4) = M @ (T_1..T_4) for rotors of thrust T_i: rows 1, y_i, -x_i, -s_i d/b (airframe.py)."""
    if frame == "plus":
        pos, spin = ARDUPILOT_PLUS_LAYOUT
        pos = pos * arm_length_m
    else:
        from mavdob.airframe import rotor_layout

        pos, spin = rotor_layout("x", arm_length_m)
    return np.vstack([np.ones(4), pos[:, 1], -pos[:, 0], -drag_to_thrust_m * spin])


@dataclass
class ThrustModel:
    """T_i = k_n t_i (N) for the four motors; the wrench through the frame's torque map.

    calibration: what k_n rests on ("MOT_THST_HOVER = 0.249 (...)" or "in the air: ...").
    """

    frame: str
    curve: ThrustCurve
    torque_map: np.ndarray
    k_n: float
    calibration: str
    calibration_samples: int = 0

    def thrusts(self, raw: np.ndarray) -> np.ndarray:
        return self.k_n * self.curve.thrust_fraction(raw)

    def wrench(self, raw: np.ndarray) -> np.ndarray:
        """(N, 4) outputs -> (N, 4) rows (U1 [N], U2, U3, U4 [N m])."""
        return self.thrusts(raw) @ self.torque_map.T


def calibrate(curve: ThrustCurve, params: dict[str, float], raw_in_air: np.ndarray, weight_n: float,
              frame: str, torque_map: np.ndarray) -> Optional[ThrustModel]:
    """k from the hover-thrust parameter, else from the in-air outputs (mean total thrust = m g).

    raw_in_air: (N, 4) outputs sampled in the air only.  None when neither is available.
    """
    hover = hover_thrust(params)
    if hover is not None:
        t_hover, what = hover
        return ThrustModel(frame, curve, torque_map, weight_n / (N_MOTORS * t_hover), what, 0)
    if len(raw_in_air):
        mean_total = float(np.mean(curve.thrust_fraction(raw_in_air).sum(axis=1)))
        if mean_total > 0:
            return ThrustModel(frame, curve, torque_map, weight_n / mean_total,
                               f"in the air: mean total thrust over {len(raw_in_air)} in-flight samples = m g "
                               "(no hover-thrust parameter in the capture)", len(raw_in_air))
    return None
