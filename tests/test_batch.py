"""The compiled closed loop (studies/batch.py) flies the numbers of the Python-driven loop.

``run_inprocess`` calls the simulator and the core from Python once per control period;
``run_compiled`` and ``fly_vehicles`` run the same kernels in one compiled loop.  The arithmetic is
the same IEEE arithmetic in the same order and the noise the same draws, so the series must be
equal bit for bit, step by step (tolerance 0), including the step at which a run diverges.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mavdob.config import load_scenario
from mavdob.studies import batch, experiment
from mavdob.studies.experiment import error_metrics, run_compiled, run_inprocess, table2

SERIES = ("t_s", "error", "position_m", "euler_rad", "euler_d_rad", "disturbance", "estimate", "omega_rad_s",
          "saturated", "u_n")


def short(name: str, duration_s: float, **changes):
    if name == "paper-substeps":
        name, changes = "paper", {"physics_substeps": 3, **changes}
    return dataclasses.replace(load_scenario(name), duration_s=duration_s, **changes)


@pytest.mark.parametrize(("scenario", "observer", "duration_s"), [
    ("paper", "proposed", 0.6),
    ("paper", "conventional-matched", 0.3),
    ("paper-substeps", "proposed", 0.3),  # 3 RK4 steps a period: D(t + h) carried to the next step when equal
    ("realistic", "proposed", 2.4),  # rotor limits and motor lag: the mixer saturates (first at step 2339)
    ("px4x", "proposed", 0.3),
    ("paper", "none", 2.0),  # overturns at 1.47 s: the divergence step must agree too
    ("steps", "proposed", 0.6),  # a moving reference: the errors are measured against the path flown
    ("takeoff", "type2", 1.5),  # the ground, and observers held until airborne
    ("paper", "periodic", 0.6),  # delay lines: ring buffers advanced in place inside core_step
    ("paper", "adaptive", 0.6),  # and the adaptive notch's frequency, moving the read position
    ("drift", "internal-model", 0.4),  # a drifting fundamental (warped-time sines)
    ("gust", "proposed", 5.3),  # a step gust starts at 5 s
    ("delay", "internal-model", 1.0),  # 250 Hz, random link delays: commands land between physics steps
    ("delay", "proposed", 3.0),  # ... and saturate
])
def test_compiled_loop_equals_the_python_loop_step_by_step(scenario, observer, duration_s):
    sc = short(scenario, duration_s)
    fast, slow = run_compiled(sc, observer), run_inprocess(sc, observer)
    for name in SERIES:
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.shape == b.shape, name
        assert np.array_equal(a, b), f"{name}: first difference at step {int(np.argmax(np.any((a != b).reshape(len(a), -1), axis=1)))}"
    assert fast.diverged_at_s == slow.diverged_at_s
    if observer == "none":
        assert fast.diverged_at_s is not None and 1.0 < fast.diverged_at_s < 2.0
    if scenario == "realistic":
        assert fast.saturated.any()  # the case exercises the mixer's saturation branch


def test_another_seed_gives_other_noise_and_the_same_agreement():
    sc = short("paper", 0.2)
    a, b = run_compiled(sc, "proposed", seed=5), run_inprocess(sc, "proposed", seed=5)
    assert np.array_equal(a.error, b.error)
    assert not np.array_equal(a.error, run_compiled(sc, "proposed").error)


def test_the_noise_drawn_at_once_is_the_stream_drawn_per_sample():
    one = batch.draw_noise(np.random.default_rng(3), 50)
    rng = np.random.default_rng(3)
    assert np.array_equal(one, np.stack([rng.standard_normal(15) for _ in range(50)]))


def test_table2_flies_the_compiled_loop_with_the_python_loops_numbers():
    sc = short("paper", 0.4)
    fast, _ = table2(sc, ["conventional", "proposed"])
    slow, _ = table2(sc, ["conventional", "proposed"], runner=run_inprocess)
    assert fast == slow


@pytest.mark.parametrize("name", ["paper", "delay"])
def test_table2_draws_the_noise_once_and_it_is_each_flights_own(name):
    """experiment.table2 gives every flight of a seed (each observer, with and without the disturbance)
    one draw of the sensor noise: the same normals each Vehicle draws for itself, with a [link_delay]
    too (its delays come from a child Generator), so the table is the one each flight drawing its own gives."""
    sc = short(name, 0.3)
    quiet = experiment.without_disturbance(sc)
    for scenario, obs in ((sc, "proposed"), (quiet, "proposed"), (sc, "none")):
        own = batch.Vehicle(scenario, obs, np.random.default_rng(sc.seed))
        assert np.array_equal(own.noise, experiment.shared_noise(sc))
    shared, _ = table2(sc, ["none", "proposed"], estimate_noise=True)
    each, _ = table2(sc, ["none", "proposed"], runner=lambda s, o: run_compiled(s, o), estimate_noise=True)
    assert shared == each and "noise_x_m_s2" in shared["observers"]["proposed"]


def vehicles(sc, observers):
    """One sample (one noise draw) flown by several observers, as a sweep batches them."""
    noise = batch.draw_noise(np.random.default_rng(sc.seed), sc.steps)
    return [batch.Vehicle(sc, obs, noise=noise) for obs in observers], noise


def test_a_batch_flown_in_chunks_gives_each_vehicles_own_run():
    sc = short("paper", 2.0, settle_time_s=0.5)
    observers = ["none", "conventional", "proposed", "conventional-matched"]
    vs, noise = vehicles(sc, observers)
    accs, steps, codes = batch.fly_vehicles(vs, noise[None], [0] * len(vs), [(0, 700), (700, 1300), (1300, sc.steps)])
    for i, obs in enumerate(observers):
        ref = run_inprocess(sc, obs)
        assert steps[i] == ref.t_s.size
        assert (codes[i] != batch.FLYING) == (ref.diverged_at_s is not None), obs
        whole, settled = batch.metrics_from_acc(accs[i])
        # Sums in step order against numpy's pairwise sums: equal to rounding
        for got, want in ((whole, error_metrics(ref.t_s, ref.error)), (settled, error_metrics(ref.t_s, ref.error, 0.5))):
            for key, value in want.items():
                assert got[key] == pytest.approx(value, rel=1e-12), (obs, key)
        assert accs[i, batch.METRIC_SATURATED] == ref.saturated.sum()
    assert codes[0] == batch.LEFT_HOVER and codes[2] == batch.FLYING


def test_settle_step_is_the_first_sample_at_or_after_the_settle_time():
    for rate, settle in ((1000.0, 5.0), (300.0, 0.1), (1000.0, 0.0), (977.0, 1.2345)):
        sc = dataclasses.replace(load_scenario("paper"), control_rate_hz=rate, settle_time_s=settle)
        k = batch.settle_step(sc)
        t = np.arange(k + 2) * sc.dt_s
        assert t[k] >= settle and (k == 0 or t[k - 1] < settle)
    assert math.isclose(batch.DIVERGED_ANGLE_RAD, math.pi / 2)


@pytest.mark.parametrize("substeps", [1, 3])
def test_the_disturbance_carried_to_the_next_sample_is_the_one_at_its_time(substeps):
    """The loop reuses a period's D(t + h) as the next sample's D(t) only when the two times are the
    same float; both cases occur (k dt and (k - 1) dt + h differ at about a third of the samples)."""
    from sim_bridge.disturbances import PeriodicDisturbance, periodic

    sc = short("paper", 0.3, physics_substeps=substeps)
    run = run_compiled(sc, "proposed")
    dist = PeriodicDisturbance(sc.disturbance, sc.vehicle)
    h = sc.dt_s / substeps
    ends = [(k - 1) * sc.dt_s + (substeps - 1) * h + h for k in range(1, sc.steps)]
    same = [end == k * sc.dt_s for k, end in zip(range(1, sc.steps), ends)]
    assert any(same) and not all(same)
    for k in range(sc.steps):
        d = np.empty(6)
        periodic(k * sc.dt_s, dist.waves, dist.gains, d)
        assert np.array_equal(run.disturbance[k], d), k


# Counts numba's allocations (NRT statistics, switched on by NUMBA_NRT_STATS before numba starts:
# hence a fresh interpreter) over 10 and over 100 steps of one flight.  The loop's own arrays and the
# arguments' wrappers are made once per call, so a kernel that allocated an array every step would
# make the second count larger by 90 times its allocations.
ALLOCATIONS_PER_CALL = """
import json, sys
import numpy as np
from numba.core.runtime import rtsys
from mavdob.config import load_scenario
from mavdob.studies import batch
sc = load_scenario(sys.argv[1])
v = batch.Vehicle(sc, sys.argv[2], np.random.default_rng(sc.seed))
acc, rec, counts = np.zeros(batch.METRIC_SIZE), batch._not_recorded(), []
# No step: loads the kernel, which starts numba's runtime (and its statistics) before the first count
batch.fly(v.sim_args, v.state, v.omega_held, v.core._kernel_args, v.noise, v.setpoint, 0, 0, v.settle_step, acc, *rec)
for k0, k1 in ((0, 10), (10, 20), (20, 120)):
    before = rtsys.get_allocation_stats().alloc
    batch.fly(v.sim_args, v.state, v.omega_held, v.core._kernel_args, v.noise, v.setpoint, k0, k1, v.settle_step,
              acc, *rec)
    counts.append(rtsys.get_allocation_stats().alloc - before)
print(json.dumps(counts))
"""


@pytest.mark.parametrize(("scenario", "observer"), [("paper", "proposed"), ("realistic", "internal-model"),
                                                  ("paper", "periodic"), ("drift", "adaptive")])
def test_a_control_step_allocates_no_array(scenario, observer):
    import json
    import os
    import subprocess
    import sys

    from mavdob._jit import is_compiled

    if not is_compiled(batch.fly):
        pytest.skip("numba absent or NUMBA_DISABLE_JIT set")
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}
    out = subprocess.run([sys.executable, "-c", ALLOCATIONS_PER_CALL, scenario, observer], env=env, check=True,
                         capture_output=True, text=True).stdout
    ten, ten_again, hundred = json.loads(out)
    assert ten > 0  # the statistics are on: the call's own arrays are counted
    assert ten == ten_again == hundred
