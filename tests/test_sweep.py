"""Sweeps (studies/sweep.py, ``mavdob sweep``): the spec is checked, every observer flies each draw,
and the rows do not depend on how the work is spread (one process, two processes, a Dask cluster)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from mavdob.config import ConfigError, load_scenario
from mavdob.studies import batch, sweep

SPEC = """
scenario = "paper"
observers = ["conventional", "proposed"]
seed = 4
duration_s = 0.4
settle_time_s = 0.2
samples = 3
batch_size = 2
[vary]
"uncertainty.mass_factor" = [0.7, 1.3]
"disturbance.frequency_factor" = { grid = [1.0, 1.25] }
[pass]
rms_phi_deg = 1.0
"""


@pytest.fixture
def spec(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    return sweep.load_spec(path)


def same_rows(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for key in a:
        x, y = np.asarray(a[key]), np.asarray(b[key])
        equal = np.array_equal(x, y, equal_nan=True) if x.dtype.kind == "f" else np.array_equal(x, y)
        assert equal, key


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "spec.toml"
    path.write_text(SPEC)
    spec = sweep.load_spec(path)
    return spec, sweep.run_sweep(spec, workers=1, progress=False)


def test_every_sample_flies_every_observer_on_its_draw(local_rows):
    spec, rows = local_rows
    assert spec.total == 6 and len(rows["sample"]) == 12
    assert list(rows["observer"][:2]) == ["conventional", "proposed"]
    # both observers of a sample saw the same drawn values; draws repeat across the grid (common random numbers)
    m = rows["uncertainty.mass_factor"]
    assert np.array_equal(m[0::2], m[1::2])
    assert np.array_equal(m[0:6], m[6:12]) and len(set(m[0:6:2])) == 3
    assert np.all((m >= 0.7) & (m <= 1.3))
    assert set(rows["disturbance.frequency_factor"]) == {1.0, 1.25}
    assert set(rows["status"]) <= {"ok", "saturated", "diverged"}
    for key in sweep.RESULT_KEYS[4:]:
        assert np.all(np.isfinite(rows[key][rows["status"] != "diverged"])), key


def test_a_row_is_the_flight_of_its_scenario_and_noise(local_rows):
    """Row 3 (sample 1, proposed) re-flown on its own from its values and noise Generator."""
    spec, rows = local_rows
    values, noise_rng = spec.sample(1)
    sc = spec.scenario(values)
    v = batch.Vehicle(sc, "proposed", noise=batch.draw_noise(noise_rng, sc.steps))
    accs, steps, codes = batch.fly_vehicles([v], v.noise[None], [0])
    whole, _ = batch.metrics_from_acc(accs[0])
    assert rows["observer"][3] == "proposed"
    assert rows["rms_phi_deg"][3] == whole["rms_phi_deg"]
    assert rows["uncertainty.mass_factor"][3] == values["uncertainty.mass_factor"]


def test_the_frequency_factor_moves_the_disturbance_not_the_observer():
    sc = load_scenario("paper")
    off = sweep.scale_frequencies(sc, 1.25)
    for axis in ("x", "phi"):
        assert [t.frequency_hz for t in getattr(off.disturbance, axis)] == pytest.approx(
            [1.25 * t.frequency_hz for t in getattr(sc.disturbance, axis)])
    a, b = batch.Vehicle(sc, "proposed"), batch.Vehicle(off, "proposed")
    assert np.array_equal(a.core.vbdob.filter.M, b.core.vbdob.filter.M)  # the bank keeps its design
    assert np.allclose(b.sim.disturbance.waves[0], 1.25 * a.sim.disturbance.waves[0])


def test_the_rows_do_not_depend_on_the_number_of_processes(local_rows):
    spec, rows = local_rows
    same_rows(sweep.run_sweep(spec, workers=2, progress=False), rows)
    # nor on how the samples are cut into batches (one per task here, two in the local run)
    same_rows(sweep.run_sweep(dataclasses.replace(spec, batch_size=1), workers=2, progress=False), rows)


def test_the_rows_on_a_dask_cluster_equal_the_local_run(local_rows):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    spec, rows = local_rows
    # Two workers on loopback TCP (threads of this process: no interpreter start-up per worker)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = sweep.run_sweep(spec, scheduler=cluster.scheduler_address, progress=False)
    same_rows(remote, rows)


def test_summary_counts_and_quantiles(local_rows):
    spec, rows = local_rows
    s = sweep.summarize(spec, rows)
    for obs in spec.observers:
        mine = rows["observer"] == obs
        phi = rows["rms_phi_deg"][mine]
        assert s[obs]["flights"] == 6
        assert s[obs]["metrics"]["rms_phi_deg"]["median"] == pytest.approx(float(np.median(phi)))
        assert s[obs]["metrics"]["rms_phi_deg"]["p5"] <= s[obs]["metrics"]["rms_phi_deg"]["p95"]
        assert s[obs]["pass_fraction"] == pytest.approx(float(np.mean(phi <= 1.0)))
    assert s["proposed"]["pass_fraction"] > s["conventional"]["pass_fraction"]


@pytest.mark.parametrize(("text", "message"), [
    ('samples = 2\n[vary]\n"uncertainty.mass_factor" = [1.3, 0.7]', "lo < hi"),
    ('[vary]\n"uncertainty.mass_factor" = [0.5, 20.0]', "uncertainty.mass_factor"),  # config allows 0.1-10
    ('[vary]\n"uncertainty.mas_factor" = [0.5, 1.0]', "unknown key 'uncertainty.mas_factor'"),
    ('[vary]\n"uncertainty.mass_factor" = [0.5, 1.0, 2.0]', "grid"),
    ('observers = ["proposed", "bogus"]', "observers"),
    ('sample = 3', "unknown key 'sample'"),
    ('[pass]\nrms_phi = 1.0', "[pass]"),
])
def test_a_bad_spec_is_refused_by_name(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=None) as err:
        sweep.load_spec(path)
    assert message in str(err.value)


def test_the_command_writes_rows_summary_and_figures(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.replace("samples = 3", "samples = 1"))
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "mavdob", "sweep", str(spec), "--out", str(out), "--json",
                           str(out / "summary.json"), "--format", "csv", "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "proposed" in done.stdout and "pass" in done.stdout
    rows = sweep.read_table(out / "rows.csv")
    assert len(rows["sample"]) == 4 and set(rows["observer"]) == {"conventional", "proposed"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["observers"]["proposed"]["flights"] == 2
    assert math.isfinite(summary["observers"]["proposed"]["metrics"]["rms_phi_deg"]["median"])
    if (out / "rms_distributions.png").exists():  # figures need matplotlib (the plot extra)
        assert (out / "stability_map.png").stat().st_size > 0
    bad = subprocess.run([sys.executable, "-m", "mavdob", "sweep", str(tmp_path / "missing.toml")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no such sweep spec" in bad.stderr


def test_the_fast_scenario_build_equals_the_checked_one(spec):
    for i in range(spec.total):
        values, _ = spec.sample(i)
        assert spec.scenario(values) == spec.checked_scenario(values)
    assert spec.scenario(values).uncertainty.mass_factor == values["uncertainty.mass_factor"]


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path):
    import socket

    with socket.socket() as s:  # a loopback port with nothing listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.replace("samples = 3", "samples = 1"))
    done = subprocess.run([sys.executable, "-m", "mavdob", "sweep", str(spec), "--scheduler", f"tcp://127.0.0.1:{port}",
                           "--out", str(tmp_path / "out"), "--no-progress"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert f"no Dask scheduler answered at tcp://127.0.0.1:{port}" in done.stderr
    assert not (tmp_path / "out").exists()
    bad = subprocess.run([sys.executable, "-m", "mavdob", "sweep", str(spec), "--scheduler", "10.0.0.1:8786"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "tcp://HOST:8786" in bad.stderr
