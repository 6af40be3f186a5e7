"""The ``piezobench`` command.

    piezobench run [SCENARIO_OR_FOLDER ...] [--out DIR] [--jobs N] [--check]   the paper's suite by default
    piezobench scenarios [--json]    the shipped suites, scenarios and sweeps (names for run and sweep)
    piezobench plant [--json]        FE summary (frequencies, static gain)
    piezobench identify [--json]     Preisach identification report
    piezobench design [--scenario FILE] [--robust] [--json]   controller designs (cached, as a run's)
    piezobench export-fmu [-o PATH] [--json]  the plant FMU for other tools
    piezobench export-controller NAME [--scenario FILE] -o K.fmu [--json]   a designed controller as an FMU
    piezobench export-ssp SCENARIO [--controller NAME] [--reference-input W] -o loop.ssp [--json] the closed loop as SSP 1.0
    piezobench plant --scenario FILE / identify --scenario FILE   the same for a scenario's own plant
    piezobench identify-fmu FMU --input V --output tip_displacement [--grid-V 0:60:10] [--max-fit-error-pct 10] [--json]
                                     identification experiments through any plant FMU (exit 2 above the fit limit)
    piezobench sweep SWEEP [--out DIR] [--samples N] [--workers N | --scheduler ADDRESS] [--seed S]

Every command takes ``--json``: its result as one strict JSON document on stdout (a non-finite number is
``null``): ``run`` the summary rows and the output folder, ``sweep`` the yields, the exporters the path
written (``{"path": ...}``), the reports their report.

A scenario or sweep argument is a path, or the name of a shipped one (``paper``, ``step_100um``,
``paper/step_100um``, ``robustness_step``); an existing path wins (:mod:`piezobench.testbench.catalog`).
Every command exits with status 2 and a one-line reason on bad input (a
``piezobench.errors.PiezobenchError``); anything else is a bug and shows its traceback.
``run --check`` exits 1 when a run fails its scenario's ``[criteria]``.
The design stack is imported only by the commands that need it.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import sys

import numpy as np

from piezobench import defaults as D
from piezobench.errors import PiezobenchError, ScenarioError, UsageError
from piezobench.testbench import kinds
from piezobench.testbench.config import LOOP_ENGINES, MAX_MODES, DesignConfig, PlantConfig, Scenario, toml_key
from piezobench.testbench.tomlschema import Bounded

__all__ = ["main"]


_ELEMENTS = Bounded(True, D.FE_MIN_ELEMENTS, D.FE_MAX_ELEMENTS)
_PROCESSES = Bounded(True, 1, D.MAX_PROCESSES)


def _design_fields(kind) -> tuple:
    """A kind's options that change its design (``piezobench design`` flags; not e.g. the canceller)."""
    return tuple(f for f in dataclasses.fields(kind.options) if f.metadata.get("design", True)) \
        if kind.options is not None else ()


def _design_option_keys() -> tuple[str, ...]:
    """``piezobench design``'s options that describe the plant and the designs (``--scenario`` gives them)."""
    options = [toml_key(f) for kind in kinds.kinds() for f in _design_fields(kind)]
    return ("modes", "gain_reading", "frequencies_hz", "damping", "static_gain_um_per_V", "design_modes",
            "preisach_data", "rate_hz", *options)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def _finite(x):
    """Strict JSON: non-finite floats (an infinite gain margin, a NaN metric) become null."""
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def _print(report: dict, as_json: bool, title: str) -> None:
    if as_json:
        print(json.dumps(_finite(report), indent=2, default=_jsonable, allow_nan=False))
        return
    print(title)
    for key, value in report.items():
        if isinstance(value, dict) and value:
            print(f"  {key}:")
            for k2, v2 in value.items():
                print(f"    {str(k2):30s} {_fmt(v2)}")
        else:
            print(f"  {key:32s} {_fmt(value)}")


def _print_path(path, as_json: bool) -> None:
    """An exporter's result: the file written (``{"path": ...}`` with ``--json``)."""
    print(json.dumps({"path": str(path)}) if as_json else path)


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], float):
        return ", ".join(f"{v:.6g}" for v in value)
    return str(value)


def _load_data(args):
    from piezobench.models.tables import load_bimorph, load_forc
    bimorph, forc = args.bimorph, args.forc
    if getattr(args, "scenario", None):
        bimorph, forc = _scenario_files(args)
    return load_bimorph(bimorph), load_forc(forc)


def spec_source(args, which: str, paper: str) -> str:
    """What a report is about: the scenario, the data file given, or the paper's table."""
    if getattr(args, "scenario", None):
        return f"the plant of {args.scenario}"
    return getattr(args, which) or paper


def _scenario_files(args):
    """The beam and FORC files of ``--scenario`` (loaded and checked like ``run``; None: the paper's)."""
    from piezobench.testbench.scenario import load_scenario
    if args.bimorph or args.forc:
        raise UsageError(f"piezobench {args.command}: give --scenario or --bimorph/--forc, not both")
    plant = load_scenario(args.scenario).plant
    if plant.fmu is not None:
        raise UsageError(f"piezobench {args.command}: {args.scenario} brings its own plant FMU "
                         f"({plant.fmu}); use piezobench identify-fmu")
    return plant.bimorph_file, plant.forc_file


def cmd_plant(args) -> int:
    from piezobench.models.bimorph import BimorphFE
    from piezobench.models.modal import dc_gain_error, modal_plant
    if args.modes > 2 * args.elements:
        raise UsageError(f"piezobench plant: --modes: found {args.modes}, expected at most the "
                         f"{2 * args.elements} bending modes of --elements {args.elements} (2 per element)")
    spec, _ = _load_data(args)
    fe = BimorphFE(spec, n_elements=args.elements, ep_reading=args.ep_reading)
    gain = fe.static_tip_per_volt()
    full = modal_plant(fe, n_modes=args.modes)
    report = {
        "n_elements": args.elements,
        "ep_reading": args.ep_reading,
        "natural_frequencies_hz": full.frequencies_hz.tolist(),
        "damping": full.damping.tolist(),
        "static_gain_um_per_V": gain * 1e6,
        "piezo_layers": spec.piezo_layers,
        "dc_gain_error_by_modes": {n: dc_gain_error(fe, n) for n in range(1, args.modes + 1)},
    }
    _print(report, args.json, f"FE model of the bimorph ({spec_source(args, 'bimorph', 'Table 1')})")
    return 0


def cmd_identify(args) -> int:
    from piezobench.models.bimorph import BimorphFE
    from piezobench.models.identify import identify
    spec, forc = _load_data(args)
    gain = BimorphFE(spec, n_elements=args.elements, ep_reading=args.ep_reading).static_tip_per_volt()
    ident = identify(forc, gain, args.gain_reading, args.negative_density,
                     preisach_density=args.preisach_density)
    _print(ident.report, args.json, f"Preisach identification from {spec_source(args, 'forc', 'Table 2')} "
                                    f"(gain reading '{args.gain_reading}')")
    return 0


def _scenario_of_options(args):
    """The scenario the options give (a 100 um step), checked like a scenario file."""
    from piezobench.testbench.scenario import scenario_from_mapping
    plant = {}
    for key in ("modes", "gain_reading", "frequencies_hz", "damping", "static_gain_um_per_V"):
        if getattr(args, key) is not None:
            value = getattr(args, key)
            plant[key] = list(value) if isinstance(value, (list, tuple)) else value
    design = {key: getattr(args, key) for key in ("preisach_data",) if getattr(args, key, None) is not None}
    if getattr(args, "design_modes", None) is not None:
        design["modes"] = args.design_modes
    plant["design"] = design
    options = {}
    for kind in kinds.kinds():
        given = {toml_key(f): getattr(args, toml_key(f)) for f in _design_fields(kind)
                 if getattr(args, toml_key(f), None) is not None}
        if given:
            options[kind.id] = given
    data = {"command": {"type": "step", "amplitude_um": 100.0}, "plant": plant, "controller_options": options,
            "loop_rate_hz": getattr(args, "rate_hz", None) or D.LOOP_RATE_HZ}
    try:
        return scenario_from_mapping(data, name=args.command)
    except ScenarioError as exc:  # name the option, not the scenario key
        key = exc.key.replace("plant.design.modes", "design_modes").replace("plant.design.", "")
        key = key.split(".")[-1] if key.startswith("controller_options.") else key
        option = "--" + key.replace("plant.", "").replace("loop_rate_hz", "rate_hz").split("[")[0].replace("_", "-")
        raise UsageError(f"piezobench {args.command}: {option}: found {exc.found}, expected {exc.expected}") from None


def cmd_design(args) -> int:
    """The designs of ``--scenario`` (its plant, design model, controller options and loop rate) or of the
    options, from the design cache a run uses (designed and cached on a miss)."""
    from piezobench.errors import SynthesisError
    from piezobench.testbench.designcache import compiled_design
    from piezobench.testbench.margincheck import minimum_margins
    from piezobench.testbench.runner import design_of, truth_of
    from piezobench.testbench.truth import design_report
    if args.scenario is not None:
        from piezobench.testbench.scenario import load_scenario
        given = [key for key in _design_option_keys() if getattr(args, key, None) is not None]
        if given:
            raise UsageError(f"piezobench design: give --scenario or --{given[0].replace('_', '-')}, not both")
        scenario = load_scenario(args.scenario)
        title = f"Controller designs of {args.scenario}, judged on its truth plant"
        compiled = design_of(scenario)
    else:
        scenario = _scenario_of_options(args)
        try:  # every kind: the options describe no scenario's controllers
            compiled = compiled_design(scenario.plant, scenario.loop_rate_hz, scenario.controller_options)
            compiled.require()
        except SynthesisError as exc:
            option = f"--{exc.key.replace('loop_rate_hz', 'rate_hz').replace('_', '-')}: " if exc.key else ""
            raise UsageError(f"piezobench design: {option}{exc}") from None
        title = "Controller designs, judged on the design model and on the truth plant"
    truth = truth_of(scenario, compiled)
    report = {**design_report(compiled, truth), "minimum_margins": minimum_margins(scenario, compiled, truth)}
    if args.robust:
        from piezobench.testbench.robust import design_robustness, summary_lines, uncertainty_of
        report["robustness"] = design_robustness(compiled, truth, uncertainty_of(scenario))
    if args.json:
        _print(report, True, title)
        return 0
    from piezobench.testbench.report import LOOP_MODELS, margins_table
    robustness = report.pop("robustness", None)
    report["minimum_margins"] = {
        name: (f"meets {m['min_gain_margin_db']:g} dB / {m['min_phase_margin_deg']:g} deg" if m["meets"] else
               f"refused: {m['shortfall']}") + f" on the truth with {m['delay_samples']} sample(s) of delay"
        for name, m in report["minimum_margins"].items()}
    _print({key: {k: v for k, v in value.items() if k not in LOOP_MODELS} if isinstance(value, dict) else value
            for key, value in report.items()}, False, title)
    table = margins_table([report]).drop(columns="design")
    if len(table):
        print("  margins (every gain crossover, Hz; the phase margin is the least over them):")
        text = table.to_string(index=False, float_format=lambda x: f"{x:.4g}")
        print("\n".join("    " + line for line in text.splitlines()))
    if robustness is not None:
        print(f"Robustness over [uncertainty] {scenario.uncertainty or '(defaults)'}:")
        for name, result in robustness.items():
            print("\n".join(summary_lines(name, result)))
    return 0


def cmd_export_fmu(args) -> int:
    from piezobench.fmus.export import export_fmu
    from piezobench.models.plant import build_plant
    cfg = _scenario_of_options(args).plant
    spec = build_plant(**cfg.modal_kwargs(cfg.modes))
    path = export_fmu(spec, args.output, hysteresis_default=not args.no_hysteresis, fmi_version=args.fmi)
    _print_path(path, args.json)
    return 0


def cmd_run(args) -> int:
    from piezobench.testbench.report import format_table
    from piezobench.testbench.runner import run_suite
    # the modules' objects live as long as this process: the collector need not scan them again in the
    # full collections the runs trigger (~0.05 s of a warm rerun of the paper suite)
    gc.freeze()
    summary = run_suite(args.scenarios or None, out_dir=args.out, jobs=args.jobs, progress=not args.quiet,
                        engine=args.engine)
    if args.json:
        _print({"out": args.out, "summary": summary.to_dict("records")}, True, "")
    else:
        print(format_table(summary))
        print(f"results in {args.out}/ (summary.csv, report.md, runs/, plots)")
    if not args.check:
        return 0
    failed = summary[summary["pass"].eq(False)]  # None (no [criteria]) neither passes nor fails
    for _, row in failed.iterrows():
        print(f"failed: {row['scenario']} / {row['controller']}: {row['failed_criteria']}", file=sys.stderr)
    return 1 if len(failed) else 0


def cmd_scenarios(args) -> int:
    """List the shipped scenarios (suite, name, description) and sweep files."""
    from piezobench.testbench.catalog import shipped
    scenarios, sweeps = shipped().scenarios(), shipped().sweeps()
    if args.json:
        print(json.dumps({"scenarios": [e.to_dict() for e in scenarios], "sweeps": [e.to_dict() for e in sweeps]},
                         indent=2))
        return 0
    suite_width = max(len("suite"), *(len(e.suite) for e in scenarios + sweeps))
    name_width = max(len("name"), *(len(e.name) for e in scenarios + sweeps))
    print(f"{'suite':{suite_width}s}  {'name':{name_width}s}  description")
    for entry in scenarios + sweeps:
        print(f"{entry.suite:{suite_width}s}  {entry.name:{name_width}s}  {entry.description}")
    print("piezobench run SUITE | NAME | SUITE/NAME runs them; piezobench sweep NAME the sweeps")
    return 0


def _resolve_names(args) -> None:
    """The scenario and sweep arguments as paths: an existing path as given, else a shipped name (:mod:`.catalog`)."""
    from piezobench.testbench.catalog import shipped
    where = f"piezobench {args.command}: "
    if args.command == "run":
        args.scenarios = [shipped().scenario_target(text, where + "SCENARIO_OR_FOLDER") for text in args.scenarios]
    elif args.command == "sweep":
        args.sweep = shipped().sweep_file(args.sweep, where + "SWEEP")
    elif getattr(args, "scenario", None) is not None:
        option = "SCENARIO" if args.command == "export-ssp" else "--scenario"
        args.scenario = shipped().scenario_file(args.scenario, where + option)


def _interop_scenario(path):
    """The scenario of ``export-controller``/``export-ssp`` (default: the paper's 100 um step)."""
    from piezobench.testbench import runner
    return runner.load([runner.PAPER_SUITE / "step_100um.toml" if path is None else path])[0]


def _interop_controller(command: str, scenario, name: str | None) -> str:
    """``name`` checked against the exportable kinds and the scenario's own controllers (default: its first)."""
    known = [k.id for k in kinds.kinds() if k.exportable] + [c.name for c in scenario.custom_controllers]
    name = scenario.controllers[0] if name is None else name
    if name not in known:
        raise UsageError(f"piezobench {command}: unknown controller {name!r} for scenario {scenario.name!r} "
                         f"(known: {', '.join(known)})")
    return name


def cmd_export_controller(args) -> int:
    from piezobench.fmus.controller_export import export_controller_fmu
    from piezobench.testbench.interop import controller_plan
    from piezobench.testbench.runner import design_of
    scenario = _interop_scenario(args.scenario)
    name = _interop_controller(args.command, scenario, args.name)
    _print_path(export_controller_fmu(controller_plan(scenario, name, design_of(scenario, (name,))), args.output,
                                      fmi_version=args.fmi), args.json)
    return 0


def cmd_export_ssp(args) -> int:
    from piezobench.testbench.interop import export_ssp
    scenario = _interop_scenario(args.scenario)
    _print_path(export_ssp(scenario, _interop_controller(args.command, scenario, args.controller), args.output,
                           reference_input=args.reference_input), args.json)
    return 0


def _add_parents_option(sp) -> None:
    """``--parents``: create the missing folders of ``-o`` (else a missing folder is refused)."""
    sp.add_argument("--parents", action="store_true", help="create the missing folders of -o (as mkdir -p)")
    sp.add_argument("--json", action="store_true", help='machine-readable output: {"path": ...}')


def _add_fmi_option(sp) -> None:
    """``--fmi {2,3}``: the FMI version of the exported FMU (the same model either way)."""
    sp.add_argument("--fmi", type=Bounded(True, 2, 3), choices=(2, 3), default=D.FMI_VERSION,
                    help=f"FMI version of the Co-Simulation FMU (default {D.FMI_VERSION})")


def _check_output_folder(args) -> None:
    """Refuse an exporter's ``-o`` that is empty (it would mean the current folder), whose names are too long
    for the file system, or whose folder does not exist unless ``--parents`` is given.

    The folder is ``-o`` itself when it ends with a slash (a folder to write into), else its parent.
    """
    from pathlib import Path

    from piezobench.files import long_name
    if args.output is None:
        return
    text = str(args.output)
    into_folder = text.endswith(("/", "\\"))
    if text == "":
        raise UsageError(f"piezobench {args.command}: -o: found an empty path, expected a file to write, or a "
                         "folder ending in /")
    problem = long_name(text, 0 if into_folder else D.TMP_NAME_EXTRA_BYTES)
    if problem is not None:
        raise UsageError(f"piezobench {args.command}: -o: found {problem}")
    if args.parents:
        return
    folder = Path(text) if into_folder else Path(text).parent
    if not folder.is_dir():
        raise UsageError(f"piezobench {args.command}: -o: found {text!r} in a folder that does not exist "
                         f"({folder}), expected an existing folder (or give --parents)")


def _add_interop_commands(sub) -> None:
    """``export-controller`` and ``export-ssp``: the loop's other half, and the whole loop, for other tools."""
    from piezobench.fmus.ssp import REFERENCE_INPUTS
    sp = sub.add_parser("export-controller",
                        help="write a scenario's designed controller as an FMU (FMI 2.0 Co-Simulation)")
    sp.add_argument("name", metavar="NAME",
                    help=", ".join(k.id for k in kinds.kinds() if k.exportable)
                    + " or a [[controller]] of the scenario")
    sp.add_argument("--scenario", metavar="FILE", help="scenario TOML or shipped name (default: the paper's "
                    "100 um step)")
    sp.add_argument("-o", "--output", metavar="PATH", required=True, help="the .fmu to write (or a folder/)")
    _add_parents_option(sp)
    _add_fmi_option(sp)
    sp.set_defaults(func=cmd_export_controller)

    sp = sub.add_parser("export-ssp", help="write a scenario's closed loop (plant + controller FMUs) as SSP 1.0")
    sp.add_argument("scenario", metavar="SCENARIO", help="scenario TOML or shipped name (piezobench scenarios)")
    sp.add_argument("--controller", metavar="NAME", help="controller id (default: the scenario's first)")
    sp.add_argument("-o", "--output", metavar="PATH", required=True,
                    help="the .ssp to write (or a folder/: <scenario name>.ssp in it)")
    sp.add_argument("--reference-input", choices=REFERENCE_INPUTS, default=D.SSP_REFERENCE_INPUT,
                    help="where the reference enters: the controller FMU's input, set by the master (ecos "
                         "and fmpy.ssp load it), or a system input connector (fmpy.ssp, OMSimulator; ecos "
                         f"refuses it); default {D.SSP_REFERENCE_INPUT}")
    _add_parents_option(sp)
    sp.set_defaults(func=cmd_export_ssp)


def _grid(text: str) -> np.ndarray:
    """``--grid-V``: ``start:stop:step`` (stop included) or ``v0,v1,...`` in volts, finite, strictly ascending, of
    at least 2 and at most :data:`~piezobench.defaults.FORC_MAX_GRID_POINTS` voltages (counted before any array
    is made)."""
    def refuse(found: str, expected: str = "START:STOP:STEP (e.g. 0:60:10) or a comma-separated list of volts"):
        raise UsageError(f"piezobench identify-fmu: --grid-V: found {found}, expected {expected}")
    try:
        values = [float(x) for x in text.split(":" if ":" in text else ",")]
    except ValueError:
        refuse(repr(text))
    if not all(math.isfinite(v) for v in values):
        refuse(repr(text), "finite voltages")
    if ":" in text:
        if len(values) != 3:
            refuse(repr(text))
        start, stop, step = values
        if step <= 0 or stop <= start:
            refuse(repr(text), "STOP above START and a positive STEP")
        span = (stop - start) / step  # inf for a step below the span over the largest float
        count = math.ceil(span + 0.5) if span <= D.FORC_MAX_GRID_POINTS else span + 1  # np.arange's length
        if not 2 <= count <= D.FORC_MAX_GRID_POINTS:
            refuse(f"{text!r} ({count:.3g} voltages)", f"2 to {D.FORC_MAX_GRID_POINTS} voltages")
        return start + step * np.arange(count)
    if len(values) > D.FORC_MAX_GRID_POINTS:
        refuse(f"{len(values)} voltages", f"at most {D.FORC_MAX_GRID_POINTS} voltages")
    if len(values) < 2 or any(b <= a for a, b in zip(values, values[1:])):
        refuse(repr(text), "at least 2 strictly ascending voltages")
    return np.array(values)


def cmd_identify_fmu(args) -> int:
    import time
    from piezobench.errors import IdentificationRefused
    from piezobench.files import check_regular_file
    from piezobench.testbench.cosim import FmuMismatch, FmuPlant, check_fmu
    from piezobench.testbench.experiments import identify_fmu
    grid = None if args.grid_V is None else _grid(args.grid_V)  # before the FMU is opened
    try:  # a FIFO or device would block the FMU reader forever
        check_regular_file(args.fmu, D.USER_FMU_MAX_BYTES)
    except OSError as exc:
        raise UsageError(f"piezobench identify-fmu: FMU: found {args.fmu!r}, which cannot be read "
                         f"({exc.strerror or exc}), expected a regular .fmu file") from None
    try:
        interface = check_fmu(args.fmu, args.input, args.output, args.output_unit)
    except FmuMismatch as exc:
        option = {"fmu": "FMU", "output_unit": "--output-unit"}.get(exc.key, f"--{exc.key}")
        raise UsageError(f"piezobench identify-fmu: {option}: found {exc.found}, expected {exc.expected}") from None
    low, high = interface.input_min_V, interface.input_max_V
    if grid is not None:
        if (low is not None and grid[0] < low) or (high is not None and grid[-1] > high):
            declared = f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}] V"
            raise UsageError(f"piezobench identify-fmu: --grid-V: found {grid[0]:g}-{grid[-1]:g} V, expected "
                             f"voltages in {declared}, the range the FMU declares for its input {args.input!r}")
    elif low is not None and high is not None:
        grid = np.linspace(low, high, 7)
    else:
        grid = np.linspace(D.AMPLIFIER_MIN_V, D.AMPLIFIER_MAX_V, 7)
    t0 = time.perf_counter()
    with FmuPlant(args.fmu, None, "identify-fmu", input_name=args.input, output_name=args.output,
                  output_unit=args.output_unit, require_effective_input=False) as plant:
        try:
            report, _, _ = identify_fmu(plant, grid, 1.0 / args.rate_hz, args.modes,
                                        max_fit_error_pct=args.max_fit_error_pct)
        except IdentificationRefused as exc:
            raise UsageError(f"piezobench identify-fmu: {exc} (--max-fit-error-pct; more modes: --modes)") from None
    report["wall_s"] = time.perf_counter() - t0
    if report["fit_verdict"] == "warning":
        print(f"piezobench identify-fmu: WARNING: fit error {report['fit_error_pct']:.3g} % of the measured "
              f"frequency response, above {report['fit_error_warning_pct']:g} % (refused above "
              f"{report['fit_error_limit_pct']:g} %, --max-fit-error-pct): check the fitted modes", file=sys.stderr)
    _print(report, args.json, f"Identification of {args.fmu} (input {args.input!r}, output {args.output!r})")
    return 0


def _add_identify_fmu(sub) -> None:
    """The ``identify-fmu`` subcommand."""
    sp = sub.add_parser("identify-fmu", help="identify any plant FMU by experiments (FORC + frequency response)")
    sp.add_argument("fmu", metavar="FMU", help="an FMI 2.0 Co-Simulation .fmu")
    sp.add_argument("--input", default="V", help="the drive voltage input (default V)")
    sp.add_argument("--output", default="tip_displacement", help="the tip displacement output")
    sp.add_argument("--output-unit", choices=("m", "um"), default="m", help="unit of the output (default m)")
    sp.add_argument("--grid-V", metavar="START:STOP:STEP", help="FORC grid, V, or v0,v1,...: at most "
                    f"{D.FORC_MAX_GRID_POINTS} voltages in the input's declared min-max (default 7 lines over it, "
                    "else 0-60 V)")
    sp.add_argument("--modes", type=Bounded.of(PlantConfig, "modes"),
                    help=f"modes to fit, at most {MAX_MODES} (default: every resonance found)")
    sp.add_argument("--rate-hz", type=Bounded.of(Scenario, "loop_rate_hz"), default=D.LOOP_RATE_HZ,
                    help="step rate (default 20 kHz)")
    sp.add_argument("--max-fit-error-pct", type=Bounded.of(DesignConfig, "max_fit_error_pct"),
                    default=D.IDENTIFY_MAX_FIT_ERROR_PCT,
                    help="refuse (exit 2) a modal fit further than this from the measured frequency response, "
                         f"%% (default {D.IDENTIFY_MAX_FIT_ERROR_PCT:g}; a warning above "
                         f"{D.IDENTIFY_WARN_FIT_ERROR_PCT:g})")
    sp.add_argument("--json", action="store_true", help="machine-readable output")
    sp.set_defaults(func=cmd_identify_fmu)


def _add_scenario_option(sp) -> None:
    """``--scenario FILE``: report on that scenario's plant (its beam and FORC files)."""
    sp.add_argument("--scenario", metavar="FILE", help="a scenario file or shipped name: its [plant] bimorph_file "
                    "and forc_file")
def cmd_sweep(args) -> int:
    from piezobench.testbench.sweep import run_sweep
    from piezobench.testbench.sweepreport import yields
    table = run_sweep(args.sweep, out_dir=args.out, samples=args.samples, workers=args.workers,
                      scheduler=args.scheduler, seed=args.seed, progress=not args.quiet, engine=args.engine)
    if args.json:
        _print({"yields": yields(table, table["controller"].unique()).to_dict("records")}, True, "")
        return 0
    for _, row in yields(table, table["controller"].unique()).iterrows():
        print(f"{row.controller:20s} yield {100 * row['yield']:5.1f} % ({row.passed}/{row.runs}; 95 % CI "
              f"{100 * row.ci_low:.1f}-{100 * row.ci_high:.1f} %), unstable {row.unstable}")
    return 0


def _sweep_parser(sub) -> None:
    """``piezobench sweep SWEEP [--out DIR] [--samples N] [--workers N | --scheduler ADDRESS] [--seed S]``."""
    sp = sub.add_parser("sweep", help="run a robustness sweep (Monte-Carlo or grid) on Dask")
    sp.add_argument("sweep", metavar="SWEEP", help="sweep file (scenarios/README.md, 'Sweep files') or shipped "
                    "name (robustness_step)")
    sp.add_argument("--out", metavar="DIR", help="output folder (default results/sweep_<name>); a rerun resumes")
    sp.add_argument("--samples", type=Bounded(True, 1, D.SWEEP_MAX_SAMPLES),
                    help="number of samples (a grid: its first N points)")
    where = sp.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_PROCESSES, help=f"local worker processes, 1-{D.MAX_PROCESSES} (default: the "
                       "machine's cores); at most one per chunk of samples is started")
    where.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, tcp://HOST:PORT (given up "
                       f"after {D.DASK_CONNECT_TIMEOUT_S:g} s)")
    sp.add_argument("--seed", type=Bounded.of(DesignConfig, "seed"), help="seed of the sweep (default: the file's)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.add_argument("--json", action="store_true", help="machine-readable output: the yields")
    sp.add_argument("--engine", choices=LOOP_ENGINES, help="loop engine, demanded (native: exit 2 if a run cannot "
                    "go native); default: native when every run can (the same numbers), else python")
    sp.set_defaults(func=cmd_sweep)


def _version() -> str:
    from piezobench import __version__
    return __version__


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="piezobench",
                description="piezobench: co-simulation testbench for precision positioning of a piezoelectric "
                            "bimorph (FE + Preisach plant FMU, H-infinity with hysteresis cancellation, "
                            "PI + double-lead, open loop; after Chao et al. 2011).")
    p.add_argument("--version", action="version", version=f"piezobench {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def data_options(sp):
        sp.add_argument("--bimorph", metavar="TOML", help="geometry/materials file (default: Table 1)")
        sp.add_argument("--forc", metavar="CSV", help="first-order-reversal data (default: Table 2)")
        sp.add_argument("--elements", type=_ELEMENTS, default=D.FE_ELEMENTS,
                        help=f"FE elements, {D.FE_MIN_ELEMENTS}-{D.FE_MAX_ELEMENTS} (default {D.FE_ELEMENTS})")
        sp.add_argument("--json", action="store_true", help="machine-readable output")

    sp = sub.add_parser("plant", help="FE summary of the bimorph")
    data_options(sp)
    sp.add_argument("--modes", type=Bounded.of(PlantConfig, "modes"), default=D.PLANT_MODES,
                    help=f"bending modes to report, at most {MAX_MODES} and 2 per element (default {D.PLANT_MODES})")
    sp.add_argument("--ep-reading", choices=("short_circuit", "open_circuit"), default=D.EP_READING,
                    help="which modulus Table 1's 5.8e10 Pa is (models.bimorph)")
    _add_scenario_option(sp)
    sp.set_defaults(func=cmd_plant)

    sp = sub.add_parser("identify", help="identify the Preisach polarization term from Table 2")
    data_options(sp)
    sp.add_argument("--gain-reading", choices=("fe", "measured"), default="fe",
                    help="linear gain carrying V: literal FE (default here: the paper's method, which "
                         "shows the polarization share) or calibrated to Table 2 (the plant's default)")
    sp.add_argument("--negative-density", choices=("keep", "clip"), default=D.NEGATIVE_DENSITY,
                    help="keep the negative Preisach density (exact fit) or clip it to zero")
    sp.add_argument("--preisach-density", choices=("paper", "smooth"), default=D.PREISACH_DENSITY,
                    help="Eqs 8-9 on Table 2 (default) or the smooth non-negative density fitted to it")
    sp.add_argument("--ep-reading", choices=("short_circuit", "open_circuit"), default=D.EP_READING,
                    help="which modulus Table 1's 5.8e10 Pa is (sets the FE gain)")
    _add_scenario_option(sp)
    sp.set_defaults(func=cmd_identify)

    def plant_options(sp, defaults=True):
        sp.add_argument("--modes", type=Bounded.of(PlantConfig, "modes"), default=D.PLANT_MODES if defaults else None,
                        help=f"truth plant (FMU) bending modes (default {D.PLANT_MODES})")
        sp.add_argument("--gain-reading", choices=("measured", "fe"), default=D.GAIN_READING if defaults else None,
                        help="linear gain carrying V (default: calibrated to Table 2)")
        sp.add_argument("--frequencies-hz", type=Bounded.of(PlantConfig, "frequencies_hz"), nargs="+",
                        help="calibrate mode frequencies (Hz)")
        sp.add_argument("--damping", type=Bounded.of(PlantConfig, "damping"), nargs="+", help="modal damping ratios")
        sp.add_argument("--static-gain-um-per-V", type=Bounded.of(PlantConfig, "static_gain_um_per_V"),
                        help="calibrate the linear static gain (um/V)")

    sp = sub.add_parser("design", help="design the registered controllers (H-infinity, PI + double-lead, ...); "
                                       "cached as a run's designs")
    sp.add_argument("--scenario", metavar="FILE", help="a scenario file or shipped name: the designs a run of it "
                    "uses (its plant, [plant.design], [controller_options] and loop rate); not with the options below")
    plant_options(sp, defaults=False)
    sp.add_argument("--design-modes", type=Bounded.of(DesignConfig, "modes"), help=f"design model modes (default {D.DESIGN_MODES})")
    sp.add_argument("--preisach-data", choices=("holdout20", "perturbed", "exact"),
                    help=f"data of the design model's Everett table (default {D.PREISACH_DATA})")
    for kind in kinds.kinds():  # each kind's options, e.g. --order of [controller_options.hinf_cancel]
        for f in _design_fields(kind):
            meta = f.metadata
            numeric = meta["kind"] in ("integer", "number")
            sp.add_argument("--" + toml_key(f).replace("_", "-"), type=Bounded.of(kind.options, f.name) if numeric else str,
                            choices=meta["choices"] or None,
                            help=f"{kind.id}: {toml_key(f)} (default {f.default!r}{' ' + meta['unit'] if meta['unit'] else ''})")
    sp.add_argument("--rate-hz", type=Bounded.of(Scenario, "loop_rate_hz"), help="controller sampling rate (default 20 kHz)")
    sp.add_argument("--robust", action="store_true", help="add the robustness analysis over the scenario's "
                    "[uncertainty] (robust-stability margin bounds, worst plant, sensitivity peak, delay margin)")
    sp.add_argument("--json", action="store_true", help="machine-readable output")
    sp.set_defaults(func=cmd_design)

    sp = sub.add_parser("export-fmu", help="write the plant FMU (FMI 2.0 Co-Simulation) for other tools")
    plant_options(sp)
    sp.add_argument("-o", "--output", metavar="PATH", help="the .fmu to write (default: the cache folder, $PIEZOBENCH_CACHE or ~/.cache/piezobench)")
    sp.add_argument("--no-hysteresis", action="store_true", help="export with the hysteresis parameter off")
    _add_parents_option(sp)
    _add_fmi_option(sp)
    sp.set_defaults(func=cmd_export_fmu)
    _add_interop_commands(sub)

    sp = sub.add_parser("run", help="run scenarios (default: the paper's suite) and score them")
    sp.add_argument("scenarios", nargs="*", metavar="SCENARIO_OR_FOLDER",
                    help="TOML files or folders, or shipped suites and scenarios by name (piezobench scenarios)")
    sp.add_argument("--out", default="results", metavar="DIR", help="output folder (default results/)")
    sp.add_argument("--jobs", type=_PROCESSES, default=1, help=f"parallel processes, 1-{D.MAX_PROCESSES}; at most one "
                    "per run (scenario x controller) is started (results do not depend on it)")
    sp.add_argument("--quiet", action="store_true", help="no progress lines")
    sp.add_argument("--check", action="store_true",
                    help="exit 1 when a run fails its scenario's [criteria] (one line per failure on stderr)")
    sp.add_argument("--json", action="store_true", help="machine-readable output: the summary rows and the folder")
    sp.add_argument("--engine", choices=LOOP_ENGINES, help="loop engine of every run, demanded: with native, a run "
                    "that cannot go native is an error (exit 2); default: each scenario's [loop] engine, whose "
                    "native falls back to python with a one-line notice")
    sp.set_defaults(func=cmd_run)
    sp = sub.add_parser("scenarios", help="list the shipped suites, scenarios and sweeps (the names run and sweep take)")
    sp.add_argument("--json", action="store_true", help="machine-readable output")
    sp.set_defaults(func=cmd_scenarios)
    _add_identify_fmu(sub)
    _sweep_parser(sub)
    return p


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        if hasattr(args, "parents"):
            _check_output_folder(args)
        _resolve_names(args)
        return args.func(args)
    except PiezobenchError as exc:  # bad input; anything else is a bug and shows its traceback
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted (no result file was left half-written)", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`piezobench scenarios | head`): nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes
        return 1


if __name__ == "__main__":
    sys.exit(main())
