"""Frames: the paper's Z-up world (North-West-Up) and FLU body, and MAVLink's NED world and FRD body.

This is the one place where frames are converted; the simulator converts on the way out, the
controller process on the way in, both through these functions.

NWU -> NED and FLU -> FRD are both a rotation by pi about the x axis: (x, y, z) -> (x, -y, -z).
With ZYX Euler angles R = Rz(psi) Ry(theta) Rx(phi), conjugating by Rx(pi) flips the sign of the
pitch and the yaw angles and keeps the roll: (phi, theta, psi)_NED = (phi, -theta, -psi)_NWU.
The same holds for body rates: (p, q, r)_FRD = (p, -q, -r)_FLU.
"""

from __future__ import annotations

import math

import numpy as np

from mavdob._jit import jit, preload


_FLIP_YZ = np.array([1.0, -1.0, -1.0])
_TWO_PI = 2.0 * math.pi


def flip_yz(v) -> np.ndarray:
    """(x, y, z) -> (x, -y, -z): NWU <-> NED for world vectors, FLU <-> FRD for body vectors."""
    return np.asarray(v, dtype=float) * _FLIP_YZ


def _floats3(v) -> tuple | list:
    """Three Python floats of an array or a sequence (an array through tolist, which is cheaper
    than float() of each element; a tuple without building an array for it)."""
    if isinstance(v, np.ndarray):
        return np.asarray(v, dtype=float).tolist()
    x, y, z = v
    return float(x), float(y), float(z)


def flip_yz_floats(v) -> list[float]:
    """``flip_yz`` as a list of Python floats: for the fields of a message, which take floats, where
    an array product and a conversion of each element back cost more than the two negations."""
    x, y, z = _floats3(v)
    return [x, -y, -z]


def _flip_yaw(psi_rad: float) -> float:
    """Yaw of FLU in NWU <-> of FRD in NED: wrap_pi(-psi), in [-pi, pi).  wrap_pi's formula on a
    Python float: the compiled wrap_pi costs more to call than to compute (this runs for every
    message that carries angles, both ways)."""
    return (math.pi - psi_rad) % _TWO_PI - math.pi


def euler_nwu_to_ned_floats(euler_rad) -> tuple[float, float, float]:
    """``euler_nwu_to_ned`` as Python floats (phi, theta, psi), rad: for the fields of a message."""
    phi, theta, psi = _floats3(euler_rad)
    return phi, -theta, _flip_yaw(psi)


def euler_nwu_to_ned(euler_rad) -> np.ndarray:
    """ZYX Euler angles (phi, theta, psi) of FLU in NWU -> of FRD in NED.  Involution."""
    return np.array(euler_nwu_to_ned_floats(euler_rad))


euler_ned_to_nwu = euler_nwu_to_ned


def flip_yz_pair(x0: float, y0: float, z0: float, x1: float, y1: float, z1: float) -> np.ndarray:
    """flip_yz of two vectors in one array operation: (x0, -y0, -z0, x1, -y1, -z1), float64; its
    slices [0:3] and [3:6] are the two vectors (HIL_SENSOR's accelerometer and gyro, per sample).
    The same numbers as two flip_yz calls (negation is exact)."""
    return np.array((x0, -y0, -z0, x1, -y1, -z1))


def ned_state_to_nwu(roll: float, pitch: float, yaw: float, p: float, q: float, r: float,
                     x: float, y: float, z: float, vx: float, vy: float, vz: float) -> np.ndarray:
    """ATTITUDE + LOCAL_POSITION_NED's four vectors (Euler angles of FRD in NED, FRD rates, NED
    position, NED velocity) in the paper's frames, in one array operation: slices [0:3]
    (euler_ned_to_nwu), [3:6], [6:9], [9:12] (flip_yz), the same numbers as those calls give."""
    return np.array((roll, -pitch, _flip_yaw(yaw), p, -q, -r, x, -y, -z, vx, -vy, -vz))


@jit
def euler_nwu_to_ned_of(phi: float, theta: float, psi: float) -> tuple:
    """``euler_nwu_to_ned`` of three floats, for kernels: (phi, -theta, wrap_pi(-psi)), with
    ``_flip_yaw``'s formula (numba's float % is Python's: the same numbers)."""
    return phi, -theta, (math.pi - psi) % _TWO_PI - math.pi


@jit
def measurement_nwu_to_ned(f_flu, omega_flu, euler_nwu, pos_nwu, vel_nwu, out) -> None:
    """A Measurement's five vectors in MAVLink's frames, in one call, written to out (15): specific
    force FRD [0:3] and body rates FRD [3:6] (flip_yz), ZYX Euler angles of FRD in NED [6:9]
    (euler_nwu_to_ned), position NED [9:12] and velocity NED [12:15] (flip_yz); units unchanged
    (m/s^2, rad/s, rad, m, m/s).  Bit for bit what those functions give (negation is exact).  For
    the simulator's encoders, which would otherwise convert each vector in Python on the way to
    every sample's send."""
    for i, v in enumerate((f_flu, omega_flu, pos_nwu, vel_nwu)):
        j = 3 * i if i < 2 else 3 * i + 3
        out[j] = v[0]
        out[j + 1] = -v[1]
        out[j + 2] = -v[2]
    out[6], out[7], out[8] = euler_nwu_to_ned_of(euler_nwu[0], euler_nwu[1], euler_nwu[2])


@jit
def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle (or an array of angles) to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@jit
def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-world rotation R = Rz(psi) Ry(theta) Rx(phi).  Its third column is eq. (9)'s thrust
    direction (with the sphi*cpsi of eq. (21) in the second row, see ERRATA.md)."""
    r = rotation_zyx_of(phi, theta, psi)
    # Element by element: a nested list literal would build four lists on every call in compiled code.
    R = np.empty((3, 3))
    for i in range(9):
        R[i // 3, i % 3] = r[i]
    return R


@jit
def rotation_zyx_of(phi: float, theta: float, psi: float) -> tuple:
    """``rotation_zyx`` as nine floats, row by row (R[i, j] = r[3 i + j]), for kernels: a tuple lives
    in registers, while an array costs an allocation and its reference counts (the sensors and the
    core ask for a rotation every sample)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf)


def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Hamilton quaternion (w, x, y, z) of R = Rz(psi) Ry(theta) Rx(phi)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def euler_from_quaternion(q) -> np.ndarray:
    """ZYX Euler angles (phi, theta, psi) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("quaternion of zero or non-finite norm")
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([phi, theta, psi])


def preload_kernels() -> None:
    """Load ``wrap_pi`` and ``rotation_zyx`` now (see _jit.preload): the link decodes and encodes
    angles with them at every message, so the controller's and the simulator's loaders call this
    before they are ready.  Not at import: the compiled loop of ``mavdob table2`` and ``mavdob
    sweep`` has them inlined and never calls them from Python (they cost it 0.1 s to load)."""
    preload(wrap_pi, 0.0)
    preload(rotation_zyx, 0.0, 0.0, 0.0)
