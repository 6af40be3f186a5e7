"""TOML scenario files: parse once into the frozen configuration of :mod:`piezobench.testbench.config`.

A scenario says which command the loop follows, which controllers run it, and how the sensor, the
amplifier, the plant, the loop and the scoring are set up. Every key that carries a physical quantity
names its unit in a suffix (``_um``, ``_s``, ``_hz``, ``_V``, ``_V_per_s``, ``_um_per_V``, ``_pct``). The
schema, with defaults and ranges, is documented in ``scenarios/README.md``; the keys a section accepts
are the fields of its config class, and each field's documented range is checked here.

Everything is checked before anything runs: :func:`load_scenario` parses the file (unknown keys, types,
missing keys, units, ranges) and then calls :func:`validate` (cross-checks, the plant's reach). Every
problem raises :class:`~piezobench.errors.ScenarioError`, whose message is one line::

    <file>: <key.path>: found <what>, expected <what>

This module imports no design code.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from piezobench import defaults as D
from piezobench.errors import ScenarioError
from piezobench.files import read_user_file
from piezobench.testbench import kinds
from piezobench.testbench.criteria import LOOP_CRITERIA, Criteria
from piezobench.testbench.tomlschema import (
    NAME_EXPECTED, Table, describe, field_of, is_name, read_toml, section, variant_keys_check,
)
from piezobench.testbench.config import (
    COMMAND_TYPES, MAX_RUN_SAMPLES, MAX_STEP_SAMPLES, AmplifierConfig,
    Command, ControllerSpec, DesignConfig, LoopConfig, OutputConfig, PlantConfig, Scenario, ScoringConfig,
    SensorConfig, UncertaintyConfig, toml_keys,
)


__all__ = [
    "COMMAND_TYPES", "DEFAULT_REACH_UM", "Command", "Scenario",
    "ScenarioError", "load_scenario", "load_scenarios", "plant_limits", "scenario_from_mapping", "validate",
]

#: Reach of the default plant, um: Table 2 of Chao et al. (2011), tip displacement at 60 V on the
#: ascending branch. A command whose maximum exceeds the reach is rejected by :func:`validate`.
DEFAULT_REACH_UM = 855.76
#: Smallest step or periodic amplitude scored, um (below the sensor's resolution a step has no shape).
MIN_AMPLITUDE_UM = 1e-3
_TOP_SECTIONS = {"sensor": SensorConfig, "amplifier": AmplifierConfig, "scoring": ScoringConfig,
                 "loop": LoopConfig, "output": OutputConfig, "uncertainty": UncertaintyConfig}
_TOP_KEYS = ("name", "description", "controllers", "loop_rate_hz", "duration_s", "command", "plant",
             "controller", "controller_options", "criteria") + tuple(_TOP_SECTIONS)


def _read_csv_command(file: str, table: Table, base: Path) -> tuple[Path, str, tuple, tuple]:
    name = table.read(field_of(Command, "file"), required=True)
    path = (base / name).resolve()
    try:
        raw = read_user_file(path)
    except OSError as exc:
        raise table.error("file", f"{json.dumps(name)} which cannot be read ({exc.strerror})",
                          "a CSV file relative to the scenario file") from exc
    try:
        lines = [line for line in raw.decode("utf-8-sig").splitlines() if line.strip()]
    except UnicodeDecodeError as exc:
        raise table.error("file", f"{json.dumps(name)} which is not UTF-8 text", "a CSV text file") from exc
    header = [cell.strip() for cell in lines[0].split(",")] if lines else []
    if header != ["time_s", "position_um"]:
        raise table.error("file", f"columns {header}", "columns ['time_s', 'position_um']")
    try:
        values = np.array([[float(cell) for cell in line.split(",")] for line in lines[1:]], dtype=float)
    except ValueError as exc:
        raise table.error("file", f"{json.dumps(name)} with a cell that is not a number ({exc})",
                          "rows of two numbers") from exc
    if values.ndim != 2 or values.shape[0] < 2 or values.shape[1] != 2 or not np.all(np.isfinite(values)):
        raise table.error("file", f"{len(lines) - 1} rows", "at least 2 rows of two finite numbers")
    t, r = values[:, 0], values[:, 1]
    if np.any(np.diff(t) <= 0.0) or t[0] < 0.0:
        raise table.error("file", "time_s not strictly increasing from >= 0", "strictly increasing time_s >= 0 s")
    if t[-1] > 3600.0 or np.max(np.abs(r)) > 1e4:
        raise table.error("file", f"samples up to {t[-1]:g} s and {np.max(np.abs(r)):g} um",
                          "times within 3600 s and positions within 1e4 um")
    return path, hashlib.sha256(raw).hexdigest(), tuple(map(float, t)), tuple(map(float, r))


def _parse_command(file: str, data: Any, base: Path) -> Command:
    if not isinstance(data, dict):
        raise ScenarioError(file, "command", describe(data), "a table")
    if "type" not in data:
        raise ScenarioError(file, "command.type", "nothing (missing required key)", "one of " + ", ".join(COMMAND_TYPES))
    kind = Table({"type": data["type"]}, "command", file, ("type",)).read(field_of(Command, "type"))
    variant_keys_check(file, "command", data, Command, kind, "command")
    required = {"step": ("amplitude_um",), "sine": ("amplitude_um", "frequency_hz"),
                "triangle": ("amplitude_um", "frequency_hz"), "staircase": ("levels_um", "dwell_s"),
                "csv": ("file",)}[kind]
    given: dict[str, Any] = {"type": kind}
    if kind == "step" and "start_s" not in data:
        given["start_s"] = D.STEP_START_S
    if kind == "csv":
        path, digest, times, positions = _read_csv_command(file, Table(data, "command", file, toml_keys(Command)),
                                                           base)
        given.update(file=path, file_sha256=digest, samples_time_s=times, samples_position_um=positions)
    return section(Command, data, "command", file, kind, required, **given)


def _parse_controller(file: str, data: Any, index: int) -> ControllerSpec:
    path = f"controller[{index}]"
    if not isinstance(data, dict):
        raise ScenarioError(file, path, describe(data), "a table ([[controller]])")
    probe = Table({k: v for k, v in data.items() if k == "kind"}, path, file, ("kind",))
    kind = probe.read(field_of(ControllerSpec, "kind"), required=True)
    variant_keys_check(file, path, data, ControllerSpec, kind, "controller")
    required = ("name", "num", "den") if kind == "tf" else ("name", "A", "B", "C", "D")
    return section(ControllerSpec, data, path, file, kind, required)


def _moved_options(file: str, data: dict) -> tuple[dict, dict]:
    """The controller options still written under ``[plant.design]`` (deprecated), and the document without them.

    Returns ``(document, {id: {key: value}})``; each moved key is checked against its kind's option (errors
    name ``plant.design.<key>``, as before the move) and announced once on stderr (:func:`_deprecated`).
    """
    design = data.get("plant", {}).get("design") if isinstance(data.get("plant"), dict) else None
    if not isinstance(design, dict):
        return data, {}
    moved: dict[str, dict] = {}
    for kind in kinds.kinds():
        for key in kind.moved_options:
            if key in design:
                new = f"controller_options.{kind.id}.{key}"
                value = Table({key: design[key]}, "plant.design", file, (key,)).read(field_of(kind.options, key))
                _deprecated(file, f"plant.design.{key}", new)
                moved.setdefault(kind.id, {})[key] = value
    if not moved:
        return data, {}
    keys = {key for values in moved.values() for key in values}
    plant = {**data["plant"], "design": {k: v for k, v in design.items() if k not in keys}}
    return {**data, "plant": plant}, moved


@lru_cache(maxsize=256)
def _deprecated(file: str, old: str, new: str) -> None:
    """One line on stderr, once per file and key: an old key that still works."""
    print(f"{file}: {old} is deprecated: write it as {new} (scenarios/README.md)", file=sys.stderr)


def _parse_controller_options(file: str, data: Any, moved: dict) -> tuple[tuple[str, Any], ...]:
    """``[controller_options.<id>]`` of every registered kind with options, with the moved ``[plant.design]`` keys."""
    with_options = tuple(k.id for k in kinds.kinds() if k.options is not None)
    table = Table(data, "controller_options", file, with_options)
    out = []
    for name in with_options:
        kind = kinds.get(name)
        given = moved.get(name, {})
        sub = table.data.get(name, {})
        both = next((key for key in given if isinstance(sub, dict) and key in sub), None)
        if both is not None:
            raise ScenarioError(file, f"controller_options.{name}.{both}", f"key '{both}' here and in plant.design",
                                f"it here only (plant.design.{both} is its deprecated place)")
        out.append((name, section(kind.options, sub, f"controller_options.{name}", file, **given)))
    return tuple(out)


#: ``[plant]`` keys that build the plant from data: a user FMU replaces them.
_BUILD_KEYS = ("modes", "hysteresis", "gain_reading", "frequencies_hz", "damping", "static_gain_um_per_V",
               "bimorph_file", "forc_file")
#: ``[plant]`` keys that only mean something for a user FMU.
_FMU_KEYS = ("input", "output", "output_unit", "parameters")


def _parse_criteria(file: str, data: Any, controllers: Sequence[str]) -> tuple[tuple[str, Any], ...]:
    """``[criteria]``: the keys of :class:`~.criteria.Criteria` apply to every controller of the scenario;
    a ``[criteria.<controller>]`` table overrides them for that controller. Returns ``(controller,
    Criteria)`` pairs, one per controller run."""
    keys = tuple(k for k in toml_keys(Criteria) if k not in LOOP_CRITERIA)
    table = Table(data, "criteria", file, keys + tuple(c for c in controllers if c not in keys))
    shared = {k: v for k, v in table.data.items() if k in keys}
    section(Criteria, shared, "criteria", file)  # the shared keys, blamed where they are written
    out = []
    for name in controllers:
        own = table.data.get(name, {})
        for key in LOOP_CRITERIA:
            if isinstance(own, dict) and key in own:
                raise ScenarioError(file, f"criteria.{name}.{key}", f"key '{key}', a sweep file's criterion",
                                    "one of a run's criteria (the loop's sensitivity peak and delay margin are judged "
                                    "per sample by a sweep, and reported by piezobench design --robust)")
        section(Criteria, own, f"criteria.{name}", file)
        out.append((name, section(Criteria, {**shared, **own}, f"criteria.{name}", file)))
    return tuple(out)


def _user_file(table: Table, key: str, base: Path) -> tuple[Path, bytes]:
    """A path key resolved against the scenario's folder, and the file's bytes (ScenarioError if unreadable)."""
    name = table.data[key]
    path = (base / name).resolve()
    try:
        return path, read_user_file(path, max_bytes=1 << 30)
    except OSError as exc:
        raise table.error(key, f"{json.dumps(name)} which cannot be read ({exc.strerror})",
                          "a readable file, relative to the scenario file") from exc


def _parse_plant(file: str, data: Any, base: Path) -> PlantConfig:
    """``[plant]`` and ``[plant.design]``: paths resolved, data files read and checked, a user FMU checked.

    A bad beam or FORC file raises :class:`~piezobench.errors.DataFileError` naming that file and its key
    or row and column; a user FMU whose interface does not fit raises :class:`ScenarioError` on the key.
    """
    from piezobench.models.tables import load_bimorph, load_forc
    table = Table(data, "plant", file, toml_keys(PlantConfig) + ("design",))
    design_table = Table(table.data.get("design", {}), "plant.design", file, toml_keys(DesignConfig))
    loaders = {"bimorph_file": load_bimorph, "forc_file": load_forc}
    given: dict[str, dict[str, Any]] = {"plant": {}, "design": {}}
    for where, tab in (("plant", table), ("design", design_table)):
        for key in (*loaders, "fmu") if where == "plant" else loaders:
            if key in tab.data:
                tab.read(field_of(PlantConfig, key))  # type check: a string path
                path, raw = _user_file(tab, key, base)
                given[where][key] = path
                if key in loaders:
                    loaders[key](path)  # DataFileError names the file and the key or row/column
                else:
                    given[where]["fmu_sha256"] = hashlib.sha256(raw).hexdigest()
    design = section(DesignConfig, design_table.data, "plant.design", file, **given["design"])
    plant = section(PlantConfig, {k: v for k, v in table.data.items() if k != "design"}, "plant", file,
                     design=design, **given["plant"])
    if plant.fmu is not None:
        clash = [k for k in _BUILD_KEYS if k in table.data]
        if clash:
            raise table.error(clash[0], f"key '{clash[0]}' next to plant.fmu",
                              "no keys that build the plant from data when the user brings the plant FMU")
        from piezobench.testbench.cosim import FmuMismatch, check_fmu
        try:
            check_fmu(plant.fmu, plant.input, plant.output, plant.output_unit, dict(plant.parameters))
        except FmuMismatch as exc:
            raise table.error(exc.key, exc.found, exc.expected) from None
    else:
        stray = [k for k in _FMU_KEYS if k in table.data]
        if stray:
            raise table.error(stray[0], f"key '{stray[0]}' without plant.fmu", "plant.fmu (the key maps the FMU's variables)")
    return plant


def _parse_amplifier(file: str, data: Any, plant: PlantConfig) -> AmplifierConfig:
    """``[amplifier]``, its default range the plant's identified input range (the FORC grid's ends)."""
    limits = input_range_V(plant)
    given = {}
    if isinstance(data, dict) and limits is not None:
        given = {key: value for key, value in zip(("min_V", "max_V"), limits) if key not in data}
    return section(AmplifierConfig, data, "amplifier", file, **given)


def input_range_V(plant: PlantConfig) -> tuple[float, float] | None:
    """The plant's input range, V: the FORC grid's ends, or the range a user FMU declares (None if it declares none)."""
    limits = plant_limits(plant)
    if limits is not None:
        return limits.input_min_V, limits.input_max_V
    from piezobench.testbench.cosim import check_fmu
    interface = check_fmu(plant.fmu, plant.input, plant.output, plant.output_unit, dict(plant.parameters))
    if interface.input_min_V is None or interface.input_max_V is None:
        return None
    return interface.input_min_V, interface.input_max_V


def _default_duration(command: Command, scoring: ScoringConfig) -> float:
    if command.is_periodic:
        return command.start_s + (scoring.settle_periods + scoring.steady_periods) / command.frequency_hz
    if command.type == "staircase":
        return command.start_s + len(command.levels_um) * command.dwell_s
    if command.type == "csv":
        return command.start_s + command.samples_time_s[-1]
    return D.STEP_DURATION_S


def _check_uncertainty(file: str, unc: UncertaintyConfig) -> None:
    """``[uncertainty]``: each range two numbers, low <= high, a frequency range and a gain range holding 0."""
    for key in ("frequency_pct", "damping", "static_gain_pct"):
        pair = getattr(unc, key)
        if len(pair) != 2 or pair[0] > pair[1]:
            raise ScenarioError(file, f"uncertainty.{key}", str(list(pair)), "a range [low, high] with low <= high")
        if key != "damping" and not pair[0] <= 0.0 <= pair[1]:
            raise ScenarioError(file, f"uncertainty.{key}", str(list(pair)), "a range holding 0 (the truth's value)")
    if unc.min_delay_samples > unc.max_delay_samples:
        raise ScenarioError(file, "uncertainty.max_delay_samples", str(unc.max_delay_samples),
                            f"at least min_delay_samples = {unc.min_delay_samples}")


def _parse(file: str, data: dict, raw: bytes, source: Path | None, default_name: str) -> Scenario:
    top = Table(data, "", file, _TOP_KEYS)
    data, moved = _moved_options(file, data)
    base = source.resolve().parent if source is not None else Path.cwd()
    if "command" not in data:
        raise top.error("command", "nothing (missing required key)", "a value for 'command'")
    command = _parse_command(file, data["command"], base)
    plant = _parse_plant(file, data.get("plant", {}), base)
    sections = {key: section(cls, data.get(key, {}), key, file) for key, cls in _TOP_SECTIONS.items()
                if key not in ("amplifier", "uncertainty")}
    sections["amplifier"] = _parse_amplifier(file, data.get("amplifier", {}), plant)
    if "uncertainty" in data:
        sections["uncertainty"] = section(UncertaintyConfig, data["uncertainty"], "uncertainty", file)
        _check_uncertainty(file, sections["uncertainty"])

    entries = data.get("controller", [])
    if not isinstance(entries, list):
        raise ScenarioError(file, "controller", describe(entries), "an array of tables ([[controller]])")
    if len(entries) > 64:
        raise ScenarioError(file, "controller", f"{len(entries)} entries", "at most 64 custom controllers")
    custom = tuple(_parse_controller(file, entry, i) for i, entry in enumerate(entries))

    fields = {f.name: f for f in dataclasses.fields(Scenario)}
    controllers = top.read(fields["controllers"]) if "controllers" in data else \
        kinds.default_ids() + tuple(spec.name for spec in custom)
    options = _parse_controller_options(file, data.get("controller_options", {}), moved)
    if "name" in data:
        name = top.read(fields["name"])
    elif is_name(default_name):
        name = default_name
    else:
        raise top.error("name", f"no name, and the file stem {json.dumps(default_name)} is not one",
                        NAME_EXPECTED + " (set 'name')")
    flags = ()
    if plant.design.preisach_data == "exact":
        flags = ("inverse crime: plant.design.preisach_data = 'exact' gives the canceller the plant's own "
                 "Everett table",)
    explicit = "duration_s" in data
    scoring = sections["scoring"]
    criteria = _parse_criteria(file, data["criteria"], controllers) if "criteria" in data else ()
    return Scenario(name=name, description=top.read(fields["description"]), controllers=controllers,
                    loop_rate_hz=top.read(fields["loop_rate_hz"]),
                    duration_s=top.read(fields["duration_s"]) if explicit else _default_duration(command, scoring),
                    duration_explicit=explicit, command=command, plant=plant, custom_controllers=custom,
                    controller_options=options, criteria=criteria,
                    source=source, scenario_hash=hashlib.sha256(raw).hexdigest(), flags=flags, **sections)


# --------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PlantLimits:
    """What the plant's data allow: the identified input range and the reach within it.

    Attributes
    ----------
    input_min_V, input_max_V : float
        Range the Preisach model was identified on (the FORC grid), V.
    diagonal_V, diagonal_um : tuple of float
        First ascending branch f(V, V) of the FORC data: tip displacement reached at V, um.
    """

    input_min_V: float
    input_max_V: float
    diagonal_V: tuple[float, ...]
    diagonal_um: tuple[float, ...]

    def reach_um(self, max_V: float) -> float:
        """Largest quasi-static tip displacement with the input up to ``max_V``, um.

        The static voltage-to-tip map of the plant is the FORC data whatever the gain reading or
        calibration (the Everett table is identified through the same gain), so the reach is the
        ascending branch at ``max_V``, clamped to the identified range and interpolated as the Everett
        table is (linearly along the diagonal).
        """
        return float(np.interp(max_V, self.diagonal_V, self.diagonal_um))


@lru_cache(maxsize=8)
def plant_limits(plant: PlantConfig) -> PlantLimits | None:
    """The :class:`PlantLimits` of a plant configuration, from its FORC data (``forc_file``, Table 2 by default).

    None for a user FMU (``plant.fmu``): its reach is not known before it is identified, so the amplifier
    range is then checked only against the range the FMU declares for its input, if any
    (:func:`piezobench.testbench.cosim.check_fmu`), and the reach is not checked.
    """
    from piezobench.models.tables import load_forc
    if plant.fmu is not None:
        return None
    forc = load_forc(plant.forc_file)
    diagonal = np.diag(np.nan_to_num(forc.displacement_um))
    return PlantLimits(float(forc.alpha_V[0]), float(forc.alpha_V[-1]), tuple(map(float, forc.alpha_V)),
                       tuple(map(float, diagonal)))


def _strip_leading_zeros(coeffs: Sequence[float]) -> list[float]:
    values = list(coeffs)
    while values and values[0] == 0.0:
        values.pop(0)
    return values


def _check_controller(fail, index: int, spec: ControllerSpec, loop_rate_hz: float) -> None:
    path = f"controller[{index}]"
    if kinds.get(spec.name) is not None:
        fail(f"{path}.name", json.dumps(spec.name), "a name that is not a built-in controller id")
    if spec.kind == "tf":
        num, den = _strip_leading_zeros(spec.num), _strip_leading_zeros(spec.den)
        if not den:
            fail(f"{path}.den", "an all-zero denominator", "a non-zero polynomial")
        if len(num) > len(den):
            fail(f"{path}.num", f"an improper transfer function (deg num {len(num) - 1} > deg den {len(den) - 1})",
                 "deg num <= deg den")
        if len(den) > D.TF_MAX_ORDER + 1:
            fail(f"{path}.den", f"a polynomial of degree {len(den) - 1}", f"degree at most {D.TF_MAX_ORDER}")
        tustin = 2.0 * loop_rate_hz  # s = 2/T maps to z = infinity
        with np.errstate(all="ignore"):
            poles = np.roots(den)
        if not np.all(np.isfinite(poles)) or np.any(np.abs(poles) > D.TF_MAX_POLE_FACTOR * tustin):
            fail(f"{path}.den", f"a pole at |s| = {np.abs(poles).max():g} (a negligible leading coefficient "
                 f"{den[0]:g})", f"poles within {D.TF_MAX_POLE_FACTOR:g} x 2 loop_rate_hz")
        if np.count_nonzero(poles == 0.0) > 1:
            fail(f"{path}.den", f"{np.count_nonzero(poles == 0.0)} poles at s = 0", "at most one integrator")
        if np.any(np.abs(poles - tustin) <= D.TF_TUSTIN_POLE_CLEARANCE * tustin):
            fail(f"{path}.den", f"a pole at s = {tustin:g} (2 / loop period: the Tustin map's singular point)",
                 "no pole at s = 2 loop_rate_hz")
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


def validate(scenario: Scenario, reach_um: float | None = None) -> Scenario:
    """Check a scenario's values against each other and the plant before anything runs.

    Single values were range-checked when parsed (the ranges are documented per key in
    ``scenarios/README.md``); this checks what involves several keys or the plant.

    Parameters
    ----------
    scenario : Scenario
        The scenario (as parsed by :func:`load_scenario`, or built in code).
    reach_um : float, optional
        Largest tip displacement the plant reaches within the amplifier's range, um; default: from the
        plant's FORC data at ``amplifier.max_V`` (:func:`plant_limits`).

    Returns
    -------
    Scenario
        The same scenario, for chaining (a copy for one built in code without ``controllers`` or
        ``controller_options``: with the registry's default set and its ``[[controller]]`` names, and every
        kind's default options).

    Raises
    ------
    ScenarioError
        On the first problem, naming the key.
    """
    file = str(scenario.source) if scenario.source is not None else scenario.name
    options = kinds.complete_options(scenario.controller_options)
    if not scenario.controllers or options != scenario.controller_options:  # built in code without them
        custom = tuple(c.name for c in scenario.custom_controllers)
        scenario = dataclasses.replace(scenario, controllers=scenario.controllers or kinds.default_ids() + custom,
                                       controller_options=options)

    def fail(key: str, found: str, expected: str) -> None:
        raise ScenarioError(file, key, found, expected)

    cmd, nyquist = scenario.command, scenario.loop_rate_hz / 2.0
    sensor, amp, plant, scoring = scenario.sensor, scenario.amplifier, scenario.plant, scenario.scoring
    limits = plant_limits(plant)
    if cmd.type in ("step", "sine", "triangle") and not abs(cmd.amplitude_um) >= MIN_AMPLITUDE_UM:
        fail("command.amplitude_um", f"{cmd.amplitude_um:g} um", f"a size of at least {MIN_AMPLITUDE_UM:g} um")
    if cmd.is_periodic and cmd.amplitude_um < 0.0:
        fail("command.amplitude_um", f"{cmd.amplitude_um:g} um", "a positive peak-to-peak amplitude in um")
    if cmd.frequency_hz is not None and cmd.frequency_hz >= nyquist:
        fail("command.frequency_hz", f"{cmd.frequency_hz:g} Hz", f"below half the loop rate ({nyquist:g} Hz)")
    # the key that set the run's length: duration_s, or without it what the default length is made of
    length_key = "duration_s" if scenario.duration_explicit else {
        "staircase": "command.dwell_s", "csv": "command.file"}.get(
        cmd.type, "command.frequency_hz" if cmd.is_periodic else "duration_s")
    if cmd.type == "staircase" and not cmd.dwell_s >= scenario.loop_period_s:
        fail("command.dwell_s", f"{cmd.dwell_s:g} s", f"at least one loop period ({scenario.loop_period_s:g} s)")
    if scenario.n_samples < 2:
        fail(length_key, f"a run of {scenario.duration_s:g} s",
             f"at least two loop periods ({2 / scenario.loop_rate_hz:g} s)")
    if cmd.start_s >= scenario.duration_s:
        # a default length is start_s plus the staircase's or the file's own length: then that is too short
        fail(length_key if length_key in ("command.dwell_s", "command.file") else "command.start_s",
             f"a command from {cmd.start_s:g} s in a run of {scenario.duration_s:g} s",
             "a command that starts before the end of the run")
    if not scenario.duration_s <= 3600.0:
        fail(length_key, f"a run of {scenario.duration_s:g} s", "a run of at most 3600 s")
    if scenario.n_samples > MAX_RUN_SAMPLES:
        fail(length_key, f"{scenario.n_samples} loop samples ({scenario.duration_s:g} s at "
             f"{scenario.loop_rate_hz:g} Hz)", f"at most {MAX_RUN_SAMPLES} samples per run")
    if cmd.type == "step" and scenario.n_samples > MAX_STEP_SAMPLES:
        fail("duration_s", f"a step record of {scenario.n_samples} loop samples ({scenario.duration_s:g} s at "
             f"{scenario.loop_rate_hz:g} Hz)", f"at most {MAX_STEP_SAMPLES} samples "
             f"({MAX_STEP_SAMPLES / scenario.loop_rate_hz:g} s at this rate): a step's record is kept whole")

    if amp.max_V <= amp.min_V:
        fail("amplifier.max_V", f"{amp.max_V:g} V", f"more than amplifier.min_V = {amp.min_V:g} V")
    allowed = input_range_V(plant)
    for key, value in (("amplifier.min_V", amp.min_V), ("amplifier.max_V", amp.max_V)):
        if allowed is not None and not allowed[0] <= value <= allowed[1]:
            fail(key, f"{value:g} V", f"a voltage in [{allowed[0]:g}, {allowed[1]:g}] V, the range "
                 + ("the plant's hysteresis was identified on" if limits is not None else "the plant FMU declares"))
    key = {"staircase": "command.levels_um", "csv": "command.file"}.get(cmd.type, "command.amplitude_um")
    reach = (limits.reach_um(amp.max_V) if limits is not None else math.inf) if reach_um is None else float(reach_um)
    # the lowest position: the rest position 0 um, or below it what the ascending branch reaches at the
    # amplifier's min_V (a bipolar actuator's FORC data); unknown for a user FMU: 0 um
    floor = min(0.0, limits.reach_um(amp.min_V)) if limits is not None else 0.0
    if cmd.min_um < floor:
        fail("command.offset_um" if cmd.offset_um < floor else key, f"a command down to {cmd.min_um:g} um",
             f"a command >= {floor:g} um (the plant's reach from rest at amplifier.min_V = {amp.min_V:g} V)")
    if cmd.max_um > reach:
        fail(key, f"a command up to {cmd.max_um:g} um",
             f"at most {reach:g} um (the plant's reach at amplifier.max_V = {amp.max_V:g} V)")
    if sensor.bandwidth_hz is not None and sensor.bandwidth_hz >= nyquist:
        fail("sensor.bandwidth_hz", f"{sensor.bandwidth_hz:g} Hz", f"below half the loop rate ({nyquist:g} Hz)")
    if sensor.resolution_um > max(cmd.range_um, MIN_AMPLITUDE_UM):
        fail("sensor.resolution_um", f"{sensor.resolution_um:g} um",
             f"a resolution finer than the command's range ({cmd.range_um:g} um)")

    grid = plant.design.grid_V
    if grid is not None and (len(grid) < 2 or any(b <= a for a, b in zip(grid, grid[1:]))):
        fail("plant.design.grid_V", str(list(grid)), "at least 2 strictly ascending voltages")
    if plant.fmu is None and plant.design.modes > plant.modes:
        fail("plant.design.modes", str(plant.design.modes), f"at most plant.modes = {plant.modes}")
    for key, values in (("plant.frequencies_hz", plant.frequencies_hz), ("plant.damping", plant.damping)):
        counts = (1, plant.modes) if key == "plant.damping" else (plant.modes,)
        if values is not None and len(values) not in counts:
            fail(key, f"{len(values)} values", f"one per mode (plant.modes = {plant.modes})")
    if plant.frequencies_hz is not None and max(plant.frequencies_hz) >= nyquist:
        fail("plant.frequencies_hz", f"a mode at {max(plant.frequencies_hz):g} Hz",
             f"modes below half the loop rate ({nyquist:g} Hz; a higher one aliases in the sampled loop)")
    if plant.frequencies_hz is not None and list(plant.frequencies_hz) != sorted(plant.frequencies_hz):
        fail("plant.frequencies_hz", str(list(plant.frequencies_hz)), "ascending frequencies (mode 1 first)")
    if cmd.is_periodic:
        needed = cmd.start_s + (scoring.settle_periods + scoring.steady_periods) / cmd.frequency_hz
        end = min(scenario.duration_s, cmd.end_s)
        if end < needed - 1e-9 / cmd.frequency_hz:
            which = "duration_s" if scenario.duration_s <= cmd.end_s else "command.duration_s"
            fail(which, f"a command ending at {end:g} s",
                 f"at least {needed:g} s (start_s + (settle_periods + steady_periods) / frequency_hz)")

    names = [spec.name for spec in scenario.custom_controllers]
    for i, spec in enumerate(scenario.custom_controllers):
        _check_controller(fail, i, spec, scenario.loop_rate_hz)
        if names.count(spec.name) > 1:
            fail(f"controller[{i}].name", json.dumps(spec.name), "a name used by one [[controller]] only")
    known = kinds.ids() + tuple(names)
    for i, name in enumerate(scenario.controllers):
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            hint = f" ('{close[0]}'?)" if close else ""
            fail(f"controllers[{i}]", json.dumps(name)[:80], "a built-in id or a [[controller]] name: "
                 + ", ".join(known) + hint)
        if scenario.controllers.index(name) != i:
            fail(f"controllers[{i}]", json.dumps(name), "each controller listed once")
    return scenario


# --------------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------------


def load_scenario(path: str | Path, reach_um: float | None = None) -> Scenario:
    """Read, parse and validate one scenario file.

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file (a regular file of at most :data:`piezobench.files.MAX_INPUT_BYTES`).
    reach_um : float, optional
        Passed to :func:`validate`.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On an unreadable file, invalid TOML, an unknown key (with the closest valid key), a wrong type,
        a missing key or unit, a value out of its range, or any check of :func:`validate`.
    """
    source = Path(path)
    data, raw = read_toml(source, "TOML scenario file")
    return validate(_parse(str(path), data, raw, source, source.stem), reach_um=reach_um)


def load_scenarios(paths: str | Path | Iterable[str | Path], reach_um: float | None = None) -> list[Scenario]:
    """Load several scenarios; folders expand to their ``*.toml`` files (sorted, not recursive).

    Parameters
    ----------
    paths : path or iterable of paths
        Scenario files and folders.
    reach_um : float, optional
        Passed to :func:`validate`.

    Returns
    -------
    list of Scenario
        In the order given (folder contents sorted by name).

    Raises
    ------
    ScenarioError
        On the first invalid scenario, a folder without scenarios, or two scenarios of one name (their
        results would overwrite each other).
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
    scenarios, seen = [], {}
    for f in files:
        sc = load_scenario(f, reach_um=reach_um)
        if sc.name in seen:
            raise ScenarioError(str(f), "name", f"{json.dumps(sc.name)}, the name of {seen[sc.name]} too",
                                "a name no other scenario of the run has")
        seen[sc.name] = str(f)
        scenarios.append(sc)
    return scenarios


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
