"""TOML scenario files for the piezobench testbench.

A scenario says which command the loop follows, which controllers run it, and how the sensor, the
amplifier, the plant and the scoring are set up. Every key that carries a physical quantity names its
unit in a suffix (``_um``, ``_s``, ``_hz``, ``_V``, ``_V_per_s``, ``_um_per_V``, ``_pct``). The full
schema, with defaults, is documented in ``scenarios/README.md``.

Everything is checked before anything runs: :func:`load_scenario` parses the file (unknown keys, types,
missing keys, units) and then calls :func:`validate` (values, cross-checks, the plant's reach). Every
problem raises :class:`ScenarioError`, whose message is one line::

    <file>: <key.path>: found <what>, expected <what>
"""

from __future__ import annotations

import dataclasses
import datetime
import difflib
import hashlib
import json
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from piezobench.errors import ScenarioError, one_line as _one_line

from piezobench.models.identify import GAIN_READINGS
from piezobench.testbench.controllers import CONTROLLER_IDS as BUILTIN_CONTROLLERS  # the ids the testbench provides
from piezobench.testbench.design import PREISACH_DATA, WEIGHT_SOURCES, PlantConfig

#: The one home of the plant and design defaults (``testbench.design.PlantConfig``).
_DEFAULTS = PlantConfig()

__all__ = [
    "BUILTIN_CONTROLLERS",
    "COMMAND_TYPES",
    "DEFAULT_CONTROLLERS",
    "DEFAULT_REACH_UM",
    "Amplifier",
    "Command",
    "ControllerSpec",
    "Plant",
    "PlantDesign",
    "Scenario",
    "ScenarioError",
    "Scoring",
    "Sensor",
    "load_scenario",
    "load_scenarios",
    "scenario_from_mapping",
    "validate",
]

#: Controllers run when a scenario does not list any (plus its custom ``[[controller]]`` entries).
DEFAULT_CONTROLLERS = ("hinf_cancel", "pi_double_lead", "open_loop")
#: Command types of ``[command] type``.
COMMAND_TYPES = ("step", "staircase", "sine", "triangle", "csv")
PERIODIC_TYPES = ("sine", "triangle")
#: Default reach of the plant, um: Table 2 of Chao et al. (2011), tip displacement at 60 V on the
#: ascending branch. A command whose maximum exceeds the reach is rejected by :func:`validate`.
DEFAULT_REACH_UM = 855.76

CONTROLLER_KINDS = ("tf", "ss_discrete")

# Unit suffixes of keys, longest first (used to explain a key written without or with another unit).
_UNIT_SUFFIXES = ("_um_per_V", "_V_per_s", "_pct", "_um", "_hz", "_s", "_V")

_TOP_KEYS = ("name", "description", "controllers", "loop_rate_hz", "duration_s", "command", "sensor",
             "amplifier", "plant", "scoring", "controller")
_COMMAND_COMMON_KEYS = ("type", "offset_um", "start_s", "duration_s")
_COMMAND_TYPE_KEYS = {
    "step": ("amplitude_um",),
    "staircase": ("levels_um", "dwell_s"),
    "sine": ("amplitude_um", "frequency_hz"),
    "triangle": ("amplitude_um", "frequency_hz"),
    "csv": ("file",),
}
_SENSOR_KEYS = ("noise_rms_um", "resolution_um", "seed", "bandwidth_hz")
_AMPLIFIER_KEYS = ("min_V", "max_V", "slew_V_per_s")
_PLANT_KEYS = ("modes", "hysteresis", "gain_reading", "frequencies_hz", "damping", "static_gain_um_per_V",
               "design")
_DESIGN_KEYS = ("modes", "preisach_data", "perturbation_um", "seed", "weights", "order", "eps_e", "eps_u")
_SCORING_KEYS = ("settling_band_pct", "steady_periods", "settle_periods")
_CONTROLLER_KEYS = ("name", "kind", "num", "den", "A", "B", "C", "D", "cancel")
_CONTROLLER_KIND_KEYS = {"tf": ("num", "den"), "ss_discrete": ("A", "B", "C", "D")}

#: Bending modes of the 16-element FE model: the most a plant may keep.
MAX_MODES = 32
STEP_DEFAULT_DURATION_S = 0.1
STEP_DEFAULT_START_S = 0.005


def _describe(value: Any) -> str:
    """Short description of a TOML value for error messages, with its TOML type."""
    if isinstance(value, bool):
        text, kind = str(value).lower(), "boolean"
    elif isinstance(value, int):
        text, kind = str(value), "integer"
    elif isinstance(value, float):
        text, kind = repr(value), "float"
    elif isinstance(value, str):
        text, kind = json.dumps(value), "string"
    elif isinstance(value, list):
        text, kind = json.dumps(value, default=str), "array"
    elif isinstance(value, dict):
        return "a table"
    elif isinstance(value, (datetime.date, datetime.time)):
        text, kind = value.isoformat(), "date/time"
    else:
        text, kind = repr(value), type(value).__name__
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({kind})"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# --------------------------------------------------------------------------------------------------
# Dataclasses
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """The reference position r(t) the loop follows.

    Attributes
    ----------
    type : str
        One of ``step``, ``staircase``, ``sine``, ``triangle``, ``csv``.
    amplitude_um : float or None
        Step size (step) or peak-to-peak amplitude (sine, triangle), um.
    offset_um : float
        Position the command starts from and returns to, um.
    frequency_hz : float or None
        Frequency of sine and triangle commands, Hz.
    start_s : float
        Time the command starts, s.
    duration_s : float or None
        How long the command is active, s; ``None`` = until the end of the run.
    levels_um : tuple of float
        Staircase levels above ``offset_um``, um.
    dwell_s : float or None
        Time on each staircase level, s.
    file : pathlib.Path or None
        CSV file of a ``csv`` command (columns ``time_s``, ``position_um``).
    file_sha256 : str or None
        SHA-256 of the CSV file bytes.
    samples_time_s, samples_position_um : tuple of float
        The CSV samples, s and um (not written to the manifest; ``file_sha256`` identifies them).

    Notes
    -----
    With ``tau = t - start_s`` and ``A = amplitude_um``, inside the active window
    ``start_s <= t < start_s + duration_s``:

    - step: ``r = offset_um + A``;
    - staircase: ``r = offset_um + levels_um[k]`` for ``k dwell_s <= tau < (k+1) dwell_s``, the last
      level held after;
    - sine: ``r = offset_um + A/2 (1 - cos(2 pi f tau))`` (starts at ``offset_um`` with zero slope, peaks
      at ``offset_um + A`` at half a period);
    - triangle: ``r = offset_um + A (1 - |1 - 2 frac(f tau)|)`` (starts at ``offset_um``, rises linearly to
      ``offset_um + A`` at half a period, falls back);
    - csv: ``r = offset_um + interp(tau, time_s, position_um)``, end samples held.

    Outside the window ``r = offset_um``.
    """

    type: str
    amplitude_um: float | None = None
    offset_um: float = 0.0
    frequency_hz: float | None = None
    start_s: float = 0.0
    duration_s: float | None = None
    levels_um: tuple[float, ...] = ()
    dwell_s: float | None = None
    file: Path | None = None
    file_sha256: str | None = None
    samples_time_s: tuple[float, ...] = field(default=(), repr=False, metadata={"manifest": False})
    samples_position_um: tuple[float, ...] = field(default=(), repr=False, metadata={"manifest": False})

    @property
    def end_s(self) -> float:
        """End of the active window, s (``inf`` when ``duration_s`` is None)."""
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    @property
    def is_periodic(self) -> bool:
        """True for sine and triangle commands."""
        return self.type in PERIODIC_TYPES

    def _active(self, tau: np.ndarray) -> np.ndarray:
        """Command relative to ``offset_um`` inside the active window, um."""
        if self.type == "step":
            return np.full_like(tau, self.amplitude_um)
        if self.type == "staircase":
            k = np.clip(np.floor(tau / self.dwell_s).astype(int), 0, len(self.levels_um) - 1)
            return np.asarray(self.levels_um, dtype=float)[k]
        if self.type == "sine":
            return 0.5 * self.amplitude_um * (1.0 - np.cos(2.0 * np.pi * self.frequency_hz * tau))
        if self.type == "triangle":
            phase = np.mod(self.frequency_hz * tau, 1.0)
            return self.amplitude_um * (1.0 - np.abs(1.0 - 2.0 * phase))
        return np.interp(tau, self.samples_time_s, self.samples_position_um)

    def reference(self, t_s: np.ndarray) -> np.ndarray:
        """Reference position at the given times.

        Parameters
        ----------
        t_s : array_like
            Times, s.

        Returns
        -------
        numpy.ndarray
            Reference position r, um, same shape as ``t_s``.
        """
        t = np.asarray(t_s, dtype=float)
        active = (t >= self.start_s) & (t < self.end_s)
        return np.where(active, self.offset_um + self._active(t - self.start_s), self.offset_um)

    def _extremes(self) -> tuple[float, float]:
        if self.type in ("step", "sine", "triangle"):
            values = [0.0, self.amplitude_um]
        elif self.type == "staircase":
            values = list(self.levels_um)
        else:
            values = list(self.samples_position_um)
        if self.start_s > 0.0 or self.duration_s is not None:
            values.append(0.0)
        return self.offset_um + min(values), self.offset_um + max(values)

    @property
    def min_um(self) -> float:
        """Smallest value the command takes, um."""
        return self._extremes()[0]

    @property
    def max_um(self) -> float:
        """Largest value the command takes, um."""
        return self._extremes()[1]

    @property
    def range_um(self) -> float:
        """Range of the command, ``max_um - min_um``, um."""
        low, high = self._extremes()
        return high - low


@dataclass(frozen=True)
class Sensor:
    """Tip displacement sensor (the paper's laser sensor, +-0.1-0.2 um resolution).

    Attributes
    ----------
    noise_rms_um : float
        RMS of the white measurement noise, um.
    resolution_um : float
        Quantisation step of the measurement, um (0 = none).
    seed : int
        Seed of the noise generator.
    bandwidth_hz : float or None
        First-order low-pass bandwidth of the sensor, Hz; ``None`` = ideal.
    """

    noise_rms_um: float = 0.05
    resolution_um: float = 0.1
    seed: int = 1
    bandwidth_hz: float | None = None


@dataclass(frozen=True)
class Amplifier:
    """Power amplifier between the controller and the plant.

    Attributes
    ----------
    min_V, max_V : float
        Output voltage limits, V.
    slew_V_per_s : float or None
        Slew-rate limit, V/s; ``None`` = unlimited.
    """

    min_V: float = 0.0
    max_V: float = 60.0
    slew_V_per_s: float | None = None


@dataclass(frozen=True)
class PlantDesign:
    """The model the controllers were designed on (the mismatch against the simulated plant).

    Attributes
    ----------
    modes : int
        Number of beam modes of the design model.
    preisach_data : str
        Everett table of the hysteresis canceller: ``holdout20`` (identified from the 20 V sub-grid of
        Table 2), ``perturbed`` (Table 2 plus seeded noise of ``perturbation_um``), ``exact`` (the
        plant's own table; an inverse crime, flagged in :attr:`Scenario.flags`).
    perturbation_um : float
        RMS of the noise added to Table 2 for ``perturbed``, um.
    seed : int
        Seed of that noise.
    weights : str
        ``derived`` (W_a from our identification error, Eqs 29a-31b) or ``paper`` (Eq 32 verbatim).
    order : int
        Reduced order of the H-infinity controller (the paper: 7).
    eps_e, eps_u : float
        Parameters of W_e (Eq 33) and W_u (Eq 34); both must be > 0.
    """

    modes: int = _DEFAULTS.design_modes
    preisach_data: str = _DEFAULTS.preisach_data
    perturbation_um: float = _DEFAULTS.perturbation_um
    seed: int = _DEFAULTS.seed
    weights: str = _DEFAULTS.weights
    order: int = _DEFAULTS.order
    eps_e: float = _DEFAULTS.eps_e
    eps_u: float = _DEFAULTS.eps_u


@dataclass(frozen=True)
class Plant:
    """The simulated plant (the FMU).

    Attributes
    ----------
    modes : int
        Number of beam modes simulated.
    hysteresis : bool
        Whether the Preisach hysteresis is simulated.
    gain_reading : str
        ``measured`` (linear gain calibrated to Table 2) or ``fe`` (the FE gain of Table 1).
    frequencies_hz : tuple of float or None
        Natural frequencies of the modes, Hz; ``None`` = the plant model's.
    damping : tuple of float or None
        Damping ratios of the modes (dimensionless); ``None`` = the plant model's.
    static_gain_um_per_V : float or None
        Static gain to calibrate the beam to, um/V; ``None`` = from ``gain_reading``.
    design : PlantDesign
        The design model.
    """

    modes: int = _DEFAULTS.modes
    hysteresis: bool = _DEFAULTS.hysteresis
    gain_reading: str = _DEFAULTS.gain_reading
    frequencies_hz: tuple[float, ...] | None = None
    damping: tuple[float, ...] | None = None
    static_gain_um_per_V: float | None = None
    design: PlantDesign = PlantDesign()


@dataclass(frozen=True)
class Scoring:
    """Scoring settings.

    Attributes
    ----------
    settling_band_pct : float
        Settling band, percent of the step size.
    steady_periods : int
        Number of full periods scored at the end of a periodic command.
    settle_periods : int
        Periods discarded before the steady state (they set the default run length).
    """

    settling_band_pct: float = 2.0
    steady_periods: int = 2
    settle_periods: int = 1


@dataclass(frozen=True)
class ControllerSpec:
    """A custom controller of a ``[[controller]]`` entry.

    Attributes
    ----------
    name : str
        Id used in ``controllers``.
    kind : str
        ``tf`` (continuous transfer function, discretised by the testbench) or ``ss_discrete``
        (discrete state space, sample time = loop period).
    num, den : tuple of float
        Numerator and denominator coefficients in descending powers of s, V/um (``tf``).
    A, B, C, D : tuple of tuple of float
        State-space matrices (``ss_discrete``), input tracking error in um, output volts.
    cancel : bool
        Whether the controller sits behind the hysteresis canceller.

    Notes
    -----
    The controller acts in negative feedback on the tracking error ``e = r - y_meas``: ``V = K e``.
    """

    name: str
    kind: str
    num: tuple[float, ...] = ()
    den: tuple[float, ...] = ()
    A: tuple[tuple[float, ...], ...] = ()
    B: tuple[tuple[float, ...], ...] = ()
    C: tuple[tuple[float, ...], ...] = ()
    D: tuple[tuple[float, ...], ...] = ()
    cancel: bool = False


@dataclass(frozen=True)
class Scenario:
    """One scenario file, defaults filled in.

    Attributes
    ----------
    name : str
        Scenario name (default: the file stem).
    description : str
        Free text.
    controllers : tuple of str
        Controller ids to run.
    loop_rate_hz : float
        Sampling rate of the controller loop, Hz.
    duration_s : float
        Length of each run, s.
    command : Command
    sensor : Sensor
    amplifier : Amplifier
    plant : Plant
    scoring : Scoring
    custom_controllers : tuple of ControllerSpec
        The ``[[controller]]`` entries.
    source : pathlib.Path or None
        The scenario file, as given to :func:`load_scenario`.
    scenario_hash : str
        SHA-256 (hex) of the scenario file bytes.
    flags : tuple of str
        Warnings that do not stop the run (e.g. an inverse crime).
    """

    name: str
    command: Command
    description: str = ""
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    loop_rate_hz: float = 20000.0
    duration_s: float = STEP_DEFAULT_DURATION_S
    sensor: Sensor = Sensor()
    amplifier: Amplifier = Amplifier()
    plant: Plant = Plant()
    scoring: Scoring = Scoring()
    custom_controllers: tuple[ControllerSpec, ...] = ()
    source: Path | None = None
    scenario_hash: str = ""
    flags: tuple[str, ...] = ()

    @property
    def loop_period_s(self) -> float:
        """Loop sample time, s."""
        return 1.0 / self.loop_rate_hz

    def controller_spec(self, name: str) -> ControllerSpec | None:
        """The custom controller called ``name``, or None for a built-in id."""
        return next((c for c in self.custom_controllers if c.name == name), None)

    def to_dict(self) -> dict[str, Any]:
        """Plain (JSON-serialisable) nested dict of the scenario, for the run manifest.

        Returns
        -------
        dict
            Every field with defaults filled in; paths as strings, tuples as lists; the CSV samples
            are left out (``command.file_sha256`` identifies them).
        """
        return _plain(self)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.metadata.get("manifest", True)}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


# --------------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------------


_REQUIRED = object()


def _unknown_key_error(file: str, path: str, key: str, allowed: Sequence[str]) -> ScenarioError:
    where = f"{path}.{key}" if path else key
    for valid in allowed:
        unit = next((u for u in _UNIT_SUFFIXES if valid.endswith(u)), None)
        if unit is None:
            continue
        stem = valid[: -len(unit)]
        if key == stem:
            return ScenarioError(file, where, f"key '{key}' without a unit",
                                 f"'{valid}' (the unit {unit[1:]} is part of the key)")
        if key.startswith(stem + "_"):
            return ScenarioError(file, where, f"key '{key}' with unit '{key[len(stem) + 1:]}'",
                                 f"'{valid}' (in {unit[1:]})")
    close = [valid for valid in allowed if valid.startswith(key + "_")]
    if len(close) != 1:
        close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    expected = f"'{close[0]}' (closest valid key)" if close else "one of " + ", ".join(allowed)
    return ScenarioError(file, where, f"unknown key '{key}'", expected)


class _Table:
    """Typed access to one TOML table, with the key path for error messages."""

    def __init__(self, data: Any, path: str, file: str, allowed: Sequence[str]) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(file, path, _describe(data), "a table")
        self.data, self.path, self.file = data, path, file
        for key in data:
            if key not in allowed:
                raise _unknown_key_error(file, path, key, allowed)

    def where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, found: str, expected: str) -> ScenarioError:
        return ScenarioError(self.file, self.where(key), found, expected)

    def _raw(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise self.error(key, "nothing (missing required key)", f"a value for '{key}'")
        return default

    def number(self, key: str, default: Any = _REQUIRED) -> float | None:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        if not _is_number(value):
            raise self.error(key, _describe(value), "a number")
        if not math.isfinite(value):
            raise self.error(key, _describe(value), "a finite number")
        return float(value)

    def integer(self, key: str, default: Any = _REQUIRED) -> int:
        value = self._raw(key, default)
        if key in self.data and (isinstance(value, bool) or not isinstance(value, int)):
            raise self.error(key, _describe(value), "an integer")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self._raw(key, default)
        if key in self.data and not isinstance(value, bool):
            raise self.error(key, _describe(value), "a boolean (true or false)")
        return value

    def string(self, key: str, default: Any = _REQUIRED, choices: Sequence[str] | None = None) -> str:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        if not isinstance(value, str):
            raise self.error(key, _describe(value), "a string")
        if choices is not None and value not in choices:
            close = difflib.get_close_matches(value, choices, n=1, cutoff=0.6)
            hint = f" ('{close[0]}'?)" if close else ""
            raise self.error(key, _describe(value), "one of " + ", ".join(choices) + hint)
        return value

    def numbers(self, key: str, default: Any = _REQUIRED) -> tuple[float, ...] | None:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        if not isinstance(value, list) or not value:
            raise self.error(key, _describe(value), "a non-empty array of numbers")
        for i, item in enumerate(value):
            if not _is_number(item) or not math.isfinite(item):
                raise ScenarioError(self.file, f"{self.where(key)}[{i}]", _describe(item), "a finite number")
        return tuple(float(v) for v in value)

    def numbers_or_number(self, key: str) -> tuple[float, ...] | None:
        value = self.data.get(key)
        if _is_number(value):
            return (self.number(key),)
        return self.numbers(key, None)

    def matrix(self, key: str) -> tuple[tuple[float, ...], ...]:
        value = self._raw(key, _REQUIRED)
        if not isinstance(value, list) or not value or not all(isinstance(row, list) for row in value):
            raise self.error(key, _describe(value), "a non-empty array of rows, e.g. [[1.0, 0.0], [0.0, 1.0]]")
        rows = []
        for i, row in enumerate(value):
            for j, item in enumerate(row):
                if not _is_number(item) or not math.isfinite(item):
                    raise ScenarioError(self.file, f"{self.where(key)}[{i}][{j}]", _describe(item),
                                        "a finite number")
            rows.append(tuple(float(v) for v in row))
        return tuple(rows)


def _read_csv_command(file: str, table: _Table, base: Path) -> tuple[Path, str, tuple, tuple]:
    name = table.string("file")
    path = (base / name).resolve()
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise table.error("file", f"{json.dumps(name)} which cannot be read ({exc.strerror})",
                          "a CSV file relative to the scenario file") from exc
    try:
        frame = pd.read_csv(path)
    except (ValueError, pd.errors.ParserError) as exc:
        raise table.error("file", f"{json.dumps(name)} which is not a readable CSV ({exc})",
                          "a CSV with columns time_s, position_um") from exc
    if list(frame.columns) != ["time_s", "position_um"]:
        raise table.error("file", f"columns {list(frame.columns)}", "columns ['time_s', 'position_um']")
    values = frame.to_numpy()
    if len(frame) < 2 or not np.issubdtype(values.dtype, np.number) or not np.all(np.isfinite(values)):
        raise table.error("file", f"{len(frame)} rows, dtype {values.dtype}", "at least 2 rows of finite numbers")
    if np.any(np.diff(frame["time_s"].to_numpy()) <= 0.0) or frame["time_s"].iloc[0] < 0.0:
        raise table.error("file", "time_s not strictly increasing from >= 0", "strictly increasing time_s >= 0 s")
    return (path, hashlib.sha256(raw).hexdigest(), tuple(map(float, frame["time_s"])),
            tuple(map(float, frame["position_um"])))


def _parse_command(file: str, data: Any, base: Path) -> Command:
    if not isinstance(data, dict):
        raise ScenarioError(file, "command", _describe(data), "a table")
    kind = data.get("type")
    if "type" not in data:
        raise ScenarioError(file, "command.type", "nothing (missing required key)", "one of " + ", ".join(COMMAND_TYPES))
    if kind not in COMMAND_TYPES:
        probe = _Table({"type": kind}, "command", file, ("type",))
        probe.string("type", choices=COMMAND_TYPES)
    allowed = _COMMAND_COMMON_KEYS + _COMMAND_TYPE_KEYS[kind]
    for key in data:
        if key not in allowed and any(key in keys for keys in _COMMAND_TYPE_KEYS.values()):
            raise ScenarioError(file, f"command.{key}", f"key '{key}', which a {kind} command does not use",
                                "one of " + ", ".join(allowed))
    t = _Table(data, "command", file, allowed)
    default_start = STEP_DEFAULT_START_S if kind == "step" else 0.0
    common = dict(type=kind, offset_um=t.number("offset_um", 0.0), start_s=t.number("start_s", default_start),
                  duration_s=t.number("duration_s", None))
    if kind == "step":
        return Command(amplitude_um=t.number("amplitude_um"), **common)
    if kind in PERIODIC_TYPES:
        return Command(amplitude_um=t.number("amplitude_um"), frequency_hz=t.number("frequency_hz"), **common)
    if kind == "staircase":
        return Command(levels_um=t.numbers("levels_um"), dwell_s=t.number("dwell_s"), **common)
    path, digest, times, positions = _read_csv_command(file, t, base)
    return Command(file=path, file_sha256=digest, samples_time_s=times, samples_position_um=positions, **common)


def _parse_controller(file: str, data: Any, index: int) -> ControllerSpec:
    path = f"controller[{index}]"
    if not isinstance(data, dict):
        raise ScenarioError(file, path, _describe(data), "a table ([[controller]])")
    kind = _Table({k: v for k, v in data.items() if k == "kind"}, path, file, ("kind",)).string(
        "kind", choices=CONTROLLER_KINDS)
    allowed = ("name", "kind", "cancel") + _CONTROLLER_KIND_KEYS[kind]
    for key in data:
        if key not in allowed and key in _CONTROLLER_KEYS:
            raise ScenarioError(file, f"{path}.{key}", f"key '{key}', which a {kind} controller does not use",
                                "one of " + ", ".join(allowed))
    t = _Table(data, path, file, allowed)
    common = dict(name=t.string("name"), kind=kind, cancel=t.boolean("cancel", False))
    if kind == "tf":
        return ControllerSpec(num=t.numbers("num"), den=t.numbers("den"), **common)
    return ControllerSpec(A=t.matrix("A"), B=t.matrix("B"), C=t.matrix("C"), D=t.matrix("D"), **common)


def _default_duration(command: Command, scoring: Scoring) -> float:
    if command.is_periodic:
        if not command.frequency_hz > 0.0:
            return math.nan  # validate() reports the frequency
        return command.start_s + (scoring.settle_periods + scoring.steady_periods) / command.frequency_hz
    if command.type == "staircase":
        return command.start_s + len(command.levels_um) * command.dwell_s
    if command.type == "csv":
        return command.start_s + command.samples_time_s[-1]
    return STEP_DEFAULT_DURATION_S


def _parse(file: str, data: dict, raw: bytes, source: Path | None, default_name: str) -> Scenario:
    top = _Table(data, "", file, _TOP_KEYS)
    base = source.resolve().parent if source is not None else Path.cwd()
    command = _parse_command(file, top._raw("command", _REQUIRED), base)

    s = _Table(data.get("sensor", {}), "sensor", file, _SENSOR_KEYS)
    sensor = Sensor(noise_rms_um=s.number("noise_rms_um", 0.05), resolution_um=s.number("resolution_um", 0.1),
                    seed=s.integer("seed", 1), bandwidth_hz=s.number("bandwidth_hz", None))
    a = _Table(data.get("amplifier", {}), "amplifier", file, _AMPLIFIER_KEYS)
    amplifier = Amplifier(min_V=a.number("min_V", 0.0), max_V=a.number("max_V", 60.0),
                          slew_V_per_s=a.number("slew_V_per_s", None))
    p = _Table(data.get("plant", {}), "plant", file, _PLANT_KEYS)
    d = _Table(p.data.get("design", {}), "plant.design", file, _DESIGN_KEYS)
    dd, pd_ = PlantDesign(), Plant()
    design = PlantDesign(modes=d.integer("modes", dd.modes),
                         preisach_data=d.string("preisach_data", dd.preisach_data, choices=PREISACH_DATA),
                         perturbation_um=d.number("perturbation_um", dd.perturbation_um),
                         seed=d.integer("seed", dd.seed),
                         weights=d.string("weights", dd.weights, choices=WEIGHT_SOURCES),
                         order=d.integer("order", dd.order), eps_e=d.number("eps_e", dd.eps_e),
                         eps_u=d.number("eps_u", dd.eps_u))
    plant = Plant(modes=p.integer("modes", pd_.modes), hysteresis=p.boolean("hysteresis", pd_.hysteresis),
                  gain_reading=p.string("gain_reading", pd_.gain_reading, choices=GAIN_READINGS),
                  frequencies_hz=p.numbers("frequencies_hz", None), damping=p.numbers_or_number("damping"),
                  static_gain_um_per_V=p.number("static_gain_um_per_V", None), design=design)
    c = _Table(data.get("scoring", {}), "scoring", file, _SCORING_KEYS)
    scoring = Scoring(settling_band_pct=c.number("settling_band_pct", 2.0),
                      steady_periods=c.integer("steady_periods", 2), settle_periods=c.integer("settle_periods", 1))

    entries = data.get("controller", [])
    if not isinstance(entries, list):
        raise ScenarioError(file, "controller", _describe(entries), "an array of tables ([[controller]])")
    custom = tuple(_parse_controller(file, entry, i) for i, entry in enumerate(entries))

    controllers = top._raw("controllers", None)
    if controllers is None:
        controllers = DEFAULT_CONTROLLERS + tuple(spec.name for spec in custom)
    elif not isinstance(controllers, list) or not controllers or not all(isinstance(x, str) for x in controllers):
        raise top.error("controllers", _describe(controllers), "a non-empty array of controller ids (strings)")

    name = top.string("name", default_name)
    flags = ()
    if design.preisach_data == "exact":
        flags = ("inverse crime: plant.design.preisach_data = 'exact' gives the canceller the plant's own "
                 "Everett table",)
    duration_s = top.number("duration_s", None)
    return Scenario(name=name, description=top.string("description", ""), controllers=tuple(controllers),
                    loop_rate_hz=top.number("loop_rate_hz", 20000.0),
                    duration_s=_default_duration(command, scoring) if duration_s is None else duration_s,
                    command=command, sensor=sensor, amplifier=amplifier, plant=plant, scoring=scoring,
                    custom_controllers=custom, source=source, scenario_hash=hashlib.sha256(raw).hexdigest(),
                    flags=flags)


# --------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------


def _strip_leading_zeros(coeffs: Sequence[float]) -> list[float]:
    values = list(coeffs)
    while values and values[0] == 0.0:
        values.pop(0)
    return values


def _check_controller(fail: Callable[[str, str, str], None], index: int, spec: ControllerSpec) -> None:
    path = f"controller[{index}]"
    if spec.name in BUILTIN_CONTROLLERS:
        fail(f"{path}.name", json.dumps(spec.name), "a name that is not a built-in controller id")
    if spec.kind == "tf":
        num, den = _strip_leading_zeros(spec.num), _strip_leading_zeros(spec.den)
        if not den:
            fail(f"{path}.den", "an all-zero denominator", "a non-zero polynomial")
        if len(num) > len(den):
            fail(f"{path}.num", f"an improper transfer function (deg num {len(num) - 1} > deg den {len(den) - 1})",
                 "deg num <= deg den")
        return
    n = len(spec.A)
    if any(len(row) != n for row in spec.A):
        fail(f"{path}.A", f"{n} rows of lengths {[len(r) for r in spec.A]}", f"a square {n}x{n} matrix")
    shapes = {"B": (n, 1), "C": (1, n), "D": (1, 1)}
    for key, (rows, cols) in shapes.items():
        matrix = getattr(spec, key)
        if len(matrix) != rows or any(len(row) != cols for row in matrix):
            shape = f"{len(matrix)}x{len(matrix[0]) if matrix else 0}"
            fail(f"{path}.{key}", f"a {shape} matrix", f"{rows}x{cols} (single input, single output, n = {n})")


def validate(scenario: Scenario, reach_um: float | Callable[[Scenario], float] = DEFAULT_REACH_UM) -> Scenario:
    """Check a scenario's values before anything runs.

    Parameters
    ----------
    scenario : Scenario
        The scenario (as parsed by :func:`load_scenario`, or built in code).
    reach_um : float or callable
        Largest tip displacement the plant reaches within the amplifier's range, um, or a callable
        ``reach_um(scenario) -> float``. Default :data:`DEFAULT_REACH_UM` (Table 2 at 60 V).

    Returns
    -------
    Scenario
        The same scenario, for chaining.

    Raises
    ------
    ScenarioError
        On the first problem: non-positive durations, rates or frequencies, a frequency at or above half
        the loop rate, a command beyond the plant's reach or below 0 um, a run too short for the
        scored periods, an unknown controller id, an improper custom transfer function or a non-square A.
    """
    file = str(scenario.source) if scenario.source is not None else scenario.name

    def fail(key: str, found: str, expected: str) -> None:
        raise ScenarioError(file, key, found, expected)

    def positive(key: str, value: float | None, unit: str) -> None:
        if value is not None and not value > 0.0:
            fail(key, f"{value:g} {unit}".strip(), f"a positive value{' in ' + unit if unit else ''}")

    def non_negative(key: str, value: float, unit: str) -> None:
        if value < 0.0:
            fail(key, f"{value:g} {unit}".strip(), f"a value >= 0 {unit}".strip())

    cmd, nyquist = scenario.command, scenario.loop_rate_hz / 2.0
    sensor, amp, plant, scoring = scenario.sensor, scenario.amplifier, scenario.plant, scenario.scoring
    if not 0.0 < scoring.settling_band_pct < 100.0:
        fail("scoring.settling_band_pct", f"{scoring.settling_band_pct:g} %", "a band between 0 and 100 %")
    positive("scoring.steady_periods", scoring.steady_periods, "")
    non_negative("scoring.settle_periods", scoring.settle_periods, "")
    positive("command.duration_s", cmd.duration_s, "s")
    positive("command.frequency_hz", cmd.frequency_hz, "Hz")
    positive("command.dwell_s", cmd.dwell_s, "s")
    non_negative("command.start_s", cmd.start_s, "s")
    if cmd.type in PERIODIC_TYPES:
        positive("command.amplitude_um", cmd.amplitude_um, "um")
    if cmd.type == "step" and cmd.amplitude_um == 0.0:
        fail("command.amplitude_um", "0 um", "a non-zero step size in um")
    positive("loop_rate_hz", scenario.loop_rate_hz, "Hz")
    positive("duration_s", scenario.duration_s, "s")
    if cmd.frequency_hz is not None and cmd.frequency_hz >= nyquist:
        fail("command.frequency_hz", f"{cmd.frequency_hz:g} Hz", f"below half the loop rate ({nyquist:g} Hz)")
    if cmd.start_s >= scenario.duration_s:
        fail("command.start_s", f"{cmd.start_s:g} s", f"a start before the end of the run ({scenario.duration_s:g} s)")

    key = {"staircase": "command.levels_um", "csv": "command.file"}.get(cmd.type, "command.amplitude_um")
    reach = reach_um(scenario) if callable(reach_um) else float(reach_um)
    if cmd.min_um < 0.0:
        fail("command.offset_um" if cmd.offset_um < 0.0 else key, f"a command down to {cmd.min_um:g} um",
             "a command >= 0 um (the plant moves one way from rest within the amplifier range)")
    if cmd.max_um > reach:
        fail(key, f"a command up to {cmd.max_um:g} um",
             f"at most {reach:g} um (the plant's reach at amplifier.max_V = {scenario.amplifier.max_V:g} V)")

    non_negative("sensor.noise_rms_um", sensor.noise_rms_um, "um")
    non_negative("sensor.resolution_um", sensor.resolution_um, "um")
    non_negative("sensor.seed", sensor.seed, "")
    non_negative("plant.design.seed", plant.design.seed, "")
    positive("sensor.bandwidth_hz", sensor.bandwidth_hz, "Hz")
    if sensor.bandwidth_hz is not None and sensor.bandwidth_hz >= nyquist:
        fail("sensor.bandwidth_hz", f"{sensor.bandwidth_hz:g} Hz", f"below half the loop rate ({nyquist:g} Hz)")
    if amp.max_V <= amp.min_V:
        fail("amplifier.max_V", f"{amp.max_V:g} V", f"more than amplifier.min_V = {amp.min_V:g} V")
    positive("amplifier.slew_V_per_s", amp.slew_V_per_s, "V/s")
    positive("plant.modes", plant.modes, "")
    positive("plant.design.modes", plant.design.modes, "")
    if plant.modes > MAX_MODES:
        fail("plant.modes", str(plant.modes), f"at most {MAX_MODES} (the FE model's bending modes)")
    if plant.design.modes > plant.modes:
        fail("plant.design.modes", str(plant.design.modes), f"at most plant.modes = {plant.modes}")
    positive("plant.design.order", plant.design.order, "")
    positive("plant.design.eps_e", plant.design.eps_e, "")
    positive("plant.design.eps_u", plant.design.eps_u, "")
    positive("plant.static_gain_um_per_V", plant.static_gain_um_per_V, "um/V")
    non_negative("plant.design.perturbation_um", plant.design.perturbation_um, "um")
    for key, values in (("plant.frequencies_hz", plant.frequencies_hz), ("plant.damping", plant.damping)):
        if values is not None and len(values) not in ((1, plant.modes) if key == "plant.damping" else (plant.modes,)):
            fail(key, f"{len(values)} values", f"one per mode (plant.modes = {plant.modes})")
        if values is not None and key == "plant.frequencies_hz" and min(values) <= 0.0:
            fail(key, f"{min(values):g}", "positive values")
        if values is not None and key == "plant.damping" and min(values) < 0.0:
            fail(key, f"{min(values):g}", "values >= 0")
    if cmd.is_periodic:
        needed = cmd.start_s + (scoring.settle_periods + scoring.steady_periods) / cmd.frequency_hz
        end = min(scenario.duration_s, cmd.end_s)
        if end < needed - 1e-9 / cmd.frequency_hz:
            which = "duration_s" if scenario.duration_s <= cmd.end_s else "command.duration_s"
            fail(which, f"a command ending at {end:g} s",
                 f"at least {needed:g} s (start_s + (settle_periods + steady_periods) / frequency_hz)")

    names = [spec.name for spec in scenario.custom_controllers]
    for i, spec in enumerate(scenario.custom_controllers):
        _check_controller(fail, i, spec)
        if names.count(spec.name) > 1:
            fail(f"controller[{i}].name", json.dumps(spec.name), "a name used by one [[controller]] only")
    known = BUILTIN_CONTROLLERS + tuple(names)
    for i, name in enumerate(scenario.controllers):
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            hint = f" ('{close[0]}'?)" if close else ""
            fail(f"controllers[{i}]", json.dumps(name), "a built-in id or a [[controller]] name: "
                 + ", ".join(known) + hint)
        if scenario.controllers.index(name) != i:
            fail(f"controllers[{i}]", json.dumps(name), "each controller listed once")
    return scenario


# --------------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------------


def load_scenario(path: str | Path, reach_um: float | Callable[[Scenario], float] = DEFAULT_REACH_UM) -> Scenario:
    """Read, parse and validate one scenario file.

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file.
    reach_um : float or callable
        Passed to :func:`validate`.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On an unreadable file, invalid TOML, an unknown key (with the closest valid key), a wrong type,
        a missing key or unit, or any check of :func:`validate`.
    """
    source = Path(path)
    file = str(path)
    try:
        raw = source.read_bytes()
    except OSError as exc:
        raise ScenarioError(file, "(file)", f"a file that cannot be read ({exc.strerror})",
                            "a readable TOML scenario file") from exc
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(file, "(toml)", f"invalid TOML ({exc})", "a valid TOML 1.0 document") from exc
    return validate(_parse(file, data, raw, source, source.stem), reach_um=reach_um)


def load_scenarios(paths: str | Path | Iterable[str | Path],
                   reach_um: float | Callable[[Scenario], float] = DEFAULT_REACH_UM) -> list[Scenario]:
    """Load several scenarios; folders expand to their ``*.toml`` files (sorted, not recursive).

    Parameters
    ----------
    paths : path or iterable of paths
        Scenario files and folders.
    reach_um : float or callable
        Passed to :func:`validate`.

    Returns
    -------
    list of Scenario
        In the order given (folder contents sorted by name).

    Raises
    ------
    ScenarioError
        On the first invalid scenario, or a folder without scenarios.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    files: list[Path] = []
    for entry in map(Path, paths):
        if entry.is_dir():
            found = sorted(entry.glob("*.toml"))
            if not found:
                raise ScenarioError(str(entry), "(folder)", "no *.toml files", "a folder of scenario files")
            files.extend(found)
        else:
            files.append(entry)
    return [load_scenario(f, reach_um=reach_um) for f in files]


def scenario_from_mapping(data: Mapping[str, Any], name: str = "scenario") -> Scenario:
    """Build and validate a scenario from an already-parsed TOML mapping (for tests and tools).

    Parameters
    ----------
    data : mapping
        The TOML document as a dict.
    name : str
        Used in error messages and as the default name.

    Returns
    -------
    Scenario
        Its ``scenario_hash`` is the SHA-256 of the canonical JSON of ``data``; relative CSV paths are
        resolved against the current folder.
    """
    raw = json.dumps(data, sort_keys=True, default=str).encode()
    return validate(_parse(name, dict(data), raw, None, name))
