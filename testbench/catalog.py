"""The shipped scenarios and sweeps (the package data of ``piezobench.scenarios``), by name.

A *suite* is a folder of the package data that holds scenario files: ``paper``, ``realistic`` and ``extra``;
the folder ``sweeps`` holds the sweep files. A shipped file's name is its stem (``step_100um``,
``robustness_step``); ``paper/step_100um``, ``step_100um.toml`` and ``paper/step_100um.toml`` name it too.

How an argument (``piezobench run ARG``, ``--scenario ARG``, ``export-ssp ARG``, ``sweep ARG``,
``piezobench.run(ARG)``) is resolved:

1. an empty or blank argument is refused;
2. an existing path wins (a file, a folder, or a link even if broken: the loader then says what is
   wrong with it), as given, relative to the current folder;
3. else a shipped name: a suite name gives its folder (only where a folder is accepted), a scenario or
   sweep name its file;
4. else the argument is refused in one line that names the closest shipped names and
   ``piezobench scenarios`` (which lists them all).

A sweep file names its base scenario by a path relative to itself (``scenario = "../paper/step_100um.toml"``),
which holds inside the installed package as in the repository.
"""

from __future__ import annotations

import difflib
import functools
import json
import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from piezobench.errors import UsageError, one_line

__all__ = ["SWEEPS_FOLDER", "Catalog", "Entry", "shipped"]

#: The folder of the package data that holds the sweep files (every other folder with scenario files is a suite).
SWEEPS_FOLDER = "sweeps"
_SUFFIX = ".toml"
#: How many close names an unknown name's message suggests.
_SUGGESTIONS = 3


@dataclass(frozen=True)
class Entry:
    """One shipped scenario or sweep file.

    Attributes
    ----------
    suite : str
        Its folder (``paper``, ``realistic``, ``extra``; ``sweeps`` for a sweep file).
    name : str
        Its file stem: the name to give ``piezobench run`` (or ``piezobench sweep``).
    path : pathlib.Path
        The file.
    description : str
        The file's ``description`` key on one line (empty if it has none).
    """

    suite: str
    name: str
    path: Path
    description: str

    def to_dict(self) -> dict:
        """The entry as JSON-serialisable values (``piezobench scenarios --json``)."""
        return {"suite": self.suite, "name": self.name, "path": str(self.path), "description": self.description}


class Catalog:
    """The scenario suites and sweep files under one folder (:func:`shipped`: the package's).

    Parameters
    ----------
    root : str or pathlib.Path
        The folder whose sub-folders are the suites and :data:`SWEEPS_FOLDER`.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def suites(self) -> tuple[str, ...]:
        """The suite names: the sub-folders (but :data:`SWEEPS_FOLDER`) holding ``*.toml`` files, sorted."""
        return tuple(sorted(p.name for p in self.root.iterdir()
                            if p.is_dir() and p.name != SWEEPS_FOLDER and any(p.glob("*" + _SUFFIX))))

    def scenarios(self) -> list[Entry]:
        """Every shipped scenario, suite by suite, by name (a suite's ``*.toml`` files, not recursive)."""
        return [entry for suite in self.suites() for entry in self._entries(suite)]

    def sweeps(self) -> list[Entry]:
        """Every shipped sweep file, by name."""
        return self._entries(SWEEPS_FOLDER) if (self.root / SWEEPS_FOLDER).is_dir() else []

    def scenario_target(self, text: str | os.PathLike, where: str) -> Path:
        """A scenario file or folder: an existing path as given, a suite's folder or a scenario's file.

        Parameters
        ----------
        text : str or path-like
            The argument.
        where : str
            The argument's name for messages, e.g. ``"piezobench run: SCENARIO_OR_FOLDER"``.

        Returns
        -------
        pathlib.Path

        Raises
        ------
        UsageError
            On an empty argument, or one that is neither an existing path nor a shipped name.
        """
        text = os.fspath(text)
        path = self._existing(text, where, "scenario file or folder")
        if path is not None:
            return path
        if _strip(text) in self.suites():
            return self.root / _strip(text)
        return self._file(text, where, "scenario")

    def scenario_file(self, text: str | os.PathLike, where: str) -> Path:
        """One scenario file (``--scenario``, ``export-ssp``): an existing path or a shipped scenario's name.

        Parameters and errors as :meth:`scenario_target`; a suite's name is refused (it is several scenarios).
        """
        text = os.fspath(text)
        path = self._existing(text, where, "scenario file")
        if path is not None:
            return path
        if _strip(text) in self.suites():
            names = [e.name for e in self._entries(_strip(text))]
            raise UsageError(f"{where}: found {json.dumps(text)}, the shipped suite of {len(names)} scenarios "
                             f"({', '.join(names)}), expected one scenario (e.g. {_strip(text)}/{names[0]})")
        return self._file(text, where, "scenario")

    def sweep_file(self, text: str | os.PathLike, where: str) -> Path:
        """A sweep file (``piezobench sweep``): an existing path or a shipped sweep's name.

        Parameters and errors as :meth:`scenario_target`.
        """
        text = os.fspath(text)
        path = self._existing(text, where, "sweep file")
        if path is not None:
            return path
        return self._file(text, where, "sweep")

    def _entries(self, suite: str) -> list[Entry]:
        return [Entry(suite, f.stem, f, _description(f)) for f in sorted((self.root / suite).glob("*" + _SUFFIX))]

    @staticmethod
    def _existing(text: str, where: str, what: str) -> Path | None:
        """``text`` as a path if something is there (None if not); an empty or blank ``text`` is refused."""
        if not text.strip():
            raise UsageError(f"{where}: found an empty argument ({json.dumps(text)}), expected a {what} or a shipped name "
                             "(piezobench scenarios lists them)")
        return Path(text) if os.path.lexists(text) else None

    def _file(self, text: str, where: str, kind: str) -> Path:
        """The file of the shipped ``kind`` (``"scenario"`` or ``"sweep"``) that ``text`` names; else a one-line
        error with the closest names (and the other command, when ``text`` names a shipped file of the other kind)."""
        entries, others = (self.scenarios(), self.sweeps()) if kind == "scenario" else (self.sweeps(), self.scenarios())
        matches = _matching(text, entries)
        if len(matches) == 1:
            return matches[0].path
        if matches:
            raise UsageError(f"{where}: found {json.dumps(text)}, the name of {len(matches)} shipped {kind}s ("
                             f"{', '.join(e.suite + '/' + e.name for e in matches)}), expected one of these")
        names = ([e.suite + "/" + e.name for e in entries] if "/" in text else
                 [e.name for e in entries] + (list(self.suites()) if kind == "scenario" else []))
        close = difflib.get_close_matches(_strip(text), names, n=_SUGGESTIONS)
        hint = f"closest: {', '.join(close)}; " if close else ""
        other = ""
        if _matching(text, others) or (kind == "sweep" and _strip(text) in self.suites()):
            other = (f"; {json.dumps(text)} names shipped scenarios, for piezobench run" if kind == "sweep" else
                     f"; {json.dumps(text)} is a shipped sweep, for piezobench sweep")
        raise UsageError(f"{where}: found {json.dumps(text)}, which is neither a file or folder nor a shipped {kind} "
                         f"name, expected a path or a shipped name ({hint}piezobench scenarios lists them){other}")


def _strip(text: str) -> str:
    """``text`` without a trailing ``.toml`` or slash (``step_100um.toml`` names ``step_100um``, ``realistic/``
    the suite ``realistic``, as a shell completes a folder's name)."""
    text = text.rstrip("/")
    return text[:-len(_SUFFIX)] if text.endswith(_SUFFIX) else text


def _matching(text: str, entries: list[Entry]) -> list[Entry]:
    """The entries ``text`` names: ``NAME`` or ``SUITE/NAME``, either with ``.toml``."""
    name = _strip(text)
    return [e for e in entries if name in (e.name, f"{e.suite}/{e.name}")]


def _description(path: Path) -> str:
    """The ``description`` key of a shipped TOML file, on one line (empty if none)."""
    value = tomllib.loads(path.read_text(encoding="utf-8")).get("description", "")
    return one_line(value) if isinstance(value, str) else ""


@functools.cache
def shipped() -> Catalog:
    """The catalogue of the installed package's scenarios and sweeps."""
    return Catalog(Path(str(resources.files("piezobench.scenarios"))))
