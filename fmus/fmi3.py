"""The FMI version an exporter builds: FMI 2.0 or FMI 3.0 Co-Simulation from the same model sources.

An FMU's model (``model.c`` + ``config.h`` of ``fmus/src``) is compiled with one generic layer:
``fmi2_layer.c`` (:mod:`piezobench.fmus.export`) or ``fmi3_layer.c``, both on ``fmu_common.h``, so the
two FMUs of one model step the same C code and serialize their state in the same form. This module
holds what differs for FMI 3.0: the ``modelDescription.xml`` writer (``instantiationToken``, typed
variables ``Float64``/``Int32``/``Boolean``, the independent variable ``time``, the 3.0 capability
flags), the layer's files, ``sources/buildDescription.xml`` and ``FMU_TIME_VR`` in the generated
``variables.h``.

:func:`fmi_layer` gives an exporter the :class:`FmiLayer` of a version. The standard FMI 3.0 headers
come, as the FMI 2.0 ones, from fmpy's ``c-code/`` folder (:func:`fmi3_headers_dir`); the binary is
compiled with them, but ``sources/`` does not hold them (FMI 3.0, section 2.5: the importer provides
``fmi3Functions.h``, ``fmi3FunctionTypes.h`` and ``fmi3PlatformTypes.h``). The FMI 2.0 headers are in
``sources/``: the model hooks of ``fmu_layer.h`` are written in their types.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, NamedTuple

from piezobench.errors import FmuBuildError
from piezobench.fmus import export as fx

__all__ = ["FmiLayer", "build_description_xml", "fmi_layer", "fmi3_headers_dir", "model_description_xml3", "time_vr",
           "variables_header3", "FMI_VERSIONS"]

#: the FMI versions the exporters write
FMI_VERSIONS = (2, 3)

_FMI3_HEADERS = ["fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"]
_LAYER3_FILES = ["fmi3_layer.c", "fmu_layer.h", "fmu_common.h"]
_C_SOURCES3 = ["fmi3_layer.c", "model.c"]
_TYPE3 = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


class FmiLayer(NamedTuple):
    """What an exporter needs of one FMI version.

    Attributes
    ----------
    version : int
        2 or 3.
    sources : callable
        ``sources(model_files, identifier)``: the map of ``sources/`` file name -> content: the layer,
        the standard FMI 2.0 headers, ``model_files`` of ``fmus/src`` and (FMI 3.0) the
        ``buildDescription.xml`` of the binary ``identifier``.
    c_sources : list of str
        The C files compiled into the binary (names inside ``sources/``).
    variables_header : callable
        ``variables_header(identifier, variables)``: the text of ``variables.h``.
    model_description : callable
        As :func:`piezobench.fmus.export.model_description_xml` (the GUID is the instantiation token).
    platform : str
        The folder of the binary under ``binaries/`` (FMI 2.0: ``linux64``, FMI 3.0: ``x86_64-linux``).
    """

    version: int
    sources: Callable[[list], dict]
    c_sources: list
    variables_header: Callable[..., str]
    model_description: Callable[..., str]
    platform: str


def fmi3_headers_dir() -> Path:
    """The folder of the standard FMI 3.0 headers (fmpy's ``c-code/``, as for FMI 2.0: not vendored).

    Raises
    ------
    FmuBuildError
        The installed fmpy has no FMI 3.0 headers.
    """
    import fmpy
    folder = fx.fmi2_headers_dir()
    missing = [h for h in _FMI3_HEADERS if not (folder / h).is_file()]
    if missing:
        raise FmuBuildError(f"fmpy {fmpy.__version__} has no FMI 3.0 headers {missing} in {folder}")
    return folder


def build_description_xml(identifier: str, c_sources=tuple(_C_SOURCES3)) -> str:
    """``sources/buildDescription.xml`` of an FMI 3.0 FMU (FMI 3.0, section 2.5): one build configuration
    of the binary ``identifier`` from ``c_sources`` (C99, linked with the math library). Every other
    header is next to them in ``sources/``, found by ``#include "..."`` (no include directory), and no
    preprocessor definition is needed; the standard FMI 3.0 headers are the importer's."""
    files = "".join(f'      <SourceFile name="{name}"/>\n' for name in c_sources)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{identifier}">\n    <SourceFileSet language="C99">\n{files}'
            '    </SourceFileSet>\n    <Library name="m" external="true" description="the C math library (-lm)"/>\n'
            '  </BuildConfiguration>\n</fmiBuildDescription>\n')


def _sources3(model_files: list, identifier: str) -> dict:
    """``sources/`` of an FMI 3.0 FMU: the FMI 3.0 layer, the FMI 2.0 headers (whose types the model hooks
    of ``fmu_layer.h`` are written in), ``model_files`` and ``buildDescription.xml``; not the FMI 3.0
    headers (checked to be installed: the binary is compiled with them)."""
    fmi3_headers_dir()
    files = fx.read_sources(_LAYER3_FILES + model_files)
    files["buildDescription.xml"] = build_description_xml(identifier).encode()
    return files


def time_vr(variables) -> int:
    """The value reference of the independent variable ``time``: one above the model's highest."""
    return max(v.vr for v in variables) + 1


def variables_header3(identifier: str, variables) -> str:
    """``variables.h`` of the FMI 3.0 build: the FMI 2.0 one with ``FMU_TIME_VR`` (:func:`time_vr`)."""
    text = fx.variables_header(identifier, variables)
    guard = "#endif /* VARIABLES_H */"
    define = f"/* the independent variable time (FMI 3.0 layer) */\n#define FMU_TIME_VR {time_vr(variables)}u\n\n"
    return text.replace(guard, define + guard, 1)


def model_description_xml3(identifier: str, token: str, description: str, variables, *, starts: dict, units: bool,
                           stop_time: float, step_size: float) -> str:
    """``modelDescription.xml`` of an FMI 3.0 Co-Simulation FMU.

    Parameters
    ----------
    identifier : str
        Model name and model identifier.
    token : str
        The instantiation token (the content GUID, or its placeholder while it is hashed).
    description : str
        The model's description.
    variables : list of Variable
        The model's variables, written as ``Float64``, ``Int32`` or ``Boolean``, after the independent
        variable ``time`` (value reference :func:`time_vr`).
    starts : dict
        Variable name -> start value text.
    units : bool
        Write the SI units (m with display unit um, s, V).
    stop_time, step_size : float
        The default experiment, s.

    Returns
    -------
    str
        The XML text.
    """
    q = fx.quote_attribute
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="3.0" modelName={q(identifier)} instantiationToken="{token}"',
             f'  description={q(description)}',
             '  generationTool="piezobench fmus.fmi3" variableNamingConvention="flat">',
             f'  <CoSimulation modelIdentifier="{identifier}" needsExecutionTool="false"'
             ' canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUState="true" canSerializeFMUState="true"'
             ' providesDirectionalDerivatives="false" providesAdjointDerivatives="false"'
             ' providesPerElementDependencies="false" canHandleVariableCommunicationStepSize="true"'
             ' maxOutputDerivativeOrder="0" providesIntermediateUpdate="false" mightReturnEarlyFromDoStep="false"'
             ' canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false"'
             ' providesEvaluateDiscreteStates="false"/>']
    lines += fx.units_to_variables(units, stop_time, step_size)
    lines += [f'    <Float64 name="time" valueReference="{time_vr(variables)}" causality="independent"'
              f' variability="continuous"{" unit=" + q("s") if units else ""}'
              ' description="simulation time, s (the independent variable)"/>']
    outputs, initial_unknowns = [], []
    for name, vr, vtype, caus, var, initial, unit, disp, desc in variables:
        attrs = f'name="{name}" valueReference="{vr}" causality="{caus}" variability="{var}"'
        if initial is not None and not (caus == "parameter" and initial == "exact"):
            attrs += f' initial="{initial}"'
        if unit and units:
            attrs += f' unit="{unit}"' + (f' displayUnit="{disp}"' if disp else "")
        if name in starts:
            attrs += f' start="{starts[name]}"'
        lines.append(f'    <{_TYPE3[vtype]} {attrs} description={q(desc)}/>')
        if caus == "output":
            outputs.append(vr)
            initial_unknowns.append(vr)
        elif caus == "calculatedParameter":
            initial_unknowns.append(vr)
    lines += ['  </ModelVariables>', '  <ModelStructure>']
    lines += [f'    <Output valueReference="{vr}" dependencies=""/>' for vr in outputs]
    lines += [f'    <InitialUnknown valueReference="{vr}" dependencies=""/>' for vr in initial_unknowns]
    lines += ['  </ModelStructure>', '</fmiModelDescription>', '']
    return "\n".join(lines)


def fmi_layer(version: int) -> FmiLayer:
    """The :class:`FmiLayer` of FMI ``version`` (2 or 3).

    Raises
    ------
    FmuBuildError
        Another version.
    """
    from fmpy import platform, platform_tuple
    if version == 2:
        return FmiLayer(2, lambda names, identifier: fx.read_sources(fx.LAYER_FILES + names), fx.C_SOURCES,
                        fx.variables_header, fx.model_description_xml, platform)
    if version == 3:
        return FmiLayer(3, _sources3, _C_SOURCES3, variables_header3, model_description_xml3, platform_tuple)
    raise FmuBuildError(f"FMI version {version!r} is not exported, expected one of {FMI_VERSIONS}")
