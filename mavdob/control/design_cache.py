"""Designed observer filters and discretised set-up matrices kept on disk, so that a run does not
design them again, nor import scipy.signal to do it (about 1 s of a warm ``mavdob table2``'s 2 s).

Designing the observers (the proposed bank's least squares, then scipy's discretisation of every
axis) costs about 0.05-0.1 s of CPU, a quarter of what a 40 s ``mavdob table2`` run costs beyond
its imports.  The result depends only on its inputs (observer kind, ObserverSpec, period) and on
the code and libraries that compute it, so it is kept in the kernels' cache directory
(``_jit.cache_directory``) under a hash of all of these: the inputs' repr, the source of
filters.py and observers.py, and the numpy and scipy versions.  An edit to either file, or another
scipy, gives another key (and filters.py's kernels another directory): a stale design is never read.

Written atomically (a temporary file beside it, then renamed), so a reader sees a whole file or
none.  At most MAX_FILES designs are kept (a sweep that varies an observer key makes a new one
per sample): past that, the oldest half is deleted.  A file that cannot be read (truncated, corrupt, another format) is designed again and
replaced; a directory that cannot be written only costs the design, never the run.

``cont2discrete`` is scipy.signal.cont2discrete kept the same way (the command filter's and the
reference's zero-order holds, the yaw-rate prefilter's Tustin: the same arrays, read back), and
both keep what they read in memory too, so a process reads each file once.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from mavdob import _jit

MATRICES = ("Ad", "Bd", "Cd", "Dd")
MAX_FILES = 256  # each 2-40 kB
OBSERVER_CODE = ("filters.py", "observers.py")  # the files (in control/) whose code makes a design


@functools.lru_cache(maxsize=8)
def _code_fingerprint(code: tuple[str, ...]) -> bytes:
    import scipy  # the package only (a few ms): its version, not scipy.signal

    h = hashlib.sha256(f"numpy {np.__version__} scipy {scipy.__version__}".encode())
    for name in code:
        h.update((Path(__file__).parent / name).read_bytes())
    return h.digest()


def path_for(key: tuple, code: tuple[str, ...] = OBSERVER_CODE) -> Path:
    """The file of a design with these inputs (``repr(key)`` must name every input) made by ``code``."""
    h = hashlib.sha256(_code_fingerprint(code))
    h.update(repr(key).encode())
    return _jit.cache_directory() / f"design-{h.hexdigest()[:24]}.npz"


def cached(key: tuple, design: Callable[[], dict[str, np.ndarray] | None],
           code: tuple[str, ...] = OBSERVER_CODE, write: bool = True,
           written: Callable[[], None] | None = None) -> dict[str, np.ndarray] | None:
    """The arrays ``design()`` returns for ``key`` ({name: array}, e.g. of MATRICES, or None for an
    observer without a filter), read from disk when a run made them before.  ``code``: the files of
    control/ whose source the design depends on (an edit to one is another key).  ``write``: keep
    a new design on disk; ``written()`` is called when one is."""
    path = path_for(key, code)
    try:
        with np.load(path, allow_pickle=False) as f:
            if "none" in f.files:
                return None
            return {m: f[m] for m in f.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        pass  # not there yet, or unreadable: design it (again)
    matrices = design()
    if write:
        _write(path, matrices)
        if written is not None:
            written()
    return matrices


_DISCRETISED: dict[bytes, tuple[np.ndarray, ...]] = {}
_DISCRETISED_MAX = 256  # a sweep over a controller key makes one per sample: forget them past this
# A run of every observer on one scenario discretises fewer than ten systems (command filter,
# reference, yaw-rate prefilter, delay lines); a sweep over a controller key one a sample.
DISCRETISED_WRITES_MAX = 32
_discretised_writes = 0


def _count_discretised_write() -> None:
    global _discretised_writes
    _discretised_writes += 1


def cont2discrete(system: tuple, dt_s: float, method: str = "zoh") -> tuple:
    """scipy.signal.cont2discrete((A, B, C, D), dt_s, method) -> (Ad, Bd, Cd, Dd, dt_s), kept on disk
    and in memory under the inputs' exact bytes: the same arrays scipy returns, without importing
    scipy.signal when a run made them before.  A process writes at most DISCRETISED_WRITES_MAX new
    files, then only memory keeps what it makes (a sweep over a controller key would otherwise write
    a file per sample and push the observers' designs out); below that bound every one is written,
    so that one cold run warms the next whole.  Fresh copies each call (callers may keep them)."""
    arrays = [np.atleast_2d(np.asarray(m, dtype=float)) for m in system]
    h = hashlib.sha256(f"{method} {float(dt_s)!r}".encode())
    for a in arrays:
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    digest = h.digest()
    if digest not in _DISCRETISED:
        def design():
            from scipy import signal

            return dict(zip(MATRICES, signal.cont2discrete(tuple(arrays), dt_s, method=method)[:4]))

        global _discretised_writes
        key = ("cont2discrete", digest.hex())
        if _discretised_writes < DISCRETISED_WRITES_MAX:
            m = cached(key, design, code=(), written=_count_discretised_write)
        else:  # past the bound: a file already there is still read, a new one is not written
            m = cached(key, design, code=(), write=False)
        if len(_DISCRETISED) >= _DISCRETISED_MAX:
            _DISCRETISED.clear()
        _DISCRETISED[digest] = tuple(m[name] for name in MATRICES)
    return (*(a.copy() for a in _DISCRETISED[digest]), dt_s)


def _write(path: Path, matrices: dict[str, np.ndarray] | None) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **(matrices if matrices is not None else {"none": np.zeros(0)}))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        _prune(path.parent)
    except OSError:
        pass  # a read-only install: the design is made again next time


def _prune(folder: Path) -> None:
    """Keep the newest MAX_FILES // 2 designs once there are more than MAX_FILES."""
    files = list(folder.glob("design-*.npz"))
    if len(files) <= MAX_FILES:
        return

    def age(f: Path) -> float:
        try:
            return f.stat().st_mtime
        except OSError:
            return 0.0

    for f in sorted(files, key=age)[: len(files) - MAX_FILES // 2]:
        f.unlink(missing_ok=True)
