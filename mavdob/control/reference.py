"""The position reference the core flies: a set point, or a path through waypoints at a speed limit.

The paper holds one set point (a step, if the vehicle starts elsewhere).  A step of metres asks for
an acceleration the vehicle cannot give, and the tilt bound and the rotor limits then hold the
command while the observers read the shortfall as a disturbance (issue 7).  With
``[reference] speed_m_s > 0`` the reference instead starts where the vehicle is at the first
sample and moves in a straight line to each target in turn (the set point, then each of
``waypoints_m``), with speed at most ``speed_m_s`` and acceleration at most ``accel_m_s2``
(a trapezoidal speed profile: it brakes at ``accel_m_s2`` to stop on the target), and waits
``dwell_s`` at each target.  The trapezoid's acceleration jumps, and through eq. (31)-(32) and the
command filter a jump of the desired tilt asks for more torque than the rotors give (1.5 N m at
20 rad/s for a 12 deg step in the realistic scenario).  So the path is smoothed by a critically
damped second-order filter of ``smoothing_rad_s`` (discretised by scipy.signal), whose states
supply p_d, p_d' and p_d'' of eq. (28)-(29): p_d'' is continuous and the jerk bounded.

Take-off (``start_on_ground``): the vehicle starts on the ground, where the ground, not the
disturbance, holds it; an observer running there integrates the ground's reaction as a
disturbance (a 72 rad/s^2 pitch estimate after 1 s, issue 7).  The observers are held (no
integration, zero estimate) until the vehicle is airborne: measured height above the first sample's
height more than ``AIRBORNE_HEIGHT_M``.

Landing (``land``): after the last target and its dwell, the reference descends at the speed
limit (PX4's MPC_LAND_SPEED default is 0.7 m/s) towards ``LANDING_DEPTH_M`` below the take-off
height.  Back within ``AIRBORNE_HEIGHT_M`` of that height, the observers are held again
(touch-down): running on, the attitude observer read the ground's contact as a disturbance and
tipped the vehicle by 23 deg (proposed DOB, takeoff scenario).  The vehicle is landed once the
reference is ``LANDED_GAP_M`` below it and it has stopped (``LANDED_SPEED_M_S``), the ground
holding it; then the core asks for zero thrust and torque, which the mixer grants as idle rotors.
(Idling at once from 5 cm dropped it at 1.07 m/s.)  Disarming is the node's.
"""

from __future__ import annotations

import math

import numpy as np


from mavdob._jit import assign, jit
from mavdob.config import ReferenceSpec
from mavdob.control import design_cache

# 5 cm: five times the position noise of the scenarios (1 cm std), and well inside the landing-gear
# stroke of nothing: a vehicle that high has left the ground.  Our choice.
AIRBORNE_HEIGHT_M = 0.05
# A landing descends towards this far below the take-off height, at the speed limit.
LANDING_DEPTH_M = 1.0
N_CONSTANTS = 15  # rc[0:15] below; the waypoints follow, 3 numbers each
N_STATE = 20
# Landed: the reference has gone this far below the vehicle, which the ground holds.  Our choice
# (four times the airborne height).
LANDED_GAP_M = 0.2
LANDED_SPEED_M_S = 0.1  # and it has stopped: five times the velocity noise (2 cm/s std)
ON_GROUND, AIRBORNE, LANDED, TOUCHDOWN = 0.0, 1.0, 2.0, 3.0  # rs[9]


@jit
def reference_step(pos_m, vel_m_s, setpoint_m, rc, rs, pos_d, vel_d, acc_d) -> float:
    """One control period of the reference; returns the flight phase: ON_GROUND (before take-off),
    AIRBORNE (the observers run), TOUCHDOWN (landing, within the airborne height of the ground:
    observers held) or LANDED.

    rc: (speed, accel, dwell, dt, number of waypoints, start on ground, airborne height, the
    smoothing filter's Ad (4, row-major), Bd (2) and w, land, waypoints...).  rs, advanced in place:
    (started, target index, dwell left, smoothed position (3), path velocity (3), phase, start
    height, path position (3), smoothed velocity (3), p_d as flown (3)).  Writes p_d to pos_d and
    rs[17:20], p_d' to vel_d and p_d'' to acc_d."""
    speed, amax, dwell, dt, n_wp = rc[0], rc[1], rc[2], rc[3], int(rc[4])
    if rs[0] == 0.0:
        rs[0], rs[1], rs[2] = 1.0, 0.0, dwell
        assign(rs[3:6], pos_m)
        assign(rs[11:14], pos_m)
        for i in range(3):
            rs[6 + i], rs[14 + i] = 0.0, 0.0
        rs[9] = ON_GROUND if rc[5] > 0.0 else AIRBORNE
        rs[10] = pos_m[2]
    if rs[9] == ON_GROUND and pos_m[2] - rs[10] > rc[6]:
        rs[9] = AIRBORNE
    for i in range(3):
        vel_d[i], acc_d[i] = 0.0, 0.0
    if not speed > 0.0:  # a set point: the paper's reference
        for i in range(3):
            pos_d[i] = rs[17 + i] = setpoint_m[i]
        return rs[9]
    # The path: a trapezoidal speed profile along the straight line to the target.
    # (Scalars, not arrays: this runs every sample.)
    k = int(rs[1])
    last = min(k, n_wp)
    t0, t1, t2 = (setpoint_m[0], setpoint_m[1], setpoint_m[2]) if last == 0 else (
        rc[N_CONSTANTS + 3 * last - 3], rc[N_CONSTANTS + 3 * last - 2], rc[N_CONSTANTS + 3 * last - 1])
    if k > n_wp:  # landing: straight down, towards below the take-off height
        t2 = rs[10] - LANDING_DEPTH_M
    g0, g1, g2 = t0 - rs[11], t1 - rs[12], t2 - rs[13]
    dist = math.sqrt(g0**2 + g1**2 + g2**2)
    s_old = math.sqrt(rs[6] ** 2 + rs[7] ** 2 + rs[8] ** 2)
    if dist == 0.0:
        rs[2] -= dt
        if rs[2] <= 0.0 and (k < n_wp or (k == n_wp and rc[14] > 0.0)):
            rs[1], rs[2] = k + 1.0, dwell
        s_new = 0.0
    else:
        s_want = min(speed, math.sqrt(2.0 * amax * dist))
        s_new = min(max(s_want, s_old - amax * dt), s_old + amax * dt)
    arrived = s_new * dt >= dist
    w = rc[13]
    for i in range(3):
        target, gap = (t0, g0) if i == 0 else ((t1, g1) if i == 1 else (t2, g2))
        rs[6 + i] = 0.0 if arrived else s_new * gap / dist
        r = target if arrived else rs[11 + i] + rs[6 + i] * dt
        rs[11 + i] = r
        # The smoothing filter p'' = w^2 (r - p) - 2 w p' (zero-order hold on r)
        p, pd = rs[3 + i], rs[14 + i]
        pos_d[i], rs[17 + i], vel_d[i] = p, p, pd
        acc_d[i] = w * w * (r - p) - 2.0 * w * pd
        rs[3 + i] = rc[7] * p + rc[8] * pd + rc[11] * r
        rs[14 + i] = rc[9] * p + rc[10] * pd + rc[12] * r
    if rs[9] == AIRBORNE and k > n_wp and pos_m[2] - rs[10] < rc[6]:
        rs[9] = TOUCHDOWN
    if rs[9] == TOUCHDOWN and pos_m[2] - pos_d[2] > LANDED_GAP_M and abs(vel_m_s[2]) < LANDED_SPEED_M_S:
        rs[9] = LANDED
    return rs[9]


def reference_arrays(spec: ReferenceSpec, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(rc, rs) of ``reference_step`` for a scenario's [reference] table."""
    w = spec.smoothing_rad_s
    A, B = np.array([[0.0, 1.0], [-w * w, -2.0 * w]]), np.array([[0.0], [w * w]])
    Ad, Bd, *_ = design_cache.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt_s, method="zoh")
    wp = np.asarray(spec.waypoints_m, dtype=float).reshape(-1)
    rc = np.array([spec.speed_m_s, spec.accel_m_s2, spec.dwell_s, dt_s, len(spec.waypoints_m),
                   1.0 if spec.start_on_ground else 0.0, AIRBORNE_HEIGHT_M, *Ad.ravel(), *Bd[:, 0], w,
                   1.0 if spec.land else 0.0, *wp])
    return rc, np.zeros(N_STATE)
