"""Reading TOML files against a schema of frozen dataclasses (scenario files, sweep files).

A config class's fields are the TOML keys of its section; each field's metadata (``testbench.config._f``)
gives its TOML kind, unit, documented range and choices. :func:`section` reads a section generically and
checks every value; :class:`Table` gives typed access with the key path for messages. Every problem raises
:class:`~piezobench.errors.ScenarioError`: ``<file>: <key.path>: found <what>, expected <what>``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import difflib
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from piezobench.errors import ScenarioError
from piezobench.files import read_user_file
from piezobench.testbench.config import NAME_PATTERN, toml_key, toml_keys

__all__ = ["Bounded", "MAX_DESCRIPTION_CHARS", "NAME_EXPECTED", "NAME_RE", "Table", "describe", "field_of", "in_range", "is_name",
           "read_toml", "section", "variant_keys_check"]

#: Longest description, characters.
MAX_DESCRIPTION_CHARS = 2000

# Unit suffixes of keys, longest first (used to explain a key written without or with another unit).
_UNIT_SUFFIXES = ("_um_per_V", "_V_per_s", "_pct", "_um", "_hz", "_s", "_V")
NAME_RE = re.compile(NAME_PATTERN)
NAME_EXPECTED = ("a name of letters, digits, '_', '-' and '.', starting with a letter or digit, "
                  "at most 64 characters, without '..' or '__' (a run's file is runs/<scenario>__<controller>.csv)")


def is_name(value: Any) -> bool:
    """Whether ``value`` is a scenario or controller name (:data:`NAME_EXPECTED`). Without ``__`` the run
    labels ``<scenario>__<controller>`` are unique: ``a__b`` with ``c`` and ``a`` with ``b__c`` cannot both be."""
    return isinstance(value, str) and NAME_RE.fullmatch(value) is not None and ".." not in value and "__" not in value


def describe(value: Any) -> str:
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


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def in_range(value: float, meta: Mapping[str, Any]) -> bool:
    """Whether ``value`` lies in the range of a field's metadata (``low``, ``high``, ``open_low``)."""
    low, high = meta["low"], meta["high"]
    return (value > low if meta["open_low"] else value >= low) and value <= high


def range_text(meta: Mapping[str, Any]) -> str:
    """``a value in [low, high] unit`` (``(low`` if open_low) of a config field's metadata."""
    low, high, unit = meta["low"], meta["high"], meta["unit"]
    text = f"{'(' if meta['open_low'] else '['}{low:g}, {high:g}]"
    return f"a value in {text}{' ' + unit if unit else ''}"


class Table:
    """Typed access to one TOML table, with the key path for error messages."""

    def __init__(self, data: Any, path: str, file: str, allowed: Sequence[str]) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(file, path, describe(data), "a table")
        self.data, self.path, self.file = data, path, file
        for key in data:
            if key not in allowed:
                raise _unknown_key_error(file, path, key, allowed)

    def where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, found: str, expected: str) -> ScenarioError:
        return ScenarioError(self.file, self.where(key), found, expected)

    def _number(self, where: str, value: Any, meta: Mapping[str, Any], integer: bool = False) -> float | int:
        if integer and (isinstance(value, bool) or not isinstance(value, int)):
            raise ScenarioError(self.file, where, describe(value), "an integer")
        if not integer and not _is_number(value):
            raise ScenarioError(self.file, where, describe(value), "a finite number" if "[" in where else "a number")
        if not integer and not math.isfinite(value):
            raise ScenarioError(self.file, where, describe(value), "a finite number")
        if meta.get("low") is not None and not in_range(value, meta):
            unit = f" {meta['unit']}" if meta["unit"] else ""
            raise ScenarioError(self.file, where, f"{value:g}{unit}", range_text(meta))
        return int(value) if integer else float(value)

    def _numbers(self, key: str, value: Any, meta: Mapping[str, Any]) -> tuple[float, ...]:
        if not isinstance(value, list) or not value:
            raise self.error(key, describe(value), "a non-empty array of numbers")
        if len(value) > 10_000:
            raise self.error(key, f"an array of {len(value)} values", "at most 10000 values")
        return tuple(self._number(f"{self.where(key)}[{i}]", v, meta) for i, v in enumerate(value))

    def _matrix(self, key: str, value: Any, meta: Mapping[str, Any]) -> tuple[tuple[float, ...], ...]:
        if not isinstance(value, list) or not value or not all(isinstance(row, list) for row in value):
            raise self.error(key, describe(value), "a non-empty array of rows, e.g. [[1.0, 0.0], [0.0, 1.0]]")
        if len(value) > 64 or any(len(row) > 64 for row in value):
            raise self.error(key, "a matrix larger than 64 x 64", "at most 64 states")
        return tuple(tuple(self._number(f"{self.where(key)}[{i}][{j}]", v, meta) for j, v in enumerate(row))
                     for i, row in enumerate(value))

    def _parameters(self, key: str, value: Any) -> tuple[tuple[str, float | bool], ...]:
        if not isinstance(value, dict):
            raise self.error(key, describe(value), "a table of FMU parameter start values, e.g. { zeta = 0.02 }")
        out = []
        for name, v in value.items():
            if not (isinstance(v, bool) or (_is_number(v) and math.isfinite(v))):
                raise ScenarioError(self.file, f"{self.where(key)}.{name}", describe(v), "a finite number or a boolean")
            out.append((name, v if isinstance(v, (bool, int)) else float(v)))
        return tuple(out)

    def _name(self, key: str, value: Any) -> str:
        if not is_name(value):
            raise self.error(key, describe(value), NAME_EXPECTED)
        return value

    def read(self, field: dataclasses.Field, required: bool = False) -> Any:
        """The value of a config field from this table (its default when absent), type- and range-checked."""
        key, meta = toml_key(field), field.metadata
        if key not in self.data:
            if required:
                raise self.error(key, "nothing (missing required key)", f"a value for '{key}'")
            return field.default
        value, kind = self.data[key], meta["kind"]
        if kind in ("number", "integer"):
            return self._number(self.where(key), value, meta, integer=kind == "integer")
        if kind == "numbers":
            return self._numbers(key, value, meta)
        if kind == "numbers_or_number":
            return (self._number(self.where(key), value, meta),) if _is_number(value) else self._numbers(key, value, meta)
        if kind == "matrix":
            return self._matrix(key, value, meta)
        if kind == "boolean":
            if not isinstance(value, bool):
                raise self.error(key, describe(value), "a boolean (true or false)")
            return value
        if kind == "name":
            return self._name(key, value)
        if kind == "parameters":
            return self._parameters(key, value)
        if kind == "names":
            if not isinstance(value, list) or not value or not all(isinstance(x, str) for x in value):
                raise self.error(key, describe(value), "a non-empty array of controller ids (strings)")
            return tuple(value)
        if not isinstance(value, str):  # string, text, path
            raise self.error(key, describe(value), "a string")
        if kind == "text" and len(value) > MAX_DESCRIPTION_CHARS:
            raise self.error(key, f"a text of {len(value)} characters", f"at most {MAX_DESCRIPTION_CHARS}")
        if kind == "path" and (not value or "\0" in value or len(value) > 4096):
            raise self.error(key, describe(value), "a file path relative to the scenario file")
        choices = meta["choices"]
        if choices and value not in choices:
            close = difflib.get_close_matches(value, choices, n=1, cutoff=0.6)
            hint = f" ('{close[0]}'?)" if close else ""
            raise self.error(key, describe(value), "one of " + ", ".join(choices) + hint)
        return value


def section(cls: type, data: Any, path: str, source_file: str, variant: str | None = None,
             required: Sequence[str] = (), **given: Any) -> Any:
    """A config section from its TOML table: keys = the class's fields (of ``variant``), each read and checked."""
    table = Table(data, path, source_file, toml_keys(cls, variant))
    values = dict(given)
    for f in dataclasses.fields(cls):
        if toml_key(f) in table.data and f.name not in values and "kind" in f.metadata:
            values[f.name] = table.read(f)
        elif f.name in required and f.name not in values:
            table.read(f, required=True)
    return cls(**values)


def variant_keys_check(file: str, path: str, data: dict, cls: type, variant: str, what: str) -> None:
    """A key of another variant (e.g. ``frequency_hz`` in a step) gets its own message."""
    allowed = toml_keys(cls, variant)
    for key in data:
        if key not in allowed and key in toml_keys(cls):
            raise ScenarioError(file, f"{path}.{key}", f"key '{key}', which a {variant} {what} does not use",
                                "one of " + ", ".join(allowed))


def field_of(cls: type, name: str) -> dataclasses.Field:
    return next(f for f in dataclasses.fields(cls) if f.name == name)


def read_toml(path: str | Path, what: str) -> tuple[dict, bytes]:
    """The TOML document of a user's file and its bytes (``what``: e.g. "TOML scenario file", for messages)."""
    file = str(path)
    try:
        raw = read_user_file(Path(path))
    except OSError as exc:
        raise ScenarioError(file, "(file)", f"a file that cannot be read ({exc.strerror})", f"a readable {what}") from exc
    try:
        return tomllib.loads(raw.decode("utf-8")), raw
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(file, "(toml)", f"invalid TOML ({exc})", "a valid TOML 1.0 document") from exc
    except RecursionError as exc:
        raise ScenarioError(file, "(toml)", "invalid TOML (arrays or tables nested too deeply)",
                            "a valid TOML 1.0 document") from exc


class Bounded:
    """The argparse type of a numeric command-line option: an integer or a finite number in a documented range,
    tested as the scenario keys are (:func:`in_range`).

    Parameters
    ----------
    integer : bool
        An integer (else a finite float).
    low, high : float
        The range ``[low, high]`` (``(low, high]`` if ``open_low``).
    unit : str, optional
        The unit the range is in, for the message.
    open_low : bool, optional
        Whether ``low`` itself is refused.

    Notes
    -----
    A value outside is refused by argparse: ``argument --modes: found 0, expected a value in [1, 32]``
    (exit 2). Every numeric option of every subcommand has one (tests/test_cli.py checks).
    """

    def __init__(self, integer: bool, low: float, high: float, unit: str = "", open_low: bool = False):
        self.integer, self.meta = integer, {"low": low, "high": high, "unit": unit, "open_low": open_low}

    @classmethod
    def of(cls, section: type, name: str) -> "Bounded":
        """The range of config field ``name`` of ``section`` (the one its scenario key has)."""
        meta = next(f.metadata for f in dataclasses.fields(section) if f.name == name)
        return cls(meta["kind"] == "integer", meta["low"], meta["high"], meta["unit"], meta["open_low"])

    def __call__(self, text: str):
        try:
            value = int(text) if self.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"found {text!r}, expected {'an integer' if self.integer else 'a number'}"
                                             ) from None
        if not (math.isfinite(value) and in_range(value, self.meta)):
            raise argparse.ArgumentTypeError(f"found {text}, expected {range_text(self.meta)}")
        return value
