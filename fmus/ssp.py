"""The closed loop of a scenario as an SSP 1.0 archive: the plant FMU and the controller FMU, connected.

``write_ssp(path, plant_fmu, controller_fmu, ...)`` writes ``loop.ssp`` (the testbench's
:func:`piezobench.testbench.interop.export_ssp` hands it a scenario's two FMUs and loop numbers; this
module imports nothing of the testbench), a zip archive of

* ``SystemStructure.ssd`` -- one system ``loop`` with the components ``controller``
  (``resources/BimorphController.fmu``, :mod:`piezobench.fmus.controller_export`) and ``plant``
  (``resources/BimorphPlant.fmu``, the scenario's truth plant),
  and the connections

  ==============  ================================  =====================================
  id              from                              to
  ==============  ================================  =====================================
  reference       loop.reference (system input, m)  controller.reference
  measurement     plant.tip_displacement (m)        controller.y_measured
  voltage         controller.V (V)                  plant.V
  tip             plant.tip_displacement (m)        loop.tip_displacement (system output)
  ==============  ================================  =====================================

  the units, the default experiment (0 to the scenario's duration) and an annotation of type
  ``org.piezobench.loop`` with what SSP 1.0 has no element for: the communication step (the loop
  period, the only step the controller FMU accepts), the amplifier limits and slew rate, the
  computation delay (inside the controller FMU) and the master order;
* ``resources/`` -- the two FMUs.

There is no amplifier component: the plant FMU clamps its input to the identified range
(``input_min``/``input_max``, 0-60 V), which equals the default amplifier range. A scenario whose
amplifier is narrower or slew-limited is exported with those limits in the annotation only, and a tool
running the archive then applies the plant's clamp alone. The testbench's sensor (noise, resolution,
bandwidth) is not part of the archive either: the measurement is the true tip displacement.

Master order: the testbench steps the controller first and then the plant with the controller's new
``V`` (Gauss-Seidel): that reproduces :func:`piezobench.testbench.cosim.run_loop`. A master that steps
both FMUs on the outputs of the previous communication point (Jacobi, e.g. ``fmpy.ssp``) applies each
command one loop period later, i.e. adds one sample of computation delay.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

from piezobench.atomic import write_bytes_atomic
from piezobench.errors import FmuBuildError
from piezobench.fmus.export import quote_attribute, writable_target, zip_member

__all__ = ["write_ssp", "CONNECTIONS", "SSD_NAMESPACE", "LOOP_ANNOTATION_TYPE"]

SSD_NAMESPACE = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NAMESPACE = "http://ssp-standard.org/SSP1/SystemStructureCommon"
#: the annotation that documents the loop's step, amplifier and master order
LOOP_ANNOTATION_TYPE = "org.piezobench.loop"
_LOOP_NAMESPACE = "urn:piezobench:loop:1"

_PLANT_RESOURCE = "resources/BimorphPlant.fmu"
_CONTROLLER_RESOURCE = "resources/BimorphController.fmu"

#: (connection id, start element, start connector, end element, end connector); "" is the system
CONNECTIONS = (
    ("reference", "", "reference", "controller", "reference"),
    ("measurement", "plant", "tip_displacement", "controller", "y_measured"),
    ("voltage", "controller", "V", "plant", "V"),
    ("tip", "plant", "tip_displacement", "", "tip_displacement"),
)


def _connector(name: str, kind: str, unit: str) -> str:
    return f'<ssd:Connector name="{name}" kind="{kind}"><ssc:Real unit="{unit}"/></ssd:Connector>'


def _ssd(*, name: str, description: str, step_size_s: float, stop_time_s: float, amplifier,
         delay_samples: int, controller: str) -> str:
    def connectors(items) -> str:
        return "<ssd:Connectors>" + "".join(_connector(*c) for c in items) + "</ssd:Connectors>"

    connections = []
    for cid, start_el, start_c, end_el, end_c in CONNECTIONS:
        start = f'startElement="{start_el}" ' if start_el else ""
        end = f'endElement="{end_el}" ' if end_el else ""
        connections.append(f'      <ssd:Connection id="{cid}" {start}startConnector="{start_c}" '
                           f'{end}endConnector="{end_c}"/>')
    slew = "none" if amplifier.slew_V_per_s is None else repr(float(amplifier.slew_V_per_s))
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<ssd:SystemStructureDescription xmlns:ssd="{SSD_NAMESPACE}" xmlns:ssc="{SSC_NAMESPACE}"',
        f'    version="1.0" name={quote_attribute(name)} description={quote_attribute(description)}'
        ' generationTool="piezobench fmus.ssp">',
        '  <ssd:System name="loop" description="the scenario\'s closed loop: controller -> plant -> measurement">',
        "    " + connectors([("reference", "input", "m"), ("tip_displacement", "output", "m")]),
        "    <ssd:Elements>",
        f'      <ssd:Component name="controller" type="application/x-fmu-sharedlibrary" source="{_CONTROLLER_RESOURCE}">',
        "        " + connectors([("reference", "input", "m"), ("y_measured", "input", "m"), ("V", "output", "V")]),
        "      </ssd:Component>",
        f'      <ssd:Component name="plant" type="application/x-fmu-sharedlibrary" source="{_PLANT_RESOURCE}">',
        "        " + connectors([("V", "input", "V"), ("tip_displacement", "output", "m")]),
        "      </ssd:Component>",
        "    </ssd:Elements>",
        "    <ssd:Connections>",
        *connections,
        "    </ssd:Connections>",
        "  </ssd:System>",
        "  <ssd:Units>",
        '    <ssc:Unit name="m"><ssc:BaseUnit m="1"/></ssc:Unit>',
        '    <ssc:Unit name="V"><ssc:BaseUnit kg="1" m="2" s="-3" A="-1"/></ssc:Unit>',
        "  </ssd:Units>",
        f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{float(stop_time_s)!r}"/>',
        "  <ssd:Annotations>",
        f'    <ssc:Annotation type="{LOOP_ANNOTATION_TYPE}">',
        f'      <pb:Loop xmlns:pb="{_LOOP_NAMESPACE}" controller={quote_attribute(controller)}'
        f' stepSize_s="{float(step_size_s)!r}" computationDelaySamples="{int(delay_samples)}"'
        ' masterOrder="controller plant"'
        ' delayInside="controller"'
        ' note="fixed communication step stepSize_s (the controller rejects others); step the controller,'
        ' then the plant with its new V (a master stepping both on the previous outputs adds one sample of'
        ' delay); the plant clamps V to its identified range, the amplifier below is not a component">',
        f'        <pb:Amplifier min_V="{float(amplifier.min_V)!r}" max_V="{float(amplifier.max_V)!r}"'
        f' slew_V_per_s="{slew}"/>',
        "      </pb:Loop>",
        "    </ssc:Annotation>",
        "  </ssd:Annotations>",
        "</ssd:SystemStructureDescription>",
        "",
    ])


def _target(path) -> Path:
    """``path`` checked to be a regular file or a new path, its folder created."""
    return writable_target(Path(path), "the SSP archive")


def write_ssp(path, plant_fmu, controller_fmu, *, name: str, description: str, step_size_s: float,
              stop_time_s: float, amplifier, delay_samples: int, controller: str) -> Path:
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

    Returns
    -------
    Path
    """
    path = _target(path)
    ssd = _ssd(name=name, description=description, step_size_s=step_size_s, stop_time_s=stop_time_s,
               amplifier=amplifier, delay_samples=delay_samples, controller=controller)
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
