"""The closed loop of a scenario as an SSP 1.0 archive: the plant FMU and the controller FMU, connected.

``write_ssp(path, plant_fmu, controller_fmu, ...)`` writes ``loop.ssp`` (the testbench's
:func:`piezobench.testbench.interop.export_ssp` hands it a scenario's two FMUs and loop numbers; this
module imports nothing of the testbench), a zip archive of

* ``SystemStructure.ssd`` -- one system ``loop`` with the components ``controller``
  (``resources/BimorphController.fmu``, :mod:`piezobench.fmus.controller_export`) and ``plant``
  (``resources/BimorphPlant.fmu``, the scenario's truth plant) and the connections

  ==============  ================================  =====================================
  id              from                              to
  ==============  ================================  =====================================
  measurement     plant.tip_displacement (m)        controller.y_measured
  voltage         controller.V (V)                  plant.V
  reference       loop.reference (system input, m)  controller.reference  (``system`` only)
  tip             plant.tip_displacement (m)        loop.tip_displacement (``system`` only)
  ==============  ================================  =====================================

  Where the reference enters is ``reference_input`` (:data:`REFERENCE_INPUTS`), since the masters
  disagree: ``"system"`` gives the system an input connector ``reference`` and an output
  ``tip_displacement``, connected to the components (SSP 1.0 allows it; fmpy.ssp runs it, OMSimulator
  did in issue 22's trial, ecos 0.7.2 refuses a connection to or from the system, "No element named: "). ``"controller"``
  has component-to-component connections only; the reference is the controller FMU's own input
  ``controller.reference``, given its initial value r(0) by a parameter binding (an inline parameter set
  named ``reference``; SSP 1.0 lets a binding set the start value of an FMU input) and set by the master
  during the run. The controller's ``reference`` is then not one of the component's connectors: fmpy.ssp
  writes every listed input connector before each step, and an unconnected one would hold it at 0.

  The system's annotations are, first (OMSimulator reads only the first), ``org.openmodelica``: a
  fixed-step master (``oms-ma``) at the loop period, which OMSimulator needs to import the system as a
  weakly coupled (co-simulation) one; and ``org.piezobench.loop`` with what SSP 1.0 has no element for:
  the communication step, the amplifier limits and slew rate, the computation delay (inside the
  controller FMU), the master order and where the reference enters. The root element carries no
  annotation (OMSimulator refuses one: "wrong xml schema detected"). Units and the default experiment
  (0 to the scenario's duration) close the description;
* ``resources/`` -- the two FMUs.

There is no amplifier component: the plant FMU clamps its input to the identified range
(``input_min``/``input_max``, 0-60 V), which equals the default amplifier range. A scenario whose
amplifier is narrower or slew-limited is exported with those limits in the annotation only, and a tool
running the archive then applies the plant's clamp alone. The testbench's sensor (noise, resolution,
bandwidth) is not part of the archive either: the measurement is the true tip displacement.

Master order: the testbench steps the controller first and then the plant with the controller's new
``V`` (Gauss-Seidel): that reproduces :func:`piezobench.testbench.cosim.run_loop`. A master that steps
both FMUs on the outputs of the previous communication point (Jacobi: fmpy.ssp, ecos, OMSimulator's
``oms-ma``) applies each command one loop period later, i.e. adds one sample of computation delay.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

from piezobench.atomic import write_bytes_atomic
from piezobench.errors import FmuBuildError
from piezobench.fmus.export import quote_attribute, writable_target, zip_member

__all__ = ["write_ssp", "connections", "REFERENCE_INPUTS", "SSD_NAMESPACE", "OMS_NAMESPACE", "LOOP_ANNOTATION_TYPE",
           "OMS_ANNOTATION_TYPE", "REFERENCE_PARAMETER_SET"]

SSD_NAMESPACE = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NAMESPACE = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NAMESPACE = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
#: the namespace OMSimulator declares for its ``oms:`` annotations (it matches the prefix, not the URI)
OMS_NAMESPACE = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
#: the annotation that documents the loop's step, amplifier, master order and reference input
LOOP_ANNOTATION_TYPE = "org.piezobench.loop"
#: OMSimulator's vendor annotation; the system's first annotation must be this one
OMS_ANNOTATION_TYPE = "org.openmodelica"
#: ``oms-ma``'s tolerances: the value OMSimulator writes by default (its fixed-step master does not use
#: them for co-simulation FMUs, and both FMUs step exactly)
_OMS_TOLERANCE = 1e-4
_LOOP_NAMESPACE = "urn:piezobench:loop:1"

#: where the reference enters the loop (``export-ssp --reference-input``): the controller FMU's own input,
#: or a system input connector
REFERENCE_INPUTS = ("controller", "system")
#: the name of the inline parameter set that gives ``controller.reference`` its initial value
REFERENCE_PARAMETER_SET = "reference"

_PLANT_RESOURCE = "resources/BimorphPlant.fmu"
_CONTROLLER_RESOURCE = "resources/BimorphController.fmu"

#: (connection id, start element, start connector, end element, end connector); "" is the system
_LOOP_CONNECTIONS = (
    ("measurement", "plant", "tip_displacement", "controller", "y_measured"),
    ("voltage", "controller", "V", "plant", "V"),
)
_SYSTEM_CONNECTIONS = (
    ("reference", "", "reference", "controller", "reference"),
    ("tip", "plant", "tip_displacement", "", "tip_displacement"),
)


def connections(reference_input: str) -> tuple:
    """The archive's connections for ``reference_input`` (:data:`REFERENCE_INPUTS`).

    Returns
    -------
    tuple of (id, start element, start connector, end element, end connector)
        ``""`` as an element is the system itself.
    """
    _check_reference_input(reference_input)
    return _LOOP_CONNECTIONS + (_SYSTEM_CONNECTIONS if reference_input == "system" else ())


def _check_reference_input(reference_input: str) -> None:
    if reference_input not in REFERENCE_INPUTS:
        raise FmuBuildError(f"reference input: found {reference_input!r}, expected one of {', '.join(REFERENCE_INPUTS)}")


def _connector(name: str, kind: str, unit: str) -> str:
    return f'<ssd:Connector name="{name}" kind="{kind}"><ssc:Real unit="{unit}"/></ssd:Connector>'


def _connectors(items) -> str:
    return "<ssd:Connectors>" + "".join(_connector(*c) for c in items) + "</ssd:Connectors>"


def _reference_binding(reference_start_m: float) -> list[str]:
    """The controller's parameter binding: ``reference`` starts at ``reference_start_m``."""
    return [
        "        <ssd:ParameterBindings>",
        "          <ssd:ParameterBinding>",
        "            <ssd:ParameterValues>",
        f'              <ssv:ParameterSet xmlns:ssv="{SSV_NAMESPACE}" version="1.0" name="{REFERENCE_PARAMETER_SET}">',
        "                <ssv:Parameters>",
        f'                  <ssv:Parameter name="reference"><ssv:Real value="{float(reference_start_m)!r}" unit="m"/>'
        "</ssv:Parameter>",
        "                </ssv:Parameters>",
        "              </ssv:ParameterSet>",
        "            </ssd:ParameterValues>",
        "          </ssd:ParameterBinding>",
        "        </ssd:ParameterBindings>",
    ]


def _oms_annotation(step_size_s: float) -> list[str]:
    """OMSimulator's fixed-step master at ``step_size_s``.

    The element names are OMSimulator's own (``src/OMSimulatorLib/ssd/Tags.cpp`` of OpenModelica/OMSimulator:
    ``oms:Annotations``, ``oms:SimulationInformation``, ``oms:FixedStepMaster``). ``Model::getSystemType``
    reads the first ``ssc:Annotation`` of the system's ``ssd:Annotations``, of type ``org.openmodelica``,
    and makes the system a weakly coupled one (``oms_system_wc``) when ``oms:FixedStepMaster`` has a
    ``description``; without it the system type is none and the import fails ("[NewSystem] internal
    error"). ``SystemWC::importFromSSD_SimulationInformation`` reads ``description`` (``oms-ma``: the fixed
    step master), ``stepSize``, ``absoluteTolerance`` (older releases) and ``relativeTolerance``.
    """
    tol = repr(_OMS_TOLERANCE)
    return [
        f'      <ssc:Annotation type="{OMS_ANNOTATION_TYPE}">',
        "        <oms:Annotations>",
        "          <oms:SimulationInformation>",
        f'            <oms:FixedStepMaster description="oms-ma" stepSize="{float(step_size_s)!r}"'
        f' absoluteTolerance="{tol}" relativeTolerance="{tol}"/>',
        "          </oms:SimulationInformation>",
        "        </oms:Annotations>",
        "      </ssc:Annotation>",
    ]


def _loop_annotation(*, step_size_s: float, amplifier, delay_samples: int, controller: str,
                     reference_input: str) -> list[str]:
    """The project's annotation: what SSP 1.0 has no element for."""
    slew = "none" if amplifier.slew_V_per_s is None else repr(float(amplifier.slew_V_per_s))
    where = ("the system input connector reference" if reference_input == "system" else
             f"the controller FMU's input controller.reference (initial value: parameter set"
             f" {REFERENCE_PARAMETER_SET}), set by the master")
    return [
        f'      <ssc:Annotation type="{LOOP_ANNOTATION_TYPE}">',
        f'        <pb:Loop xmlns:pb="{_LOOP_NAMESPACE}" controller={quote_attribute(controller)}'
        f' stepSize_s="{float(step_size_s)!r}" computationDelaySamples="{int(delay_samples)}"'
        f' masterOrder="controller plant" delayInside="controller" referenceInput="{reference_input}"'
        ' note=' + quote_attribute(
            "communication step stepSize_s, the controller's sample time; step the controller, then the plant"
            " with its new V (a master stepping both on the previous outputs adds one sample of delay); the"
            f" reference enters through {where}; the plant clamps V to its identified range, the amplifier"
            " below is not a component") + ">",
        f'          <pb:Amplifier min_V="{float(amplifier.min_V)!r}" max_V="{float(amplifier.max_V)!r}"'
        f' slew_V_per_s="{slew}"/>',
        "        </pb:Loop>",
        "      </ssc:Annotation>",
    ]


def _ssd(*, name: str, description: str, step_size_s: float, stop_time_s: float, amplifier,
         delay_samples: int, controller: str, reference_input: str, reference_start_m: float) -> str:
    on_system = reference_input == "system"
    lines = []
    for cid, start_el, start_c, end_el, end_c in connections(reference_input):
        start = f'startElement="{start_el}" ' if start_el else ""
        end = f'endElement="{end_el}" ' if end_el else ""
        lines.append(f'      <ssd:Connection id="{cid}" {start}startConnector="{start_c}" '
                     f'{end}endConnector="{end_c}"/>')
    controller_connectors = [("y_measured", "input", "m"), ("V", "output", "V")]
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<ssd:SystemStructureDescription xmlns:ssd="{SSD_NAMESPACE}" xmlns:ssc="{SSC_NAMESPACE}"',
        f'    xmlns:oms="{OMS_NAMESPACE}"',
        f'    version="1.0" name={quote_attribute(name)} description={quote_attribute(description)}'
        ' generationTool="piezobench fmus.ssp">',
        '  <ssd:System name="loop" description="the scenario\'s closed loop: controller -> plant -> measurement">',
        *(["    " + _connectors([("reference", "input", "m"), ("tip_displacement", "output", "m")])] if on_system else []),
        "    <ssd:Elements>",
        f'      <ssd:Component name="controller" type="application/x-fmu-sharedlibrary" source="{_CONTROLLER_RESOURCE}">',
        "        " + _connectors(([("reference", "input", "m")] if on_system else []) + controller_connectors),
        *([] if on_system else _reference_binding(reference_start_m)),
        "      </ssd:Component>",
        f'      <ssd:Component name="plant" type="application/x-fmu-sharedlibrary" source="{_PLANT_RESOURCE}">',
        "        " + _connectors([("V", "input", "V"), ("tip_displacement", "output", "m")]),
        "      </ssd:Component>",
        "    </ssd:Elements>",
        "    <ssd:Connections>",
        *lines,
        "    </ssd:Connections>",
        "    <ssd:Annotations>",
        *_oms_annotation(step_size_s),
        *_loop_annotation(step_size_s=step_size_s, amplifier=amplifier, delay_samples=delay_samples,
                          controller=controller, reference_input=reference_input),
        "    </ssd:Annotations>",
        "  </ssd:System>",
        "  <ssd:Units>",
        '    <ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit>',
        '    <ssc:Unit name="V"><ssc:BaseUnit kg="1" m="2" s="-3" A="-1"/></ssc:Unit>',
        "  </ssd:Units>",
        f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{float(stop_time_s)!r}"/>',
        "</ssd:SystemStructureDescription>",
        "",
    ])


def _target(path) -> Path:
    """``path`` checked to be a regular file or a new path, its folder created."""
    return writable_target(Path(path), "the SSP archive")


def write_ssp(path, plant_fmu, controller_fmu, *, name: str, description: str, step_size_s: float,
              stop_time_s: float, amplifier, delay_samples: int, controller: str, reference_input: str,
              reference_start_m: float) -> Path:
    """Pack two FMUs and their connections into an SSP 1.0 archive (written atomically).

    Parameters
    ----------
    path : str or Path
        The .ssp file to write (a regular file or a new path).
    plant_fmu, controller_fmu : str or Path
        BimorphPlant.fmu and BimorphController.fmu.
    name, description : str
        Of the system structure (the scenario's).
    step_size_s, stop_time_s : float
        Communication step (the loop period) and the default experiment's stop time, s.
    amplifier : object
        Its ``min_V``, ``max_V`` and ``slew_V_per_s`` (V, V/s; None: unlimited) are documented in the loop
        annotation (the scenario's ``AmplifierConfig``).
    delay_samples : int
        The controller FMU's computation delay, documented in the annotation.
    controller : str
        Controller id, documented in the annotation.
    reference_input : str
        Where the reference enters (:data:`REFERENCE_INPUTS`): ``"controller"``, the controller FMU's input
        (no system connectors), or ``"system"``, a system input connector connected to it.
    reference_start_m : float
        The reference at the start time, m: the initial value of ``controller.reference`` in the
        ``"controller"`` variant (not written in the ``"system"`` one, whose input the master sets).

    Returns
    -------
    Path

    Raises
    ------
    FmuBuildError
        An unknown ``reference_input``, or the archive cannot be written.
    """
    _check_reference_input(reference_input)
    path = _target(path)
    ssd = _ssd(name=name, description=description, step_size_s=step_size_s, stop_time_s=stop_time_s,
               amplifier=amplifier, delay_samples=delay_samples, controller=controller,
               reference_input=reference_input, reference_start_m=reference_start_m)
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as zf:
        for member, data in (("SystemStructure.ssd", ssd.encode()), (_CONTROLLER_RESOURCE, Path(controller_fmu).read_bytes()),
                             (_PLANT_RESOURCE, Path(plant_fmu).read_bytes())):
            zf.writestr(zip_member(member, 0o644), data)
    try:
        write_bytes_atomic(path, archive.getvalue())
    except OSError as e:
        raise FmuBuildError(f"cannot write the SSP archive to {path}: {e}") from e
    return path
