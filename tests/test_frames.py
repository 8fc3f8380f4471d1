"""mavdob.frames: NWU/FLU <-> NED/FRD, both ways."""

import numpy as np
import pytest

from mavdob.frames import (
    euler_from_quaternion,
    euler_ned_to_nwu,
    euler_nwu_to_ned,
    euler_nwu_to_ned_floats,
    flip_yz,
    flip_yz_floats,
    flip_yz_pair,
    measurement_nwu_to_ned,
    ned_state_to_nwu,
    quaternion_from_euler,
    rotation_zyx,
)

FLIP = np.diag([1.0, -1.0, -1.0])  # Rx(pi)


@pytest.mark.parametrize("euler", [(0.1, -0.2, 0.3), (-0.5, 0.4, 2.9), (0.0, 0.0, -3.0)])
def test_euler_conversion_is_the_rotation_conjugated_by_rx_pi(euler):
    R_nwu = rotation_zyx(*euler)
    R_ned = rotation_zyx(*euler_nwu_to_ned(euler))
    assert np.allclose(R_ned, FLIP @ R_nwu @ FLIP)
    assert np.allclose(euler_ned_to_nwu(euler_nwu_to_ned(euler)), euler)


def test_vectors_round_trip_and_gravity_points_down_in_ned():
    v = np.array([1.0, 2.0, 3.0])
    assert np.allclose(flip_yz(flip_yz(v)), v)
    assert flip_yz([0.0, 0.0, -9.8])[2] == pytest.approx(9.8)  # gravity: -z up is +z down


def test_body_vector_maps_consistently_with_the_rotation():
    euler = (0.2, 0.1, -0.7)
    f_flu = np.array([0.3, -0.2, 9.5])
    world_nwu = rotation_zyx(*euler) @ f_flu
    world_ned = rotation_zyx(*euler_nwu_to_ned(euler)) @ flip_yz(f_flu)
    assert np.allclose(flip_yz(world_nwu), world_ned)


def test_heading_east_in_ned_is_yaw_minus_90_deg_in_nwu():
    assert euler_ned_to_nwu((0.0, 0.0, np.pi / 2))[2] == pytest.approx(-np.pi / 2)


@pytest.mark.parametrize("euler", [(0.1, -0.2, 0.3), (-1.0, 0.5, -2.0)])
def test_quaternion_round_trip(euler):
    assert np.allclose(euler_from_quaternion(quaternion_from_euler(*euler)), euler)


def test_zero_quaternion_is_refused():
    with pytest.raises(ValueError):
        euler_from_quaternion((0.0, 0.0, 0.0, 0.0))


def test_one_array_conversions_give_the_numbers_of_flip_yz_and_euler_ned_to_nwu():
    """The controller's per-sample decoders convert a message's vectors in one call
    (flip_yz_pair, ned_state_to_nwu): bit for bit what flip_yz and euler_ned_to_nwu give, each vector."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        v = rng.normal(size=12) * [1, 1, 4, 1, 1, 1, 10, 10, 10, 3, 3, 3]
        v[2] = rng.uniform(-np.pi, np.pi)
        pair = flip_yz_pair(*v[:6])
        np.testing.assert_array_equal(pair[0:3], flip_yz(v[0:3]))
        np.testing.assert_array_equal(pair[3:6], flip_yz(v[3:6]))
        state = ned_state_to_nwu(*v)
        np.testing.assert_array_equal(state[0:3], euler_ned_to_nwu(v[0:3]))
        for k in (3, 6, 9):
            np.testing.assert_array_equal(state[k:k + 3], flip_yz(v[k:k + 3]))


def test_the_encoders_float_conversions_give_the_numbers_of_flip_yz_and_euler_nwu_to_ned():
    """The Measurement encoders (codec.encode_*) convert on Python floats (flip_yz_floats, euler_nwu_to_ned_floats):
    bit for bit what the array functions give, and back through euler_ned_to_nwu to the angles."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        v = rng.normal(size=3) * 10
        assert flip_yz_floats(v) == list(flip_yz(v))
        euler = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)])
        ned = euler_nwu_to_ned_floats(euler)
        assert all(type(a) is float for a in ned)
        np.testing.assert_array_equal(ned, euler_nwu_to_ned(euler))
        np.testing.assert_allclose(euler_ned_to_nwu(np.array(ned)), euler, rtol=0, atol=1e-15)


def test_the_encoders_one_call_conversion_gives_the_numbers_of_flip_yz_and_euler_nwu_to_ned():
    """The simulator's encoders convert a Measurement's five vectors in one compiled call
    (measurement_nwu_to_ned): bit for bit what the array functions give, also at the yaw wrap's
    edges (+-pi, +-0), and back through euler_ned_to_nwu to the angles."""
    rng = np.random.default_rng(4)
    yaws = list(rng.uniform(-4.0, 4.0, 300)) + [np.pi, -np.pi, 0.0, -0.0, 3 * np.pi, np.nextafter(np.pi, 0), 1e-300]
    for psi in yaws:
        f, w, p, v = (rng.normal(size=3) * 10 for _ in range(4))
        euler = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), psi])
        out = np.empty(15)
        measurement_nwu_to_ned(f, w, euler, p, v, out)
        want = np.concatenate([flip_yz(f), flip_yz(w), euler_nwu_to_ned(euler), flip_yz(p), flip_yz(v)])
        assert out.tobytes() == want.tobytes(), psi  # bit for bit, the sign of a zero included
        assert euler_nwu_to_ned_floats(euler) == tuple(out[6:9].tolist())
        if abs(psi) < 3.14:  # [-pi, pi) wraps the angles next to +pi to -pi
            np.testing.assert_allclose(euler_ned_to_nwu(out[6:9]), euler, rtol=0, atol=4 * np.spacing(np.pi))

