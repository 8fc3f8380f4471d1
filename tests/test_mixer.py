"""mavdob.control.mixer: the inverse of eq. (10) and its saturation priority."""

import numpy as np
import pytest

from mavdob.control.mixer import Mixer
from mavdob.params import VehicleParams

LIMITED = VehicleParams(omega_min_rad_s=100.0, omega_max_rad_s=450.0)


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_mixer_inverts_eq_10_inside_the_limits(frame):
    mixer = Mixer(VehicleParams(frame=frame, omega_min_rad_s=100.0, omega_max_rad_s=450.0))
    rng = np.random.default_rng(0)
    for _ in range(50):
        omega = rng.uniform(150.0, 400.0, 4)
        u = mixer.forward(omega)
        cmd = mixer.mix(u)
        assert not cmd.saturated
        assert np.allclose(cmd.omega_rad_s, omega, rtol=1e-12)
        assert np.allclose(cmd.u_achieved, u, rtol=1e-12, atol=1e-15)


def test_reversible_rotors_deliver_negative_thrust_demands():
    mixer = Mixer(VehicleParams())  # the paper's limit-free actuators
    u = np.array([0.5, 3.0, -2.0, 0.4])  # far beyond what a normal rotor set gives at 0.5 N
    cmd = mixer.mix(u)
    assert not cmd.saturated
    assert np.allclose(cmd.u_achieved, u)
    assert (cmd.omega_rad_s < 0).any()


def test_saturation_keeps_roll_pitch_and_gives_up_yaw_first():
    mixer = Mixer(LIMITED)
    hover = mixer.forward(np.full(4, 280.0))
    u = hover + np.array([0.0, 0.3, -0.2, 0.5])  # a yaw torque no rotor drag can produce
    cmd = mixer.mix(u)
    assert cmd.saturated
    assert cmd.u_achieved[0] == pytest.approx(u[0])
    assert cmd.u_achieved[1:3] == pytest.approx(u[1:3])
    assert 0 <= cmd.u_achieved[3] < u[3]
    assert np.all(cmd.omega_rad_s >= 100.0 - 1e-9) and np.all(cmd.omega_rad_s <= 450.0 + 1e-9)


def test_saturation_moves_thrust_to_make_room_for_roll():
    mixer = Mixer(LIMITED)
    b, l = LIMITED.thrust_factor_b, LIMITED.arm_length_m
    # Near-zero thrust demand with a roll torque: rotor 2 would have to go below idle.
    u = np.array([4 * b * 110.0**2, l * b * (200.0**2 - 100.0**2), 0.0, 0.0])
    cmd = mixer.mix(u)
    assert cmd.saturated
    assert cmd.u_achieved[1] == pytest.approx(u[1])
    assert cmd.u_achieved[0] > u[0]


def test_saturation_scales_roll_pitch_when_the_range_cannot_hold_them():
    mixer = Mixer(LIMITED)
    u = mixer.forward(np.full(4, 280.0)) + np.array([0.0, 20.0, 10.0, 0.0])
    cmd = mixer.mix(u)
    ratio = cmd.u_achieved[1:3] / u[1:3]
    assert ratio[0] == pytest.approx(ratio[1])  # direction kept
    assert 0 < ratio[0] < 1
