"""A one-line numba kernel, cached on disk (tools/__pycache__): its first call in a fresh process
costs numba's own start-up (its typing and target registries, LLVM, the cache index), which every
program that calls a compiled function pays once, whatever its kernels.  ``bench_sweep.py`` adds
that call to the interpreter that imports ``mavdob table2``'s modules, to tell numba's start-up
from the run's own cost."""

import numba


@numba.njit(cache=True)
def probe(x: float) -> float:
    return x + 1.0
