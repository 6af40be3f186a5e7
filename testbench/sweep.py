"""Robustness sweeps (``piezobench sweep``): many closed-loop runs over plant uncertainty, on Dask.

::

    load -> design -> build -> plan -> execute (Dask, chunks committed as they finish) -> table -> report

- **load**: the sweep file and its base scenario (:mod:`.sweepfile`), checked before anything runs;
- **design**: the controllers, once, on the nominal design model (:func:`.runner.design`'s cache; with
  ``redesign = true`` each sample is designed again on its worker);
- **build**: one plant FMU for the whole sweep: the sampled plant (mode frequencies, damping, gain scale)
  is set through the FMU's parameters before each run (``frequency_<i>``, ``damping_<i>``,
  ``gain_scale``), never by a recompile;
- **plan**: the samples not yet in ``DIR/parts/`` (a rerun with the same ``--out`` resumes);
- **execute**: chunks of :data:`~piezobench.defaults.SWEEP_CHUNK_SAMPLES` samples x every controller, on
  a :class:`dask.distributed.LocalCluster` of ``workers`` processes or on an existing cluster
  (``scheduler``). The FMU's bytes, the design and the sweep go to every worker once; each worker loads
  the FMU once and resets it between runs (:func:`.runner._plant`). Each finished chunk is written to
  ``DIR/parts/`` atomically as it arrives, so a kill loses only the chunks in flight;
- **table**: ``DIR/sweep.parquet`` and ``DIR/sweep.csv``, one row per (sample, controller), sorted;
- **report**: ``DIR/report.md`` (yield with a Wilson interval, score percentiles, influence of each
  parameter) and its plots.

Every run is deterministic (its values and seeds come from the sweep seed and the sample index,
:func:`.sweepfile.samples_of`), so the table does not depend on the workers or the order runs finish in.
Unstable loops are stopped by the loop's bounded-response check (``[bounds]``) and scored unstable.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import math
import os
import stat
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from piezobench import defaults as D
from piezobench.atomic import write_bytes_atomic, write_csv_atomic, write_text_atomic
from piezobench.errors import ScenarioError, UsageError, one_line
from piezobench.files import read_json_object, read_user_file
from piezobench.models.plant import PlantSpec
from piezobench.testbench import daskcluster, native, runner
from piezobench.testbench.catalog import shipped
from piezobench.testbench.criteria import LOOP_CRITERIA, passed
from piezobench.testbench.robust import loop_robustness, sweep_robustness
from piezobench.testbench.designcache import CompiledDesign
from piezobench.testbench.scoring import SCORE_KEYS, SCORE_TEXT_KEYS
from piezobench.testbench.sweepfile import Sample, SweepConfig, load_sweep, samples_of
from piezobench.testbench.sweepreport import write_report
from piezobench.testbench.truth import TruthAnalysis

__all__ = ["FMU_PARAMETERS", "RUN_COLUMNS", "SweepContext", "modal_zoh", "passed", "run_chunk", "run_sweep",
           "sample_plant", "sweep_engine"]

#: Columns of a run's row after the parameters: the scores of summary.csv, then the sweep's own.
RUN_COLUMNS = SCORE_KEYS + SCORE_TEXT_KEYS + ("steps", "duration_s", "duration_extended", "settling_verify_s",
                                              "unbounded_at_s", "max_pole_magnitude", "sensitivity_peak_db",
                                              "delay_margin_samples", "stable", "passed")
#: Parameters that change the truth plant (the FMU's parameters).
FMU_PARAMETERS = ("frequency_pct", "frequency_scale_pct", "damping", "static_gain_pct")
_PARTS = "parts"
_MANIFEST = "sweep.json"
#: The sweep's own files directly in ``--out`` (besides its plots): each is a regular file or absent.
_OWN_FILES = (_MANIFEST, "sweep.parquet", "sweep.csv", "report.md")


@dataclass(frozen=True)
class SweepContext:
    """What every worker needs, sent to each once.

    Attributes
    ----------
    sweep : SweepConfig
    design : CompiledDesign
        The nominal designs.
    truth : TruthAnalysis
        The nominal truth plant, with the nominal designs judged on it.
    fmu_bytes : bytes
        The plant FMU: written to the worker's cache folder (workers of a cluster need not share files).
    fmu_sha256 : str
    """

    sweep: SweepConfig
    design: CompiledDesign
    truth: TruthAnalysis
    fmu_bytes: bytes = dataclasses.field(repr=False)
    fmu_sha256: str


# --------------------------------------------------------------------------------------------------
# One sample, on a worker
# --------------------------------------------------------------------------------------------------

_WORKER_FMUS: dict[str, Path] = {}


def _worker_fmu(ctx: SweepContext) -> Path:
    """The FMU file on this worker: ``<cache>/sweep-fmus/<sha>/BimorphPlant.fmu``, written once."""
    path = _WORKER_FMUS.get(ctx.fmu_sha256)
    if path is None:
        path = D.cache_dir() / "sweep-fmus" / ctx.fmu_sha256[:16] / "BimorphPlant.fmu"
        if not path.is_file() or hashlib.sha256(path.read_bytes()).hexdigest() != ctx.fmu_sha256:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(path, ctx.fmu_bytes)
        _WORKER_FMUS[ctx.fmu_sha256] = path
    return path


def _per_mode(values: dict, name: str, n: int, nominal) -> np.ndarray:
    """A per-mode parameter's values (from ``name_<i>``, ``name`` for all modes, or ``nominal``)."""
    if f"{name}_1" in values:
        return np.array([values[f"{name}_{i}"] for i in range(1, n + 1)], dtype=float)
    if name in values:
        return np.full(n, float(values[name]))
    return np.asarray(nominal, dtype=float)


def sample_plant(truth: PlantSpec, values: dict):
    """The sample's truth plant (its linear part, from the nominal ``truth``) and the FMU parameters that give it.

    Frequencies (each mode's ``frequency_pct``, times the common ``frequency_scale_pct``) keep each mode's
    participation ``g_i w_i^2`` and then the nominal static gain (``ModalPlant.calibrated``);
    ``static_gain_pct`` scales the whole output.

    Returns
    -------
    modal : ModalPlant
    parameters : dict
        ``frequency_<i>`` (Hz), ``damping_<i>`` and ``gain_scale`` when the sweep varies one of them, and
        ``creep_pct_per_decade`` when it varies the creep; empty when it varies none (the FMU's start values
        are the nominal plant).
    """
    nominal = truth.modal
    n = nominal.n_modes
    pct = _per_mode(values, "frequency_pct", n, np.zeros(n))
    common = 1.0 + float(values.get("frequency_scale_pct", 0.0)) / 100.0  # all modes together
    f_hz = nominal.frequencies_hz * (1.0 + pct / 100.0) * common
    zeta = _per_mode(values, "damping", n, nominal.damping)
    scale = 1.0 + float(values.get("static_gain_pct", 0.0)) / 100.0
    modal = nominal.calibrated(f_hz, zeta, nominal.static_gain_m_per_V * scale)
    parameters = {}  # none varied: the nominal plant, the FMU's start values
    if any(key.startswith(FMU_PARAMETERS) for key in values):
        parameters = {**{f"frequency_{i + 1}": float(f_hz[i]) for i in range(n)},
                      **{f"damping_{i + 1}": float(zeta[i]) for i in range(n)}, "gain_scale": scale}
    if "creep_pct_per_decade" in values:  # the truth's creep: an FMU parameter (the loop's poles ignore it)
        parameters["creep_pct_per_decade"] = float(values["creep_pct_per_decade"])
    return modal, parameters


def modal_zoh(modal, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order-hold sampling of a modal plant from V_eff (V) to the tip (um), block-diagonal per mode.

    Each mode in the states (y_i, y_i' / w_i), whose matrix has norm ~ w_i: well scaled for ``expm``.
    """
    from scipy.linalg import expm
    n = modal.n_modes
    A, B, C = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, 1)), np.zeros((1, 2 * n))
    for i, (f, z, g) in enumerate(zip(modal.frequencies_hz, modal.damping, modal.mode_gains_m_per_V)):
        w = 2.0 * np.pi * f
        M = np.zeros((3, 3))
        M[:2, :2] = [[0.0, w], [-w, -2.0 * z * w]]
        M[1, 2] = w * g * 1e6
        E = expm(M * dt_s)
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2], B[2 * i:2 * i + 2, 0] = E[:2, :2], E[:2, 2]
        C[0, 2 * i] = 1.0
    return A, B, C


@functools.lru_cache(maxsize=1)
def _table2():
    from piezobench.models.tables import load_forc
    return load_forc()


def _canceller_everett(design: CompiledDesign, rms_um: float, seed: int):
    """The canceller's Everett table identified from Table 2 plus seeded noise, through the design gain (the
    table alone: the identification report is not needed per sample)."""
    from piezobench.models.identify import everett_from_forc, perturbed
    return everett_from_forc(perturbed(_table2(), rms_um, seed), design.model.identification.gain_m_per_V,
                             D.NEGATIVE_DENSITY)


def _sample_design(ctx: SweepContext, values: dict, sample: Sample, modal) -> tuple[CompiledDesign, TruthAnalysis]:
    """The designs a sample runs with (the nominal ones, or redesigned) and the sample's truth (its sampled
    linear part, what the loop's poles are computed on)."""
    sweep, design = ctx.sweep, ctx.design
    if sweep.redesign:
        plant = sweep.scenario.plant
        plant = replace(plant, frequencies_hz=tuple(map(float, modal.frequencies_hz)),
                        damping=tuple(map(float, modal.damping)))
        design = runner.design_of(replace(sweep.scenario, plant=plant))
    truth = replace(ctx.truth, zoh=modal_zoh(modal, sweep.scenario.loop_period_s))
    if "everett_perturbation_um" in values:
        everett = _canceller_everett(design, float(values["everett_perturbation_um"]), sample.everett_seed)
        design = replace(design, model=replace(design.model, everett=everett))
    return design, truth


def _sample_scenario(sweep: SweepConfig, values: dict, sample: Sample):
    """The base scenario with the sample's loop, sensor and amplifier, and its own sensor seed."""
    sc = sweep.scenario
    sensor = replace(sc.sensor, seed=sample.sensor_seed,
                     noise_rms_um=float(values.get("sensor_noise_rms_um", sc.sensor.noise_rms_um)))
    amp = sc.amplifier
    amplifier = replace(amp, min_V=float(values.get("amplifier_min_V", amp.min_V)),
                        max_V=float(values.get("amplifier_max_V", amp.max_V)),
                        slew_V_per_s=values.get("amplifier_slew_V_per_s", amp.slew_V_per_s))
    loop = replace(sc.loop, computation_delay_samples=int(values.get("computation_delay_samples",
                                                                     sc.loop.computation_delay_samples)))
    return replace(sc, sensor=sensor, amplifier=amplifier, loop=loop)


def _run_sample(ctx: SweepContext, sample: Sample) -> tuple[list[dict], float]:
    """Every controller's row for one sample, and the time spent in the loops (s)."""
    sweep = ctx.sweep
    values = sample.values
    modal, parameters = sample_plant(ctx.truth.spec, values)
    design, truth = _sample_design(ctx, values, sample, modal)
    sc = _sample_scenario(sweep, values, sample)
    fmu = _worker_fmu(ctx)
    rows, loop_s = [], 0.0
    loop_columns = any(getattr(sweep.criteria, key) is not None for key in LOOP_CRITERIA)  # ~0.5 s a run: on demand
    for name in sweep.controllers:
        run = runner.Run(sc, name, design, fmu, truth, fmu_parameters=parameters,
                         bounds=(sweep.bounds.y_bound_um(sc.command), sweep.bounds.max_abs_V_eff_V))
        for field, value in runner._loop(run).items():
            setattr(run, field, value)
        loop_s += run.wall_s
        runner.score_rows([run])
        summary = run.row
        unbounded = run.unbounded_at_s
        row = {"sample": sample.index, "controller": name, **values,
               **{k: summary[k] for k in RUN_COLUMNS[:-6]},
               "unbounded_at_s": math.nan if unbounded is None else float(unbounded),
               "max_pole_magnitude": run.max_pole_magnitude,
               **loop_robustness(modal, runner.controller_matrices(sc, name, design) if loop_columns else None, sc)}
        row["stable"] = summary["stable"]
        row["passed"] = passed(row, sweep.criteria)
        rows.append(row)
    return rows, loop_s


def run_chunk(ctx: SweepContext, samples: list[Sample]) -> tuple[list[dict], float, float]:
    """Run a chunk of samples on this process (a Dask task).

    Returns
    -------
    rows : list of dict
        One per (sample, controller).
    loop_s : float
        Wall time inside the co-simulation loops, s.
    task_s : float
        Wall time of the whole chunk, s (its overhead is ``task_s - loop_s``).
    """
    t0 = time.perf_counter()
    rows, loop_s = [], 0.0
    for sample in samples:
        sample_rows, s = _run_sample(ctx, sample)
        rows += sample_rows
        loop_s += s
    return rows, loop_s, time.perf_counter() - t0


# --------------------------------------------------------------------------------------------------
# The output folder
# --------------------------------------------------------------------------------------------------


def _check_frequencies(sweep: SweepConfig, truth: TruthAnalysis) -> None:
    """Every sampled mode stays below half the loop rate and the modes stay in order."""
    spec = next((s for s in sweep.vary if s.name == "frequency_pct"), None)
    scale = next((s for s in sweep.vary if s.name == "frequency_scale_pct"), None)
    if spec is None and scale is None:
        return
    f = truth.spec.modal.frequencies_hz
    low, high = (1.0 + np.array(spec.extremes if spec is not None else (0.0, 0.0)) / 100.0)
    common = 1.0 + max(scale.extremes if scale is not None else (0.0,)) / 100.0
    nyquist = sweep.scenario.loop_rate_hz / 2.0
    file = str(sweep.source)
    if f[-1] * high * common >= nyquist:
        key = "vary.frequency_pct" if spec is not None else "vary.frequency_scale_pct"
        raise ScenarioError(file, key, f"mode {len(f)} up to {f[-1] * high * common:g} Hz",
                            f"modes below half the loop rate ({nyquist:g} Hz)")
    if spec is not None and spec.modes == "each" and np.any(f[1:] * low <= f[:-1] * high):
        raise ScenarioError(file, "vary.frequency_pct", f"a range that lets modes swap order (nominal {f.round(1)} Hz)",
                            "a range that keeps every mode below the next")


def _design_digest(design: CompiledDesign) -> str:
    """Digest of what the runs take from the designs: the controllers' matrices and the canceller's table.

    (Not the design cache key, which changes with any edit of the design code, even one that changes
    no number.)
    """
    h = hashlib.sha256()
    arrays = [m for name in sorted(design.feedback) for m in design.feedback[name]]
    arrays += [design.model.everett.nodes_V, design.model.everett.values_V, np.array([design.g0_um_per_V])]
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()[:16]


def _manifest(sweep: SweepConfig, design: CompiledDesign, fmu_sha: str) -> dict:
    return {"sweep": sweep.name, "identity": sweep.identity(), "design": _design_digest(design), "fmu_sha256": fmu_sha,
            "controllers": list(sweep.controllers), "columns": list(sweep.columns), "method": sweep.method,
            "seed": sweep.seed}


def _open_out(out: Path, manifest: dict):
    """Create and lock ``out`` (with a real folder ``parts/``); refuse a folder holding another sweep's parts.

    ``sweep.json`` is untrusted input: one that is not a JSON object (or not a sweep's) counts as another
    sweep's when there are parts, and is replaced when there are none. The sweep's own files that exist as
    anything but a regular file (a symbolic link, a folder) are refused before anything runs.
    """
    from piezobench.testbench.output import OutputError, prepare
    folder = prepare(out, _PARTS)
    for name in _OWN_FILES:  # a link would be read through, or refused only after the runs
        mode = os.lstat(out / name).st_mode if os.path.lexists(out / name) else None
        if mode is not None and not stat.S_ISREG(mode):
            folder.__exit__()
            kind = "a symbolic link" if stat.S_ISLNK(mode) else "not a regular file"
            raise OutputError(f"{out / name}: {kind}, not a file of piezobench's; the sweep writes only regular "
                              "files inside --out (remove it, or choose another --out)")
    path = out / _MANIFEST
    old, _ = read_json_object(path, D.OUTPUT_MANIFEST_MAX_BYTES)
    old = old or {}
    keys = ("identity", "design", "fmu_sha256", "controllers", "columns")
    if any(old.get(k) != manifest[k] for k in keys) and any((out / _PARTS).glob("*.parquet")):
        folder.__exit__()
        which = next(k for k in keys if old.get(k) != manifest[k])
        raise OutputError(f"{out}: holds the results of another sweep ({which} differs in {path}: another sweep "
                          "file, seed, base scenario or code); choose another --out or remove it")
    write_text_atomic(path, json.dumps(manifest, indent=2) + "\n")
    return folder


def _read_parts(out: Path, sweep: SweepConfig) -> pd.DataFrame:
    """The rows of the committed parts. A part is untrusted input: one that is not a regular file, cannot be
    read as Parquet or lacks the sweep's columns is left out with a one-line warning (its samples run again)."""
    columns = {"sample", "controller", *sweep.columns, *RUN_COLUMNS}
    frames = []
    for p in sorted((out / _PARTS).glob("*.parquet")):
        try:
            df = pd.read_parquet(io.BytesIO(read_user_file(p)))
            problem = None if columns <= set(df.columns) else "not a part of this sweep (columns differ)"
        except (OSError, ValueError, ImportError) as exc:  # pyarrow's ArrowInvalid is a ValueError
            problem = f"not a Parquet file ({one_line(exc)[:80]})"
        except Exception as exc:  # noqa: BLE001 - the Parquet reader's own errors on a damaged file
            problem = f"a damaged Parquet file ({type(exc).__name__}: {one_line(exc)[:80]})"
        if problem is None:
            frames.append(df)
        else:
            print(f"piezobench sweep: warning: {p}: {problem}; ignored, its samples run again", file=sys.stderr)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _write_part(out: Path, rows: list[dict]) -> None:
    df = pd.DataFrame(rows)
    first, last = int(df["sample"].min()), int(df["sample"].max())
    buffer = io.BytesIO()
    df.to_parquet(buffer, index=False)
    write_bytes_atomic(out / _PARTS / f"{first:07d}-{last:07d}.parquet", buffer.getvalue())


def _table(parts: pd.DataFrame, sweep: SweepConfig) -> pd.DataFrame:
    """The sweep's rows (samples below ``sweep.samples``), sorted by sample and controller order."""
    order = {name: i for i, name in enumerate(sweep.controllers)}
    df = parts[parts["sample"] < sweep.samples].copy()
    df["_order"] = df["controller"].map(order)
    df = df.sort_values(["sample", "_order"]).drop(columns="_order").reset_index(drop=True)
    columns = ["sample", "controller", *sweep.columns, *RUN_COLUMNS]
    return df[columns].astype({"sample": "int64", "steps": "int64", "stable": bool, "passed": bool,
                               "duration_extended": bool})


# --------------------------------------------------------------------------------------------------
# Execution on Dask
# --------------------------------------------------------------------------------------------------


class _Progress:
    """A progress bar on stderr: runs done / total, rate and ETA (one line per update off a terminal)."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.total, self.done, self.start_done = total, done, done
        self.enabled, self.t0 = enabled, time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.last = -math.inf

    def update(self, runs: int) -> None:
        self.done += runs
        now = time.perf_counter()
        if not self.enabled or (not self.tty and now - self.last < 5.0 and self.done < self.total):
            return
        self.last = now
        rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        eta_text = "--" if not math.isfinite(eta) else f"{int(eta // 60)}m{int(eta % 60):02d}s"
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} runs, {rate:.2f} runs/s, "
                f"ETA {eta_text}")
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr, flush=True)


def _execute(client, ctx: SweepContext, todo: list[Sample], out: Path, progress: _Progress,
             chunk_samples: int) -> dict:
    """Run the samples' chunks on the cluster, committing each as it finishes; returns timing totals."""
    from dask.distributed import as_completed
    context = client.scatter(ctx, broadcast=True)
    chunks = [todo[i:i + chunk_samples] for i in range(0, len(todo), chunk_samples)]
    futures = [client.submit(run_chunk, context, chunk, pure=False) for chunk in chunks]
    totals = {"loop_s": 0.0, "task_s": 0.0}
    try:
        for future in as_completed(futures):
            rows, loop_s, task_s = future.result()
            _write_part(out, rows)
            totals["loop_s"] += loop_s
            totals["task_s"] += task_s
            progress.update(len(rows))
    finally:
        client.cancel(futures)
    return totals


def sweep_engine(sweep: SweepConfig, design: CompiledDesign, fmu_path: Path, engine: str | None = None,
                 say=None) -> str:
    """The loop engine of a sweep's runs: ``engine`` if given (a UsageError if "native" cannot run every
    controller), else "native" when every controller can go native on the sweep's plant FMU (the samples
    change numbers, not blocks), else "python", with one line (``say``) saying why."""
    if engine == "python":
        return engine
    for name in sweep.controllers:
        reason = runner.why_not_native_run(sweep.scenario, name, design, fmu_path)
        if reason is not None:
            if engine == "native":
                raise UsageError(f"piezobench sweep: --engine native: {name}: {reason}")
            runner._say(say, f"engine python: {name}: {reason}")
            return "python"
    return "native"


def run_sweep(path, out_dir=None, samples: int | None = None, workers: int | None = None,
              scheduler: str | None = None, seed: int | None = None, progress: bool = True,
              chunk_samples: int = D.SWEEP_CHUNK_SAMPLES, engine: str | None = None) -> pd.DataFrame:
    """Run a sweep and write its table and report; returns the table.

    Parameters
    ----------
    path : str or pathlib.Path
        The sweep file, or a shipped sweep's name (``"robustness_step"``; an existing path wins: :mod:`.catalog`).
    out_dir : str or pathlib.Path, optional
        Output folder (default ``results/sweep_<name>``); a rerun into it resumes (finished chunks are
        kept), unless it holds another sweep's results (refused).
    samples, seed : int, optional
        Override the file's ``samples`` and ``seed``.
    workers : int, optional
        Processes of the LocalCluster (default: the machine's cores), at most one per chunk to run.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``); then ``workers`` is not used.
    progress : bool
        A progress bar and what is happening on stderr.
    chunk_samples : int
        Samples per task and per committed part file (results do not depend on it).
    engine : {"python", "native"}, optional
        The loop engine, demanded ("native": a UsageError before anything runs if a run cannot go native).
        None (default): "native" when every run can (:func:`sweep_engine`; the same numbers), else "python".

    Returns
    -------
    pandas.DataFrame
        The table of ``DIR/sweep.parquet``. ``attrs["timing"]`` holds ``loop_s`` and ``task_s`` (summed over
        the runs of this call), ``startup_s`` of the cluster (or the connection), ``wall_s`` of the execute
        stage after it and ``runs`` run now.
    """
    say = runner._stderr if progress else None
    if scheduler is not None:
        daskcluster.scheduler_address(scheduler)  # before anything is designed
    sweep = load_sweep(shipped().sweep_file(path, "run_sweep: path"), samples)
    if seed is not None:
        if not 0 <= seed < 2**63:
            raise UsageError(f"piezobench sweep: --seed: found {seed}, expected an integer in [0, 2^63 - 1]")
        sweep = replace(sweep, seed=seed)
    runner._say(say, f"designing the controllers for plant {sweep.scenario.plant.key()}")
    design = runner.design_of(sweep.scenario)
    runner._say(say, "building the plant FMU")
    truth = runner.truth_of(sweep.scenario, design)
    _check_frequencies(sweep, truth)
    fmu_path = runner.plant_fmu(sweep.scenario.plant, truth)
    sweep = replace(sweep, scenario=native.with_engine([sweep.scenario],
                                                      sweep_engine(sweep, design, fmu_path, engine, say))[0])
    fmu_bytes = fmu_path.read_bytes()
    fmu_sha = hashlib.sha256(fmu_bytes).hexdigest()
    out = Path(out_dir) if out_dir is not None else Path("results") / f"sweep_{sweep.name}"
    with _open_out(out, _manifest(sweep, design, fmu_sha)):
        parts = _read_parts(out, sweep)
        done = set(parts["sample"].unique().tolist()) if len(parts) else set()
        todo = [s for s in samples_of(sweep) if s.index not in done]
        total = sweep.samples * len(sweep.controllers)
        bar = _Progress(total, total - len(todo) * len(sweep.controllers), progress)
        timing = {"loop_s": 0.0, "task_s": 0.0, "wall_s": 0.0, "startup_s": 0.0,
                  "runs": len(todo) * len(sweep.controllers)}
        if todo:
            runner._say(say, f"{len(todo)} of {sweep.samples} samples to run x {len(sweep.controllers)} controllers"
                             f" -> {out}")
            t0 = time.perf_counter()
            with daskcluster.client(workers, scheduler, math.ceil(len(todo) / chunk_samples)) as client:
                timing["startup_s"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                ctx = SweepContext(sweep, design, truth, fmu_bytes, fmu_sha)
                try:
                    timing.update(_execute(client, ctx, todo, out, bar, chunk_samples))
                finally:
                    bar.close()
            timing["wall_s"] = time.perf_counter() - t0
        table = _table(_read_parts(out, sweep), sweep)
        buffer = io.BytesIO()
        table.to_parquet(buffer, index=False)
        try:
            write_bytes_atomic(out / "sweep.parquet", buffer.getvalue())
            write_csv_atomic(table, out / "sweep.csv")
            write_report(table, sweep, design, out, sweep_robustness(sweep, design, truth, say))
        except OSError as exc:  # e.g. a plot's name taken by a link since (atomic writers refuse it), a full disk
            from piezobench.testbench.output import OutputError
            raise OutputError(f"{exc.filename or out}: cannot write the sweep's results ({exc.strerror or exc}); "
                              "the runs are kept in parts/, a rerun writes them") from exc
    table.attrs["timing"] = timing
    return table
