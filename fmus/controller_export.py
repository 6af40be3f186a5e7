"""Export a scenario's designed discrete controller as an FMI 2.0 Co-Simulation FMU.

``export_controller_fmu(plan, path)`` writes ``BimorphController.fmu`` from a :class:`ControllerPlan`, the
controller's plain numbers (the testbench makes one from a scenario's design:
:func:`piezobench.testbench.interop.controller_plan`; this package imports nothing of the testbench). It is
built like the plant FMU (:mod:`piezobench.fmus.export`: the same generic FMI layer, content-hash
GUID, atomic write) from ``fmus/src/controller/`` and two GENERATED headers: ``variables.h`` from
:data:`CONTROLLER_VARIABLES` (which ``modelDescription.xml`` is written from too) and
``controller_data.h`` (the numbers of the controller).

The FMU is the Python block of :mod:`piezobench.testbench.controllers` at the loop period:

* inputs ``reference`` and ``y_measured`` (m), output ``V`` (V, the command before the amplifier);
* its own clock at the scenario's loop period T: sample k at ``startTime + k T`` is computed by the
  communication step during which it falls (a sample at the step's end, to within ``1e-4 T``, by the next
  one) and ``V`` is held between samples, so any step pattern works
  (``canHandleVariableCommunicationStepSize`` is true): steps of T, a master's shortened last step, steps
  that drift by some ulps, shorter or longer steps (with the inputs held over each step);
* no direct feedthrough: the ``V`` read after ``fmi2DoStep(t_k, h)`` is the command computed from the
  inputs set before that step, so a master that steps the controller and then the plant (with that
  ``V``) reproduces the testbench's loop (:func:`piezobench.testbench.cosim.run_loop`) exactly;
* the scenario's ``[loop] computation_delay_samples`` d: ``V`` after the step of t_k is the command of
  t_{k-d} (0 V before), so the importer adds no delay of its own;
* ``hinf_cancel`` (and a ``[[controller]]`` with ``cancel = true``, and ``cancel_only``): the hysteresis
  canceller on the design model's Everett table, dead-band and memory capacity, solved exactly as
  ``PreisachOperator.track`` does. Its memory follows the command it computes (clamped to the
  identified range), not the amplifier's output, as the Python block: with amplifier limits inside
  that range or a slew limit the two can differ while the amplifier saturates or slews.

The linear part is stepped in the dense form it is designed in (``CompiledDesign.feedback``, the
Tustin realisation of a ``tf`` controller, the matrices of an ``ss_discrete`` one); the Python block
steps a similar (modal) form of the same matrices, so the two agree to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from piezobench import defaults as D
from piezobench.errors import FmuBuildError
from piezobench.fmus.export import (EXPORTER_VERSION, GUID_PLACEHOLDER, Variable, build_fmu_archive, c_array,
                                    c_double, cflags_key, check_everett, content_guid, fmu_target, guid_define)
from piezobench.fmus.fmi3 import fmi_layer

__all__ = ["CONTROLLER_IDENTIFIER", "CONTROLLER_VARIABLES", "ControllerPlan", "export_controller_fmu"]

CONTROLLER_IDENTIFIER = "BimorphController"
_CONTROLLER_FILES = ["controller/model.c", "controller/config.h", "preisach.h"]

#: the controller FMU's variables (value references are the FMU's interface: never renumber one)
CONTROLLER_VARIABLES = [Variable(*v) for v in (
    ("reference", 0, "Real", "input", "continuous", None, "m", "um",
     "reference tip displacement r(t_k), read by the next fmi2DoStep"),
    ("y_measured", 1, "Real", "input", "continuous", None, "m", "um",
     "measured tip displacement y(t_k), read by the next fmi2DoStep"),
    ("V", 2, "Real", "output", "discrete", "calculated", "V", None,
     "voltage command for the amplifier computed by the last step (of the inputs computation_delay_samples "
     "steps earlier; 0 before), to be held over the next loop period"),
    ("V_hat", 3, "Real", "output", "discrete", "calculated", "V", None,
     "output of the linear part of the last step: the wanted effective voltage (with the canceller), "
     "else the command itself, before the computation delay"),
    ("loop_period", 10, "Real", "calculatedParameter", "fixed", "calculated", "s", None,
     "the controller's sample time: sample k at startTime + k loop_period (the default step size)"),
    ("computation_delay_samples", 11, "Integer", "calculatedParameter", "fixed", "calculated", None, None,
     "samples between the inputs and the output V computed from them, beyond the step itself"),
    ("n_states", 12, "Integer", "calculatedParameter", "fixed", "calculated", None, None,
     "states of the linear part"),
    ("canceller", 13, "Boolean", "calculatedParameter", "fixed", "calculated", None, None,
     "true: the linear part's output goes through the hysteresis canceller (design model's Everett table)"),
    ("feedback", 14, "Boolean", "calculatedParameter", "fixed", "calculated", None, None,
     "true: the linear part acts on r - y_measured; false: on r alone (feed-forward, y_measured unused)"),
)]


@dataclass(frozen=True)
class ControllerPlan:
    """The numbers of one controller of a scenario, as the controller FMU bakes them in.

    Attributes
    ----------
    name : str
        Controller id (built-in or ``[[controller]]`` name).
    A, B, C, D : ndarray
        Discrete linear part, shapes (n, n), (n,), (n,), scalar; input um, output V; n may be 0
        (a static gain).
    feedback : bool
        The input of the linear part is r - y_meas (True) or r (False), um.
    loop_period_s : float
        Sample time of the controller's clock (the FMU's default communication step), s.
    delay_samples : int
        Computation delay inside the FMU, samples.
    canceller : object or None
        What the canceller is made of: any object with ``everett`` (an Everett table, volts of V_eff),
        ``deadband_V`` and ``memory_capacity`` (the design model's ``models.plant.PlantSpec``).
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    feedback: bool
    loop_period_s: float
    delay_samples: int
    canceller: object | None


def _data_header_body(plan: ControllerPlan) -> str:
    """``controller_data.h`` without the GUID: every number of the controller."""
    n, d = plan.A.shape[0], plan.delay_samples
    if not (math.isfinite(plan.loop_period_s) and plan.loop_period_s > 0):
        raise FmuBuildError(f"controller {plan.name}: the loop period must be finite and > 0, got {plan.loop_period_s!r}")
    if not 0 <= d <= 100000:
        raise FmuBuildError(f"controller {plan.name}: computation_delay_samples must be in [0, 100000], got {d}")
    A = plan.A if n else np.zeros((1, 1))
    B, C = (v if n else np.zeros(1) for v in (plan.B, plan.C))
    rows = ",\n    ".join(c_array(r) for r in A)
    defines = [f"#define CTRL_N_STATES {n}", f"#define CTRL_N_STATES_ALLOC {max(n, 1)}",
               f"#define CTRL_FEEDBACK {int(plan.feedback)}", f"#define CTRL_CANCEL {int(plan.canceller is not None)}",
               f"#define CTRL_DELAY_SAMPLES {d}", f"#define CTRL_DELAY_ALLOC {max(d, 1)}",
               f"#define CTRL_LOOP_PERIOD_S {c_double(plan.loop_period_s)}", f"#define CTRL_D {c_double(plan.D)}"]
    tables = [f"static const double CTRL_A[CTRL_N_STATES_ALLOC][CTRL_N_STATES_ALLOC] = {{\n    {rows}\n}};",
              f"static const double CTRL_B[CTRL_N_STATES_ALLOC] = {c_array(B)};",
              f"static const double CTRL_C[CTRL_N_STATES_ALLOC] = {c_array(C)};"]
    if plan.canceller is not None:
        model = plan.canceller  # the design model: its own Everett table, dead-band and memory capacity
        ev = check_everett(model.everett, model.deadband_V, model.memory_capacity)
        defines += [f"#define CTRL_N_NODES {len(ev['nodes'])}", f"#define CTRL_INPUT_MIN_V {c_double(ev['lo'])}",
                    f"#define CTRL_INPUT_MAX_V {c_double(ev['hi'])}", f"#define CTRL_DEADBAND_V {c_double(ev['deadband'])}",
                    f"#define CTRL_MEMORY_CAPACITY {ev['cap']}"]
        values = ",\n    ".join(c_array(r) for r in ev["values"])
        tables += ["/* the design model's Everett function F(alpha = nodes[i], beta = nodes[j]) for i >= j, volts */",
                   f"static const double CTRL_EVERETT_NODES_V[CTRL_N_NODES] = {c_array(ev['nodes'])};",
                   f"static const double CTRL_EVERETT_VALUES_V[CTRL_N_NODES][CTRL_N_NODES] = {{\n    {values}\n}};"]
    nl = "\n"
    return f"""/* controller_data.h -- GENERATED by fmus/controller_export.py for controller {plan.name!r}.
 * DO NOT EDIT: re-export instead (fmus.controller_export.export_controller_fmu).
 */
#ifndef CONTROLLER_DATA_H
#define CONTROLLER_DATA_H

{nl.join(defines)}

#endif /* CONTROLLER_DATA_H */

/* the tables: only in the translation unit that defines CTRL_DATA_TABLES (model.c) */
#if defined(CTRL_DATA_TABLES) && !defined(CTRL_DATA_TABLES_DEFINED)
#define CTRL_DATA_TABLES_DEFINED

/* x[k+1] = A x[k] + B u[k], V_hat[k] = C x[k] + D u[k]; u in um, V_hat in V */
{nl.join(tables)}

#endif /* CTRL_DATA_TABLES */
"""


def export_controller_fmu(plan: ControllerPlan, path, *, fmi_version: int = D.FMI_VERSION) -> Path:
    """Write a controller as an FMI 2.0 (or 3.0) Co-Simulation FMU (``BimorphController``).

    Parameters
    ----------
    plan : ControllerPlan
        The controller (:func:`controller_plan`).
    path : str or Path
        Target .fmu file; an existing directory, or a path written with a trailing slash, means
        ``<directory>/BimorphController.fmu``.
    fmi_version : int
        2 or 3: the FMI version (:mod:`piezobench.fmus.fmi3`), from the same model sources.

    Returns
    -------
    Path
        The .fmu file (reused if it already holds the same content hash, the GUID).

    Raises
    ------
    FmuBuildError
        Non-finite controller data, an invalid Everett table, a target that is not a regular file or
        a new path, no C compiler, or a compile error.
    """
    for what, m in (("A", plan.A), ("B", plan.B), ("C", plan.C), ("D", plan.D)):
        if not np.all(np.isfinite(m)):
            raise FmuBuildError(f"controller {plan.name}: non-finite entries in {what}")
    layer = fmi_layer(fmi_version)
    body = _data_header_body(plan)
    path = fmu_target(path, CONTROLLER_IDENTIFIER)
    files = layer.sources(_CONTROLLER_FILES, CONTROLLER_IDENTIFIER)
    files["variables.h"] = layer.variables_header(CONTROLLER_IDENTIFIER, CONTROLLER_VARIABLES).encode()
    kind = ("feedback on r - y" if plan.feedback else "feed-forward on r") + \
        (" behind the hysteresis canceller" if plan.canceller is not None else "")
    description = (f"piezobench controller {plan.name!r}: {plan.A.shape[0]}-state discrete {kind}, "
                   f"sample time {plan.loop_period_s!r} s, computation delay {plan.delay_samples} samples")
    xml_template = layer.model_description(
        CONTROLLER_IDENTIFIER, GUID_PLACEHOLDER, description, CONTROLLER_VARIABLES,
        starts={"reference": "0.0", "y_measured": "0.0"}, units=True,
        stop_time=1.0, step_size=plan.loop_period_s)
    parts = [EXPORTER_VERSION.encode(), body.encode(), xml_template.encode(), cflags_key()]
    parts += [name.encode() + b"\0" + files[name] for name in sorted(files)]
    guid = content_guid(*parts)
    files["controller_data.h"] = (body + guid_define(guid)).encode()
    return build_fmu_archive(CONTROLLER_IDENTIFIER, files, xml_template.replace(GUID_PLACEHOLDER, guid), path,
                             layer.c_sources, layer.platform)
