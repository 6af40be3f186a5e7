"""Export the plant (modal dynamics + Preisach hysteresis) as an FMI 2.0 Co-Simulation FMU.

``export_fmu(spec)`` writes ``BimorphPlant.fmu``:

* ``modelDescription.xml`` -- FMI 2.0, Co-Simulation, units, variables, default experiment;
* ``sources/`` -- the generic FMI layer (``fmi2_layer.c``, ``fmu_layer.h``), the model
  (``model.c``, ``config.h``), the standard FMI 2.0 headers (fmpy's copy, :func:`fmi2_headers_dir`)
  and two GENERATED headers:
  ``variables.h`` (the value references and the layer's variable table, from
  :data:`VARIABLES`, the one definition the ``<ModelVariables>`` are written from too) and
  ``plant_data.h`` (every number of the plant);
* ``binaries/<platform>/BimorphPlant.<so|dylib|dll>`` -- compiled at export time with the
  system C compiler (``$CC``, else ``cc``, else ``gcc``).

The GUID is a SHA-256 content hash of the generated data, the sources, the
``modelDescription.xml`` (variables, units, default experiment; hashed with a placeholder
where the GUID goes) and the compiler flags ``CFLAGS``, so an FMU and a serialized FMU
state are tied to exactly one build. A second export of the same content to the same path
reuses the existing file; any change of these rebuilds.
The .fmu is written atomically with :func:`piezobench.atomic.write_bytes_atomic` (mode 0644
under the default umask; its members are stored as 0644, the shared library as 0755), and only
over a regular file or a new path: a directory, device or FIFO as the target raises
:class:`FmuBuildError`.

The other exporters (:mod:`piezobench.fmus.controller_export`, :mod:`piezobench.fmus.ssp`) build their archives
with the public helpers of this module (C literals, variable headers, the model description, the content GUID,
the compile-and-zip step); they take plain numbers and tables and import nothing of the testbench.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import re
import shutil
import stat
import subprocess
import tempfile
import zipfile
from pathlib import Path
from typing import NamedTuple

from piezobench import defaults as D
from piezobench.atomic import check_replaceable, write_bytes_atomic
from piezobench.defaults import cache_dir
from piezobench.errors import FmuBuildError

__all__ = ["export_fmu", "export_passthrough_fmu", "fmi2_headers_dir", "FmuBuildError", "Variable", "vr_macro",
           "plant_variables", "EXPORTER_VERSION", "GUID_PLACEHOLDER", "LAYER_FILES", "build_fmu_archive", "c_array",
           "c_double", "cflags_key", "check_everett", "content_guid", "fmu_target", "guid_define",
           "model_description_xml", "output_target", "read_sources", "variables_header", "writable_target",
           "zip_member", "C_SOURCES",
           "MODEL_IDENTIFIER", "VARIABLES", "PASSTHROUGH_VARIABLES", "CFLAGS"]

SRC_DIR = Path(__file__).resolve().parent / "src"

MODEL_IDENTIFIER = "BimorphPlant"
PASSTHROUGH_IDENTIFIER = "PassThrough"
CFLAGS = ["-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror"]
DEFAULT_STEP_SIZE_S = 1.0 / D.LOOP_RATE_HZ  # the default experiment steps at the loop rate
DEFAULT_STOP_TIME_S = 1.0

_FMI_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]  # from fmpy: fmi2_headers_dir
#: The generic FMI layer every exported FMU is compiled with (files of ``fmus/src``).
LAYER_FILES = ["fmi2_layer.c", "fmu_layer.h", "fmu_common.h"]
_PLANT_FILES = ["model.c", "config.h", "preisach.h"]
_PASSTHROUGH_FILES = ["passthrough/model.c", "passthrough/config.h"]
#: The C files the FMI 2.0 binary is compiled from (the FMI 3.0 ones: :mod:`piezobench.fmus.fmi3`).
C_SOURCES = ["fmi2_layer.c", "model.c"]
#: Version of the exporters' generated code, hashed into every GUID.
EXPORTER_VERSION = "4"


class Variable(NamedTuple):
    """One scalar variable of an FMU: the single definition of its name, value reference and attributes.

    ``modelDescription.xml`` and the generated C header ``variables.h`` (the ``VR_<NAME>``
    defines that ``model.c`` uses and the layer's variable table) are both written from it.
    """

    name: str
    vr: int
    type: str          #: "Real", "Integer" or "Boolean"
    causality: str
    variability: str
    initial: str | None
    unit: str | None
    display_unit: str | None
    description: str


#: the plant FMU's variables (value references are the FMU's interface: never renumber one)
VARIABLES = [Variable(*v) for v in (
    ("V", 0, "Real", "input", "continuous", None, "V", None,
     "drive voltage, held over each communication step; clamped to [input_min, input_max]"),
    ("tip_displacement", 1, "Real", "output", "continuous", "calculated", "m", "um",
     "tip displacement sum_i y_i at the end of the step"),
    ("V_eff", 2, "Real", "output", "continuous", "calculated", "V", None,
     "effective voltage driving the modes at the end of the last step: with creep off (creep_pct_per_decade = 0) "
     "the Preisach output V + 0.5 h_p alphaP(V) (Eq 23), held over the step; with creep on, that output through "
     "the creep relaxations (it includes the creep)"),
    ("polarization_term", 3, "Real", "output", "continuous", "calculated", "V", None,
     "V_eff - V_applied: with creep off the hysteretic part 0.5 h_p alphaP(V); with creep on that part plus "
     "the creep's part of V_eff"),
    ("V_applied", 4, "Real", "output", "continuous", "calculated", "V", None,
     "the input actually applied over the last step, clamp(V)"),
    ("input_min", 10, "Real", "calculatedParameter", "fixed", "calculated", "V", None,
     "lower end of the identified input range (inputs below are clamped)"),
    ("input_max", 11, "Real", "calculatedParameter", "fixed", "calculated", "V", None,
     "upper end of the identified input range (inputs above are clamped)"),
    ("deadband", 12, "Real", "calculatedParameter", "fixed", "calculated", "V", None,
     "Preisach minor loops narrower than this are forgotten; an extremum within it of the input is not counted"),
    ("hysteresis", 20, "Boolean", "parameter", "fixed", "exact", None, None,
     "true: Preisach operator on clamp(V); false: none, V_eff = clamp(V) (through the creep when it is on)"),
    ("input_clamped", 21, "Boolean", "output", "discrete", "calculated", None, None,
     "true if V was outside [input_min, input_max] over the last step (V_applied is the clamped value)"),
    ("creep_pct_per_decade", 13, "Real", "parameter", "fixed", "exact", None, None,
     "creep, % per decade of time after a step, in [0, 10]; 0 = off (the actuation relaxes through "
     "log-spaced first-order relaxations of 1 ms-100 s, docs/physics_notes.md)"),
    ("preisach_density", 33, "Integer", "parameter", "fixed", "exact", None, None,
     "Preisach density: 0 = paper (Eqs 8-9 on Table 2), 1 = smooth (non-negative density fitted to "
     "Table 2, small-signal hysteresis)"),
    ("n_modes", 30, "Integer", "calculatedParameter", "fixed", "calculated", None, None,
     "number of bending modes"),
    ("memory_capacity", 31, "Integer", "calculatedParameter", "fixed", "calculated", None, None,
     "maximum Preisach memory stack entries (base included)"),
    ("memory_entries", 32, "Integer", "output", "discrete", "calculated", None, None,
     "remembered Preisach extrema (base included): the stack without a newest extremum within the dead-band of V"),
)]

#: value references of the plant parameters: frequency_<i> at FREQUENCY_VR + i - 1, damping_<i> at
#: DAMPING_VR + i - 1 (i = 1..n, n <= 32 modes), gain_scale at GAIN_SCALE_VR
FREQUENCY_VR, DAMPING_VR, GAIN_SCALE_VR = 100, 200, 300


def plant_variables(n_modes: int) -> list[Variable]:
    """The plant FMU's variables for ``n_modes`` modes: :data:`VARIABLES` and the plant parameters.

    The fixed parameters ``frequency_<i>`` (Hz), ``damping_<i>`` and ``gain_scale`` are settable before
    initialisation; their start values are the exported plant, and the exact zero-order hold is
    recomputed from them at initialisation (a frequency keeps its mode's participation ``g_i w_i^2``,
    then the static gain is the exported one times ``gain_scale``, as ``ModalPlant.calibrated``).
    """
    modes = [Variable(f"frequency_{i}", FREQUENCY_VR + i - 1, "Real", "parameter", "fixed", "exact", None, None,
                      f"natural frequency of mode {i}, Hz (the mode's participation g w^2 is kept)")
             for i in range(1, n_modes + 1)]
    modes += [Variable(f"damping_{i}", DAMPING_VR + i - 1, "Real", "parameter", "fixed", "exact", None, None,
                       f"damping ratio of mode {i} (>= 0)") for i in range(1, n_modes + 1)]
    modes.append(Variable("gain_scale", GAIN_SCALE_VR, "Real", "parameter", "fixed", "exact", None, None,
                          "factor on the static gain of the whole plant (> 0; 1 = the exported gain)"))
    return VARIABLES + modes


#: the pass-through FMU's variables (bench/fmu_step.py)
PASSTHROUGH_VARIABLES = [Variable(*v) for v in (
    ("u", 0, "Real", "input", "continuous", None, None, None, "input"),
    ("y", 1, "Real", "output", "continuous", "calculated", None, None, "y = u after each step"),
)]


# ----------------------------------------------------------------------------------------
# variables -> C (variables.h)
# ----------------------------------------------------------------------------------------

_C_TYPE = {"Real": "VT_REAL", "Integer": "VT_INTEGER", "Boolean": "VT_BOOLEAN"}
_C_CAUSALITY = {"parameter": "VC_PARAMETER", "calculatedParameter": "VC_CALCULATED_PARAMETER",
                "input": "VC_INPUT", "output": "VC_OUTPUT", "local": "VC_LOCAL"}
_C_VARIABILITY = {"constant": "VV_CONSTANT", "fixed": "VV_FIXED", "tunable": "VV_TUNABLE",
                  "discrete": "VV_DISCRETE", "continuous": "VV_CONTINUOUS"}


def vr_macro(name: str) -> str:
    """The C name of a variable's value reference in ``variables.h``: ``VR_`` + the name in capitals."""
    return "VR_" + re.sub(r"\W", "_", name).upper()


def variables_header(identifier: str, variables) -> str:
    """``variables.h``: one ``#define VR_<NAME> <vr>u`` per variable and the layer's ``MODEL_VARIABLES`` table."""
    variables = [Variable(*v) for v in variables]
    for key, what in ((lambda v: v.name, "name"), (lambda v: v.vr, "value reference"),
                      (lambda v: vr_macro(v.name), "C name")):
        keys = [key(v) for v in variables]
        if len(set(keys)) != len(keys):
            raise FmuBuildError(f"{identifier} variables: duplicate {what} in {keys}")
    for v in variables:
        if (v.type not in _C_TYPE or v.causality not in _C_CAUSALITY or v.variability not in _C_VARIABILITY
                or not 0 <= v.vr < 2**32):
            raise FmuBuildError(f"{identifier} variable {v.name!r}: unsupported type, causality, "
                                f"variability or value reference {v[1:5]}")
    defines = "\n".join(f"#define {vr_macro(v.name)} {v.vr}u /* {v.type} {v.causality} */" for v in variables)
    rows = ",\n    ".join(f'{{{vr_macro(v.name)}, {_C_TYPE[v.type]}, {_C_CAUSALITY[v.causality]}, '
                          f'{_C_VARIABILITY[v.variability]}, "{v.name}"}}' for v in variables)
    return f"""/* variables.h -- GENERATED by fmus/export.py from its variable list ({identifier}).
 * DO NOT EDIT: modelDescription.xml, these value references and the table below
 * are all written from that one definition.
 */
#ifndef VARIABLES_H
#define VARIABLES_H

{defines}

#define MODEL_N_VARIABLES {len(variables)}

#endif /* VARIABLES_H */

/* the table: only in the translation unit that defines MODEL_VARIABLE_TABLE (fmi2_layer.c) */
#if defined(MODEL_VARIABLE_TABLE) && !defined(MODEL_VARIABLE_TABLE_DEFINED)
#define MODEL_VARIABLE_TABLE_DEFINED

static const VarInfo MODEL_VARIABLES[MODEL_N_VARIABLES] = {{
    {rows}
}};

#endif /* MODEL_VARIABLE_TABLE */
"""


# ----------------------------------------------------------------------------------------
# plant data -> C
# ----------------------------------------------------------------------------------------

def quote_attribute(value: str) -> str:
    """``value`` as a quoted XML attribute, character for character as ``xml.sax.saxutils.quoteattr``
    writes it, without importing that module (it pulls in urllib and http.client: 13 ms of every run)."""
    value = (value.replace("&", "&amp;").replace(">", "&gt;").replace("<", "&lt;")
             .replace("\n", "&#10;").replace("\r", "&#13;").replace("\t", "&#9;"))
    if '"' not in value:
        return f'"{value}"'
    if "'" not in value:
        return f"'{value}'"
    return '"' + value.replace('"', "&quot;") + '"'


def c_double(x: float) -> str:
    """A C double literal: the float's repr (shortest round trip; it always has a '.' or an exponent)."""
    x = float(x)
    if not math.isfinite(x):
        raise FmuBuildError(f"non-finite number {x!r} in the plant data")
    return repr(x)


def c_array(values) -> str:
    """A C array initialiser ``{a, b, ...}`` of :func:`c_double` literals (one finiteness check for all)."""
    import numpy as np  # as in _check_spec: importing this module needs no numpy
    v = np.asarray(values, dtype=float).ravel()
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        c_double(v[bad[0]])  # raises, naming the number
    return "{" + ", ".join(map(repr, v.tolist())) + "}"


def check_everett(ev, deadband_V, memory_capacity) -> dict:
    """Validate a Preisach operator's data (an Everett table, its dead-band and memory capacity), as the
    plant and the controller's canceller share them: ``nodes`` and ``values`` (lower triangle) arrays,
    ``lo``, ``hi``, ``deadband``, ``cap``."""
    import numpy as np

    nodes = np.asarray(ev.nodes_V, dtype=float).reshape(-1)
    values = np.asarray(ev.values_V, dtype=float)
    m = nodes.size
    if m < 2 or not np.all(np.diff(nodes) > 0) or not np.all(np.isfinite(nodes)):
        raise FmuBuildError("Everett table: nodes_V must be a finite strictly ascending grid of >= 2 nodes")
    if values.shape != (m, m):
        raise FmuBuildError(f"Everett table: values_V must have shape ({m}, {m}), got {values.shape}")
    values = np.tril(values)
    if not np.all(np.isfinite(values)):
        raise FmuBuildError("Everett table: values_V must be finite")
    lo, hi = float(ev.input_min_V), float(ev.input_max_V)
    if not (math.isfinite(lo) and math.isfinite(hi) and nodes[0] <= lo < hi <= nodes[-1]):
        raise FmuBuildError("Everett table: need nodes_V[0] <= input_min_V < input_max_V <= nodes_V[-1]")
    deadband = float(deadband_V)
    if not (math.isfinite(deadband) and deadband >= 0):
        raise FmuBuildError(f"deadband_V must be finite and >= 0, got {deadband_V!r}")
    cap = memory_capacity
    if int(cap) != cap or int(cap) < 3 or int(cap) > 100000:
        raise FmuBuildError(f"memory_capacity must be an integer in [3, 100000], got {cap!r}")
    return dict(nodes=nodes, values=values, lo=lo, hi=hi, deadband=deadband, cap=int(cap))


def _check_spec(spec) -> dict:
    """Validate the plant and return plain Python data for the header."""
    import numpy as np

    modal, ev = spec.modal, spec.everett
    f = np.asarray(modal.frequencies_hz, dtype=float).reshape(-1)
    zeta = np.asarray(modal.damping, dtype=float).reshape(-1)
    g = np.asarray(modal.mode_gains_m_per_V, dtype=float).reshape(-1)
    n = f.size
    if n < 1 or zeta.size != n or g.size != n:
        raise FmuBuildError(f"modal data: need n >= 1 modes with matching damping and gains, got "
                            f"{f.size}, {zeta.size}, {g.size}")
    if not (np.all(np.isfinite(f)) and np.all(f > 0)):
        raise FmuBuildError(f"modal data: frequencies_hz must be finite and > 0, got {f}")
    if not (np.all(np.isfinite(zeta)) and np.all(zeta >= 0)):
        raise FmuBuildError(f"modal data: damping must be finite and >= 0 (zeta >= 1 is supported), got {zeta}")
    if not np.all(np.isfinite(g)):
        raise FmuBuildError(f"modal data: mode_gains_m_per_V must be finite, got {g}")
    hysteresis = check_everett(ev, spec.deadband_V, spec.memory_capacity)
    nodes, lo, hi, deadband, cap = (hysteresis[k] for k in ("nodes", "lo", "hi", "deadband", "cap"))
    from piezobench.models.creep import creep_taus_s
    from piezobench.models.plant import PREISACH_DENSITIES
    tables = []
    for name in PREISACH_DENSITIES:
        table = spec.densities.get(name, ev if name == spec.preisach_density else None)
        if table is None:
            raise FmuBuildError(f"the plant has no {name!r} Preisach density (build it with models.plant.build_plant)")
        t_nodes = np.asarray(table.nodes_V, dtype=float)
        if (t_nodes[0] != nodes[0] or table.input_min_V != lo or table.input_max_V != hi
                or not np.all(np.isfinite(table.values_V)) or not np.all(np.diff(t_nodes) > 0)):
            raise FmuBuildError(f"Everett table {name!r}: its lower limit and input range must be those of the plant's")
        tables.append((t_nodes.tolist(), np.tril(np.asarray(table.values_V, dtype=float)).ravel().tolist()))
    tau = creep_taus_s()
    w = 2 * np.pi * f
    for lam in 1.0 / tau:  # det(A_i + lambda I) / w^2 of each mode and relaxation (model.c's creep_coupling)
        det = (lam / w) ** 2 - 2 * zeta * (lam / w) + 1.0
        if np.any(np.abs(det) < 1e-6):  # between the two real poles of an overdamped mode det < 0: no pole
            raise FmuBuildError(f"modal data: an overdamped mode has a pole at a creep relaxation rate ({lam:g} 1/s); "
                                "move its damping")
    pct = float(spec.creep.pct_per_decade)
    return dict(f=f.tolist(), zeta=zeta.tolist(), g=g.tolist(), lo=lo, hi=hi, deadband=deadband, cap=int(cap),
                tables=tables,
                density=PREISACH_DENSITIES.index(spec.preisach_density), creep_pct=pct, tau=tau.tolist(),
                s_t0=float(np.sum(np.exp(-D.CREEP_T0_S / tau))))


def _plant_header_body(d: dict, hysteresis_default: bool) -> str:
    n = len(d["f"])
    names = ("PAPER", "SMOOTH")
    sizes = "\n".join(f"#define PLANT_N_NODES_{k} {len(nodes)}" for k, (nodes, _) in zip(names, d["tables"]))
    tables = "\n".join(
        f"static const double PLANT_NODES_{k}_V[PLANT_N_NODES_{k}] = {c_array(nodes)};\n"
        f"static const double PLANT_VALUES_{k}_V[PLANT_N_NODES_{k} * PLANT_N_NODES_{k}] = {c_array(values)};"
        for k, (nodes, values) in zip(names, d["tables"]))
    entries = ", ".join(f"{{PLANT_N_NODES_{k}, PLANT_NODES_{k}_V, PLANT_VALUES_{k}_V}}" for k in names)
    return f"""/* plant_data.h -- GENERATED by fmus/export.py from a models.plant.PlantSpec.
 * DO NOT EDIT: re-export instead (fmus.export.export_fmu).
 */
#ifndef PLANT_DATA_H
#define PLANT_DATA_H

#define PLANT_N_MODES {n}
#define PLANT_N_DENSITIES {len(d["tables"])}
{sizes}
#define PLANT_MEMORY_CAPACITY {d["cap"]}
#define PLANT_INPUT_MIN_V {c_double(d["lo"])}
#define PLANT_INPUT_MAX_V {c_double(d["hi"])}
#define PLANT_DEADBAND_V {c_double(d["deadband"])}
#define PLANT_HYSTERESIS_DEFAULT {1 if hysteresis_default else 0}
#define PLANT_PREISACH_DENSITY_DEFAULT {d["density"]}
#define PLANT_CREEP_PCT_DEFAULT {c_double(d["creep_pct"])}

/* creep (models.creep): relaxations per decade, their number, the largest creep accepted
 * (% per decade), sum_k exp(-t0 / tau_k) at the log law's t0 */
#define PLANT_CREEP_TAUS_PER_DECADE {c_double(D.CREEP_TAUS_PER_DECADE)}
#define PLANT_N_CREEP {len(d["tau"])}
#define PLANT_CREEP_MAX_PCT {c_double(D.CREEP_MAX_PCT_PER_DECADE)}
#define PLANT_CREEP_S_T0 {c_double(d["s_t0"])}

#endif /* PLANT_DATA_H */

/* the tables: only in the translation unit that defines PLANT_DATA_TABLES (model.c) */
#if defined(PLANT_DATA_TABLES) && !defined(PLANT_DATA_TABLES_DEFINED)
#define PLANT_DATA_TABLES_DEFINED

/* mode i: y'' + 2 zeta w y' + w^2 y = w^2 g V_eff, w = 2 pi f */
static const double PLANT_FREQUENCIES_HZ[PLANT_N_MODES] = {c_array(d["f"])};
static const double PLANT_DAMPING[PLANT_N_MODES] = {c_array(d["zeta"])};
static const double PLANT_MODE_GAINS_M_PER_V[PLANT_N_MODES] = {c_array(d["g"])};

/* creep relaxation times, s */
static const double PLANT_CREEP_TAU_S[PLANT_N_CREEP] = {c_array(d["tau"])};

/* Everett functions F(alpha = nodes[i], beta = nodes[j]) = values[i * n + j] for i >= j, volts,
 * one per Preisach density (the parameter preisach_density: 0 paper, 1 smooth) */
typedef struct {{
    int n;
    const double *nodes;
    const double *values;
}} PlantEverett;
{tables}
static const PlantEverett PLANT_DENSITIES[PLANT_N_DENSITIES] = {{{entries}}};

#endif /* PLANT_DATA_TABLES */
"""


def guid_define(guid: str) -> str:
    """The ``MODEL_GUID`` define appended to a generated data header (``guid``: :func:`content_guid`)."""
    return f"""
/* content hash of this header, the sources, modelDescription.xml and the compiler flags (fmus/export.py) */
#ifndef MODEL_GUID
#define MODEL_GUID "{guid}"
#endif
"""


#: Where the GUID goes in a model description while its content hash is computed.
GUID_PLACEHOLDER = "{GUID-PLACEHOLDER}"


def cflags_key() -> bytes:
    """The compiler flags as they go to the compiler (``CFLAGS`` looked up at call time)."""
    return "\0".join(CFLAGS).encode()


def content_guid(*parts: bytes) -> str:
    """An FMU's GUID: the SHA-256 of ``parts`` (each prefixed by its length), as ``{8-4-4-4-12}`` hex digits."""
    h = hashlib.sha256()
    for p in parts:
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)
    x = h.hexdigest()
    return "{" + f"{x[0:8]}-{x[8:12]}-{x[12:16]}-{x[16:20]}-{x[20:32]}" + "}"


# ----------------------------------------------------------------------------------------
# modelDescription.xml
# ----------------------------------------------------------------------------------------

def units_to_variables(units: bool, stop_s: float, step_s: float) -> list[str]:
    """``modelDescription.xml`` lines of FMI 2.0 and 3.0: the SI units if ``units``, log categories, experiment (s)."""
    si = ['  <UnitDefinitions>',
          '    <Unit name="m"><BaseUnit m="1"/><DisplayUnit name="um" factor="1000000.0"/></Unit>',
          '    <Unit name="s"><BaseUnit s="1"/></Unit>',
          '    <Unit name="V"><BaseUnit kg="1" m="2" s="-3" A="-1"/></Unit>', '  </UnitDefinitions>']
    return (si if units else []) + [
        '  <LogCategories>', '    <Category name="logEvents" description="instantiation and other events"/>',
        '    <Category name="logStatusWarning" description="warnings, e.g. the input clamp"/>',
        '    <Category name="logStatusError" description="errors (always logged)"/>', '  </LogCategories>',
        f'  <DefaultExperiment startTime="0.0" stopTime="{stop_s!r}" stepSize="{step_s!r}"/>', '  <ModelVariables>']


def model_description_xml(identifier: str, guid: str, description: str, variables, *,
                       starts: dict, units: bool, stop_time: float, step_size: float) -> str:
    """``modelDescription.xml`` of an FMU: FMI 2.0 Co-Simulation (any communication step), ``variables``
    (:class:`Variable`) with their ``starts`` (name -> start text), the SI units when ``units``, the default
    experiment (``stop_time``, ``step_size``, s)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName={quote_attribute(identifier)} guid="{guid}"',
             f'  description={quote_attribute(description)}',
             '  generationTool="piezobench fmus.export" variableNamingConvention="flat" numberOfEventIndicators="0">',
             f'  <CoSimulation modelIdentifier="{identifier}" needsExecutionTool="false"'
             ' canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false"'
             ' maxOutputDerivativeOrder="0" canRunAsynchronuously="false"'
             ' canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"'
             ' canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false">',
             '    <SourceFiles>']
    lines += [f'      <File name="{s}"/>' for s in C_SOURCES]
    lines += ['    </SourceFiles>', '  </CoSimulation>'] + units_to_variables(units, stop_time, step_size)
    outputs, initial_unknowns = [], []
    for index, (name, vr, vtype, caus, var, initial, unit, disp, desc) in enumerate(variables, start=1):
        attrs = f'name="{name}" valueReference="{vr}" causality="{caus}" variability="{var}"'
        if initial is not None and not (caus == "parameter" and initial == "exact"):
            attrs += f' initial="{initial}"'
        attrs += f" description={quote_attribute(desc)}"
        type_attrs = ""
        if unit and units:
            type_attrs += f' unit="{unit}"'
            if disp:
                type_attrs += f' displayUnit="{disp}"'
        if name in starts:
            type_attrs += f' start="{starts[name]}"'
        lines.append(f'    <!-- index {index} -->')
        lines.append(f'    <ScalarVariable {attrs}>')
        lines.append(f'      <{vtype}{type_attrs}/>')
        lines.append('    </ScalarVariable>')
        if caus == "output":
            outputs.append(index)
            initial_unknowns.append(index)
        elif caus == "calculatedParameter":
            initial_unknowns.append(index)
    lines += ['  </ModelVariables>', '  <ModelStructure>', '    <Outputs>']
    lines += [f'      <Unknown index="{i}" dependencies=""/>' for i in outputs]
    lines += ['    </Outputs>', '    <InitialUnknowns>']
    lines += [f'      <Unknown index="{i}" dependencies=""/>' for i in sorted(initial_unknowns)]
    lines += ['    </InitialUnknowns>', '  </ModelStructure>', '</fmiModelDescription>', '']
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# build
# ----------------------------------------------------------------------------------------

def _platform() -> tuple[str, str]:
    from fmpy import platform, sharedLibraryExtension
    return platform, sharedLibraryExtension


def _compiler() -> str:
    for cand in (os.environ.get("CC"), "cc", "gcc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    raise FmuBuildError("no C compiler found: install gcc (or set $CC); the FMU binary is compiled at export time")


def _is_current(path: Path, model_description: str, binary_member: str) -> bool:
    """Whether ``path`` is an FMU with exactly this model description and a binary for this platform."""
    try:
        with zipfile.ZipFile(path) as zf:
            return (binary_member in zf.namelist()
                    and zf.read("modelDescription.xml").decode("utf-8") == model_description)
    except (OSError, zipfile.BadZipFile, KeyError, UnicodeDecodeError):
        return False


def zip_member(name: str, mode: int) -> zipfile.ZipInfo:
    """A deflated archive member with Unix permissions ``mode`` (zipfile's default for written data is 0600)."""
    info = zipfile.ZipInfo(name)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.create_system = 3  # Unix: extractors that honour permissions read external_attr
    info.external_attr = (stat.S_IFREG | mode) << 16
    return info


def fmu_target(path, identifier: str) -> Path:
    """The .fmu file that ``path`` names (:func:`output_target`, ``<identifier>.fmu`` in a folder); None: the
    cache folder's."""
    if path is None:
        return writable_target(cache_dir() / f"{identifier}.fmu", "the FMU")
    return output_target(path, f"{identifier}.fmu", "the FMU")


def output_target(path, file_name: str, what: str) -> Path:
    """The file an exporter's ``path`` names: a directory (existing, or written with a trailing slash) means
    ``<directory>/<file_name>``; checked to be a regular file or a new path, its folder created.

    Raises
    ------
    FmuBuildError
        For an empty path (it would mean the current folder), a name the system refuses (too long), or a
        target that is not a regular file or a new path.
    """
    raw = os.fspath(path)
    if raw == "":
        raise FmuBuildError(f"cannot write {what} to an empty path: give a file, or a folder ending in /")
    target = Path(raw)
    try:
        folder = raw.endswith(("/", os.sep)) or target.is_dir()
    except OSError as e:  # e.g. a name longer than the file system allows
        raise FmuBuildError(f"cannot write {what} to {target}: {e}") from e
    return writable_target(target / file_name if folder else target, what)


def writable_target(target: Path, what: str) -> Path:
    """``target`` checked to be a regular file or a new path, its folder created; else FmuBuildError
    ("cannot write <what> to <target>: ...")."""
    try:
        check_replaceable(target)
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FmuBuildError(f"cannot write {what} to {target}: {e}") from e
    return target


def build_fmu_archive(identifier: str, files: dict[str, bytes], model_description: str, path: Path,
                      c_sources: list[str] = C_SOURCES, platform: str | None = None) -> Path:
    """Compile the sources (``c_sources`` of ``files``) into ``binaries/<platform>/`` (default: the FMI 2.0
    platform name) and write the .fmu atomically, unless ``path`` already holds this build."""
    plat, ext = _platform()
    plat = platform or plat
    binary_member = f"binaries/{plat}/{identifier}{ext}"
    if _is_current(path, model_description, binary_member):
        return path  # same content already built here
    cc = _compiler()
    with tempfile.TemporaryDirectory(prefix=f"{identifier}_") as tmp:
        tmp = Path(tmp)
        src = tmp / "sources"
        src.mkdir()
        for name, content in files.items():
            (src / name).write_bytes(content)
        lib = tmp / f"{identifier}{ext}"
        cmd = [cc, *CFLAGS, "-I", str(src), "-I", str(fmi2_headers_dir()), "-o", str(lib),  # + fmpy's fmi3*.h
               *[str(src / s) for s in c_sources], "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except OSError as e:
            raise FmuBuildError(f"could not run the C compiler {cc}: {e}") from e
        if proc.returncode != 0:
            raise FmuBuildError(f"compiling {identifier} failed ({' '.join(cmd)}):\n{proc.stderr}")
        archive = io.BytesIO()
        with zipfile.ZipFile(archive, "w") as zf:
            zf.writestr(zip_member("modelDescription.xml", 0o644), model_description)
            for name in sorted(files):
                zf.writestr(zip_member(f"sources/{name}", 0o644), files[name])
            zf.writestr(zip_member(binary_member, 0o755), lib.read_bytes())
    try:
        write_bytes_atomic(path, archive.getvalue())
    except OSError as e:
        raise FmuBuildError(f"cannot write the FMU to {path}: {e}") from e
    return path


def fmi2_headers_dir() -> Path:
    """The folder of the standard FMI 2.0 headers the FMUs are compiled with: fmpy's ``c-code/``.

    Not vendored: the exporters copy ``fmi2Functions.h``, ``fmi2FunctionTypes.h`` and
    ``fmi2TypesPlatform.h`` from there into each FMU's ``sources/``; a C file of ``fmus/src`` that
    includes them (the drivers) is compiled with ``-I`` this folder.
    """
    import fmpy
    folder = Path(fmpy.__file__).resolve().parent / "c-code"
    missing = [h for h in _FMI_HEADERS if not (folder / h).is_file()]
    if missing:
        raise FmuBuildError(f"fmpy {fmpy.__version__} has no FMI 2.0 headers {missing} in {folder}")
    return folder


def read_sources(names: list[str]) -> dict[str, bytes]:
    """Map of file name inside sources/ -> content: the standard FMI 2.0 headers and ``names`` of
    fmus/src (passthrough/ and controller/ files replace the plant's)."""
    headers = fmi2_headers_dir()
    files = {h: (headers / h).read_bytes() for h in _FMI_HEADERS}
    files.update({Path(name).name: (SRC_DIR / name).read_bytes() for name in names})
    return files


def export_fmu(spec, path=None, *, hysteresis_default: bool = True, fmi_version: int = D.FMI_VERSION) -> Path:
    """Write the plant as an FMI 2.0 (or 3.0) Co-Simulation FMU.

    Parameters
    ----------
    spec : piezobench.models.plant.PlantSpec
        The plant (modal data, Everett table, dead-band, memory capacity).
    path : str or Path, optional
        Target .fmu file; default ``<cache>/BimorphPlant.fmu`` (:func:`piezobench.defaults.cache_dir`).
        An existing directory, or a path written with a trailing slash (``"out/"``, created if
        missing), means ``<directory>/BimorphPlant.fmu``.
    hysteresis_default : bool
        Start value of the fixed Boolean parameter ``hysteresis``.
    fmi_version : int
        2 or 3: the FMI version (:mod:`piezobench.fmus.fmi3`), from the same model sources.

    Returns
    -------
    Path
        The .fmu file. If a file with the same content hash (GUID) is already there,
        it is returned without rebuilding.

    Raises
    ------
    FmuBuildError
        Invalid plant data, a target that is not a regular file or a new path (a device, a
        FIFO, ...), no C compiler, or a compile error (with the compiler output).
    """
    from piezobench.fmus.fmi3 import fmi_layer
    layer = fmi_layer(fmi_version)
    data = _check_spec(spec)
    path = fmu_target(path, MODEL_IDENTIFIER)
    body = _plant_header_body(data, bool(hysteresis_default))
    files = layer.sources(_PLANT_FILES, MODEL_IDENTIFIER)
    n = len(data["f"])
    variables = plant_variables(n)
    files["variables.h"] = layer.variables_header(MODEL_IDENTIFIER, variables).encode()
    description = (f"Piezoelectric bimorph plant of Chao et al. (2011): {n} bending modes driven by the "
                   "Preisach effective voltage, exact zero-order-hold stepping")
    # the description with a placeholder for the GUID is part of what the GUID hashes
    xml_template = layer.model_description(
        MODEL_IDENTIFIER, GUID_PLACEHOLDER, description, variables,
        starts={"V": "0.0", "hysteresis": "true" if hysteresis_default else "false", "gain_scale": "1.0",
                "creep_pct_per_decade": c_double(data["creep_pct"]), "preisach_density": str(data["density"]),
                **{f"frequency_{i + 1}": repr(float(f)) for i, f in enumerate(data["f"])},
                **{f"damping_{i + 1}": repr(float(z)) for i, z in enumerate(data["zeta"])}},
        units=True, stop_time=DEFAULT_STOP_TIME_S, step_size=DEFAULT_STEP_SIZE_S)
    parts = [EXPORTER_VERSION.encode(), body.encode(), repr(bool(hysteresis_default)).encode(),
             xml_template.encode(), cflags_key()]
    parts += [name.encode() + b"\0" + files[name] for name in sorted(files)]
    guid = content_guid(*parts)
    files["plant_data.h"] = (body + guid_define(guid)).encode()
    xml = xml_template.replace(GUID_PLACEHOLDER, guid)
    return build_fmu_archive(MODEL_IDENTIFIER, files, xml, path, layer.c_sources, layer.platform)


def export_passthrough_fmu(path=None) -> Path:
    """The trivial y = u FMU on the same FMI layer (for benchmarking the layer and the importer).

    Parameters
    ----------
    path : str or Path, optional
        Target .fmu file, as for :func:`export_fmu`; default ``<cache>/PassThrough.fmu``.

    Returns
    -------
    Path
        The .fmu file (reused if it holds the same sources, flags and description).
    """
    path = fmu_target(path, PASSTHROUGH_IDENTIFIER)
    files = read_sources(LAYER_FILES + _PASSTHROUGH_FILES)
    files["variables.h"] = variables_header(PASSTHROUGH_IDENTIFIER, PASSTHROUGH_VARIABLES).encode()
    guid = re.search(rb'#define MODEL_GUID "([^"]+)"', files["config.h"]).group(1).decode()
    parts = [EXPORTER_VERSION.encode(), cflags_key()]
    parts += [name.encode() + b"\0" + files[name] for name in sorted(files)]
    content = content_guid(*parts)
    # the GUID is fixed for the pass-through: the description carries the content hash of the
    # sources and flags, so an FMU with the same description is the same build
    xml = model_description_xml(PASSTHROUGH_IDENTIFIER, guid, f"y = u (bench); sources {content}",
                             PASSTHROUGH_VARIABLES, starts={"u": "0.0"}, units=False,
                             stop_time=DEFAULT_STOP_TIME_S, step_size=DEFAULT_STEP_SIZE_S)
    return build_fmu_archive(PASSTHROUGH_IDENTIFIER, files, xml, path)
