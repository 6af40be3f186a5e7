"""The ``piezobench`` command.

    piezobench run [SCENARIO_OR_FOLDER ...] [--out DIR] [--jobs N]   the paper's suite by default
    piezobench plant [--json]        FE summary (frequencies, static gain)
    piezobench identify [--json]     Preisach identification report
    piezobench design [--json]       controller designs
    piezobench export-fmu [-o PATH]  the plant FMU for other tools
    piezobench sweep SWEEP.toml [--out DIR] [--samples N] [--workers N | --scheduler ADDRESS] [--seed S]

Every command exits with status 2 and a one-line reason on bad input (a
``piezobench.errors.PiezobenchError``); anything else is a bug and shows its traceback.
The design stack is imported only by the commands that need it.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from piezobench import defaults as D
from piezobench.errors import PiezobenchError, ScenarioError, UsageError

__all__ = ["main"]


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
    return load_bimorph(args.bimorph), load_forc(args.forc)


def cmd_plant(args) -> int:
    from piezobench.models.bimorph import BimorphFE
    from piezobench.models.modal import dc_gain_error, modal_plant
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
        "tip_at_60V_um_linear": gain * 60e6,
        "dc_gain_error_by_modes": {n: dc_gain_error(fe, n) for n in range(1, args.modes + 1)},
    }
    _print(report, args.json, "FE model of the bimorph (Table 1)")
    return 0


def cmd_identify(args) -> int:
    from piezobench.models.bimorph import BimorphFE
    from piezobench.models.identify import identify
    spec, forc = _load_data(args)
    gain = BimorphFE(spec, n_elements=args.elements, ep_reading=args.ep_reading).static_tip_per_volt()
    ident = identify(forc, gain, args.gain_reading, args.negative_density)
    _print(ident.report, args.json, f"Preisach identification from Table 2 (gain reading '{args.gain_reading}')")
    return 0


def _plant_config(args):
    """The plant configuration the options give, checked like a scenario's ``[plant]`` table."""
    from piezobench.testbench.scenario import scenario_from_mapping
    plant = {"modes": args.modes, "gain_reading": args.gain_reading}
    for key in ("frequencies_hz", "damping", "static_gain_um_per_V"):
        if getattr(args, key) is not None:
            plant[key] = list(getattr(args, key)) if key != "static_gain_um_per_V" else getattr(args, key)
    design = {key: getattr(args, key) for key in ("preisach_data", "weights", "order", "eps_e", "eps_u")
              if getattr(args, key, None) is not None}
    if getattr(args, "design_modes", None) is not None:
        design["modes"] = args.design_modes
    plant["design"] = design
    data = {"command": {"type": "step", "amplitude_um": 100.0}, "plant": plant,
            "loop_rate_hz": getattr(args, "rate_hz", D.LOOP_RATE_HZ)}
    try:
        return scenario_from_mapping(data, name=args.command).plant
    except ScenarioError as exc:  # name the option, not the scenario key
        option = "--" + exc.key.replace("plant.design.modes", "design_modes").replace("plant.design.", "")\
            .replace("plant.", "").replace("loop_rate_hz", "rate_hz").split("[")[0].replace("_", "-")
        raise UsageError(f"piezobench {args.command}: {option}: found {exc.found}, expected {exc.expected}") from None


def cmd_design(args) -> int:
    from piezobench.errors import SynthesisError
    from piezobench.testbench.design import design_controllers
    try:
        d = design_controllers(_plant_config(args), args.rate_hz)
    except SynthesisError as exc:
        option = f"--{exc.key.replace('_', '-')}: " if exc.key else ""
        raise UsageError(f"piezobench design: {option}{exc}") from None
    _print(d.report(), args.json, "Controller designs on the design model")
    return 0


def cmd_export_fmu(args) -> int:
    from piezobench.fmus.export import export_fmu
    from piezobench.models.plant import build_plant
    cfg = _plant_config(args)
    spec = build_plant(**cfg.modal_kwargs(cfg.modes))
    path = export_fmu(spec, args.output, hysteresis_default=not args.no_hysteresis)
    print(path)
    return 0


def cmd_run(args) -> int:
    from piezobench.testbench.report import format_table
    from piezobench.testbench.runner import run_suite
    if args.jobs < 1:
        raise UsageError("piezobench run: --jobs must be >= 1")
    summary = run_suite(args.scenarios or None, out_dir=args.out, jobs=args.jobs, progress=not args.quiet)
    print(format_table(summary))
    print(f"results in {args.out}/ (summary.csv, report.md, runs/, plots)")
    return 0


def cmd_sweep(args) -> int:
    from piezobench.testbench.sweep import run_sweep, yields
    if args.workers is not None and args.workers < 1:
        raise UsageError("piezobench sweep: --workers must be >= 1")
    table = run_sweep(args.sweep, out_dir=args.out, samples=args.samples, workers=args.workers,
                      scheduler=args.scheduler, seed=args.seed, progress=not args.quiet)
    for _, row in yields(table, table["controller"].unique()).iterrows():
        print(f"{row.controller:20s} yield {100 * row['yield']:5.1f} % ({row.passed}/{row.runs}; 95 % CI "
              f"{100 * row.ci_low:.1f}-{100 * row.ci_high:.1f} %), unstable {row.unstable}")
    return 0


def _sweep_parser(sub) -> None:
    """``piezobench sweep SWEEP.toml [--out DIR] [--samples N] [--workers N | --scheduler ADDRESS] [--seed S]``."""
    sp = sub.add_parser("sweep", help="run a robustness sweep (Monte-Carlo or grid) on Dask")
    sp.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (scenarios/README.md, 'Sweep files')")
    sp.add_argument("--out", metavar="DIR", help="output folder (default results/sweep_<name>); a rerun resumes")
    sp.add_argument("--samples", type=int, help="number of samples (a grid: its first N points)")
    where = sp.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: the machine's cores)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, tcp://HOST:PORT")
    sp.add_argument("--seed", type=int, help="seed of the sweep (default: the file's)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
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
        sp.add_argument("--elements", type=int, default=16, help="FE elements (default 16)")
        sp.add_argument("--json", action="store_true", help="machine-readable output")

    sp = sub.add_parser("plant", help="FE summary of the bimorph")
    data_options(sp)
    sp.add_argument("--modes", type=int, default=4, help="bending modes to report (default 4)")
    sp.add_argument("--ep-reading", choices=("short_circuit", "open_circuit"), default="short_circuit",
                    help="which modulus Table 1's 5.8e10 Pa is (models.bimorph)")
    sp.set_defaults(func=cmd_plant)

    sp = sub.add_parser("identify", help="identify the Preisach polarization term from Table 2")
    data_options(sp)
    sp.add_argument("--gain-reading", choices=("fe", "measured"), default="fe",
                    help="linear gain carrying V: literal FE (default here: the paper's method, which "
                         "shows the polarization share) or calibrated to Table 2 (the plant's default)")
    sp.add_argument("--negative-density", choices=("keep", "clip"), default="keep",
                    help="keep the negative Preisach density (exact fit) or clip it to zero")
    sp.add_argument("--ep-reading", choices=("short_circuit", "open_circuit"), default="short_circuit",
                    help="which modulus Table 1's 5.8e10 Pa is (sets the FE gain)")
    sp.set_defaults(func=cmd_identify)

    def plant_options(sp):
        sp.add_argument("--modes", type=int, default=D.PLANT_MODES,
                        help=f"truth plant (FMU) bending modes (default {D.PLANT_MODES})")
        sp.add_argument("--gain-reading", choices=("measured", "fe"), default=D.GAIN_READING,
                        help="linear gain carrying V (default: calibrated to Table 2)")
        sp.add_argument("--frequencies-hz", type=float, nargs="+", help="calibrate mode frequencies (Hz)")
        sp.add_argument("--damping", type=float, nargs="+", help="modal damping ratios")
        sp.add_argument("--static-gain-um-per-V", type=float, help="calibrate the linear static gain (um/V)")

    sp = sub.add_parser("design", help="design the H-infinity and PI + double-lead controllers")
    plant_options(sp)
    sp.add_argument("--design-modes", type=int, default=D.DESIGN_MODES,
                    help=f"design model modes (default {D.DESIGN_MODES})")
    sp.add_argument("--preisach-data", choices=("holdout20", "perturbed", "exact"), default=D.PREISACH_DATA,
                    help="data of the design model's Everett table")
    sp.add_argument("--order", type=int, default=D.HINF_ORDER,
                    help=f"reduced H-infinity order (default {D.HINF_ORDER})")
    sp.add_argument("--weights", choices=("derived", "paper"), default=D.WEIGHTS,
                    help="W_a from our identification error (derived) or the paper's Eq 32")
    sp.add_argument("--eps-e", type=float, default=D.EPS_E, help="W_e's low-frequency parameter (Eq 33)")
    sp.add_argument("--eps-u", type=float, default=D.EPS_U, help="W_u's high-frequency parameter (Eq 34)")
    sp.add_argument("--rate-hz", type=float, default=D.LOOP_RATE_HZ,
                    help="controller sampling rate (default 20 kHz)")
    sp.add_argument("--json", action="store_true", help="machine-readable output")
    sp.set_defaults(func=cmd_design)

    sp = sub.add_parser("export-fmu", help="write the plant FMU (FMI 2.0 Co-Simulation) for other tools")
    plant_options(sp)
    sp.add_argument("-o", "--output", metavar="PATH", help="the .fmu to write (default: the cache folder, $PIEZOBENCH_CACHE or ~/.cache/piezobench)")
    sp.add_argument("--no-hysteresis", action="store_true", help="export with the hysteresis parameter off")
    sp.set_defaults(func=cmd_export_fmu)

    sp = sub.add_parser("run", help="run scenarios (default: the paper's suite) and score them")
    sp.add_argument("scenarios", nargs="*", metavar="SCENARIO_OR_FOLDER", help="TOML files or folders")
    sp.add_argument("--out", default="results", metavar="DIR", help="output folder (default results/)")
    sp.add_argument("--jobs", type=int, default=1, help="parallel processes (results do not depend on it)")
    sp.add_argument("--quiet", action="store_true", help="no progress lines")
    sp.set_defaults(func=cmd_run)
    _sweep_parser(sub)
    return p


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        if getattr(args, "elements", 1) < 1:
            raise UsageError(f"piezobench {args.command}: --elements must be >= 1")
        return args.func(args)
    except PiezobenchError as exc:  # bad input; anything else is a bug and shows its traceback
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted (no result file was left half-written)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
