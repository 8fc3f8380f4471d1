"""Rotor geometry and the allocation of eq. (9)-(10): rotor speeds squared -> (U1, U2, U3, U4).

Shared vocabulary: the simulator uses the forward map, the mixer its inverse.

Each rotor i sits at (x_i, y_i) in the FLU body frame and spins with s_i = +1 (counter-clockwise
seen from above) or -1.  Its thrust is b w_i^2 along +z; it gives the roll torque y_i b w_i^2, the
pitch torque -x_i b w_i^2 and the reaction (yaw) torque -s_i d w_i^2.

plus (the paper, eq. 10): rotor 1 front, 2 right, 3 back, 4 left; 1 and 3 counter-clockwise, which
gives U2 = l b (w4^2 - w2^2), U3 = l b (w3^2 - w1^2), U4 = d (-w1^2 + w2^2 - w3^2 + w4^2).
x (PX4 quad-X motor order): 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.

Actuator maps (``params.ACTUATOR_MAPS``): the normalised command c of HIL_ACTUATOR_CONTROLS and
the equivalent rotor speed w (rad/s, thrust b w|w|) convert into each other through the vehicle's
map, here and nowhere else: the codec (both processes' wire), the mixer's output and the
simulator's input all call ``control_from_omega`` / ``omega_from_control``.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob.params import ActuatorMap, VehicleParams


def rotor_layout(frame: str, arm_length_m: float, offsets_m=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions (4x2, FLU, m) and spin directions (4,) of a frame.

    x: each rotor at (+-a, +-b); a = b = l / sqrt(2) (a square frame), or (a, b) = ``offsets_m``
    when given (not (0, 0)), for frames that are wider than long such as the 3DR Iris."""
    l = arm_length_m
    if frame == "plus":
        pos = [(l, 0.0), (0.0, -l), (-l, 0.0), (0.0, l)]
        spin = [1.0, -1.0, 1.0, -1.0]
    elif frame == "x":
        a = b = l / math.sqrt(2.0)
        if tuple(offsets_m) != (0.0, 0.0):
            a, b = offsets_m
        pos = [(a, -b), (-a, b), (a, b), (-a, -b)]
        spin = [1.0, 1.0, -1.0, -1.0]
    else:
        raise ValueError(f"unknown frame {frame!r} (allowed: 'plus', 'x')")
    return np.array(pos), np.array(spin)


def allocation_matrix(vehicle: VehicleParams) -> np.ndarray:
    """4x4 matrix A with (U1, U2, U3, U4) = A @ w^2, eq. (10) for the plus frame."""
    pos, spin = rotor_layout(vehicle.frame, vehicle.arm_length_m, vehicle.rotor_offsets_m)
    b, d = vehicle.thrust_factor_b, vehicle.drag_factor_d
    return np.vstack([b * np.ones(4), b * pos[:, 1], -b * pos[:, 0], -d * spin])


def spin_directions(vehicle: VehicleParams) -> np.ndarray:
    """s_i, so that Omega = sum(s_i w_i) is the net rotor speed about body +z (eq. 7-8)."""
    return rotor_layout(vehicle.frame, vehicle.arm_length_m, vehicle.rotor_offsets_m)[1]


def _thrust_fraction(c: np.ndarray, am: ActuatorMap) -> np.ndarray:
    """T / T_max of the thrust-linear and pwm maps, for c in [0, 1]."""
    if am.map == "thrust-linear":
        return c
    e = am.thrust_expo
    return (1.0 - e) * c + e * c * c


def _control_of_fraction(f: np.ndarray, am: ActuatorMap) -> np.ndarray:
    """Inverse of ``_thrust_fraction`` on [0, 1] (the positive root of e c^2 + (1 - e) c - f = 0)."""
    e = am.thrust_expo
    if am.map == "thrust-linear" or e == 0.0:
        return f
    return np.minimum((np.sqrt((1.0 - e) ** 2 + 4.0 * e * f) - (1.0 - e)) / (2.0 * e), 1.0)  # 1 + rounding at f = 1


def _clip(x, lo: float, hi: float) -> np.ndarray:
    # np.minimum(np.maximum()) is np.clip's result at a third of its cost on 4 rotors (both run per message)
    return np.minimum(np.maximum(np.asarray(x, dtype=float), lo), hi)


def control_from_omega(omega_rad_s, vehicle: VehicleParams) -> np.ndarray:
    """Equivalent rotor speeds (rad/s) -> commands c through the vehicle's actuator map, the speeds
    first clipped to [omega_min, omega_max].  c lies in [0, 1], or in [-1, 1] for reversible rotors."""
    am, w_max = vehicle.actuator, vehicle.omega_max_rad_s
    w = _clip(omega_rad_s, vehicle.omega_min_rad_s, w_max)
    if am.map == "speed-linear":
        w0 = am.omega_offset_rad_s
        return (w - w0) / (w_max - w0)
    return _control_of_fraction((w / w_max) ** 2, am)


def control_list_from_omega(omega_rad_s, vehicle: VehicleParams) -> list[float]:
    """``control_from_omega`` as a list of Python floats (HIL_ACTUATOR_CONTROLS.controls[0:4]), the
    same numbers.  The speed-linear map (the default) is computed in float arithmetic: on four
    rotors numpy's cost per call exceeds the work, and the controller does this for every answer."""
    am = vehicle.actuator
    if am.map != "speed-linear":
        return control_from_omega(omega_rad_s, vehicle).tolist()
    lo, hi, w0 = vehicle.omega_min_rad_s, vehicle.omega_max_rad_s, am.omega_offset_rad_s
    span = hi - w0
    # clipped as min(max(w, lo), hi) clips (and np.minimum(np.maximum())), NaN included (it stays NaN),
    # in comparisons: two builtin calls per rotor cost more than the rest of this arithmetic
    return [((lo if w < lo else hi if w > hi else w) - w0) / span for w in np.asarray(omega_rad_s, dtype=float).tolist()]


_RANGES: dict[int, tuple[VehicleParams, tuple[float, float]]] = {}  # id(vehicle) -> (vehicle, its range)


def control_range(vehicle: VehicleParams) -> tuple[float, float]:
    """[c_min, 1]: the commands of omega_min and omega_max (c_min = -1 for reversible rotors).
    Kept per vehicle object (VehicleParams is frozen): the simulator needs it for every answer it
    decodes, and hashing the dataclass would cost as much as computing it."""
    kept = _RANGES.get(id(vehicle))
    if kept is not None and kept[0] is vehicle:
        return kept[1]
    lo, hi = control_from_omega(np.array([vehicle.omega_min_rad_s, vehicle.omega_max_rad_s]), vehicle)
    if len(_RANGES) > 64:  # vehicles made and dropped (a sweep): start again rather than grow
        _RANGES.clear()
    _RANGES[id(vehicle)] = (vehicle, (float(lo), float(hi)))
    return float(lo), float(hi)


def omega_from_control(control, vehicle: VehicleParams) -> np.ndarray:
    """Commands c -> equivalent rotor speeds (rad/s) through the vehicle's actuator map, c first
    clipped to ``control_range``: the inverse of ``control_from_omega``."""
    am, w_max = vehicle.actuator, vehicle.omega_max_rad_s
    lo, hi = control_range(vehicle)
    if am.map == "speed-linear":
        w0 = am.omega_offset_rad_s
        span = w_max - w0
        if type(control) is list:  # a decoded HIL_ACTUATOR_CONTROLS' floats: no array on the way in
            values = control
        else:
            c = np.asarray(control, dtype=float)
            if c.ndim != 1:
                return w0 + _clip(c, lo, hi) * span
            values = c.tolist()
        # one command (the simulator decodes one per answer): the same arithmetic on Python
        # floats, at a third of the cost of numpy's on 4 elements; the clip as comparisons, which
        # cost a tenth of min(max()) calls and give the same (a NaN fails both and stays NaN)
        return np.array([w0 + (lo if x < lo else hi if x > hi else x) * span for x in values])
    return w_max * np.sqrt(_thrust_fraction(_clip(control, lo, hi), am))


def thrust_from_control(control, vehicle: VehicleParams) -> np.ndarray:
    """Rotor thrust (N) of commands c: b w|w| with w = ``omega_from_control(c)``."""
    w = omega_from_control(control, vehicle)
    return vehicle.thrust_factor_b * w * np.abs(w)


def control_from_thrust(thrust_n, vehicle: VehicleParams) -> np.ndarray:
    """Commands c that give rotor thrusts T (N): the inverse of ``thrust_from_control``."""
    t = np.asarray(thrust_n, dtype=float) / vehicle.thrust_factor_b
    return control_from_omega(np.sign(t) * np.sqrt(np.abs(t)), vehicle)
