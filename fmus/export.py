"""Export the plant (modal dynamics + Preisach hysteresis) as an FMI 2.0 Co-Simulation FMU.

``export_fmu(spec)`` writes ``BimorphPlant.fmu``:

* ``modelDescription.xml`` -- FMI 2.0, Co-Simulation, units, variables, default experiment;
* ``sources/`` -- the generic FMI layer (``fmi2_layer.c``, ``fmu_layer.h``), the model
  (``model.c``, ``config.h``), the standard FMI 2.0 headers and the GENERATED
  ``plant_data.h`` holding every number of the plant;
* ``binaries/<platform>/BimorphPlant.<so|dylib|dll>`` -- compiled at export time with the
  system C compiler (``$CC``, else ``cc``, else ``gcc``).

The GUID is a SHA-256 content hash of the generated data, the sources, the
``modelDescription.xml`` (variables, units, default experiment; hashed with a placeholder
where the GUID goes) and the compiler flags ``CFLAGS``, so an FMU and a serialized FMU
state are tied to exactly one build. A second export of the same content to the same path
reuses the existing file; any change of these rebuilds.
The .fmu is written atomically (temporary file + ``os.replace``).
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from piezobench.defaults import cache_dir
from piezobench.errors import FmuBuildError

__all__ = ["export_fmu", "export_passthrough_fmu", "FmuBuildError", 
           "MODEL_IDENTIFIER", "VARIABLES", "CFLAGS"]

SRC_DIR = Path(__file__).resolve().parent / "src"

MODEL_IDENTIFIER = "BimorphPlant"
PASSTHROUGH_IDENTIFIER = "PassThrough"
CFLAGS = ["-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror"]
DEFAULT_STEP_SIZE_S = 5e-5
DEFAULT_STOP_TIME_S = 1.0

_FMI_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]
_LAYER_FILES = ["fmi2_layer.c", "fmu_layer.h"] + _FMI_HEADERS
_PLANT_FILES = ["model.c", "config.h"]
_PASSTHROUGH_FILES = ["passthrough/model.c", "passthrough/config.h"]
_C_SOURCES = ["fmi2_layer.c", "model.c"]
_EXPORTER_VERSION = "1"


# name, vr, type, causality, variability, initial, unit, displayUnit, description
# (the value references must agree with fmus/src/config.h)
VARIABLES = [
    ("V", 0, "Real", "input", "continuous", None, "V", None,
     "drive voltage, held over each communication step; clamped to [input_min, input_max]"),
    ("tip_displacement", 1, "Real", "output", "continuous", "calculated", "m", "um",
     "tip displacement sum_i y_i at the end of the step"),
    ("V_eff", 2, "Real", "output", "continuous", "calculated", "V", None,
     "effective voltage V + 0.5 h_p alphaP(V) (Eq 23) applied over the last step"),
    ("polarization_term", 3, "Real", "output", "continuous", "calculated", "V", None,
     "V_eff - V_applied, the hysteretic part 0.5 h_p alphaP(V)"),
    ("V_applied", 4, "Real", "output", "continuous", "calculated", "V", None,
     "the input actually applied over the last step, clamp(V)"),
    ("input_min", 10, "Real", "calculatedParameter", "fixed", "calculated", "V", None,
     "lower end of the identified input range (inputs below are clamped)"),
    ("input_max", 11, "Real", "calculatedParameter", "fixed", "calculated", "V", None,
     "upper end of the identified input range (inputs above are clamped)"),
    ("deadband", 12, "Real", "calculatedParameter", "fixed", "calculated", "V", None,
     "Preisach minor loops narrower than this are forgotten"),
    ("hysteresis", 20, "Boolean", "parameter", "fixed", "exact", None, None,
     "true: Preisach operator V -> V_eff; false: V_eff = clamp(V)"),
    ("n_modes", 30, "Integer", "calculatedParameter", "fixed", "calculated", None, None,
     "number of bending modes"),
    ("memory_capacity", 31, "Integer", "calculatedParameter", "fixed", "calculated", None, None,
     "maximum Preisach memory stack entries (base included)"),
    ("memory_entries", 32, "Integer", "output", "discrete", "calculated", None, None,
     "current Preisach memory stack entries (base included)"),
]


# ----------------------------------------------------------------------------------------
# plant data -> C
# ----------------------------------------------------------------------------------------

def _c(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise FmuBuildError(f"non-finite number {x!r} in the plant data")
    r = repr(x)
    return r if any(ch in r for ch in ".en") else r + ".0"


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
    deadband = float(spec.deadband_V)
    if not (math.isfinite(deadband) and deadband >= 0):
        raise FmuBuildError(f"deadband_V must be finite and >= 0, got {spec.deadband_V!r}")
    cap = spec.memory_capacity
    if int(cap) != cap or int(cap) < 3 or int(cap) > 100000:
        raise FmuBuildError(f"memory_capacity must be an integer in [3, 100000], got {cap!r}")
    return dict(f=f.tolist(), zeta=zeta.tolist(), g=g.tolist(), nodes=nodes.tolist(),
                values=values.tolist(), lo=lo, hi=hi, deadband=deadband, cap=int(cap))


def _plant_header_body(d: dict, hysteresis_default: bool) -> str:
    def arr(values) -> str:
        return "{" + ", ".join(_c(v) for v in values) + "}"

    rows = ",\n    ".join(arr(r) for r in d["values"])
    n, m = len(d["f"]), len(d["nodes"])
    return f"""/* plant_data.h -- GENERATED by fmus/export.py from a models.plant.PlantSpec.
 * DO NOT EDIT: re-export instead (fmus.export.export_fmu).
 */
#ifndef PLANT_DATA_H
#define PLANT_DATA_H

#define PLANT_N_MODES {n}
#define PLANT_N_NODES {m}
#define PLANT_MEMORY_CAPACITY {d["cap"]}
#define PLANT_INPUT_MIN_V {_c(d["lo"])}
#define PLANT_INPUT_MAX_V {_c(d["hi"])}
#define PLANT_DEADBAND_V {_c(d["deadband"])}
#define PLANT_HYSTERESIS_DEFAULT {1 if hysteresis_default else 0}

#endif /* PLANT_DATA_H */

/* the tables: only in the translation unit that defines PLANT_DATA_TABLES (model.c) */
#if defined(PLANT_DATA_TABLES) && !defined(PLANT_DATA_TABLES_DEFINED)
#define PLANT_DATA_TABLES_DEFINED

/* mode i: y'' + 2 zeta w y' + w^2 y = w^2 g V_eff, w = 2 pi f */
static const double PLANT_FREQUENCIES_HZ[PLANT_N_MODES] = {arr(d["f"])};
static const double PLANT_DAMPING[PLANT_N_MODES] = {arr(d["zeta"])};
static const double PLANT_MODE_GAINS_M_PER_V[PLANT_N_MODES] = {arr(d["g"])};

/* Everett function F(alpha = nodes[i], beta = nodes[j]) for i >= j, volts */
static const double PLANT_EVERETT_NODES_V[PLANT_N_NODES] = {arr(d["nodes"])};
static const double PLANT_EVERETT_VALUES_V[PLANT_N_NODES][PLANT_N_NODES] = {{
    {rows}
}};

#endif /* PLANT_DATA_TABLES */
"""


def _guid_define(guid: str) -> str:
    return f"""
/* content hash of this header, the sources, modelDescription.xml and the compiler flags (fmus/export.py) */
#ifndef MODEL_GUID
#define MODEL_GUID "{guid}"
#endif
"""


_GUID_PLACEHOLDER = "{GUID-PLACEHOLDER}"


def _cflags_key() -> bytes:
    """The compiler flags as they go to the compiler (``CFLAGS`` looked up at call time)."""
    return "\0".join(CFLAGS).encode()


def _content_guid(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)
    x = h.hexdigest()
    return "{" + f"{x[0:8]}-{x[8:12]}-{x[12:16]}-{x[16:20]}-{x[20:32]}" + "}"


# ----------------------------------------------------------------------------------------
# modelDescription.xml
# ----------------------------------------------------------------------------------------

def _model_description(identifier: str, guid: str, description: str, variables, *,
                       starts: dict, units: bool, stop_time: float, step_size: float) -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(identifier)} guid="{guid}"',
             f'  description={quoteattr(description)}',
             '  generationTool="piezobench fmus.export" variableNamingConvention="flat" numberOfEventIndicators="0">',
             f'  <CoSimulation modelIdentifier="{identifier}" needsExecutionTool="false"'
             ' canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false"'
             ' maxOutputDerivativeOrder="0" canRunAsynchronuously="false"'
             ' canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="false"'
             ' canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false">',
             '    <SourceFiles>']
    lines += [f'      <File name="{s}"/>' for s in _C_SOURCES]
    lines += ['    </SourceFiles>', '  </CoSimulation>']
    if units:
        lines += ['  <UnitDefinitions>',
                  '    <Unit name="m"><BaseUnit m="1"/><DisplayUnit name="um" factor="1000000.0"/></Unit>',
                  '    <Unit name="s"><BaseUnit s="1"/></Unit>',
                  '    <Unit name="V"><BaseUnit kg="1" m="2" s="-3" A="-1"/></Unit>',
                  '  </UnitDefinitions>']
    lines += ['  <LogCategories>',
              '    <Category name="logEvents" description="instantiation and other events"/>',
              '    <Category name="logStatusWarning" description="warnings, e.g. the input clamp"/>',
              '    <Category name="logStatusError" description="errors (always logged)"/>',
              '  </LogCategories>',
              f'  <DefaultExperiment startTime="0.0" stopTime="{stop_time!r}" stepSize="{step_size!r}"/>',
              '  <ModelVariables>']
    outputs, initial_unknowns = [], []
    for index, (name, vr, vtype, caus, var, initial, unit, disp, desc) in enumerate(variables, start=1):
        attrs = f'name="{name}" valueReference="{vr}" causality="{caus}" variability="{var}"'
        if initial is not None and not (caus == "parameter" and initial == "exact"):
            attrs += f' initial="{initial}"'
        attrs += f" description={quoteattr(desc)}"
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


def _existing_guid(path: Path, binary_member: str) -> str | None:
    try:
        with zipfile.ZipFile(path) as zf:
            if binary_member not in zf.namelist():
                return None
            xml = zf.read("modelDescription.xml").decode("utf-8")
    except (OSError, zipfile.BadZipFile, KeyError):
        return None
    match = re.search(r'\bguid="([^"]+)"', xml)
    return match.group(1) if match else None


def _build(identifier: str, guid: str, files: dict[str, bytes], model_description: str,
           path: Path, include_first: str | None = None) -> Path:
    plat, ext = _platform()
    binary_member = f"binaries/{plat}/{identifier}{ext}"
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_file() and _existing_guid(path, binary_member) == guid:
        return path  # same content already built here
    cc = _compiler()
    with tempfile.TemporaryDirectory(prefix=f"{identifier}_") as tmp:
        tmp = Path(tmp)
        src = tmp / "sources"
        src.mkdir()
        for name, content in files.items():
            (src / name).write_bytes(content)
        lib = tmp / f"{identifier}{ext}"
        cmd = [cc, *CFLAGS, "-I", str(src), "-o", str(lib),
               *[str(src / s) for s in _C_SOURCES], "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except OSError as e:
            raise FmuBuildError(f"could not run the C compiler {cc}: {e}") from e
        if proc.returncode != 0:
            raise FmuBuildError(f"compiling {identifier} failed ({' '.join(cmd)}):\n{proc.stderr}")
        fd, tmp_fmu = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", model_description)
                for name in sorted(files):
                    zf.writestr(f"sources/{name}", files[name])
                zf.write(lib, binary_member)
            os.replace(tmp_fmu, path)
        except BaseException:
            if os.path.exists(tmp_fmu):
                os.unlink(tmp_fmu)
            raise
    return path


def _read_sources(names: list[str]) -> dict[str, bytes]:
    """Map of file name inside sources/ -> content; passthrough/ files replace the plant's."""
    out = {}
    for name in names:
        out[Path(name).name] = (SRC_DIR / name).read_bytes()
    return out


def export_fmu(spec, path=None, *, hysteresis_default: bool = True) -> Path:
    """Write the plant as an FMI 2.0 Co-Simulation FMU.

    Parameters
    ----------
    spec : models.plant.PlantSpec
        The plant (modal data, Everett table, dead-band, memory capacity).
    path : str or Path, optional
        Target .fmu file; default ``<cache>/BimorphPlant.fmu`` (:func:`piezobench.defaults.cache_dir`). A directory means
        ``<directory>/BimorphPlant.fmu``.
    hysteresis_default : bool
        Start value of the fixed Boolean parameter ``hysteresis``.

    Returns
    -------
    Path
        The .fmu file. If a file with the same content hash (GUID) is already there,
        it is returned without rebuilding.

    Raises
    ------
    FmuBuildError
        Invalid plant data, no C compiler, or a compile error (with the compiler output).
    """
    data = _check_spec(spec)
    path = cache_dir() / f"{MODEL_IDENTIFIER}.fmu" if path is None else Path(path)
    if path.is_dir():
        path = path / f"{MODEL_IDENTIFIER}.fmu"
    body = _plant_header_body(data, bool(hysteresis_default))
    files = _read_sources(_LAYER_FILES + _PLANT_FILES)
    n = len(data["f"])
    description = (f"Piezoelectric bimorph plant of Chao et al. (2011): {n} bending modes driven by the "
                   "Preisach effective voltage, exact zero-order-hold stepping")
    # the description with a placeholder for the GUID is part of what the GUID hashes
    xml_template = _model_description(
        MODEL_IDENTIFIER, _GUID_PLACEHOLDER, description, VARIABLES,
        starts={"V": "0.0", "hysteresis": "true" if hysteresis_default else "false"},
        units=True, stop_time=DEFAULT_STOP_TIME_S, step_size=DEFAULT_STEP_SIZE_S)
    parts = [_EXPORTER_VERSION.encode(), body.encode(), repr(bool(hysteresis_default)).encode(),
             xml_template.encode(), _cflags_key()]
    parts += [name.encode() + b"\0" + files[name] for name in sorted(files)]
    guid = _content_guid(*parts)
    files["plant_data.h"] = (body + _guid_define(guid)).encode()
    xml = xml_template.replace(_GUID_PLACEHOLDER, guid)
    return _build(MODEL_IDENTIFIER, guid, files, xml, path)


PASSTHROUGH_VARIABLES = [
    ("u", 0, "Real", "input", "continuous", None, None, None, "input"),
    ("y", 1, "Real", "output", "continuous", "calculated", None, None, "y = u after each step"),
]


def export_passthrough_fmu(path=None) -> Path:
    """The trivial y = u FMU on the same FMI layer (for benchmarking the layer and the importer)."""
    path = cache_dir() / f"{PASSTHROUGH_IDENTIFIER}.fmu" if path is None else Path(path)
    if path.is_dir():
        path = path / f"{PASSTHROUGH_IDENTIFIER}.fmu"
    files = _read_sources(_LAYER_FILES + _PASSTHROUGH_FILES)
    guid = re.search(rb'#define MODEL_GUID "([^"]+)"', files["config.h"]).group(1).decode()
    parts = [_EXPORTER_VERSION.encode(), _cflags_key()]
    parts += [name.encode() + b"\0" + files[name] for name in sorted(files)]
    content = _content_guid(*parts)
    xml = _model_description(PASSTHROUGH_IDENTIFIER, guid, f"y = u (bench); sources {content}",
                             PASSTHROUGH_VARIABLES, starts={"u": "0.0"}, units=False,
                             stop_time=DEFAULT_STOP_TIME_S, step_size=DEFAULT_STEP_SIZE_S)
    # the cache key is the GUID, which is fixed for the pass-through: rebuild unless the
    # description (which carries the content hash of the sources and flags) matches
    if path.is_file():
        try:
            with zipfile.ZipFile(path) as zf:
                if zf.read("modelDescription.xml").decode() == xml:
                    return path
        except (OSError, zipfile.BadZipFile, KeyError):
            pass
        path.unlink()
    return _build(PASSTHROUGH_IDENTIFIER, guid, files, xml, path)
