"""sim_bridge.model: eq. (1)-(13) as physical facts."""

import math

import numpy as np
import pytest

from mavdob.airframe import allocation_matrix
from mavdob.params import VehicleParams
from sim_bridge.model import QuadrotorModel

NO_DIST = lambda t: np.zeros(6)  # noqa: E731


def test_hover_equilibrium_holds_without_disturbance():
    v = VehicleParams()
    model = QuadrotorModel(v)
    x = model.hover_state((1.0, -2.0, 3.0))
    w = x[12:16].copy()
    for k in range(1000):
        x = model.rk4_step(x, w, k * 1e-3, 1e-3, NO_DIST)
    assert np.allclose(x[0:3], (1.0, -2.0, 3.0), atol=1e-9)
    assert np.allclose(x[3:12], 0.0, atol=1e-9)


def test_rotor_speeds_give_the_forces_of_eq_10():
    v = VehicleParams()
    model = QuadrotorModel(v)
    w = [300.0, 310.0, 320.0, 330.0]
    U1, U2, U3, U4, Om = model.generalized_forces(w)
    b, d, l = v.thrust_factor_b, v.drag_factor_d, v.arm_length_m
    w1, w2, w3, w4 = (wi**2 for wi in w)
    assert U1 == pytest.approx(b * (w1 + w2 + w3 + w4))
    assert U2 == pytest.approx(l * b * (-w2 + w4))
    assert U3 == pytest.approx(l * b * (-w1 + w3))
    assert U4 == pytest.approx(d * (-w1 + w2 - w3 + w4))
    assert Om == pytest.approx(300 - 310 + 320 - 330)
    assert np.allclose(allocation_matrix(v) @ np.array([w1, w2, w3, w4]), [U1, U2, U3, U4])


def test_accelerations_of_eq_21_and_38_40():
    v = VehicleParams()
    model = QuadrotorModel(v)
    phi, theta, psi = 0.1, -0.2, 0.3
    p, q, r = 0.5, -0.4, 0.3
    w = [300.0, 310.0, 320.0, 330.0]
    x = [0, 0, 0, 0, 0, 0, phi, theta, psi, p, q, r, *w]
    d = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    dx = model.derivative(x, w, d)
    U1, U2, U3, U4, Om = model.generalized_forces(w)
    m, g = v.mass_kg, v.gravity_m_s2
    s, c = math.sin, math.cos
    assert dx[3] == pytest.approx((s(psi) * s(phi) + c(psi) * s(theta) * c(phi)) * U1 / m + 0.1)
    assert dx[4] == pytest.approx((-c(psi) * s(phi) + s(psi) * s(theta) * c(phi)) * U1 / m + 0.2)
    assert dx[5] == pytest.approx(-g + c(theta) * c(phi) * U1 / m + 0.3)
    Ixx, Iyy, Izz, JT = v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2, v.rotor_inertia_jt
    assert dx[9] == pytest.approx((Iyy - Izz) / Ixx * q * r - JT * q * Om / Ixx + U2 / Ixx + 0.4)
    assert dx[10] == pytest.approx((Izz - Ixx) / Iyy * p * r + JT * p * Om / Iyy + U3 / Iyy + 0.5)
    assert dx[11] == pytest.approx((Ixx - Iyy) / Izz * p * q + U4 / Izz + 0.6)


def test_euler_kinematics_eq_11_agree_with_rotation_matrix():
    """Integrating eq. (11) must track R' = R [omega]x (a check independent of the Euler formula)."""
    from mavdob.frames import rotation_zyx

    x = [0.0] * 16
    x[6:9] = [0.2, -0.1, 0.5]
    x[9:12] = [0.3, 0.2, -0.4]
    R0 = rotation_zyx(*x[6:9])
    omega = np.array(x[9:12])
    h, n = 1e-4, 2000
    # Equal inertias and no rotor inertia: the body rates stay constant without torque.
    v_sym = VehicleParams(ixx_kg_m2=0.1, iyy_kg_m2=0.1, izz_kg_m2=0.1, rotor_inertia_jt=0.0, omega_min_rad_s=0.0)
    model = QuadrotorModel(v_sym)
    state = np.array(x, dtype=float)
    for k in range(n):
        state = model.rk4_step(state, [0.0] * 4, k * h, h, NO_DIST)
    W = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    from scipy.linalg import expm

    R_expected = R0 @ expm(W * h * n)
    assert np.allclose(rotation_zyx(*state[6:9]), R_expected, atol=1e-8)


def test_motor_lag_is_first_order():
    v = VehicleParams(motor_lag=True, motor_time_constant_s=0.02, omega_min_rad_s=0.0, omega_max_rad_s=1000.0)
    model = QuadrotorModel(v)
    x = model.hover_state()
    w0 = x[12]
    target = np.full(4, w0 + 100.0)
    for k in range(20):  # one time constant at 1 ms
        x = model.rk4_step(x, target, k * 1e-3, 1e-3, NO_DIST)
    assert x[12] == pytest.approx(w0 + 100.0 * (1 - math.exp(-1.0)), rel=1e-4)


def test_rotor_commands_are_clipped_to_the_vehicle_limits():
    v = VehicleParams(omega_min_rad_s=100.0, omega_max_rad_s=450.0)
    model = QuadrotorModel(v)
    assert model.clip_command([0.0, 50.0, 500.0, 300.0]) == [100.0, 100.0, 450.0, 300.0]
