"""The project's errors: one base class, a few kinds.

Everything the user can get wrong (a scenario file, a data file, a design option, an FMU) raises a
subclass of :class:`PiezobenchError` with a one-line message that names the file and the key (or the
option) and what was expected. The command line turns exactly these into exit status 2; any other
exception is a bug and shows its traceback.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PiezobenchError", "ScenarioError", "DataFileError", "DesignError", "SynthesisError", "FmuError",
           "FmuBuildError", "IdentificationRefused", "UsageError"]


def one_line(text: object) -> str:
    """``text`` with every run of whitespace (newlines included) collapsed to one space."""
    return " ".join(str(text).split())


class PiezobenchError(Exception):
    """Base of every error the user can act on (bad input, an impossible design, a broken FMU)."""


class UsageError(PiezobenchError):
    """A command-line option that cannot be honoured."""


class ScenarioError(PiezobenchError):
    """A scenario file that cannot run.

    Parameters
    ----------
    file : str
        The scenario file (as given by the caller).
    key : str
        Dotted key path of the offending value, e.g. ``command.amplitude_um``.
    found : str
        What the file holds.
    expected : str
        What it should hold.

    Notes
    -----
    ``str(error)`` is one line: ``"<file>: <key>: found <found>, expected <expected>"``.
    """

    def __init__(self, file: str, key: str, found: str, expected: str) -> None:
        self.file, self.key = str(file), key
        self.found, self.expected = one_line(found), one_line(expected)
        super().__init__(f"{self.file}: {self.key}: found {self.found}, expected {self.expected}")


class DataFileError(PiezobenchError):
    """A data file (beam geometry TOML, FORC CSV) that cannot be used.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    key : str
        The key, or ``row N`` / ``column NAME`` of a table.
    problem : str
        What is wrong and what was expected.
    """

    def __init__(self, path, key: str, problem: str) -> None:
        self.path, self.key, self.problem = Path(path), key, one_line(problem)
        super().__init__(f"{self.path}: {key}: {self.problem}")


class DesignError(PiezobenchError):
    """A plant or design model that cannot be built from the user's data (e.g. a FORC grid the smooth
    Preisach density cannot be fitted on).

    Parameters
    ----------
    found : str
        What the data hold.
    expected : str
        What the build needs.

    Notes
    -----
    ``str(error)`` is one line: ``"found <found>, expected <expected>"``; the runner reports it against the
    scenario file (:class:`ScenarioError`).
    """

    def __init__(self, found: str, expected: str) -> None:
        self.found, self.expected = one_line(found), one_line(expected)
        super().__init__(f"found {self.found}, expected {self.expected}")


class SynthesisError(PiezobenchError):
    """A controller design that cannot be made (weights, synthesis conditions, an unstable result).

    Parameters
    ----------
    message : str
        What failed and what would work.
    key : str, optional
        The design option that caused it (a ``[plant.design]`` key such as ``order``), when one did.
    """

    def __init__(self, message: str, key: str | None = None) -> None:
        self.key = key
        super().__init__(message)


class FmuError(PiezobenchError):
    """An FMU that cannot be loaded or stepped (the FMU's own log message is included)."""


class FmuBuildError(FmuError):
    """An FMU that cannot be built (bad plant data, no C compiler, a compile error)."""


class IdentificationRefused(PiezobenchError):
    """An identification whose modal fit is too far from the measured frequency response to be a model of
    the plant (``testbench.experiments.fit_verdict``). The caller names the option or key of the limit.

    Parameters
    ----------
    fit_error_pct, limit_pct : float
        The fit's error and the limit it exceeds, % of the measured response.
    frequencies_hz : sequence of float
        The modes fitted, Hz.
    top_line_hz : float
        The highest line of the measured response, Hz.
    """

    def __init__(self, fit_error_pct: float, limit_pct: float, frequencies_hz, top_line_hz: float) -> None:
        self.fit_error_pct, self.limit_pct = float(fit_error_pct), float(limit_pct)
        self.frequencies_hz = [float(f) for f in frequencies_hz]
        self.top_line_hz = float(top_line_hz)
        modes = ", ".join(f"{f:.4g}" for f in self.frequencies_hz)
        #: The fit error and what it was measured on, without the limit.
        self.what = (f"fit error {self.fit_error_pct:.3g} % of the measured frequency response (modes {modes} Hz "
                     f"fitted, lines up to {self.top_line_hz:.6g} Hz)")
        super().__init__(f"{self.what} is above the limit {self.limit_pct:g} %")
