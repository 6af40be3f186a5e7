"""The scenario runner: ``piezobench run``.

For a list of scenario files it

1. validates every file before anything runs (``testbench.scenario``);
2. builds the plant FMU once per plant configuration (cached by content hash under
   ``piezobench.defaults.cache_dir()``) and designs the controllers once per design
   (``testbench.design``);
3. runs every scenario x controller pair through the co-simulation loop on the FMU
   (``testbench.cosim``), in parallel local processes with ``jobs > 1``; each run is
   deterministic (seeded sensor noise), so results do not depend on ``jobs``;
4. scores each run (``testbench.scoring``) and writes to the output folder, each file
   whole or not at all (``piezobench.atomic``): ``summary.csv`` (one row per run),
   ``runs/<scenario>__<controller>.csv`` (time series), PNG plots, ``report.md`` and
   ``manifest.json`` (versions, seeds, FMU sha256, scenario hashes).

Custom controllers (``[[controller]]`` in a scenario): a continuous transfer function is
discretised at the loop rate with the bilinear (Tustin) transform, without prewarping,
which keeps a stable controller stable and adds no delay; a discrete state space runs as
given. Either may sit behind the hysteresis canceller (``cancel = true``).
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

import control as ct
import numpy as np
import pandas as pd

from piezobench.models.tables import load_forc
from piezobench.defaults import cache_dir
from piezobench.atomic import write_csv_atomic, write_text_atomic
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace, Sensor
from piezobench.testbench.controllers import FeedbackController
from piezobench.testbench.cosim import FmuPlant, run_loop
from piezobench.testbench.design import DesignSet, PlantConfig, design_controllers
from piezobench.testbench.scenario import Scenario, load_scenarios
from piezobench.testbench.scoring import score_run, steady_window, score_params

__all__ = ["PAPER_SUITE", "plant_config", "plant_reach_um", "plant_fmu", "build_controller", "run_scenario_controller",
           "run_suite"]

PAPER_SUITE = Path(__file__).resolve().parent.parent / "scenarios" / "paper"




def plant_config(sc: Scenario) -> PlantConfig:
    """The ``PlantConfig`` of a scenario's ``[plant]`` table."""
    p = sc.plant
    return PlantConfig(modes=p.modes, hysteresis=p.hysteresis, gain_reading=p.gain_reading,
                       frequencies_hz=p.frequencies_hz, damping=p.damping,
                       static_gain_um_per_V=p.static_gain_um_per_V, design_modes=p.design.modes,
                       preisach_data=p.design.preisach_data, perturbation_um=p.design.perturbation_um,
                       seed=p.design.seed, weights=p.design.weights, order=p.design.order,
                       eps_e=p.design.eps_e, eps_u=p.design.eps_u)


def plant_reach_um(sc: Scenario) -> float:
    """Largest quasi-static tip displacement within the scenario's amplifier range, um.

    The static voltage-to-tip map of the plant is Table 2 whatever the gain reading or
    calibration (the Everett table is identified through the same gain), so the reach is
    the first ascending branch f(V, V) of Table 2 at the amplifier's ``max_V``, clamped to
    the identified 0-60 V range, interpolated as the Everett table is (linearly along the
    diagonal). ``validate`` rejects commands above it.
    """
    forc = load_forc()
    diagonal = np.diag(np.nan_to_num(forc.displacement_um))
    return float(np.interp(sc.amplifier.max_V, forc.alpha_V, diagonal))


def plant_fmu(design: DesignSet) -> Path:
    """The truth plant's FMU, exported once per plant configuration."""
    from piezobench.fmus.export import export_fmu
    return export_fmu(design.truth, cache_dir() / design.config.plant_key() / "BimorphPlant.fmu")


def build_controller(sc: Scenario, name: str, design: DesignSet):
    """A fresh controller block for a built-in id or one of the scenario's own controllers."""
    spec = sc.controller_spec(name)
    if spec is None:
        return design.controller(name)
    dt = sc.loop_period_s
    if spec.kind == "tf":
        Kd = ct.ss(ct.sample_system(ct.tf(list(spec.num), list(spec.den)), dt, method="bilinear"))
    else:
        Kd = ct.ss(np.array(spec.A), np.array(spec.B), np.array(spec.C), np.array(spec.D), dt)
    block = DiscreteStateSpace(Kd.A, Kd.B, Kd.C, Kd.D)
    return FeedbackController(block, design.canceller() if spec.cancel else None)


def run_scenario_controller(sc: Scenario, name: str, controller, fmu_path: Path, hysteresis: bool):
    """One run: the loop on the FMU, scored. Returns (summary row, time series)."""
    dt = sc.loop_period_s
    n = int(round(sc.duration_s * sc.loop_rate_hz))
    t = np.arange(n) * dt
    sensor = Sensor(dt, n, **asdict(sc.sensor))
    amplifier = Amplifier(dt, **asdict(sc.amplifier))
    t0 = time.perf_counter()
    with FmuPlant(fmu_path, hysteresis=hysteresis, instance_name=f"{sc.name}-{name}") as plant:
        df = run_loop(plant, controller, sensor, amplifier, sc.command.reference(t), dt)
    wall = time.perf_counter() - t0
    scores = score_run(df, sc)
    row = {"scenario": sc.name, "controller": name, "command": sc.command.type,
           "frequency_hz": sc.command.frequency_hz if sc.command.is_periodic else np.nan,
           **scores, "loop_area": scores["loop_area_um2"], "steps": n, "wall_s": wall}
    return row, df


def _run_task(args):
    sc, name, controller, fmu_path, hysteresis = args
    return run_scenario_controller(sc, name, controller, fmu_path, hysteresis)


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _versions() -> dict:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("piezobench", "numpy", "scipy", "control", "slycot", "fmpy", "pandas", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _robustness_curves(design: DesignSet):
    """|S|, |KS|, |W_a K S| and the inverse weights on a log grid (Fig 12, Eqs 38-39)."""
    f = np.logspace(-1, np.log10(5000), 600)
    w = 2 * np.pi * f
    G0, K = design.G0, design.hinf.K
    L = np.squeeze(ct.frequency_response(G0 * K, w).complex)
    k = np.squeeze(ct.frequency_response(K, w).complex)
    S = 1.0 / (1.0 + L)
    W = design.hinf.weights
    mag = lambda sys: np.abs(np.squeeze(ct.frequency_response(sys, w).complex))  # noqa: E731
    return f, {"|S|": np.abs(S), "|KS| (V/um)": np.abs(k * S), "1/|W_e|": 1 / mag(W["We"]),
               "1/|W_u|": 1 / mag(W["Wu"]), "1/|W_a|": 1 / mag(W["Wa"])}


def run_suite(paths=None, out_dir="results", jobs: int = 1, progress=True) -> pd.DataFrame:
    """Run scenarios and write the results; returns the summary table.

    Parameters
    ----------
    paths : list of str or Path, optional
        Scenario files or folders (default: the paper's suite, ``scenarios/paper``).
    out_dir : str or Path
        Output folder (created; existing files are overwritten whole).
    jobs : int
        Parallel worker processes (results do not depend on it).
    progress : bool
        Print one line per finished run on stderr.
    """
    from piezobench.testbench import report

    scenarios = load_scenarios([Path(p) for p in (paths or [PAPER_SUITE])], reach_um=plant_reach_um)
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    designs, fmus, tasks = {}, {}, []
    for sc in scenarios:
        cfg = plant_config(sc)
        key = (cfg, sc.loop_rate_hz)
        if key not in designs:
            designs[key] = design_controllers(cfg, sc.loop_rate_hz)
            fmus[key] = plant_fmu(designs[key])
        for name in sc.controllers:
            tasks.append((sc, name, build_controller(sc, name, designs[key]), fmus[key], cfg.hysteresis))

    results = [None] * len(tasks)
    t0 = time.perf_counter()
    if jobs > 1:
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(_run_task, task): i for i, task in enumerate(tasks)}
            for done, fut in enumerate(concurrent.futures.as_completed(futures), 1):
                i = futures[fut]
                results[i] = fut.result()
                _progress(progress, done, len(tasks), tasks[i], results[i], t0)
    else:
        for i, task in enumerate(tasks):
            results[i] = _run_task(task)
            _progress(progress, i + 1, len(tasks), task, results[i], t0)

    rows, written = [], []
    for (sc, name, _, _, _), (row, df) in zip(tasks, results):
        design = designs[(plant_config(sc), sc.loop_rate_hz)]
        row.update({f"mismatch_{k}": v for k, v in design.mismatch.items()})
        rows.append(row)
        written.append(write_csv_atomic(df, out / "runs" / f"{sc.name}__{name}.csv"))
    summary = pd.DataFrame(rows)
    written.append(report.write_summary(summary, out))

    plots = {}
    for sc in scenarios:
        runs = {name: df for (s, name, _, _, _), (_, df) in zip(tasks, results) if s is sc}
        if sc.command.is_periodic:
            window = steady_window(score_params(sc), sc.duration_s)
            plots[f"{sc.name}: tracking"] = report.plot_tracking(runs, out / f"{sc.name}_tracking.png", window,
                                                                 title=sc.description or sc.name)
            plots[f"{sc.name}: loops"] = report.plot_loops(runs, out / f"{sc.name}_loops.png", window,
                                                           title=sc.description or sc.name)
        else:
            plots[f"{sc.name}: response"] = report.plot_step(runs, out / f"{sc.name}_step.png",
                                                             title=sc.description or sc.name)
    for i, design in enumerate(designs.values()):
        f, curves = _robustness_curves(design)
        plots[f"robustness (design {i + 1})"] = report.plot_robustness(f, curves, out / f"robustness_{i + 1}.png")
    written += [Path(p) for p in plots.values()]
    written.append(report.write_report_md(summary, plots, out))
    stale = _previous_outputs(out) - {p.resolve().relative_to(out.resolve()).as_posix() for p in written}

    manifest = {
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": sys.argv,
        "versions": _versions(),
        "jobs": jobs,
        "scenarios": [{"name": sc.name, "file": str(sc.source), "sha256": sc.scenario_hash,
                       "sensor_seed": sc.sensor.seed, "design_seed": sc.plant.design.seed,
                       "flags": list(sc.flags)} for sc in scenarios],
        "fmus": [{"path": str(p), "sha256": _sha256(p)} for p in fmus.values()],
        "designs": [{"plant": asdict(d.config), **d.report()} for d in designs.values()],
        "files": sorted(p.resolve().relative_to(out.resolve()).as_posix() for p in written),
    }
    write_text_atomic(out / "manifest.json", json.dumps(manifest, indent=2, default=_json_default))
    for name in stale:  # results of an earlier run that this run did not write again
        (out / name).unlink(missing_ok=True)
    return summary


def _previous_outputs(out: Path) -> set:
    """The files an earlier run listed in ``out/manifest.json`` (only those are ever removed)."""
    try:
        files = json.loads((out / "manifest.json").read_text()).get("files", [])
    except (OSError, ValueError):
        return set()
    return {f for f in files if isinstance(f, str) and ".." not in Path(f).parts and not Path(f).is_absolute()}


def _json_default(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _progress(enabled, done, total, task, result, t0):
    if enabled:
        sc, name = task[0], task[1]
        print(f"[{done}/{total}] {sc.name} / {name}: {result[0]['steps']} steps in {result[0]['wall_s']:.1f} s "
              f"(elapsed {time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
