"""A scenario's controller, and its whole loop, for other tools: the plain numbers :mod:`piezobench.fmus` builds from.

:func:`controller_plan` turns one controller of a scenario (a registered kind, :mod:`.kinds`, or a
``[[controller]]``) and the scenario's design into a :class:`~piezobench.fmus.controller_export.ControllerPlan`:
the matrices the Python loop runs (:func:`.runner.controller_matrices`), or the static inverse gain of a
feed-forward kind, and the design model's Everett table when the controller sits behind the canceller.
:func:`export_ssp` writes the scenario's closed loop (plant FMU + controller FMU) as an SSP 1.0 archive.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from piezobench import defaults as D
from piezobench.errors import FmuBuildError
from piezobench.fmus.controller_export import ControllerPlan, export_controller_fmu
from piezobench.fmus.export import output_target
from piezobench.fmus.ssp import write_ssp
from piezobench.testbench import kinds, runner
from piezobench.testbench.config import Scenario
from piezobench.testbench.designcache import CompiledDesign

__all__ = ["controller_plan", "export_ssp"]


def controller_plan(sc: Scenario, name: str, design: CompiledDesign) -> ControllerPlan:
    """The :class:`ControllerPlan` of controller ``name`` of scenario ``sc`` on its design.

    The same controller as :func:`piezobench.testbench.runner.build_controller` builds: an exportable
    registered kind (``ControllerKind.exportable``) or a ``[[controller]]`` of the scenario (a ``tf`` is
    discretised by Tustin through a balanced realisation, ``ss_discrete`` as given).

    Parameters
    ----------
    sc : Scenario
    name : str
    design : CompiledDesign
        The scenario's design (:func:`.runner.design_of`).

    Raises
    ------
    FmuBuildError
        An unknown controller id, or a kind that does not export.
    SynthesisError
        A kind that could not be designed on this design model (``CompiledDesign.undesignable``).
    """
    spec, kind = sc.controller_spec(name), kinds.get(name)
    if spec is None and (kind is None or not kind.exportable):
        known = sorted({k.id for k in kinds.kinds() if k.exportable} | {c.name for c in sc.custom_controllers})
        raise FmuBuildError(f"scenario {sc.name!r} has no exportable controller {name!r} (known: {', '.join(known)})")
    design.require((name,))  # never the static inverse in its place (runner.design_of names the key)
    matrices = runner.controller_matrices(sc, name, design)
    feedback = matrices is not None
    if feedback:
        A, B, C, D = matrices
    else:  # a feed-forward kind: the static inverse gain
        A, B, C, D = np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0 / design.g0_um_per_V
    canceller = kinds.scenario_canceller(sc, name)
    if canceller == "prandtl_ishlinskii":
        raise FmuBuildError(f"scenario {sc.name!r}: {name} runs behind the Prandtl-Ishlinskii canceller "
                            f"(controller_options.{name}.canceller), which the controller FMU does not carry "
                            "(it carries the Preisach canceller only)")
    cancels = canceller == "preisach"
    A = np.atleast_2d(np.asarray(A, dtype=float)) if np.size(A) else np.zeros((0, 0))
    n = A.shape[0]
    return ControllerPlan(name=name, A=A.reshape(n, n), B=np.asarray(B, dtype=float).reshape(n),
                          C=np.asarray(C, dtype=float).reshape(n),
                          D=float(np.asarray(D, dtype=float).reshape(-1)[0]), feedback=feedback,
                          loop_period_s=float(sc.loop_period_s), delay_samples=int(sc.loop.computation_delay_samples),
                          canceller=design.model if cancels else None)


def export_ssp(sc: Scenario, controller: str, path, design: CompiledDesign | None = None, *,
               reference_input: str = D.SSP_REFERENCE_INPUT) -> Path:
    """Write the closed loop of scenario ``sc`` with one of its controllers as an SSP 1.0 archive.

    Parameters
    ----------
    sc : Scenario
    controller : str
        An exportable kind's id or one of the scenario's ``[[controller]]`` names.
    path : str or Path
        The .ssp file (:func:`piezobench.fmus.ssp.write_ssp`); an existing folder, or a path ending with a
        slash, means ``<folder>/<scenario name>.ssp`` (as the FMU exporters).
    design : CompiledDesign, optional
        The scenario's design; default: designed (or read from the cache) now (:func:`.runner.design_of`).
    reference_input : {"controller", "system"}
        Where the reference enters (:data:`piezobench.fmus.ssp.REFERENCE_INPUTS`): the controller FMU's input,
        initialised to the command's value at t = 0, or a system input connector.

    Returns
    -------
    Path
    """
    path = output_target(path, f"{sc.name}.ssp", "the SSP archive")  # before designing and building anything
    design = runner.design_of(sc, (controller,)) if design is None else design
    plan = controller_plan(sc, controller, design)
    plant = runner.plant_fmu(sc.plant, runner.truth_of(sc, design))
    with tempfile.TemporaryDirectory(prefix="piezobench_ssp_") as tmp:
        ctrl = export_controller_fmu(plan, Path(tmp) / "BimorphController.fmu")
        return write_ssp(path, plant, ctrl, name=sc.name, description=sc.description or sc.name,
                         step_size_s=sc.loop_period_s, stop_time_s=sc.duration_s, amplifier=sc.amplifier,
                         delay_samples=plan.delay_samples, controller=controller, reference_input=reference_input,
                         reference_start_m=float(sc.command.reference(np.zeros(1))[0]) * 1e-6)
