"""mavdob.control.core: the controller core over a lossy link (samples that never arrive)."""

import dataclasses

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.control.core import ControllerCore
from mavdob.signals import Measurement, interpolate
from sim_bridge.simulator import Simulator

# The robustness runs' rate: real time at 1 kHz is out of reach of three Python processes here.
SCENARIO = dataclasses.replace(load_scenario("paper"), duration_s=4.0, control_rate_hz=500.0)


def fly_with_loss(loss: float, ride_through: bool, seed: int = 3) -> float:
    """3-D position RMS after 1 s, with each sample lost with probability ``loss`` (the vehicle then
    holds the last command, as the simulator does)."""
    rng = np.random.default_rng(seed)
    sim = Simulator(SCENARIO, np.random.default_rng(1))
    core = ControllerCore.from_scenario(SCENARIO, "proposed")
    cmd, previous, lost, errors = None, None, 0, []
    for _ in range(SCENARIO.steps):
        m = sim.measure()
        if cmd is not None and rng.random() < loss:
            lost += 1
        else:
            if ride_through and lost:
                core.ride_through(previous, m, lost)
            cmd, previous, lost = core.update(m), m, 0
        sim.step(cmd.omega_rad_s)
        errors.append(sim.state[0:3] - SCENARIO.reference.setpoint_m)
    e = np.array(errors)[int(1.0 * SCENARIO.control_rate_hz):]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


@pytest.mark.slow
def test_riding_through_lost_samples_holds_hover_up_to_ten_percent_loss():
    clean = fly_with_loss(0.0, True)
    for loss in (0.01, 0.05, 0.10):
        assert fly_with_loss(loss, True) < 2.0 * clean, loss  # the target: within 2x loss-free
    # Without it, the filters read a two-period change as one period's: hover degrades several-fold.
    assert fly_with_loss(0.10, False) > 3.0 * clean


def test_interpolated_measurement_lies_between_and_takes_yaw_the_short_way():
    def meas(t, yaw, x):
        return Measurement(t, np.array([0.0, 0.0, 9.8]), np.zeros(3), np.array([0.0, 0.0, yaw]), np.array([x, 0.0, 1.0]), np.zeros(3))

    mid = interpolate(meas(0.0, 3.1, 0.0), meas(1.0, -3.1, 2.0), 0.5)
    assert mid.time_s == 0.5 and mid.pos_world_m[0] == pytest.approx(1.0)
    assert abs(mid.euler_rad[2]) == pytest.approx(np.pi, abs=1e-9)  # through +-pi, not through 0


def test_update_reads_strided_and_integer_vectors_as_their_float_copies():
    """update calls core_step's compiled overload directly only for contiguous float64 vectors: that
    entry point does not check, and would read a strided view or an integer array wrongly.  Those go
    through numba's dispatcher (as np.asarray), and the commands and observer estimates then agree to
    the bit with those of contiguous float copies of the same numbers."""
    sc = load_scenario("paper")
    rng = np.random.default_rng(7)
    a, b = ControllerCore.from_scenario(sc, "proposed"), ControllerCore.from_scenario(sc, "proposed")
    for k in range(50):
        wide = rng.normal(size=(5, 6)) * 0.1 + np.array([0.0, 0.0, 9.81, 0.0, 0.0, 9.81])
        if k % 10 == 0:
            wide[3] = np.round(wide[3])  # whole numbers: given as an integer array below
        strided = [wide[i, 0::2] for i in range(5)]  # every other element: strides (16,)
        strided[3] = strided[3].astype(np.int64) if k % 10 == 0 else strided[3]
        plain = [np.array(x, dtype=float) for x in strided]
        ca = a.update(Measurement(k * sc.dt_s, *plain))
        cb = b.update(Measurement(k * sc.dt_s, *strided))
        assert np.array_equal(ca.omega_rad_s, cb.omega_rad_s) and ca.saturated == cb.saturated
        assert np.array_equal(a.abdob.estimate_m_s2, b.abdob.estimate_m_s2)
        assert np.array_equal(a.vbdob.estimate_rad_s2, b.vbdob.estimate_rad_s2)
    assert strided[0].strides == (16,)


def test_the_entry_point_is_the_overload_of_this_cores_argument_types():
    """update skips numba's dispatch only through the overload compiled for its own core's tuple:
    a tuple of other types (here one array float32) finds none and would go through the dispatcher."""
    from mavdob.control import core as core_module

    c = ControllerCore.from_scenario(load_scenario("paper"), "proposed")
    if not hasattr(core_module.core_step, "overloads"):
        pytest.skip("numba disabled: core_step is plain Python")
    assert callable(core_module._core_step_entry(c._kernel_args))
    other = list(c._kernel_args)
    i = next(i for i, a in enumerate(other) if isinstance(a, np.ndarray) and a.ndim == 1)
    other[i] = other[i].astype(np.float32)
    assert core_module._core_step_entry(tuple(other)) is None
