"""Monte Carlo and grid sweeps over scenario keys: thousands of flights, every observer on each draw.

A sweep spec (TOML) names a base scenario, the observers, a seed, a duration, a number of samples
and a ``[vary]`` table of dotted scenario keys:

    scenario = "paper"                    # built-in name, or a TOML file (relative to the spec)
    observers = ["conventional", "proposed"]
    seed = 1
    duration_s = 10.0                     # optional: the base scenario's duration and settle time
    settle_time_s = 5.0
    samples = 200                         # Monte Carlo draws (per grid point)
    batch_size = 4                        # optional: samples per task (local process or Dask)
    map = ["uncertainty.mass_factor", "disturbance.frequency_factor"]  # the stability map's axes
    [vary]
    "uncertainty.mass_factor" = [0.7, 1.3]              # a range: uniform draws in [0.7, 1.3]
    "disturbance.frequency_factor" = { uniform = [0.8, 1.2] }   # the same, spelled out
    "noise.gyro_std_rad_s" = { grid = [0.002, 0.005, 0.01] }    # a grid: every value in turn
    [pass]                                # optional: a flight passes if it did not diverge and
    rms_phi_deg = 1.0                     # every metric named here is at or below its limit

A range is a two-number array or ``{ uniform = [lo, hi] }``; a grid is ``{ grid = [v1, v2, ...] }``.
The grid points are the Cartesian product of the grids (keys in spec order); each grid point is
flown with draws j = 0 .. samples-1.  ``disturbance.frequency_factor`` is the one key that is not a
scenario field: it multiplies the frequency of every disturbance term, while the observers keep
the harmonics they were designed for (a mistuned bank).

Reproducibility: draw j takes its values and its sensor noise from Generators seeded by
``SeedSequence(seed, spawn_key=(j,))`` (its two children: values, then noise), never from the
order in which batches run; so the same spec and seed give the same rows on any number of
workers or machines.  Every grid point sees the same draws (common random numbers: a grid then
compares like with like), and every observer flies the same draw (the same vehicle, disturbance
and noise).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavdob.config import OBSERVER_NAMES, SCENARIO_DIR, ConfigError, Scenario, scenario_from_dict
from mavdob.studies import batch
from mavdob.studies.experiment import METRIC_KEYS, SATURATED_FRACTION

FREQUENCY_FACTOR = "disturbance.frequency_factor"
SPEC_KEYS = ("scenario", "observers", "seed", "duration_s", "settle_time_s", "samples", "batch_size", "vary", "pass", "map")
DEFAULT_BATCH_SIZE = 4  # samples per task: large enough to hide the task overhead, small enough to balance
ROW_KEYS = ("sample", "grid", "draw")  # then the varied keys, then RESULT_KEYS
RESULT_KEYS = ("observer", "status", "diverged_at_s", "saturated_fraction", *METRIC_KEYS,
               *(f"{k}_settled" for k in METRIC_KEYS))
RMS_KEYS = tuple(k for k in METRIC_KEYS if k.startswith("rms_"))
SCHEDULER_TIMEOUT_S = 10.0  # to connect to a Dask scheduler: a cluster answers in well under a second


class SchedulerUnreachable(RuntimeError):
    """--scheduler names an address where no Dask scheduler answers."""


@dataclass(frozen=True)
class Vary:
    """One varied key: uniform draws in [lo, hi] (``grid`` None) or each value of ``grid``."""

    key: str
    lo: float = math.nan
    hi: float = math.nan
    grid: tuple[float, ...] | None = None


@dataclass(frozen=True)
class SweepSpec:
    name: str
    base: dict  # the base scenario's TOML document
    base_where: str
    observers: tuple[str, ...]
    seed: int
    duration_s: float
    settle_time_s: float
    samples: int
    vary: tuple[Vary, ...]
    passing: tuple[tuple[str, float], ...] = ()
    map_keys: tuple[str, ...] = ()
    batch_size: int = DEFAULT_BATCH_SIZE

    @property
    def ranges(self) -> tuple[Vary, ...]:
        return tuple(v for v in self.vary if v.grid is None)

    @property
    def grids(self) -> tuple[Vary, ...]:
        return tuple(v for v in self.vary if v.grid is not None)

    @property
    def grid_points(self) -> list[tuple[float, ...]]:
        return list(itertools.product(*(v.grid for v in self.grids)))

    @property
    def total(self) -> int:
        """Number of samples (grid points x draws); each is flown by every observer."""
        return len(self.grid_points) * self.samples

    def draw(self, j: int) -> tuple[dict, np.random.Generator]:
        """Draw j's values of the ranges and its noise Generator (see the module docstring)."""
        values_ss, noise_ss = np.random.SeedSequence(self.seed, spawn_key=(j,)).spawn(2)
        rng = np.random.default_rng(values_ss)
        values = {v.key: float(rng.uniform(v.lo, v.hi)) for v in self.ranges}
        return values, np.random.default_rng(noise_ss)

    def sample(self, i: int) -> tuple[dict, np.random.Generator]:
        """Sample i = grid point i // samples, draw i % samples: every varied key's value, and the noise Generator."""
        g, j = divmod(i, self.samples)
        values, noise_rng = self.draw(j)
        values.update({v.key: x for v, x in zip(self.grids, self.grid_points[g])})
        return {v.key: values[v.key] for v in self.vary}, noise_rng

    def checked_scenario(self, values: dict) -> Scenario:
        """The base scenario with the varied keys set, checked as a scenario file is (names the key
        and the allowed range).  ``spec_from_dict`` checks every range's ends and every grid value
        this way; the values in between lie in the same ranges."""
        doc = copy.deepcopy(self.base)
        doc["duration_s"], doc["settle_time_s"], doc["seed"] = self.duration_s, self.settle_time_s, self.seed
        for key, value in values.items():
            if key != FREQUENCY_FACTOR:
                _set_dotted(doc, key, value, self.name)
        return _frequency(scenario_from_dict(doc, f"{self.name} [vary] on {self.base_where}"), values)

    @functools.cached_property
    def _base_scenario(self) -> Scenario:
        return self.checked_scenario({})

    def scenario(self, values: dict) -> Scenario:
        """``checked_scenario`` without parsing the document again for every sample (a scenario
        build checks every field: about 10 ms, as long as flying a 2 s run)."""
        sc = self._base_scenario
        for key, value in values.items():
            if key != FREQUENCY_FACTOR:
                sc = _replace_dotted(sc, key.split("."), value)
        return _frequency(sc, values)


def _replace_dotted(obj, parts: list[str], value):
    head = parts[0]
    new = value if len(parts) == 1 else _replace_dotted(getattr(obj, head), parts[1:], value)
    return dataclasses.replace(obj, **{head: new})


def _frequency(sc: Scenario, values: dict) -> Scenario:
    return scale_frequencies(sc, values[FREQUENCY_FACTOR]) if FREQUENCY_FACTOR in values else sc


def scale_frequencies(sc: Scenario, factor: float) -> Scenario:
    """The scenario with every disturbance frequency times ``factor`` (observers untouched)."""
    d = sc.disturbance

    def scaled(terms):
        return tuple(dataclasses.replace(t, frequency_hz=t.frequency_hz * factor) for t in terms)

    return dataclasses.replace(sc, disturbance=dataclasses.replace(
        d, **{axis: scaled(getattr(d, axis)) for axis in ("x", "y", "z", "phi", "theta", "psi")}))


def _set_dotted(doc: dict, key: str, value: float, where: str) -> None:
    parts = key.split(".")
    table = doc
    for i, part in enumerate(parts[:-1]):
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            prefix = ".".join(parts[: i + 1])
            raise ConfigError(f"{where}: [vary] '{key}': '{prefix}' is not a table")
        table = nxt
    table[parts[-1]] = value


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _vary(key: str, value, where: str) -> Vary:
    w = f"{where}: [vary] '{key}'"
    if isinstance(value, list):
        value = {"uniform": value}
    if not isinstance(value, dict) or len(value) != 1 or next(iter(value)) not in ("uniform", "grid"):
        raise ConfigError(f"{w} must be [lo, hi], {{ uniform = [lo, hi] }} or {{ grid = [v1, v2, ...] }}, got {value!r}")
    kind, items = next(iter(value.items()))
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{w}: {kind} must be a non-empty array of numbers, got {items!r}")
    numbers = [_number(x, f"{w} {kind}[{i}]") for i, x in enumerate(items)]
    if kind == "grid":
        return Vary(key, grid=tuple(numbers))
    if len(numbers) != 2 or not numbers[0] < numbers[1]:
        raise ConfigError(f"{w}: a range is two numbers lo < hi, got {items!r} (a list of values: {{ grid = [...] }})")
    return Vary(key, lo=numbers[0], hi=numbers[1])


def _base_document(name: str, spec_dir: Path) -> tuple[dict, str]:
    """The base scenario's TOML document: a built-in name, or a file (relative to the spec's folder)."""
    path = Path(name)
    if not path.is_absolute():
        path = spec_dir / path
    if not path.suffix and not path.exists():
        path = SCENARIO_DIR / f"{name}.toml"
    doc = _read_toml(path, f"no scenario '{name}' (built-in name or a .toml file; looked for {path})")
    doc.setdefault("name", path.stem)
    return doc, str(path)


def spec_from_dict(data: dict, where: str = "<spec>", spec_dir: Path = Path(".")) -> SweepSpec:
    """A checked SweepSpec: unknown keys, bad ranges and out-of-range values are refused by name."""
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (allowed: {', '.join(SPEC_KEYS)})")
    base, base_where = _base_document(str(data.get("scenario", "paper")), spec_dir)
    observers = data.get("observers", list(OBSERVER_NAMES))
    if not isinstance(observers, list) or not observers or any(o not in OBSERVER_NAMES for o in observers):
        raise ConfigError(f"{where}: 'observers' must be a non-empty array of {', '.join(OBSERVER_NAMES)}, got {observers!r}")
    ints = {}
    for key, default, lo in (("seed", 1, 0), ("samples", 1, 1), ("batch_size", DEFAULT_BATCH_SIZE, 1)):
        v = data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(f"{where}: '{key}' must be an integer >= {lo}, got {v!r}")
        ints[key] = v
    duration = _number(data.get("duration_s", base.get("duration_s", 40.0)), f"{where}: 'duration_s'")
    settle = _number(data.get("settle_time_s", base.get("settle_time_s", 5.0)), f"{where}: 'settle_time_s'")
    vary_table = data.get("vary", {})
    if not isinstance(vary_table, dict):
        raise ConfigError(f"{where}: [vary] must be a table of dotted scenario keys")
    vary = tuple(_vary(k, v, where) for k, v in vary_table.items())
    passing = data.get("pass", {})
    if not isinstance(passing, dict) or any(k not in METRIC_KEYS and k.removesuffix("_settled") not in METRIC_KEYS
                                            for k in passing):
        raise ConfigError(f"{where}: [pass] must map Table II metrics ({', '.join(METRIC_KEYS)}, or *_settled) to limits")
    map_keys = data.get("map", [v.key for v in vary][:2])
    if not isinstance(map_keys, list) or any(k not in vary_table for k in map_keys):
        raise ConfigError(f"{where}: 'map' must name varied keys, got {map_keys!r}")
    spec = SweepSpec(
        name=where, base=base, base_where=base_where, observers=tuple(observers), seed=ints["seed"],
        duration_s=duration, settle_time_s=settle, samples=ints["samples"], vary=vary,
        passing=tuple((k, _number(v, f"{where}: [pass] '{k}'")) for k, v in passing.items()),
        map_keys=tuple(map_keys), batch_size=ints["batch_size"],
    )
    # Every corner of the ranges and every grid value must make a valid scenario: fail now, not in a worker.
    for corner in ("lo", "hi"):
        spec.checked_scenario({**{v.key: getattr(v, corner) for v in spec.ranges}, **{v.key: v.grid[0] for v in spec.grids}})
    for v in spec.grids:
        for x in v.grid:
            spec.checked_scenario({**{r.key: r.lo for r in spec.ranges}, **{g.key: g.grid[0] for g in spec.grids}, v.key: x})
    return spec


def _read_toml(path: Path, missing: str) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(missing) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load_spec(path: str | Path) -> SweepSpec:
    """The checked spec in a TOML file (see the module docstring)."""
    path = Path(path)
    return spec_from_dict(_read_toml(path, f"{path}: no such sweep spec"), str(path), path.parent)


# --- flying ------------------------------------------------------------------------------------


def run_samples(spec: SweepSpec, indices) -> list[tuple]:
    """Fly samples ``indices`` with every observer; one row (``columns(spec)``) per (sample, observer).

    The unit of work of a worker, local or on a Dask cluster: it depends only on the spec and the
    indices.  Each sample's observers fly side by side in one compiled call, on one noise draw."""
    rows = []
    for i in indices:
        values, sc, noise, vehicles = sample_vehicles(spec, i)
        accs, steps, codes = batch.fly_vehicles(vehicles, noise[None], [0] * len(vehicles))
        g, j = divmod(i, spec.samples)
        for obs, acc, m, code in zip(spec.observers, accs, steps, codes):
            rows.append((i, g, j, *values.values(), *result_row(obs, acc, int(m), int(code), sc.dt_s)))
    return rows


def sample_vehicles(spec: SweepSpec, i: int) -> tuple[dict, Scenario, np.ndarray, list[batch.Vehicle]]:
    """Sample i's set-up: its varied values, its scenario, its sensor noise and one Vehicle per observer."""
    values, noise_rng = spec.sample(i)
    sc = spec.scenario(values)
    noise = batch.draw_noise(noise_rng, sc.steps)
    # noise_rng also seeds the sample's link delays (a [link_delay] scenario), alike for every observer
    return values, sc, noise, [batch.Vehicle(sc, obs, noise_rng, noise=noise) for obs in spec.observers]


def result_row(observer: str, acc: np.ndarray, steps: int, code: int, dt_s: float) -> tuple:
    """RESULT_KEYS of one flight: status as Table II gives it, metrics NaN when it diverged."""
    sat = acc[batch.METRIC_SATURATED] / steps if steps else 0.0
    if code != batch.FLYING:
        return (observer, "diverged", (steps - 1) * dt_s, sat, *([math.nan] * (2 * len(METRIC_KEYS))))
    whole, settled = batch.metrics_from_acc(acc)
    nan = (lambda x: math.nan if x is None else x)  # noqa: E731
    return (observer, "saturated" if sat > SATURATED_FRACTION else "ok", math.nan, sat,
            *(nan(whole[k]) for k in METRIC_KEYS), *(nan(settled[k]) for k in METRIC_KEYS))


def columns(spec: SweepSpec) -> tuple[str, ...]:
    return (*ROW_KEYS, *(v.key for v in spec.vary), *RESULT_KEYS)


def batches(spec: SweepSpec, workers: int = 1) -> list[list[int]]:
    """The tasks, runs of consecutive samples: ``batch_size`` long, and on more than one worker shorter
    towards the end (guided self-scheduling: a task takes at most 1 / (2 workers) of the samples
    left), down to single samples, so that no worker idles for a whole batch while another ends one
    (at 4 samples x 8 observers x 10 s, one core stood idle for 0.7 s of a 4 s sweep).  The rows do
    not depend on the cut (each sample is its own draw)."""
    out, a, n = [], 0, spec.total
    while a < n:
        size = spec.batch_size if workers <= 1 else max(1, min(spec.batch_size, math.ceil((n - a) / (2 * workers))))
        out.append(list(range(a, min(a + size, n))))
        a += size
    return out


def run_sweep(spec: SweepSpec, workers: int = 1, scheduler: str | None = None, progress: bool = True) -> dict:
    """Every sample with every observer; returns {column: numpy array}, rows in (sample, observer) order.

    Local processes (``workers``; 1 = this process), or the Dask cluster at ``scheduler``."""
    from tqdm import tqdm

    work = batches(spec, workers) if not scheduler else None
    bar = tqdm(total=spec.total, unit="sample", desc="sweep", disable=not progress, smoothing=0.1)
    done: dict[int, list[tuple]] = {}
    try:
        for first, rows in _execute(spec, work, workers, scheduler):
            done[first] = rows
            bar.update(len(rows) // len(spec.observers))
    finally:
        bar.close()
    rows = [r for first in sorted(done) for r in done[first]]
    return {name: np.array([r[c] for r in rows]) for c, name in enumerate(columns(spec))}


def _execute(spec: SweepSpec, work: list[list[int]] | None, workers: int, scheduler: str | None):
    """Yield (first sample index, rows) per batch as batches finish (``work``: the batches; on a
    cluster, cut for its number of worker threads)."""
    if scheduler:
        from distributed import Client, as_completed

        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise SchedulerUnreachable(f"no Dask scheduler answered at {scheduler} within {SCHEDULER_TIMEOUT_S:g} s"
                                       f" ({type(exc).__name__}: {exc})") from None
        with client:
            work = batches(spec, max(1, sum(client.nthreads().values())))
            futures = client.map(run_samples, [spec] * len(work), work, pure=False)
            for fut in as_completed(futures):
                rows = fut.result()
                yield rows[0][0], rows
    elif workers <= 1:
        for indices in work:
            yield indices[0], run_samples(spec, indices)
    else:
        import multiprocessing
        import sys
        from concurrent.futures import ProcessPoolExecutor, as_completed as completed

        _warm_up(spec)  # forked workers inherit the loaded kernels and the bank designs
        # Forked, by name: Python 3.14 makes forkserver the default on Linux, whose workers would each
        # import numpy, scipy and numba and load the kernels again (about 1 s of CPU each).
        context = multiprocessing.get_context("fork") if sys.platform.startswith("linux") else None
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [pool.submit(run_samples, spec, indices) for indices in work]
            for fut in completed(futures):
                rows = fut.result()
                yield rows[0][0], rows


def _warm_up(spec: SweepSpec) -> None:
    """Fly one step of sample 0 with every observer: the kernels are loaded from the cache and each
    observer's filters designed (observers._designed keeps them) once, here, not in every worker."""
    values, _ = spec.sample(0)
    sc = dataclasses.replace(spec.scenario(values), duration_s=spec.scenario(values).dt_s)
    noise = np.zeros((1, sc.steps, 15))
    batch.fly_vehicles([batch.Vehicle(sc, obs, noise=noise[0]) for obs in spec.observers], noise,
                       [0] * len(spec.observers))


# --- results -----------------------------------------------------------------------------------


def passes(spec: SweepSpec, table: dict) -> np.ndarray:
    """Rows that did not diverge and meet every [pass] limit."""
    ok = table["status"] != "diverged"
    for key, limit in spec.passing:
        ok &= table[key] <= limit
    return ok


def summarize(spec: SweepSpec, table: dict) -> dict:
    """Per observer: flights, fraction diverged, fraction passing, and median / 5 % / 95 % of each RMS
    over the flights that did not diverge."""
    out = {}
    ok_all = passes(spec, table)
    for obs in spec.observers:
        mine = table["observer"] == obs
        flying = mine & (table["status"] != "diverged")
        s = {"flights": int(mine.sum()), "diverged_fraction": float(1.0 - flying.sum() / max(mine.sum(), 1))}
        if spec.passing:
            s["pass_fraction"] = float(ok_all[mine].mean()) if mine.any() else None
        s["metrics"] = {}
        for key in RMS_KEYS + tuple(f"{k}_settled" for k in RMS_KEYS):
            v = table[key][flying]
            s["metrics"][key] = ({"median": float(np.median(v)), "p5": float(np.percentile(v, 5)),
                                  "p95": float(np.percentile(v, 95))} if v.size else None)
        out[obs] = s
    return out


def format_summary(spec: SweepSpec, summary: dict) -> str:
    head = ["observer", "flights", "diverged"] + (["pass"] if spec.passing else [])
    head += [f"{k.removeprefix('rms_')} median [5%, 95%]" for k in RMS_KEYS]
    lines = [head]
    for obs, s in summary.items():
        row = [obs, str(s["flights"]), f"{100 * s['diverged_fraction']:.1f}%"]
        if spec.passing:
            row.append("-" if s["pass_fraction"] is None else f"{100 * s['pass_fraction']:.1f}%")
        for k in RMS_KEYS:
            m = s["metrics"][k]
            row.append("-" if m is None else f"{m['median']:.3g} [{m['p5']:.3g}, {m['p95']:.3g}]")
        lines.append(row)
    widths = [max(len(r[i]) for r in lines) for i in range(len(head))]
    text = ["  ".join(c.ljust(w) if j == 0 else c.rjust(w) for j, (c, w) in enumerate(zip(r, widths))) for r in lines]
    text.insert(1, "-" * len(text[0]))
    varied = ", ".join(f"{v.key} {'grid ' + str(list(v.grid)) if v.grid else f'U[{v.lo:g}, {v.hi:g}]'}" for v in spec.vary)
    title = (f"sweep {spec.name}: {spec.total} samples x {len(spec.observers)} observers, {spec.duration_s:g} s each, "
             f"seed {spec.seed}; varied: {varied or 'noise only'}")
    criteria = ", ".join(f"{k} <= {v:g}" for k, v in spec.passing)
    return "\n".join([title, "whole-run RMS (m, deg) over the flights that did not diverge", *text]
                     + ([f"pass: did not diverge and {criteria}"] if criteria else []))


def write_table(table: dict, folder: Path, fmt: str = "parquet") -> Path:
    """The rows as Parquet (pyarrow) or CSV in ``folder``; returns the file."""
    import pyarrow as pa

    folder.mkdir(parents=True, exist_ok=True)
    t = pa.table({k: pa.array(v.tolist()) for k, v in table.items()})
    if fmt == "csv":
        import pyarrow.csv as pcsv

        path = folder / "rows.csv"
        pcsv.write_csv(t, path)
    else:
        import pyarrow.parquet as pq

        path = folder / "rows.parquet"
        pq.write_table(t, path)
    return path


def read_table(path: Path) -> dict:
    """{column: numpy array} from a file written by ``write_table``."""
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    t = pcsv.read_csv(path) if path.suffix == ".csv" else pq.read_table(path)
    return {name: t.column(name).to_numpy(zero_copy_only=False) for name in t.column_names}
