"""Scenario configuration: dataclasses with the paper's defaults, read from TOML (stdlib tomllib).

A scenario file holds only what differs from the defaults.  Every key is checked: an unknown key,
a wrong type or a value out of range raises :class:`ConfigError` naming the file, the dotted key
and what was expected.  Built-in scenarios live in ``mavdob/scenarios/*.toml``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import typing
from pathlib import Path

from mavdob.params import ACTUATOR_MAPS, ActuatorMap, ControllerParams, Gains, VehicleParams

from mavdob.specs import (  # noqa: F401  (re-exported: the scenario's vocabulary)
    AXES, OBSERVER_NAMES, ConfigError, _rng, SinusoidTerm, GustTerm, DisturbanceSpec, LinkDelaySpec,
    NoiseSpec, UncertaintySpec, ReferenceSpec, Axes6, HarmonicsSpec, ObserverSpec, GroundSpec, PeerSpec,
    Scenario,
)

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


# Ranges of the vehicle and controller fields, which live in params.py without metadata.
_EXTRA_LIMITS = {
    ("VehicleParams", "mass_kg"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "ixx_kg_m2"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "iyy_kg_m2"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "izz_kg_m2"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "gravity_m_s2"): _rng(lo=0.0),
    ("VehicleParams", "arm_length_m"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "thrust_factor_b"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "drag_factor_d"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "rotor_inertia_jt"): _rng(lo=0.0),
    ("VehicleParams", "frame"): _rng(choices=("plus", "x")),
    ("VehicleParams", "omega_min_rad_s"): _rng(lo=-1.0e5),
    ("VehicleParams", "omega_max_rad_s"): _rng(lo=0.0, lo_open=True),
    ("VehicleParams", "motor_time_constant_s"): _rng(lo=0.0, lo_open=True),
    ("ActuatorMap", "map"): _rng(choices=ACTUATOR_MAPS),
    ("ActuatorMap", "omega_offset_rad_s"): _rng(lo=0.0),
    ("ActuatorMap", "thrust_expo"): _rng(lo=0.0, hi=1.0),
    ("ControllerParams", "command_filter_omega_rad_s"): _rng(lo=0.0, lo_open=True),
    ("ControllerParams", "command_filter_zeta"): _rng(lo=0.0, lo_open=True),
    ("ControllerParams", "command_filter_pole_ratio"): _rng(lo=0.0, lo_open=True, hi=1000.0),
    ("ControllerParams", "abdob_input"): _rng(choices=("command", "attitude")),
    ("ControllerParams", "yaw_rate_cutoff_hz"): _rng(lo=0.0, hi=5000.0),
    ("ControllerParams", "max_tilt_rad"): _rng(lo=0.0, lo_open=True, hi=1.5),
    ("ControllerParams", "mu_z_plus_g_min_m_s2"): _rng(lo=0.0, lo_open=True),
}


def _limits(cls, f) -> dict:
    return f.metadata or _EXTRA_LIMITS.get((cls.__name__, f.name), {})


def _describe(limits: dict, typ) -> str:
    if limits.get("choices"):
        return "one of " + ", ".join(repr(c) for c in limits["choices"])
    lo, hi = limits.get("lo"), limits.get("hi")
    name = getattr(typ, "__name__", str(typ))
    if lo is None and hi is None:
        return f"a {name}"
    lo_s = "(-inf" if lo is None else ("(" if limits.get("lo_open") else "[") + f"{lo:g}"
    hi_s = "inf)" if hi is None else f"{hi:g}]"
    return f"a {name} in {lo_s}, {hi_s}"


def _convert(value, typ, key: str, where: str, limits: dict):
    """Check one TOML value against a dataclass field's type and limits."""
    origin = typing.get_origin(typ)
    if dataclasses.is_dataclass(typ):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: '{key}' must be a table")
        return _build(typ, value, key, where)
    if origin is tuple:
        args = typing.get_args(typ)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: '{key}' must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]", where, {}) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: '{key}' must be an array of {len(args)} numbers, got {value!r}")
        return tuple(_convert(v, a, f"{key}[{i}]", where, {}) for i, (v, a) in enumerate(zip(value, args)))
    expected = _describe(limits, typ)
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: '{key}' must be true or false, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise ConfigError(f"{where}: '{key}' must be {expected}, got {value!r}")
        value = float(value)
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: '{key}' must be {expected}, got {value!r}")
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: '{key}' must be {expected}, got {value!r}")
    if limits.get("choices") and value not in limits["choices"]:
        raise ConfigError(f"{where}: '{key}' must be {expected}, got {value!r}")
    lo, hi = limits.get("lo"), limits.get("hi")
    if lo is not None and (value < lo or (limits.get("lo_open") and value == lo)):
        raise ConfigError(f"{where}: '{key}' must be {expected}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: '{key}' must be {expected}, got {value!r}")
    return value


@functools.lru_cache(maxsize=None)
def _fields(cls) -> tuple[dict, dict]:
    """(type hints, fields by name) of a dataclass: the same for every scenario, and resolving the
    hints (strings under ``from __future__ import annotations``) took most of a scenario's 10 ms."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls)}


def _build(cls, table: dict, prefix: str, where: str, base=None):
    """Build dataclass ``cls`` from ``table``, starting from ``base`` (or the defaults)."""
    hints, fields = _fields(cls)
    base = base if base is not None else cls()
    changes = {}
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise ConfigError(f"{where}: unknown key '{dotted}' (allowed: {', '.join(fields)})")
        typ = hints[key]
        if dataclasses.is_dataclass(typ) and isinstance(value, dict):
            changes[key] = _build(typ, value, dotted, where, getattr(base, key))
        else:
            changes[key] = _convert(value, typ, dotted, where, _limits(cls, fields[key]))
    return dataclasses.replace(base, **changes)


def _read_scenario_toml(name_or_path: str | Path) -> tuple[Path, dict]:
    """(path, parsed TOML) of a built-in scenario by name or of a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ConfigError(
                f"no scenario named '{name_or_path}' (built-in: {', '.join(builtin_scenarios())};"
                " or give a path to a .toml file)"
            )
    try:
        with open(path, "rb") as fh:
            return path, tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def _merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: tables merge key by key, any other value replaces."""
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def with_base(data: dict, where: str, seen: tuple[str, ...] = ()) -> dict:
    """A document with ``base = "NAME"`` (a built-in scenario or a .toml path): the base's document
    with this one's keys on top (tables merged, other values replaced); bases may have bases."""
    if "base" not in data:
        return data
    data = dict(data)
    base = data.pop("base")
    if not isinstance(base, str):
        raise ConfigError(f"{where}: 'base' must be a scenario name or a .toml path, got {base!r}")
    if base in seen:
        raise ConfigError(f"{where}: 'base' = {base!r} includes itself ({' -> '.join(seen + (base,))})")
    path, doc = _read_scenario_toml(base)
    doc.pop("name", None)  # the derived scenario is named after its own file
    return _merge(with_base(doc, str(path), seen + (base,)), data)


def scenario_from_dict(data: dict, where: str = "<dict>") -> Scenario:
    """Build a Scenario from a parsed TOML document; ``where`` names it in errors.  A ``base`` key
    starts from another scenario's document (``with_base``)."""
    data = dict(with_base(data, where))
    disturbance = data.get("disturbance")
    if isinstance(disturbance, dict):
        # Shorthands: 'position' and 'attitude' set the terms of all three axes of a group.
        disturbance = dict(disturbance)
        for group, axes in (("position", ("x", "y", "z")), ("attitude", ("phi", "theta", "psi"))):
            if group in disturbance:
                terms = disturbance.pop(group)
                for axis in axes:
                    disturbance.setdefault(axis, terms)
        data["disturbance"] = disturbance
    actuator = data.pop("actuator", None)
    scenario = _build(Scenario, data, "", where)
    if actuator is not None:
        # [actuator] is read at the top level and kept in the vehicle (params.VehicleParams.actuator).
        if not isinstance(actuator, dict):
            raise ConfigError(f"{where}: 'actuator' must be a table")
        am = _build(ActuatorMap, actuator, "actuator", where, scenario.vehicle.actuator)
        scenario = dataclasses.replace(scenario, vehicle=dataclasses.replace(scenario.vehicle, actuator=am))
    v = scenario.vehicle
    if v.omega_min_rad_s >= v.omega_max_rad_s:
        raise ConfigError(f"{where}: 'vehicle.omega_min_rad_s' must be below 'vehicle.omega_max_rad_s'")
    _check_actuator(v, where)
    nyquist_hz = 0.5 * scenario.control_rate_hz
    for key in ("internal_model_harmonics_hz", "internal_model_blocked_hz", "periodic_fundamentals_hz",
                "adaptive_tracked_hz"):
        for axis in AXES:
            for i, f in enumerate(getattr(getattr(scenario.observers, key), axis)):
                if not 0.0 < f < nyquist_hz:
                    raise ConfigError(
                        f"{where}: 'observers.{key}.{axis}[{i}]' must be a float in "
                        f"(0, {nyquist_hz:g}) (below the Nyquist frequency of control_rate_hz), got {f!r}"
                    )
    _check_adaptive(scenario.observers, where, nyquist_hz)
    delay = scenario.link_delay
    for way in ("sensor", "actuator"):
        lo, hi = getattr(delay, f"{way}_min_ms"), getattr(delay, f"{way}_max_ms")
        if lo > hi:
            raise ConfigError(
                f"{where}: 'link_delay.{way}_min_ms' must be a float in [0, link_delay.{way}_max_ms = {hi:g}], got {lo!r}"
            )
    c = scenario.controller
    if c.mu_z_plus_g_min_m_s2 >= c.mu_z_plus_g_max_m_s2:
        raise ConfigError(
            f"{where}: 'controller.mu_z_plus_g_min_m_s2' must be below 'controller.mu_z_plus_g_max_m_s2'"
        )
    return scenario


def _check_adaptive(o: ObserverSpec, where: str, nyquist_hz: float) -> None:
    """A tracked fundamental must be one of the periodic lines, and stay below Nyquist over its range;
    a learning gain above 1 would make the delay loop unstable (control/periodic.py)."""
    for axis in AXES:
        gain = getattr(o.periodic_learning_gain, axis)
        if not gain <= 1.0:
            raise ConfigError(
                f"{where}: 'observers.periodic_learning_gain.{axis}' must be a float in (0, 1], got {gain!r}")
        lines = getattr(o.periodic_fundamentals_hz, axis)
        for i, f in enumerate(getattr(o.adaptive_tracked_hz, axis)):
            if f not in lines:
                raise ConfigError(f"{where}: 'observers.adaptive_tracked_hz.{axis}[{i}]' must be one of"
                                  f" 'observers.periodic_fundamentals_hz.{axis}' ({list(lines)}), got {f!r}")
            if not f * (1.0 + o.adaptive_range) < nyquist_hz:
                raise ConfigError(f"{where}: 'observers.adaptive_tracked_hz.{axis}[{i}]' times (1 + adaptive_range)"
                                  f" must be below the Nyquist frequency {nyquist_hz:g} Hz, got {f!r}")


def _check_actuator(v: VehicleParams, where: str) -> None:
    """The actuator map's fields against the rotor range (params.ACTUATOR_MAPS)."""
    am = v.actuator
    if am.map == "speed-linear":
        if am.omega_offset_rad_s > 0.0 and v.omega_min_rad_s < am.omega_offset_rad_s:
            raise ConfigError(
                f"{where}: 'vehicle.omega_min_rad_s' must be at least 'actuator.omega_offset_rad_s'"
                f" ({am.omega_offset_rad_s:g} rad/s: the speed at c = 0), got {v.omega_min_rad_s:g}"
            )
        if am.omega_offset_rad_s >= v.omega_max_rad_s:
            raise ConfigError(f"{where}: 'actuator.omega_offset_rad_s' must be in [0, vehicle.omega_max_rad_s)")
    else:
        if am.omega_offset_rad_s != 0.0:
            raise ConfigError(f"{where}: 'actuator.omega_offset_rad_s' applies to map = 'speed-linear' only")
        if am.map != "pwm" and am.thrust_expo != 0.0:
            raise ConfigError(f"{where}: 'actuator.thrust_expo' applies to map = 'pwm' only")
        if v.omega_min_rad_s < 0.0:
            raise ConfigError(
                f"{where}: 'vehicle.omega_min_rad_s' must be >= 0 with actuator map {am.map!r}"
                " (only 'speed-linear' rotors are reversible)"
            )


def builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name (``paper``, ``realistic``) or a TOML file by path."""
    path, data = _read_scenario_toml(name_or_path)
    data.setdefault("name", path.stem)
    return scenario_from_dict(data, str(path))


__all__ = [
    "AXES",
    "OBSERVER_NAMES",
    "Axes6",
    "ActuatorMap",
    "ConfigError",
    "GroundSpec",
    "GustTerm",
    "PeerSpec",
    "ControllerParams",
    "DisturbanceSpec",
    "Gains",
    "HarmonicsSpec",
    "LinkDelaySpec",
    "NoiseSpec",
    "ObserverSpec",
    "ReferenceSpec",
    "Scenario",
    "SinusoidTerm",
    "UncertaintySpec",
    "VehicleParams",
    "builtin_scenarios",
    "load_scenario",
    "scenario_from_dict",
]
