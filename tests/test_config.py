"""mavdob.config: scenarios from TOML, defaults equal to Table I, clear errors."""

import pytest

from mavdob.config import ConfigError, Scenario, builtin_scenarios, load_scenario
from mavdob.params import Gains


def test_defaults_are_table_i():
    s = Scenario()
    v = s.vehicle
    assert (v.mass_kg, v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2, v.gravity_m_s2, v.arm_length_m) == (1.0, 0.1, 0.1, 0.15, 9.8, 0.25)
    g = s.controller.gains
    assert (g.kp_x, g.kd_x, g.kp_y, g.kd_y, g.kp_z, g.kd_z) == (3, 2.75, 2.75, 4.25, 1.9, 20)
    assert (g.kp_phi, g.kd_phi, g.kp_theta, g.kd_theta, g.kp_psi, g.kd_psi) == (2.55, 1.95, 7.55, 8.95, 10.25, 3.25)
    assert g == Gains()


def test_default_disturbance_is_eq_46_47():
    d = Scenario().disturbance
    assert [(t.amplitude, t.frequency_hz) for t in d.x] == [(2.0, 10.0 * l) for l in range(1, 6)]
    assert d.phi[0].amplitude == 1.0 and d.phi[0].frequency_hz == pytest.approx(1 / (2 * 3.141592653589793))
    assert d.harmonics_hz("theta")[1:] == (5.0, 10.0, 15.0, 20.0, 25.0)


def test_builtin_scenarios_load():
    assert {"paper", "realistic"} <= set(builtin_scenarios())
    paper = load_scenario("paper")
    assert paper.name == "paper" and paper.duration_s == 40.0 and paper.disturbance.units == "force"
    assert paper.nominal_vehicle().mass_kg == pytest.approx(1.1)
    realistic = load_scenario("realistic")
    assert realistic.vehicle.motor_lag and realistic.vehicle.omega_max_rad_s == 450.0


def write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_unknown_key_names_file_key_and_allowed_keys(tmp_path):
    p = write(tmp_path, "[vehicle]\nmas_kg = 2.0\n")
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg and "vehicle.mas_kg" in msg and "mass_kg" in msg


def test_out_of_range_value_names_key_and_range(tmp_path):
    p = write(tmp_path, "[vehicle]\nmass_kg = -1.0\n")
    with pytest.raises(ConfigError, match=r"'vehicle.mass_kg' must be a float in \(0, inf\), got -1.0"):
        load_scenario(p)


def test_wrong_type_and_bad_choice(tmp_path):
    with pytest.raises(ConfigError, match="'control_rate_hz' must be a float"):
        load_scenario(write(tmp_path, 'control_rate_hz = "fast"\n'))
    with pytest.raises(ConfigError, match=r"'disturbance.units' must be one of 'acceleration', 'force'"):
        load_scenario(write(tmp_path, '[disturbance]\nunits = "newtons"\n'))
    with pytest.raises(ConfigError, match=r"'reference.setpoint_m' must be an array of 3 numbers"):
        load_scenario(write(tmp_path, "[reference]\nsetpoint_m = [1.0, 2.0]\n"))


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(write(tmp_path, "duration_s = = 3\n"))
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match="no scenario named 'nope'.*paper"):
        load_scenario("nope")


def test_partial_file_keeps_the_other_defaults(tmp_path):
    s = load_scenario(write(tmp_path, "[disturbance]\nscale = 0.5\nattitude = []\n"))
    assert s.disturbance.scale == 0.5 and s.disturbance.phi == () and len(s.disturbance.x) == 5
    assert s.vehicle.mass_kg == 1.0


def test_internal_model_spec_loads_and_its_harmonics_must_be_below_nyquist(tmp_path):
    paper = load_scenario("paper")
    assert paper.observers.internal_model_harmonics_hz.phi[0] == pytest.approx(1 / (2 * 3.141592653589793))
    assert paper.observers.internal_model_harmonics_hz.x == ()
    with pytest.raises(ConfigError, match=r"'observers.internal_model_harmonics_hz.psi\[1\]' must be a float in \(0, 125\)"):
        load_scenario(write(tmp_path, "control_rate_hz = 250.0\n[observers]\n"
                                      "internal_model_harmonics_hz = { psi = [5.0, 130.0] }\n"))
    with pytest.raises(ConfigError, match=r"'observers.internal_model_bandwidth_rad_s.phi' must be a float in \(0, inf\)"):
        load_scenario(write(tmp_path, "[observers]\ninternal_model_bandwidth_rad_s = { phi = 0.0 }\n"))
