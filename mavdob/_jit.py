"""The project's one JIT decorator, ``jit``: numba's nopython compiler when numba imports, else nothing.

The per-step numerics (plant, sensors, disturbance, observers, controller, mixer) are module-level
functions of floats and float64 arrays decorated with ``@jit``.  numba compiles that same Python,
so the equations exist once, readable beside the paper.  Without numba (or with the standard
switch NUMBA_DISABLE_JIT=1, handy for pdb) they run as the plain Python they are: the same results
to rounding, about ten times slower.

Conventions that keep the compiled code cheap to call and quick to load:
  - arguments are floats, bools and float64 arrays only (one compiled signature per kernel);
  - results are floats, bools or tuples of floats; arrays come back through ``out`` arguments
    that the caller allocates (returning a new array from compiled code costs more than the
    arithmetic here);
  - fastmath=False: IEEE arithmetic, so compiled and plain Python agree to rounding;
  - error_model="numpy": a float division by zero gives inf or nan, as numpy does, instead of a
    test before every division that raises ZeroDivisionError (the same numbers otherwise; a
    non-finite state is what the loops already check for: ``simulator.all_finite``);
  - matrix-vector products through ``matvec``, not ``@``: in compiled code ``@`` calls BLAS, whose
    call costs several times the arithmetic of our 3x3 to 42x45 products;
  - arrays copied into slices through ``assign(dst, src)``, not ``dst[:] = src``: numba compiles
    an error-message formatter for the latter that alone adds seconds to the first compile.

Cache: compiled kernels are kept on disk (cache=True), so only the first run on a machine compiles.
numba checks a cached kernel against its own file only, not against the files of the kernels it
calls (a documented limitation), and our kernels call across modules (the controller core calls
the observers', the controller's and the mixer's).  So the cache lives in a directory named after
a hash of every file that defines kernels (KERNEL_SOURCES): an edit to any of them starts a fresh
cache instead of running stale machine code.  The directory is mavdob/__pycache__/numba-<hash>
(or <hash> under NUMBA_CACHE_DIR when that is set); old ones can be deleted at any time.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

import numpy as np

# Every file with a @jit function, relative to the directory that holds the two packages.
KERNEL_SOURCES = (
    "mavdob/_jit.py",
    "mavdob/frames.py",
    "mavdob/control/filters.py",
    "mavdob/control/periodic.py",
    "mavdob/control/laws.py",
    "mavdob/control/reference.py",
    "mavdob/control/mixer.py",
    "mavdob/control/core.py",
    "sim_bridge/model.py",
    "sim_bridge/disturbances.py",
    "sim_bridge/sensors.py",
    "sim_bridge/simulator.py",
    "sim_bridge/link_delay.py",
    "mavdob/studies/batch.py",
)
_ROOT = Path(__file__).resolve().parent.parent
_SOURCES = {(_ROOT / s).resolve() for s in KERNEL_SOURCES}

try:
    import numba
except ImportError:  # pragma: no cover - exercised only on machines without numba
    numba = None


def _fingerprint() -> str:
    h = hashlib.sha256()
    for s in KERNEL_SOURCES:
        p = _ROOT / s
        h.update(s.encode())
        h.update(p.read_bytes() if p.exists() else b"")
    return h.hexdigest()[:16]


_FINGERPRINT = _fingerprint()


def cache_directory() -> Path:
    """mavdob/__pycache__/numba-<hash> (or <hash> under NUMBA_CACHE_DIR): the kernels' cache, and
    the designed observer filters' (control/design_cache.py).  Not created here."""
    saved = numba.config.CACHE_DIR if numba is not None else None
    base = Path(saved) if saved else _ROOT / "mavdob" / "__pycache__"
    return base / f"numba-{_FINGERPRINT}"


@contextlib.contextmanager
def _cache_dir():
    """numba reads CACHE_DIR when a kernel is decorated; set it for our kernels only."""
    saved = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(cache_directory())
    try:
        yield
    finally:
        numba.config.CACHE_DIR = saved


def jit(fn):
    """Compile ``fn`` with numba (nopython, cached, IEEE arithmetic, numpy's error model); the
    identity without numba.

    Kernels are inlined into the kernels that call them (numba's ``inline="always"``): numba takes
    a reference on every array argument of a call and drops it at the return, an atomic add each,
    and on the loop's ~150 array arguments per control step these cost more than the arithmetic
    (perf: about 60 % of the loop's CPU time).  Inlined, the pairs fall within one function and
    numba's reference-count pruning removes them.  The same operations run in the same order, so
    the numbers do not change.  numba cannot inline a call with ``*args``: pass a tuple instead
    (core_step's ``core``).  Called from Python, every kernel is compiled on its own as before.

    The compiled kernel keeps the plain function as ``fn.py_func``."""
    if Path(fn.__code__.co_filename).resolve() not in _SOURCES:
        raise RuntimeError(f"{fn.__code__.co_filename} defines a kernel: list it in mavdob/_jit.py KERNEL_SOURCES")
    if numba is None:
        return fn
    with _cache_dir():
        return numba.njit(cache=True, fastmath=False, error_model="numpy", inline="always")(fn)


def is_compiled(fn) -> bool:
    """True when ``fn`` is a numba kernel (numba present and the JIT not disabled)."""
    return hasattr(fn, "py_func")


_PRELOAD = [True]


def preload(kernel, *args) -> None:
    """Call ``kernel`` once on throwaway arguments, so that it is loaded (or compiled) now.

    The first call of a kernel in a process reads it from the cache, and the first of all starts
    numba: about 0.2 s together, which a real-time loop must not pay at its first samples (the
    MAVLink simulator's clock runs on while the controller waits).  Nothing to do without numba,
    or inside ``without_preload``."""
    if preloading(kernel):
        kernel(*args)


def preloading(kernel) -> bool:
    """True when ``preload(kernel, ...)`` would call it: build its throwaway arguments only then."""
    return _PRELOAD[-1] and is_compiled(kernel)


@contextlib.contextmanager
def without_preload():
    """Objects built inside do not preload their kernels: for the compiled loop (studies/batch.py),
    which never calls them from Python (its own kernel holds their code), and would pay about
    15 ms a kernel to load each from the cache for nothing."""
    _PRELOAD.append(False)
    try:
        yield
    finally:
        _PRELOAD.pop()


@jit
def matvec(A, x):
    """A @ x as a plain loop (see the module docstring).  Column by column, so that a column-major A
    is read in memory order and the rows are summed side by side; each y[i] still adds its terms
    in the order of j, as a dot product does."""
    y = np.empty(A.shape[0])
    matvec_into(A, x, y)
    return y


@jit
def matvec_into(A, x, y) -> None:
    """``matvec`` written to y (A.shape[0] long), for kernels that run every sample (no allocation)."""
    for i in range(A.shape[0]):
        y[i] = 0.0
    for j in range(A.shape[1]):
        xj = x[j]
        for i in range(A.shape[0]):
            y[i] += A[i, j] * xj


@jit
def assign(dst, src) -> None:
    """dst[:] = src for 1-D arrays of the same length (see the module docstring)."""
    for i in range(dst.size):
        dst[i] = src[i]


def borrowed(x):
    """x (an array, or a tuple of arrays and scalars) with every array as a borrowed alias: the
    same data, shape and strides, and no owner (numba's meminfo null), of the same numba type.
    In plain Python (and without numba), x itself.

    Why: numba counts references to an array's owner on every view it makes (``values[0:3]``,
    ``stages[i]``, a tuple's member unpacked, an inlined kernel's argument) and on every variable
    that holds one, an atomic add each (~20 cycles), which its pruning pass removes only within
    simple control flow.  perf on the compiled loop (studies/batch.py: NRT_incref and NRT_decref)
    put 60 % of its CPU time there.  On an alias without owner they are a test of a null pointer.
    The caller must keep the owner alive while the alias is used: a kernel's arguments are (the
    caller from Python holds them); an array the kernel allocates is, up to a later use of it
    (``keep_alive``).  Nothing that holds an alias may outlive the kernel."""
    return x


def keep_alive(arrays) -> None:
    """A use of ``arrays`` (an array or a tuple of them) that computes nothing: numba releases a
    variable after its last use, so this keeps an array alive (and its ``borrowed`` aliases valid)
    up to here.  Nothing to do in plain Python."""


if numba is not None:
    from numba.core import cgutils, types
    from numba.extending import intrinsic, overload
    from numba.np.arrayobj import make_array

    def _borrow_value(context, builder, typ, value):
        """The same array with no owner (meminfo and parent null); tuples member by member."""
        if isinstance(typ, types.Array):
            a = make_array(typ)(context, builder, value=value)
            a.meminfo = cgutils.get_null_value(a.meminfo.type)
            a.parent = cgutils.get_null_value(a.parent.type)
            return a._getvalue()
        if isinstance(typ, types.BaseTuple):
            return context.make_tuple(builder, typ, [_borrow_value(context, builder, t, builder.extract_value(value, i))
                                                     for i, t in enumerate(typ)])
        return value

    @intrinsic
    def _borrowed(typingctx, x):
        def codegen(context, builder, sig, args):
            return _borrow_value(context, builder, sig.args[0], args[0])

        return x(x), codegen

    @intrinsic
    def _kept(typingctx, arrays):
        def codegen(context, builder, sig, args):
            return context.get_dummy_value()

        return types.none(arrays), codegen

    @overload(borrowed, inline="always")
    def _borrowed_overload(x):
        return lambda x: _borrowed(x)

    @overload(keep_alive, inline="always")
    def _keep_alive_overload(arrays):
        return lambda arrays: _kept(arrays)
