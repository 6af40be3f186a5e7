"""Loaders for the paper's data tables (Chao et al. 2011, Tables 1 and 2).

Two files live in ``models/data``:

``apc856_bimorph.toml``
    Table 1, the APC-856 bender bimorph: a brass core with one piezo layer bonded on each face.
    SI units throughout; every key carries its unit in its name (``thickness_m``, ``youngs_modulus_Pa``),
    so a key written in another unit (``thickness_mm``) is rejected with a message naming the expected key.
``forc_table2.csv``
    Table 2, first-order-reversal (FORC) data: tip displacement in micrometres after the voltage rose from
    0 V to ``alpha_V`` and then descended to ``beta_V`` (``beta_V <= alpha_V``).

Every problem found in a file raises :class:`DataFileError`, whose message names the file, the offending
key (or row and column) and what was expected.
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from piezobench.errors import DataFileError
from piezobench.files import read_user_file

DATA_DIR = Path(__file__).parent / "data"
BIMORPH_FILE = DATA_DIR / "apc856_bimorph.toml"
FORC_FILE = DATA_DIR / "forc_table2.csv"




def _read(path: Path) -> bytes:
    try:
        return read_user_file(path)
    except OSError as exc:
        raise DataFileError(path, "(file)", f"cannot be read ({exc.strerror})") from exc


# --------------------------------------------------------------------------------------------------
# Table 1: the bimorph
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BimorphSpec:
    """Geometry and material data of the bimorph (Table 1), SI units.

    Attributes
    ----------
    length_m, width_m : float
        Beam length L and width b (m).
    core_youngs_modulus_Pa, core_density_kg_per_m3, core_thickness_m : float
        Brass core: modulus (N/m^2), density (kg/m^3), thickness 2h (m).
    piezo_youngs_modulus_Pa, piezo_density_kg_per_m3, piezo_thickness_m : float
        Each of the two piezo layers: modulus (N/m^2; see :mod:`models.bimorph` for how it is read),
        density (kg/m^3), thickness h_p (m).
    h31_N_per_C : float
        Piezoelectric constant h31 (N/C).
    beta33_V_m_per_C : float
        Impermittivity beta33 (V m/C).
    x1_m, x2_m : float
        The piezo patches cover ``x1_m <= x <= x2_m`` (m), ``0 <= x1_m < x2_m <= length_m``.
    piezo_layers : int
        2: a bimorph (one layer on each face, parallel drive; Table 1); 1: a unimorph (one layer on the
        upper face, the core as the passive layer). ``[piezo] layers`` in the file, default 2.
    """

    length_m: float
    width_m: float
    core_youngs_modulus_Pa: float
    core_density_kg_per_m3: float
    core_thickness_m: float
    piezo_youngs_modulus_Pa: float
    piezo_density_kg_per_m3: float
    piezo_thickness_m: float
    h31_N_per_C: float
    beta33_V_m_per_C: float
    x1_m: float
    x2_m: float
    piezo_layers: int = 2


# section -> {key in the file: (BimorphSpec field, quantity name without unit, must be > 0)}
_BIMORPH_SCHEMA: dict[str, dict[str, tuple[str, str, bool]]] = {
    "beam": {
        "length_m": ("length_m", "length", True),
        "width_m": ("width_m", "width", True),
    },
    "core": {
        "youngs_modulus_Pa": ("core_youngs_modulus_Pa", "youngs_modulus", True),
        "density_kg_per_m3": ("core_density_kg_per_m3", "density", True),
        "thickness_m": ("core_thickness_m", "thickness", True),
    },
    "piezo": {
        "youngs_modulus_Pa": ("piezo_youngs_modulus_Pa", "youngs_modulus", True),
        "density_kg_per_m3": ("piezo_density_kg_per_m3", "density", True),
        "thickness_m": ("piezo_thickness_m", "thickness", True),
        "h31_N_per_C": ("h31_N_per_C", "h31", False),
        "beta33_V_m_per_C": ("beta33_V_m_per_C", "beta33", True),
        "x1_m": ("x1_m", "x1", False),
        "x2_m": ("x2_m", "x2", False),
    },
}


def _unknown_key_problem(key: str, expected: dict[str, tuple[str, str, bool]]) -> str:
    """Explain an unknown key, recognising a known quantity written with another unit."""
    for expected_key, (_, quantity, _) in expected.items():
        if key == quantity:
            return f"unit missing from the key name: expected key '{expected_key}'"
        if key.startswith(quantity + "_"):
            return f"wrong unit: expected key '{expected_key}' (SI units, the unit is part of the key name)"
    return f"unknown key; expected one of {sorted(expected)}"


#: optional keys: section -> {key: (BimorphSpec field, allowed values)}
_BIMORPH_OPTIONAL: dict[str, dict[str, tuple[str, tuple[int, ...]]]] = {"piezo": {"layers": ("piezo_layers", (1, 2))}}


def load_bimorph(path: str | Path | None = None) -> BimorphSpec:
    """The :class:`BimorphSpec` of a bimorph data file (TOML; default ``models/data/apc856_bimorph.toml``,
    Table 1), read and validated.

    Raises
    ------
    DataFileError
        On a TOML syntax error, a missing or unknown section or key, a key with the wrong unit, a
        non-numeric value, ``[piezo] layers`` other than 1 or 2, a non-positive length/width/thickness/modulus/density/beta33, or a patch not
        satisfying ``0 <= x1_m < x2_m <= length_m``.
    """
    path = BIMORPH_FILE if path is None else Path(path)
    try:
        document = tomllib.loads(_read(path).decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise DataFileError(path, "(file)", f"not valid TOML: {exc}") from exc

    for section in document:
        if section not in _BIMORPH_SCHEMA:
            raise DataFileError(path, f"[{section}]", f"unknown section; expected {sorted(_BIMORPH_SCHEMA)}")

    values: dict[str, float | int] = {}
    for section, expected in _BIMORPH_SCHEMA.items():
        if section not in document:
            raise DataFileError(path, f"[{section}]", "missing section")
        table = document[section]
        if not isinstance(table, dict):
            raise DataFileError(path, f"[{section}]", "expected a table (section)")
        optional = _BIMORPH_OPTIONAL.get(section, {})
        for key in table:
            if key in optional:
                field, allowed = optional[key]
                value = table[key]
                if isinstance(value, bool) or value not in allowed:
                    raise DataFileError(path, f"[{section}] {key}", f"expected one of {list(allowed)}, got {value!r}")
                values[field] = int(value)
            elif key not in expected:
                raise DataFileError(path, f"[{section}] {key}", _unknown_key_problem(key, expected))
        for key, (field, _, positive) in expected.items():
            where = f"[{section}] {key}"
            if key not in table:
                raise DataFileError(path, where, "missing key")
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise DataFileError(path, where, f"expected a finite number, got {value!r}")
            if positive and value <= 0:
                raise DataFileError(path, where, f"expected a positive number, got {value!r}")
            values[field] = float(value)

    spec = BimorphSpec(**values)
    if not 0.0 <= spec.x1_m < spec.x2_m <= spec.length_m:
        key = "[piezo] x1_m" if not 0.0 <= spec.x1_m < spec.length_m else "[piezo] x2_m"
        raise DataFileError(
            path, key,
            f"patch [{spec.x1_m}, {spec.x2_m}] m must satisfy 0 <= x1_m < x2_m <= length_m = {spec.length_m}",
        )
    return spec


# --------------------------------------------------------------------------------------------------
# Table 2: first-order-reversal data
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ForcData:
    """First-order-reversal data (Table 2).

    Attributes
    ----------
    alpha_V : ndarray, shape (n,)
        Reversal voltages (V), strictly ascending.
    beta_V : ndarray, shape (n,)
        Voltages descended to (V); the same grid as ``alpha_V``.
    displacement_um : ndarray, shape (n, n)
        ``displacement_um[i, j]`` is the tip displacement (um) at ``beta_V[j]`` after reversing at
        ``alpha_V[i]``; NaN where ``beta_V[j] > alpha_V[i]``.
    """

    alpha_V: np.ndarray
    beta_V: np.ndarray
    displacement_um: np.ndarray

    def points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The defined points (``beta <= alpha``), row by row.

        Returns
        -------
        alpha, beta : ndarray, shape (m,)
            Voltages (V); m = n (n + 1) / 2 (28 for Table 2).
        y_um : ndarray, shape (m,)
            Tip displacement (um).
        """
        rows, cols = np.nonzero(~np.isnan(self.displacement_um))
        return self.alpha_V[rows], self.beta_V[cols], self.displacement_um[rows, cols]


_BETA_PREFIX = "beta_V="


def _parse_number(text: str) -> float:
    """Parse a finite float, raising ValueError otherwise."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def load_forc(path: str | Path | None = None) -> ForcData:
    """Read and validate the FORC table (Table 2).

    The file is CSV; lines starting with ``#`` and blank lines are ignored. The header is
    ``alpha_V,beta_V=<v0>,beta_V=<v1>,...``; each row is ``<alpha>,<cells>``, with a number in every cell
    with ``beta <= alpha`` and an empty cell where ``beta > alpha``.

    Parameters
    ----------
    path : str or Path, optional
        CSV file; default ``models/data/forc_table2.csv``.

    Returns
    -------
    ForcData

    Raises
    ------
    DataFileError
        On a malformed header, a wrong number of cells, alpha and beta grids that differ or are not strictly
        ascending, a non-numeric cell, a value above the diagonal or a missing value on or below it. The
        message names the file, the row (line number and alpha) and the column.
    """
    path = FORC_FILE if path is None else Path(path)
    try:
        text = _read(path).decode("utf-8-sig")  # a byte-order mark is not part of the header
    except UnicodeDecodeError as exc:
        raise DataFileError(path, "(file)", f"not UTF-8 text: {exc}") from exc
    lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise DataFileError(path, "header", "no header line: expected 'alpha_V,beta_V=<value>,...'")
    records = [(number, row) for (number, _), row in zip(lines, csv.reader(line for _, line in lines))]

    header_line, header = records[0]
    if len(header) < 2 or header[0].strip() != "alpha_V":
        raise DataFileError(path, f"header (line {header_line})",
                            f"expected 'alpha_V,beta_V=<value>,...', got {','.join(header)!r}")
    beta = []
    for name in header[1:]:
        name = name.strip()
        try:
            if not name.startswith(_BETA_PREFIX):
                raise ValueError(name)
            beta.append(_parse_number(name[len(_BETA_PREFIX):]))
        except ValueError:
            raise DataFileError(path, f"header (line {header_line}), column {name!r}",
                                "expected a column named 'beta_V=<number>'") from None
    beta_V = np.array(beta)
    if np.any(np.diff(beta_V) <= 0):
        raise DataFileError(path, f"header (line {header_line})", f"beta_V grid {beta} must be strictly ascending")

    alpha = []
    table = np.full((len(records) - 1, beta_V.size), np.nan)
    for i, (line, row) in enumerate(records[1:]):
        row_name = f"row {i + 1} (line {line})"
        if len(row) != len(header):
            raise DataFileError(path, row_name, f"expected {len(header)} cells, got {len(row)}")
        try:
            alpha_i = _parse_number(row[0])
        except ValueError:
            raise DataFileError(path, f"{row_name}, column 'alpha_V'",
                                f"expected a number, got {row[0]!r}") from None
        alpha.append(alpha_i)
        row_name = f"row alpha_V={row[0].strip()} (line {line})"
        for j, cell in enumerate(row[1:]):
            where = f"{row_name}, column {header[j + 1].strip()!r}"
            cell = cell.strip()
            if beta_V[j] > alpha_i:
                if cell:
                    raise DataFileError(path, where, f"value {cell!r} above the diagonal (beta > alpha): "
                                                     "expected an empty cell")
                continue
            if not cell:
                raise DataFileError(path, where, "missing value on or below the diagonal (beta <= alpha)")
            try:
                table[i, j] = _parse_number(cell)
            except ValueError:
                raise DataFileError(path, where, f"expected a number, got {cell!r}") from None

    alpha_V = np.array(alpha)
    if alpha_V.shape != beta_V.shape or np.any(alpha_V != beta_V):
        raise DataFileError(path, "column 'alpha_V'",
                            f"alpha_V grid {alpha} must equal the beta_V grid {beta} of the header")
    for array in (alpha_V, beta_V, table):
        array.flags.writeable = False
    return ForcData(alpha_V=alpha_V, beta_V=beta_V, displacement_um=table)
