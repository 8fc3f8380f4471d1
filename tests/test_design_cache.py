"""control/design_cache.py: a design read back from disk is the design, and a bad file is replaced."""

import dataclasses

import numpy as np
import pytest

from mavdob import _jit
from mavdob.config import load_scenario
from mavdob.control import design_cache, observers


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(_jit, "cache_directory", lambda: tmp_path)
    observers._designed.cache_clear()
    yield tmp_path
    observers._designed.cache_clear()


def filters_of(kind, spec, dt_s=1e-3):
    return observers.AccelerationDOB(kind, spec, dt_s).filter, observers.VelocityDOB(kind, spec, dt_s).filter


def test_the_second_run_reads_the_first_runs_design(cache_dir, monkeypatch):
    spec = load_scenario("paper").observers
    designed = filters_of("proposed", spec)
    assert observers.AccelerationDOB("none", spec, 1e-3).filter is None
    assert len(list(cache_dir.glob("design-*.npz"))) == 3  # the AbDOB's and the VbDOB's, and "none"
    observers._designed.cache_clear()  # a new process: nothing in memory

    def no_design(*args):
        raise AssertionError("designed again instead of read from disk")

    monkeypatch.setattr(observers, "_design", no_design)
    read = filters_of("proposed", spec)
    for a, b in zip(designed, read):
        for m in (*design_cache.MATRICES, "M"):
            assert np.array_equal(getattr(a, m), getattr(b, m)), m
        assert not np.shares_memory(a.x, b.x) and not b.x.any()  # each observer its own state
    assert observers.AccelerationDOB("none", spec, 1e-3).filter is None  # read as "no filter"


def test_other_inputs_are_another_design(cache_dir):
    spec = load_scenario("paper").observers
    a = filters_of("proposed", spec)[1]
    wider = dataclasses.replace(spec, proposed_lpf=dataclasses.replace(spec.proposed_lpf, phi=40.0))
    b = filters_of("proposed", wider)[1]
    assert not np.array_equal(a.Ad, b.Ad)
    assert not np.array_equal(a.Ad, filters_of("proposed", spec, 2e-3)[1].Ad)


def test_a_corrupt_or_truncated_file_is_designed_again_and_replaced(cache_dir):
    spec = load_scenario("paper").observers
    good = filters_of("conventional", spec)
    files = sorted(cache_dir.glob("design-*.npz"))
    files[0].write_bytes(b"not a zip file")
    files[1].write_bytes(files[1].read_bytes()[:40])
    observers._designed.cache_clear()
    again = filters_of("conventional", spec)
    for a, b in zip(good, again):
        assert np.array_equal(a.Ad, b.Ad) and np.array_equal(a.M, b.M)
    observers._designed.cache_clear()
    assert all(np.load(f)["Ad"].size for f in files)  # rewritten whole


def test_an_unwritable_directory_costs_the_design_not_the_run(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the directory would be")
    monkeypatch.setattr(_jit, "cache_directory", lambda: blocker / "sub")
    observers._designed.cache_clear()
    try:
        assert filters_of("proposed", load_scenario("paper").observers)[1].M.shape[1] == 3
    finally:
        observers._designed.cache_clear()


def test_a_sweep_over_an_observer_key_does_not_fill_the_disk(cache_dir, monkeypatch):
    monkeypatch.setattr(design_cache, "MAX_FILES", 6)
    spec = load_scenario("paper").observers
    for i in range(8):  # 8 conventional designs x 2 observers = 16 files written
        cutoff = dataclasses.replace(spec.conventional_cutoff, phi=10.0 + i)
        filters_of("conventional", dataclasses.replace(spec, conventional_cutoff=cutoff))
    assert 3 <= len(list(cache_dir.glob("design-*.npz"))) <= 6


def test_cont2discrete_is_scipys_read_back(cache_dir, monkeypatch):
    """The set-up's discretisations (command filter, reference, yaw-rate prefilter) are read from disk
    on a later run, equal to scipy.signal.cont2discrete bit for bit, without calling it."""
    import sys

    from scipy import signal

    design_cache._DISCRETISED.clear()
    monkeypatch.delitem(sys.modules, "scipy.signal")  # as in a run that has not imported it: kept on disk
    w = 40.0
    system = (np.array([[0.0, 1.0], [-w * w, -2.0 * w]]), np.array([[0.0], [w * w]]), np.eye(2), np.zeros((2, 1)))
    want = {m: signal.cont2discrete(system, 1e-3, method=m) for m in ("zoh", "bilinear")}
    for method in want:
        got = design_cache.cont2discrete(system, 1e-3, method=method)
        assert all(np.array_equal(a, b) for a, b in zip(want[method][:4], got[:4])) and got[4] == 1e-3
        got[0][0, 0] = 99.0  # a caller's copy: the next caller gets scipy's arrays
        assert np.array_equal(design_cache.cont2discrete(system, 1e-3, method=method)[0], want[method][0])
    assert len(list(cache_dir.glob("design-*.npz"))) == 2
    design_cache._DISCRETISED.clear()  # a new process: nothing in memory, the files are there

    def not_again(*args, **kwargs):
        raise AssertionError("discretised again instead of read from disk")

    real = signal.cont2discrete
    monkeypatch.setattr(signal, "cont2discrete", not_again)
    for method in want:
        again = design_cache.cont2discrete(system, 1e-3, method=method)
        assert all(np.array_equal(a, b) for a, b in zip(want[method][:4], again[:4]))
    with pytest.raises(AssertionError, match="discretised again"):  # another period: another design
        design_cache.cont2discrete(system, 2e-3, method="zoh")
    # A cold run keeps every one it makes, also once scipy.signal is imported (the first design
    # imports it): the next run then reads them all.
    monkeypatch.setitem(sys.modules, "scipy.signal", signal)
    monkeypatch.setattr(signal, "cont2discrete", real)
    monkeypatch.setattr(design_cache, "_discretised_writes", 0)
    for dt_s in (3e-3, 4e-3, 5e-3):
        design_cache.cont2discrete(system, dt_s, method="zoh")
    assert len(list(cache_dir.glob("design-*.npz"))) == 5 and design_cache._discretised_writes == 3
    # Past DISCRETISED_WRITES_MAX new files a process keeps them in memory only (no file per sample
    # of a sweep over a controller key), and still reads the files that are there.
    monkeypatch.setattr(design_cache, "DISCRETISED_WRITES_MAX", 3)
    design_cache._DISCRETISED.clear()
    design_cache.cont2discrete(system, 6e-3, method="zoh")
    assert len(list(cache_dir.glob("design-*.npz"))) == 5 and len(design_cache._DISCRETISED) == 1
    monkeypatch.setattr(signal, "cont2discrete", not_again)
    again = design_cache.cont2discrete(system, 3e-3, method="zoh")
    assert np.array_equal(again[0], real(system, 3e-3, method="zoh")[0])
    design_cache._DISCRETISED.clear()


def test_a_warm_table2_imports_no_scipy_signal(tmp_path):
    """`mavdob table2` with its designs on disk (a second run) never imports scipy.signal or
    scipy.optimize (1 s of its 2 s): every design and discretisation is read back.  The designs go
    to an empty directory, so the first run makes them all (the kernels stay in their cache): one
    cold run warms the next whole."""
    import subprocess
    import sys

    from link_harness import REPO

    code = ("import sys, contextlib, io\nfrom pathlib import Path\nfrom mavdob.commands.cli import main\n"
            "from mavdob.control import design_cache\nreal = design_cache.path_for\n"
            "design_cache.path_for = lambda key, code=design_cache.OBSERVER_CODE: Path(sys.argv[1]) / real(key, code).name\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    main(['table2', '--duration', '0.05', '--observers', 'none,proposed,periodic,adaptive,internal-model'])\n"
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.signal', 'scipy.optimize'))))")
    runs = [subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout for _ in range(2)]
    assert "scipy.signal" in runs[0] and len(list(tmp_path.glob("design-*.npz"))) > 3, runs[0]
    assert runs[1].strip() == "[]", runs[1]
