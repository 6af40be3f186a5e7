"""TOML sweep files (``piezobench sweep``): what varies around a base scenario, how, and what passes.

A sweep file names a base scenario file and the parameters that vary (``[vary.<parameter>]``), drawn as
seeded random samples (uniform, normal, log-uniform, or a uniform choice among values) or laid out on a
grid, and the pass criteria of a run (``[criteria]``). The schema, with defaults and ranges, is
documented in ``scenarios/README.md`` ("Sweep files"); as for scenarios, the keys a section accepts are
the fields of its frozen config class and every problem raises
:class:`~piezobench.errors.ScenarioError` naming the file and the key (the parser's machinery,
:func:`piezobench.testbench.tomlschema.section`, is reused).

Samples are deterministic: sample ``i`` draws its values from ``numpy.random.SeedSequence([seed, i])``,
never from the order runs are scheduled in, so a sweep gives the same table on any number of workers
and a longer sweep (``--samples``) extends a shorter one. This module imports no design code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from piezobench import defaults as D
from piezobench.errors import ScenarioError
from piezobench.testbench.criteria import Criteria
from piezobench.testbench.config import (
    AmplifierConfig, DesignConfig, LoopConfig, PlantConfig, Scenario, SensorConfig, _f, toml_keys,
)
from piezobench.testbench.scenario import load_scenario, plant_limits
from piezobench.testbench.tomlschema import Table, describe, field_of, read_toml, section, variant_keys_check

__all__ = ["METHODS", "DISTRIBUTIONS", "PARAMETERS", "BoundsConfig", "Criteria", "Parameter", "ParameterSpec",
           "Sample", "SweepConfig", "load_sweep", "samples_of"]

#: How samples are laid out.
METHODS = ("random", "grid")
#: Distributions of a random parameter (``values``: a uniform choice among them).
DISTRIBUTIONS = ("uniform", "normal", "log_uniform")
#: A normal parameter is truncated at this many standard deviations from its mean.
NORMAL_TRUNCATION_STD = 3.0
#: Most samples (runs per controller) of one sweep.
MAX_SAMPLES = D.SWEEP_MAX_SAMPLES


def _meta(cls: type, name: str) -> dict:
    return dict(field_of(cls, name).metadata)


@dataclass(frozen=True)
class Parameter:
    """A quantity a sweep may vary.

    Attributes
    ----------
    name : str
        Key under ``[vary]``; the table column (``<name>_<mode>`` for a per-mode parameter varied mode by
        mode).
    meta : dict
        Unit and physical range, as a config field's metadata (``kind``, ``unit``, ``low``, ``high``,
        ``open_low``).
    integer : bool
        Integer-valued (uniform draws and grids are integers).
    per_mode : bool
        One value per beam mode of the truth plant.
    doc : str
        What it changes.
    """

    name: str
    meta: dict = field(repr=False)
    integer: bool = False
    per_mode: bool = False
    doc: str = ""


def _range(kind: str, unit: str, low: float, high: float, open_low: bool = False) -> dict:
    return {"kind": kind, "unit": unit, "low": low, "high": high, "open_low": open_low}


#: The parameters a sweep may vary, in the order samples draw them.
PARAMETERS = (
    Parameter("frequency_pct", _range("number", "%", -50.0, 50.0), per_mode=True,
              doc="each mode's natural frequency, percent off the nominal; the static gain is kept"),
    Parameter("frequency_scale_pct", _range("number", "%", -50.0, 50.0),
              doc="one factor on every mode's frequency (a beam's length or modulus: the modes move together), "
                  "percent, on top of frequency_pct; the static gain is kept"),
    Parameter("damping", _meta(PlantConfig, "damping"), per_mode=True, doc="modal damping ratio"),
    Parameter("static_gain_pct", _range("number", "%", -90.0, 900.0),
              doc="the whole plant's output (linear and hysteretic part), percent off the nominal"),
    Parameter("creep_pct_per_decade", _meta(PlantConfig, "creep_pct_per_decade"),
              doc="the truth's creep, % per decade (the FMU parameter creep_pct_per_decade; the designs have none)"),
    Parameter("everett_perturbation_um", _meta(DesignConfig, "perturbation_um"),
              doc="RMS of the seeded noise on Table 2 the canceller's Everett table is identified from"),
    Parameter("computation_delay_samples", _meta(LoopConfig, "computation_delay_samples"), integer=True,
              doc="[loop] computation_delay_samples"),
    Parameter("sensor_noise_rms_um", _meta(SensorConfig, "noise_rms_um"), doc="[sensor] noise_rms_um"),
    Parameter("amplifier_min_V", _meta(AmplifierConfig, "min_V"), doc="[amplifier] min_V"),
    Parameter("amplifier_max_V", _meta(AmplifierConfig, "max_V"), doc="[amplifier] max_V"),
    Parameter("amplifier_slew_V_per_s", _meta(AmplifierConfig, "slew_V_per_s"), doc="[amplifier] slew_V_per_s"),
)
_BY_NAME = {p.name: p for p in PARAMETERS}
_WIDE = (-1e300, 1e300)


@dataclass(frozen=True)
class ParameterSpec:
    """How one parameter varies (``[vary.<name>]``).

    Exactly one of: ``value`` (fixed), ``values`` (a uniform choice, or the grid's points), ``low`` and
    ``high`` (uniform or log-uniform draws, or ``points`` evenly spaced grid points), ``mean`` and ``std``
    (normal draws truncated at 3 standard deviations).

    Attributes
    ----------
    name : str
        The parameter (:data:`PARAMETERS`).
    distribution : str
        ``uniform`` (default), ``normal`` or ``log_uniform`` (random sweeps).
    low, high : float or None
        Range of uniform and log-uniform draws and of grid points, in the parameter's unit.
    mean, std : float or None
        Normal draws (random sweeps).
    value : float or None
        A fixed value.
    values : tuple of float
        Explicit values.
    points : int
        Grid points from ``low`` to ``high`` (grid sweeps; an integer parameter takes every integer).
    modes : str
        Per-mode parameters: ``each`` (every mode its own value, default) or ``all`` (one value for all).
    """

    name: str = ""
    distribution: str = _f("uniform", "string", choices=DISTRIBUTIONS, types=("random",))
    low: float | None = _f(None, "number", "", *_WIDE)
    high: float | None = _f(None, "number", "", *_WIDE)
    mean: float | None = _f(None, "number", "", *_WIDE, types=("random",))
    std: float | None = _f(None, "number", "", 0.0, 1e300, open_low=True, types=("random",))
    value: float | None = _f(None, "number", "", *_WIDE)
    values: tuple[float, ...] = _f((), "numbers", "", *_WIDE)
    points: int | None = _f(None, "integer", "", 1, 10_000, types=("grid",))
    modes: str = _f("each", "string", choices=("each", "all"))

    @property
    def parameter(self) -> Parameter:
        """The :class:`Parameter` varied."""
        return _BY_NAME[self.name]

    def columns(self, n_modes: int) -> tuple[str, ...]:
        """Table columns of this parameter for a truth plant of ``n_modes`` modes."""
        if self.parameter.per_mode and self.modes == "each":
            return tuple(f"{self.name}_{i}" for i in range(1, n_modes + 1))
        return (self.name,)

    def draw(self, rng: np.random.Generator) -> float:
        """One random value."""
        if self.value is not None:
            return self.value
        if self.values:
            return self.values[int(rng.integers(len(self.values)))]
        if self.mean is not None:
            from scipy.special import ndtr, ndtri
            edge = float(ndtr(NORMAL_TRUNCATION_STD))
            return self.mean + self.std * float(ndtri(rng.uniform(1.0 - edge, edge)))
        if self.parameter.integer:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        if self.distribution == "log_uniform":
            return math.exp(rng.uniform(math.log(self.low), math.log(self.high)))
        return float(rng.uniform(self.low, self.high))

    def grid(self) -> tuple[float, ...]:
        """The grid points."""
        if self.value is not None:
            return (self.value,)
        if self.values:
            return self.values
        if self.parameter.integer:
            return tuple(range(int(self.low), int(self.high) + 1))
        return tuple(float(x) for x in np.linspace(self.low, self.high, self.points))

    @property
    def extremes(self) -> tuple[float, float]:
        """Smallest and largest value this spec can give."""
        if self.value is not None:
            return self.value, self.value
        if self.values:
            return min(self.values), max(self.values)
        if self.mean is not None:
            return (self.mean - NORMAL_TRUNCATION_STD * self.std, self.mean + NORMAL_TRUNCATION_STD * self.std)
        return self.low, self.high


@dataclass(frozen=True)
class BoundsConfig:
    """Bounded-response check of every run (``[bounds]``): a run leaving a bound stops, scored unstable.

    Attributes
    ----------
    max_abs_y_um : float or None
        Largest |tip displacement|, um; default (None): :data:`~piezobench.defaults.SWEEP_Y_BOUND_FACTOR`
        times the command's largest |value| (:meth:`y_bound_um`).
    max_abs_V_eff_V : float
        Largest |effective voltage| V_eff, V.
    """

    max_abs_y_um: float | None = _f(None, "number", "um", 0.0, 1e9, open_low=True)
    max_abs_V_eff_V: float = _f(D.SWEEP_MAX_ABS_V_EFF_V, "number", "V", 0.0, 1e9, open_low=True)

    def y_bound_um(self, command) -> float:
        """The |tip| bound for a command: ``max_abs_y_um``, or the factor times the command's largest |value|."""
        if self.max_abs_y_um is not None:
            return self.max_abs_y_um
        return D.SWEEP_Y_BOUND_FACTOR * max(abs(command.min_um), abs(command.max_um))


@dataclass(frozen=True)
class SweepConfig:
    """A parsed and validated sweep file.

    Attributes
    ----------
    name : str
        Sweep name (default: the file stem).
    description : str
    scenario : Scenario
        The base scenario (``scenario = "<file>"``, relative to the sweep file).
    controllers : tuple of str
        Controllers run on every sample (default: the base scenario's).
    method : str
        ``random`` or ``grid``.
    samples : int
        Random samples (a grid: the grid's size).
    seed : int
        Seed of the sweep: sample ``i`` draws from ``SeedSequence([seed, i])``.
    redesign : bool
        ``false``: the controllers are designed once on the nominal design model; ``true``: per sample, on
        the design model calibrated to the sample's mode frequencies and damping.
    robustness : bool
        Add the robustness analysis of the nominal designs over the sweep's ranges to the report
        (:mod:`piezobench.testbench.robust`; minutes per controller).
    vary : tuple of ParameterSpec
        What varies, in :data:`PARAMETERS` order.
    criteria : Criteria
    bounds : BoundsConfig
    source : pathlib.Path or None
    sweep_hash : str
        SHA-256 of the sweep file bytes.
    """

    name: str = _f(None, "name")
    scenario: Scenario = _f(None, "path")
    description: str = _f("", "text")
    controllers: tuple[str, ...] = _f((), "names")
    method: str = _f("random", "string", choices=METHODS)
    samples: int = _f(D.SWEEP_SAMPLES, "integer", "", 1, MAX_SAMPLES, types=("random",))
    seed: int = _f(D.SWEEP_SEED, "integer", "", 0, 2**63 - 1)
    redesign: bool = _f(False, "boolean")
    robustness: bool = _f(False, "boolean")
    vary: tuple[ParameterSpec, ...] = ()
    criteria: Criteria = field(default=Criteria(), metadata={"section": Criteria})
    bounds: BoundsConfig = field(default=BoundsConfig(), metadata={"section": BoundsConfig})
    source: Path | None = None
    sweep_hash: str = ""

    @property
    def n_modes(self) -> int:
        """Modes of the truth plant."""
        return self.scenario.plant.modes

    @property
    def columns(self) -> tuple[str, ...]:
        """Parameter columns of the table, in draw order."""
        return tuple(c for spec in self.vary for c in spec.columns(self.n_modes))

    def identity(self) -> str:
        """What the results depend on besides the code: the sweep and base scenario bytes (and the seed).

        The sample count is left out: a longer sweep extends a shorter one.
        """
        return hashlib.sha256(json.dumps([self.sweep_hash, self.scenario.scenario_hash, self.seed]).encode()
                              ).hexdigest()[:16]


@dataclass(frozen=True)
class Sample:
    """One sample of a sweep: its index, its parameter values and its seeds.

    Attributes
    ----------
    index : int
    values : dict
        ``{column: value}`` (:attr:`SweepConfig.columns`).
    sensor_seed : int
        Seed of this sample's sensor noise.
    everett_seed : int
        Seed of the noise on Table 2 of this sample's canceller table.
    """

    index: int
    values: dict
    sensor_seed: int
    everett_seed: int


def _sample_rngs(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    values, seeds = np.random.SeedSequence([seed, index]).spawn(2)
    return np.random.default_rng(values), np.random.default_rng(seeds)


def samples_of(sweep: SweepConfig, count: int | None = None, start: int = 0) -> list[Sample]:
    """The samples ``start .. start + count - 1`` of a sweep (default: all of them).

    Each sample's values and seeds come from ``SeedSequence([seed, index])`` alone: any subset is drawn
    the same as in the whole sweep. A grid's sample ``i`` is its ``i``-th point (the last parameter
    varies fastest).
    """
    total = grid_size(sweep) if sweep.method == "grid" else sweep.samples
    count = total - start if count is None else count
    if sweep.method == "grid":
        axes = [axis for spec in sweep.vary for axis in [spec.grid()] * len(spec.columns(sweep.n_modes))]
        points = itertools.islice(itertools.product(*axes), start, start + count)
    out = []
    for index in range(start, start + count):
        values_rng, seeds_rng = _sample_rngs(sweep.seed, index)
        if sweep.method == "grid":
            row = next(points)
        else:
            row = [spec.draw(values_rng) for spec in sweep.vary for _ in spec.columns(sweep.n_modes)]
        out.append(Sample(index, dict(zip(sweep.columns, row)), int(seeds_rng.integers(2**63 - 1)),
                          int(seeds_rng.integers(2**63 - 1))))
    return out


def grid_size(sweep: SweepConfig) -> int:
    """Points of a grid sweep (the product of every column's points)."""
    return math.prod(len(spec.grid()) ** len(spec.columns(sweep.n_modes)) for spec in sweep.vary)


# --------------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------------

_TOP_KEYS = toml_keys(SweepConfig) + ("vary", "criteria", "bounds")


def _check_value(file: str, where: str, value: float, param: Parameter) -> None:
    meta = param.meta
    probe = Table({}, "", file, ())
    probe._number(where, value, meta)  # integrality of an integer parameter: _parse_parameter


def _parse_parameter(file: str, name: str, data: Any, method: str) -> ParameterSpec:
    path = f"vary.{name}"
    if not isinstance(data, dict):
        raise ScenarioError(file, path, describe(data), "a table, e.g. {low = -10, high = 10}")
    variant_keys_check(file, path, data, ParameterSpec, method, "sweep")  # a key of the other method
    spec = section(ParameterSpec, data, path, file, method, name=name)
    param = spec.parameter
    forms = {"value": spec.value is not None, "values": bool(spec.values),
             "low/high": spec.low is not None or spec.high is not None,
             "mean/std": spec.mean is not None or spec.std is not None}
    given = [form for form, present in forms.items() if present]
    if len(given) != 1:
        raise ScenarioError(file, path, "keys " + " and ".join(given) if given else "no values",
                            "exactly one of: value; values; low and high; mean and std")
    form = given[0]
    for key in ("low", "high") if form == "low/high" else ("mean", "std") if form == "mean/std" else ():
        if getattr(spec, key) is None:
            raise ScenarioError(file, f"{path}.{key}", "nothing (missing required key)",
                                f"a value for '{key}' (with {form.replace(key, '').strip('/')})")
    if "distribution" in data:
        fits = {"low/high": spec.distribution != "normal", "mean/std": spec.distribution == "normal"}
        if not fits.get(form, False):
            raise ScenarioError(file, f"{path}.distribution", f"{spec.distribution!r} with {form}",
                                "uniform or log_uniform with low and high, normal with mean and std, "
                                "no distribution with value or values")
    if "modes" in data and not param.per_mode:
        raise ScenarioError(file, f"{path}.modes", "a per-mode option for a parameter of the whole plant",
                            "no 'modes' key (only frequency_pct and damping have one value per mode)")
    if param.integer and (spec.distribution != "uniform" or spec.points is not None):
        key = "points" if spec.points is not None else "distribution"
        raise ScenarioError(file, f"{path}.{key}", f"{key} for an integer parameter",
                            "uniform integers from low to high (a grid takes every one), or values")
    if method == "grid" and form == "low/high" and not param.integer and spec.points is None:
        raise ScenarioError(file, f"{path}.points", "nothing (missing required key)",
                            "the number of grid points from low to high")
    if spec.points is not None and form != "low/high":
        raise ScenarioError(file, f"{path}.points", f"points with {form}", "points with low and high")
    for key, values in (("value", [spec.value]), ("values", spec.values), ("low", [spec.low]),
                        ("high", [spec.high]), ("mean", [spec.mean])):
        for i, v in enumerate(values):
            if v is not None:
                _check_value(file, f"{path}.{key}" + (f"[{i}]" if key == "values" else ""), v, param)
    if form == "low/high" and not spec.low < spec.high:
        raise ScenarioError(file, f"{path}.high", f"{spec.high:g}", f"more than low = {spec.low:g}")
    if form == "low/high" and spec.distribution == "log_uniform" and not spec.low > 0.0:
        raise ScenarioError(file, f"{path}.low", f"{spec.low:g}", "a positive value for a log-uniform distribution")
    if form == "mean/std":
        for side, v in zip(("low", "high"), spec.extremes):
            if not math.isfinite(v):
                raise ScenarioError(file, f"{path}.std", f"{spec.std:g}", "a finite spread")
            try:
                _check_value(file, f"{path}.std", v, param)
            except ScenarioError as exc:
                raise ScenarioError(file, f"{path}.std", f"{spec.std:g}, which reaches {v:g} {param.meta['unit']}"
                                    f" at {NORMAL_TRUNCATION_STD:g} std ({side} end)", exc.expected) from None
    if param.integer:
        for key in ("value", "low", "high"):
            v = getattr(spec, key)
            if v is not None and v != int(v):
                raise ScenarioError(file, f"{path}.{key}", f"{v:g}", "an integer")
        if any(v != int(v) for v in spec.values):
            raise ScenarioError(file, f"{path}.values", str(list(spec.values)), "integers")
        spec = dataclasses.replace(spec, values=tuple(int(v) for v in spec.values),
                                   **{k: int(getattr(spec, k)) for k in ("value", "low", "high")
                                      if getattr(spec, k) is not None})
    return spec


def _parse(file: str, data: dict, raw: bytes, source: Path, samples: int | None) -> SweepConfig:
    top = Table(data, "", file, _TOP_KEYS)
    fields = {f.name: f for f in dataclasses.fields(SweepConfig)}
    method = top.read(fields["method"])
    if "samples" in data and method == "grid":
        raise top.error("samples", "key 'samples', which a grid sweep does not use",
                        "a grid's size: the product of its points (--samples N runs its first N points)")
    name = top.read(fields["name"]) if "name" in data else source.stem
    if "name" not in data:
        top._name("name", name)
    scenario_file = top.read(fields["scenario"], required=True)
    try:
        scenario = load_scenario((source.resolve().parent / scenario_file))
    except ScenarioError as exc:  # the sweep's key, then the scenario's own message
        raise top.error("scenario", f"{json.dumps(scenario_file)}, which is not a valid scenario ({exc})",
                        "a valid scenario file, relative to the sweep file") from None
    controllers = top.read(fields["controllers"]) if "controllers" in data else scenario.controllers
    known = scenario.controllers + tuple(c.name for c in scenario.custom_controllers)
    for i, c in enumerate(controllers):
        if c not in known or controllers.index(c) != i:
            raise top.error(f"controllers[{i}]", json.dumps(c)[:80], "a controller of the base scenario, listed once: "
                            + ", ".join(known))
    vary_table = Table(data.get("vary", {}), "vary", file, tuple(_BY_NAME))
    vary = tuple(_parse_parameter(file, p.name, vary_table.data[p.name], method)
                 for p in PARAMETERS if p.name in vary_table.data)
    sweep = SweepConfig(
        name=name, scenario=scenario, description=top.read(fields["description"]), controllers=controllers,
        method=method, samples=top.read(fields["samples"]), seed=top.read(fields["seed"]),
        redesign=top.read(fields["redesign"]), robustness=top.read(fields["robustness"]), vary=vary,
        criteria=section(Criteria, data.get("criteria", {}), "criteria", file),
        bounds=section(BoundsConfig, data.get("bounds", {}), "bounds", file),
        source=source, sweep_hash=hashlib.sha256(raw).hexdigest())
    if sweep.method == "grid" and grid_size(sweep) > MAX_SAMPLES:
        raise ScenarioError(file, "vary", f"a grid of {grid_size(sweep)} points", f"at most {MAX_SAMPLES} points")
    _check_amplifier(file, sweep)
    if samples is not None:
        sweep = dataclasses.replace(sweep, samples=samples if method == "random" else min(samples, grid_size(sweep)))
    elif method == "grid":
        sweep = dataclasses.replace(sweep, samples=grid_size(sweep))
    return sweep


def _check_amplifier(file: str, sweep: SweepConfig) -> None:
    """Amplifier limits stay in the plant's identified input range, and max_V above min_V in every sample."""
    amp, limits = sweep.scenario.amplifier, plant_limits(sweep.scenario.plant)
    ranges = {"amplifier_min_V": (amp.min_V, amp.min_V), "amplifier_max_V": (amp.max_V, amp.max_V)}
    for spec in sweep.vary:
        if spec.name in ranges:
            ranges[spec.name] = spec.extremes
            for v in spec.extremes:
                if not limits.input_min_V <= v <= limits.input_max_V:
                    raise ScenarioError(file, f"vary.{spec.name}", f"values up to {v:g} V",
                                        f"voltages in [{limits.input_min_V:g}, {limits.input_max_V:g}] V, the range "
                                        "the plant's hysteresis was identified on")
    if ranges["amplifier_max_V"][0] <= ranges["amplifier_min_V"][1]:
        raise ScenarioError(file, "vary.amplifier_max_V", f"max_V down to {ranges['amplifier_max_V'][0]:g} V",
                            f"more than the largest min_V ({ranges['amplifier_min_V'][1]:g} V) in every sample")


def load_sweep(path: str | Path, samples: int | None = None) -> SweepConfig:
    """Read, parse and validate a sweep file (and its base scenario).

    Parameters
    ----------
    path : str or pathlib.Path
    samples : int, optional
        Override of ``samples`` (``--samples``); for a grid, its first ``samples`` points.

    Raises
    ------
    ScenarioError
        Naming the file and the key, on anything the schema does not allow (the base scenario's own
        problems are reported against ``scenario``).
    """
    source = Path(path)
    file = str(path)
    data, raw = read_toml(source, "TOML sweep file")
    if samples is not None and not 1 <= samples <= MAX_SAMPLES:
        raise ScenarioError(file, "--samples", str(samples), f"a count in [1, {MAX_SAMPLES}]")
    return _parse(file, data, raw, source, samples)
