"""Figures of a Table II study (mavdob.studies.plots): every file a real PNG, and the Bode data sound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from mavdob.studies import plots  # noqa: E402
from mavdob.config import load_scenario  # noqa: E402
from mavdob.studies.experiment import run_inprocess  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
OBSERVERS = ("conventional", "proposed")


@pytest.fixture(scope="module")
def short_paper():
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=0.5)
    return scenario, {obs: run_inprocess(scenario, obs) for obs in OBSERVERS}


def _assert_pngs(paths):
    assert paths
    for path in paths:
        assert path.exists(), path
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC, path
        assert len(data) > 5_000, f"{path} is only {len(data)} bytes"


def test_write_figures_writes_real_pngs(short_paper, tmp_path):
    scenario, results = short_paper
    paths = plots.write_figures(scenario, results, tmp_path / "figs")
    _assert_pngs(paths)
    names = {p.name for p in paths}
    for expected in ("fig06_disturbance_position.png", "fig07_disturbance_attitude.png", "fig08_x.png",
                     "fig10_z.png", "fig11_roll.png", "fig13_yaw.png", "fig14_position_errors.png",
                     "estimate_conventional.png", "estimate_proposed.png",
                     "bode_x.png", "bode_z.png", "bode_phi.png"):
        assert expected in names
    assert all(p.parent == tmp_path / "figs" for p in paths)


def test_write_figures_handles_a_diverged_run_and_no_observer(short_paper, tmp_path):
    scenario, results = short_paper
    r = results["conventional"]
    m = r.t_s.size // 3
    cut = {f.name: getattr(r, f.name) for f in dataclasses.fields(r)}
    for name in ("t_s", "error", "position_m", "euler_rad", "euler_d_rad", "disturbance", "estimate",
                 "omega_rad_s", "saturated"):
        cut[name] = cut[name][:m]
    diverged = dataclasses.replace(r, **{**cut, "observer": "none", "diverged_at_s": float(r.t_s[m - 1])})
    paths = plots.write_figures(scenario, {"none": diverged, "proposed": results["proposed"]}, tmp_path)
    _assert_pngs(paths)
    names = {p.name for p in paths}
    assert "estimate_none.png" not in names
    assert "bode_z.png" in names


@pytest.mark.parametrize("kind", ["conventional", "proposed", "type2"])
@pytest.mark.parametrize("axis", ["x", "z", "phi"])
def test_q_response_is_one_at_low_frequency(kind, axis):
    spec = load_scenario("paper").observers
    q = plots.q_response(kind, spec, axis, np.array([1e-3, 1e-2]))
    assert q.shape == (2,)
    assert np.allclose(np.abs(q), 1.0, atol=1e-3)
    # and it rolls off: Q is strictly proper
    assert abs(plots.q_response(kind, spec, axis, 1e6)[0]) < 0.01


def test_q_response_of_no_observer_is_none():
    assert plots.q_response("none", load_scenario("paper").observers, "x", [1.0]) is None


def test_bode_axes_cover_x_z_phi():
    assert {"x", "z", "phi"} <= set(plots.bode_axes(load_scenario("paper")))


def test_sensitivity_figures_are_real_pngs_one_per_analysed_axis(tmp_path):
    import warnings

    from mavdob.studies.analysis import ANALYSED_AXES, analyse

    scenario = load_scenario("paper")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        analysis = analyse(scenario, ["proposed", "internal-model"])
    paths = plots.write_sensitivity_figures(scenario, analysis, tmp_path)
    _assert_pngs(paths)
    assert sorted(p.name for p in paths) == sorted(f"sensitivity_{a}.png" for a in ANALYSED_AXES)
