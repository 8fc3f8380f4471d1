"""The compiled kernels compute what their Python source says.

Each kernel is called compiled and as plain Python (``.py_func``) on the same random inputs; the
results, and every array it writes, must agree to 1e-12 relative.  Then a short closed loop runs
with the JIT switched off (NUMBA_DISABLE_JIT=1: every kernel plain Python, as without numba) and
must fly the same numbers.  Skipped where numba is absent: there is only the Python then.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from mavdob import frames
from mavdob.control import core, filters, mixer
from mavdob.control import laws as controller
from mavdob._jit import is_compiled, matvec
from mavdob.config import load_scenario
from mavdob.studies.experiment import run_inprocess
from sim_bridge import disturbances, model, sensors, simulator

pytestmark = pytest.mark.skipif(not is_compiled(matvec), reason="numba absent or NUMBA_DISABLE_JIT set")

RTOL = 1e-12


def assert_same(a, b, what):
    if isinstance(a, np.ndarray) and a.dtype == bool:
        assert np.array_equal(a, b), what
    elif isinstance(a, np.ndarray):
        scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
        assert a.shape == b.shape and np.max(np.abs(a - b), initial=0.0) <= RTOL * scale, what
    elif isinstance(a, tuple):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{what}[{i}]")
    elif isinstance(a, (bool, np.bool_)) or a is None:
        assert a == b, what
    else:
        assert a == pytest.approx(b, rel=RTOL, abs=1e-300), what


def _copy(a):
    # order="K": copies keep the memory layout, so the compiled call uses the production signature
    if isinstance(a, tuple):
        return tuple(_copy(x) for x in a)
    return a.copy(order="K") if isinstance(a, np.ndarray) else a


def _arrays(args):
    """The arrays among args, those inside tuples (core_step's ``core``) included."""
    for a in args:
        if isinstance(a, tuple):
            yield from _arrays(a)
        elif isinstance(a, np.ndarray):
            yield a


def compare(kernel, *args):
    """Run ``kernel`` compiled and as Python on copies of ``args``; compare results and arrays."""
    fast, slow = _copy(args), _copy(args)
    assert_same(kernel(*fast), kernel.py_func(*slow), f"{kernel.__name__} result")
    for i, (x, y) in enumerate(zip(_arrays(fast), _arrays(slow), strict=True)):
        assert_same(x, y, f"{kernel.__name__} array argument {i}")


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_frames_and_matvec(rng):
    for _ in range(20):
        compare(frames.rotation_zyx, *rng.uniform(-3.0, 3.0, 3))
        compare(frames.wrap_pi, float(rng.uniform(-20.0, 20.0)))
        compare(matvec, rng.normal(size=(5, 7)), rng.normal(size=7))
        compare(matvec, np.asfortranarray(rng.normal(size=(42, 45))), rng.normal(size=45))


@pytest.mark.parametrize("observer", ["conventional", "proposed", "internal-model"])
def test_observer_filters(rng, observer):
    c = core.ControllerCore.from_scenario(load_scenario("paper"), observer)
    for f, inputs in ((c.abdob.filter, 3), (c.vbdob.filter, 6)):
        compare(filters.filter_step, f.M, rng.normal(size=f.x.size), rng.normal(size=inputs), np.empty(3))


def test_controller_laws(rng):
    c = core.ControllerCore.from_scenario(load_scenario("paper"), "proposed")
    cf = c.attitude.command_filter
    for _ in range(20):
        compare(controller.euler_rates, rng.uniform(-1.0, 1.0, 3), rng.normal(size=3))
        compare(controller.command_filter_step, rng.normal(size=2), rng.normal(size=2), cf.coeffs, rng.normal(size=(3, 2)),
                bool(rng.integers(2)), np.empty((3, 2)))
        v = [rng.normal(size=3) for _ in range(6)]
        compare(controller.position_law, *v, c.position.constants, np.empty(3))
        compare(controller.attitude_law, rng.uniform(-1.0, 1.0, 3), rng.normal(size=3), rng.normal(size=(3, 2)),
                rng.normal(size=3), c.attitude.constants, np.empty(3), np.empty(3))


def test_mixer_with_and_without_saturation(rng):
    m = mixer.Mixer(load_scenario("realistic").vehicle)
    hover = m.forward(np.full(4, 280.0))
    for scale in (0.01, 0.3, 3.0):
        for _ in range(20):
            u = hover + scale * rng.normal(size=4) * np.array([hover[0], 1.0, 1.0, 0.1])
            compare(mixer.mix, u, m.A, m.A_inv, m.w2_min, m.w2_max, np.empty(4), np.empty(4))


@pytest.mark.parametrize("scenario", ["paper", "realistic", "drift", "gust"])
def test_plant_sensors_and_disturbance(rng, scenario):
    sc = load_scenario(scenario)
    sim = simulator.Simulator(sc, np.random.default_rng(1))
    q, dist, s = sim.model, sim.disturbance, sim.sensors
    for _ in range(10):
        x = sim.state + np.concatenate([rng.normal(size=12) * 0.3, rng.normal(size=4) * 10.0])
        w, d = x[12:16] + rng.normal(size=4), rng.normal(size=6)
        t = float(rng.uniform(0.0, 40.0))
        compare(model.generalized_forces, w, q.alloc, q.spin)
        compare(model.derivative, x, w, d, q.constants, q.alloc, q.spin, np.empty(16))
        compare(model.rk4_step, x, w, d, d + 0.1, d + 0.2, 1e-3, q.constants, q.alloc, q.spin, np.empty(16))
        compare(model.clip, w * 100.0, float(q.w_min), float(q.w_max), np.empty(4))
        compare(disturbances.periodic, t, dist.waves, dist.gains, np.empty(6))
        compare(sensors.sense, x, rng.normal(size=3), rng.normal(size=15), s.std, s.accel_bias, s.gyro_bias, s.g,
                np.empty(15))
        compare(simulator.advance, x, w, t, 5e-4, 2, float(q.w_min), float(q.w_max), q.constants, q.alloc, q.spin,
                dist.waves, dist.gains, np.empty(4), np.empty(16))
        compare(simulator.sample, x, w, t, q.constants, q.alloc, q.spin, dist.waves, dist.gains, rng.normal(size=15),
                s.std, s.accel_bias, s.gyro_bias, s.g, np.empty(6), np.empty(15))


@pytest.mark.parametrize("observer", ["none", "proposed", "internal-model"])
def test_core_step(rng, observer):
    sc = load_scenario("paper")
    sim = simulator.Simulator(sc, np.random.default_rng(1))
    c = core.ControllerCore.from_scenario(sc, observer)
    for k in range(200):  # fill the filters' states with something to compare
        cmd = c.update(sim.measure())
        sim.step(cmd.omega_rad_s)
    m = sim.measure()
    meas = (m.specific_force_body_m_s2, m.omega_body_rad_s, m.euler_rad, m.pos_world_m, m.vel_world_m_s)
    outs = (np.empty(3), np.empty(3), np.empty(3), np.empty(4), np.empty(4), np.empty(4), np.empty(3))
    compare(core.core_step, *meas, c._kernel_args, False, *outs)


@pytest.mark.parametrize("scenario", ["realistic", "delay"])  # delay: link_delay.send and advance_delayed
def test_compiled_closed_loop(scenario):
    """batch.fly, the whole loop (sample, core_step, advance, metrics) compiled and as Python, each
    on a vehicle of its own."""
    from mavdob.studies import batch

    sc = dataclasses.replace(load_scenario(scenario), duration_s=0.05 if scenario == "realistic" else 0.2,
                             settle_time_s=0.02)
    n = sc.steps
    runs = []
    for kernel in (batch.fly, batch.fly.py_func):
        v = batch.Vehicle(sc, "proposed", np.random.default_rng(2))
        rec = (np.empty((n, 16)), np.empty((n, 3)), np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 4)),
               np.zeros(n, dtype=bool), np.empty((n, 4)), np.empty((n, 3)))
        acc = np.zeros(batch.METRIC_SIZE)
        result = kernel(v.sim_args, v.state, v.omega_held, v.core._kernel_args, v.noise, v.setpoint, 0, n,
                        v.settle_step, acc, *rec)
        runs.append((result, v.state, v.omega_held, *v.core._kernel_args, acc, *rec))
    assert_same(runs[0][0], runs[1][0], "fly result")
    for i, (x, y) in enumerate(zip(runs[0][1:], runs[1][1:], strict=True)):
        if isinstance(x, np.ndarray):
            assert_same(x, y, f"fly array {i}")


CLOSED_LOOP = """
import dataclasses, json, sys
from mavdob.config import load_scenario
from mavdob.studies.experiment import run_inprocess
out = {}
for scenario, observer in (("paper", "proposed"), ("realistic", "conventional")):
    sc = dataclasses.replace(load_scenario(scenario), duration_s=0.25)
    out[scenario] = run_inprocess(sc, observer).error.tolist()
json.dump(out, sys.stdout)
"""


def test_closed_loop_without_the_jit_flies_the_same_numbers():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    done = subprocess.run([sys.executable, "-c", CLOSED_LOOP], capture_output=True, text=True, env=env, check=True)
    plain = json.loads(done.stdout)
    for scenario, observer in (("paper", "proposed"), ("realistic", "conventional")):
        sc = dataclasses.replace(load_scenario(scenario), duration_s=0.25)
        compiled = run_inprocess(sc, observer).error
        p = np.array(plain[scenario])
        assert p.shape == compiled.shape
        # Closed-loop: rounding differences may grow a little over 250 steps, never to physics.
        assert np.max(np.abs(p - compiled)) <= 1e-9 * np.max(np.abs(compiled)), scenario
        assert math.isfinite(float(np.sum(p)))


def test_a_kernel_outside_the_listed_files_is_refused():
    """The cache is keyed on KERNEL_SOURCES: a kernel elsewhere could run stale after an edit."""
    from mavdob._jit import jit

    def stray(x):
        return x

    with pytest.raises(RuntimeError, match="KERNEL_SOURCES"):
        jit(stray)


def test_without_preload_builds_the_same_objects_without_calling_kernels(monkeypatch):
    from mavdob import _jit

    calls = []
    monkeypatch.setattr(_jit, "is_compiled", lambda kernel: calls.append(kernel) or False)
    sc = load_scenario("paper")
    with _jit.without_preload():
        quiet = core.ControllerCore.from_scenario(sc, "proposed")
    assert calls == []
    loud = core.ControllerCore.from_scenario(sc, "proposed")
    assert core.core_step in calls  # outside, the core preloads its kernel as before
    for a, b in zip(quiet._kernel_args, loud._kernel_args, strict=True):
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b


def _owner_of():
    """A compiled probe: the address of an array's owner (numba's meminfo), 0 for none."""
    import numba
    from numba.core import types
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array

    @intrinsic
    def meminfo_address(typingctx, a):
        def codegen(context, builder, sig, args):
            arr = make_array(sig.args[0])(context, builder, value=args[0])
            return builder.ptrtoint(arr.meminfo, context.get_value_type(types.intp))

        return types.intp(a), codegen

    return meminfo_address


def test_borrowed_aliases_have_no_owner_and_write_through():
    """_jit.borrowed (what batch.fly flies through): the same data with no owner, so that numba
    counts no references on it; writes reach the caller's arrays, and no reference leaks."""
    import numba

    from mavdob._jit import borrowed, keep_alive

    owner = _owner_of()

    @numba.njit
    def probe(t, a):
        tb, ab = borrowed(t), borrowed(a)
        x, g, y = tb
        for i in range(3):  # through views, as the loop's steps do
            x[i] += g
            ab[1][i] = y[i] * 2.0
        return owner(a), owner(ab), owner(x), owner(ab[1]), owner(t[0])

    @numba.njit
    def scratch(n):
        kept = (np.zeros(n), np.zeros(n))
        u, v = borrowed(kept)
        total = 0.0
        for k in range(100):
            for i in range(n):
                u[i] += 1.0
                v[i] += 2.0
            w = np.full(n, -1.0)  # a fresh allocation each pass: freed memory would be reused
            total += w[0]
        keep_alive(kept)
        return total, u.sum(), v.sum()

    x, y, a = np.zeros(3), np.array([1.0, 2.0, 3.0]), np.zeros((2, 3))
    counts = [sys.getrefcount(o) for o in (x, y, a)]
    for _ in range(100):
        owned_a, borrowed_a, borrowed_x, view_of_borrowed, owned_x = probe((x, 0.5, y), a)
    assert owned_a != 0 and owned_x != 0
    assert borrowed_a == borrowed_x == view_of_borrowed == 0
    assert np.array_equal(x, np.full(3, 50.0)) and np.array_equal(a[1], 2.0 * y) and not a[0].any()
    assert [sys.getrefcount(o) for o in (x, y, a)] == counts
    assert scratch(1000) == (-100.0, 100_000.0, 200_000.0)
    assert borrowed.__module__ == "mavdob._jit" and borrowed(x) is x  # plain Python: the object itself
