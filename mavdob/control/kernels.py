"""Every compiled kernel the controller process calls, loaded (or compiled) at once, before it is ready.

A kernel's first call in a process loads it from numba's cache (or, on a fresh install, compiles
it): about 0.2 s with numba's own start, seconds when compiling.  A controller that pays that at its
first sample, or at its first failsafe, answers late (issue 12: the first failsafe stalled 5.9 ms on
the mixer and the Euler-rate kernels).  The kernels it calls from Python, found by listing the numba
dispatchers with a signature after a flight through startup, normal, propagated state and failsafe:
``core.core_step`` (observers, laws, mixer inside), ``mixer.mix`` (the failsafe law),
``laws.euler_rates`` (a state brought forward to its sample), and ``frames.rotation_zyx`` and
``frames.wrap_pi`` (dead reckoning, the codec: ``frames.preload_kernels``).
"""

from __future__ import annotations

import time

import numpy as np

from mavdob._jit import preload
from mavdob.config import Scenario
from mavdob.control.core import ControllerCore
from mavdob.control.laws import euler_rates
from mavdob.control.mixer import Mixer
from mavdob.frames import preload_kernels


def load_controller_kernels(scenario: Scenario, observer: str) -> float:
    """Load the controller's kernels (module docstring) for ``scenario`` and ``observer``; returns
    the seconds it took (imports included, so a cold start shows its full cost)."""
    start = time.perf_counter()
    ControllerCore.from_scenario(scenario, observer)  # preloads core_step on its own arrays
    vehicle = scenario.nominal_vehicle()
    Mixer(vehicle).mix(np.array([vehicle.mass_kg * vehicle.gravity_m_s2, 0.0, 0.0, 0.0]))
    preload(euler_rates, np.zeros(3), np.zeros(3))
    preload_kernels()
    return time.perf_counter() - start
