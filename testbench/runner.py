"""The scenario runner (``piezobench run``), in named stages.

::

    load -> plan -> design -> build -> execute -> score -> write

- **load**: parse and validate every scenario file before anything runs (:mod:`.scenario`);
- **plan**: one :class:`Run` per scenario x controller;
- **design**: one :class:`~.designcache.CompiledDesign` per distinct (design model, loop rate, controller
  options), from the disk cache or designed now; it sees the design model only;
- **build**: the truth plant (:mod:`.truth`): one plant FMU per distinct truth plant, cached by content hash
  (:mod:`piezobench.fmus`), or the user's own FMU (``[plant] fmu``); and each design judged on its truth
  (:class:`~.truth.TruthAnalysis`: margins, the sampled truth the loop's poles are computed on), cached;
- **execute**: each run through the co-simulation loop on its FMU (:mod:`.cosim`), in parallel local
  processes with ``jobs > 1``; runs are deterministic (seeded sensor noise), so results do not depend
  on ``jobs``. A run of more than :data:`STREAM_MIN_SAMPLES` samples (not a step: a step's record is
  short) is streamed: scored while it runs (:class:`~.scoring.StreamScore`, keeping only a periodic
  command's steady-state window) and its time series written chunk by chunk (:class:`~.output.CsvStream`),
  so that memory stays bounded however long the run;
- **score**: the metrics of each run (:mod:`.scoring`), with the design mismatch and where the plant came
  from (``PlantConfig.provenance``: data files, or the user's FMU with its SHA-256; the design model given
  or identified);
- **write**: the result files (:mod:`.output`), each whole or not at all.

Custom controllers (``[[controller]]``): a continuous transfer function is discretised at the loop rate
with the bilinear (Tustin) transform, without prewarping, through a balanced state-space realisation;
a discrete state space runs as given. Either may sit behind the hysteresis canceller (``cancel = true``).
"""

from __future__ import annotations

import atexit
import math
import concurrent.futures
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from piezobench import defaults as D
from piezobench.errors import DesignError, IdentificationRefused, ScenarioError, SynthesisError
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace, Sensor
from piezobench.testbench.canonical import canonical_ss
from piezobench.testbench.config import PlantConfig, Scenario
from piezobench.testbench.controllers import FeedbackController
from piezobench.testbench import kinds, margincheck, native
from piezobench.testbench.criteria import failed_criteria, loop_stable, unstable_note
from piezobench.testbench.cosim import LOOP_COLUMNS, FmuPlant, loop_frame
from piezobench.testbench.designcache import CompiledDesign, cache_file, compiled_design, design_key
from piezobench.testbench.native import NativeUnavailable, make_loop, why_not_native
from piezobench.testbench.output import CsvStream
from piezobench.testbench.scenario import load_scenarios
from piezobench.testbench.scoring import (ScoreParams, StreamScore, next_step_duration_s, score_params, score_run,
                                          settling, verify_window_s)
from piezobench.testbench.truth import (TruthAnalysis, design_report, mismatch, truth_analysis,
                                        truth_fmu, truth_plant_options)

__all__ = ["PAPER_SUITE", "STREAM_MIN_SAMPLES", "DesignReport", "Results", "Run", "run", "build", "build_controller",
           "controller_matrices", "design", "design_of", "design_reports", "execute", "load",
           "plan", "plant_fmu", "run_suite", "score", "truth_of"]

#: The paper's scenario suite (shipped as package data).
PAPER_SUITE = Path(str(resources.files("piezobench.scenarios") / "paper"))
#: Runs longer than this many samples (2^20: 52 s at 20 kHz) are streamed (scored while they run, their
#: time series written chunk by chunk); shorter ones are held whole (:attr:`Run.series`).
STREAM_MIN_SAMPLES = 1 << 20


@dataclass
class Run:
    """One scenario x controller run, filled in stage by stage.

    Attributes
    ----------
    scenario : Scenario
    controller : str
        Controller id (built-in or ``[[controller]]`` name).
    design : CompiledDesign or None
        Set by :func:`design`.
    fmu_path : pathlib.Path or None
        Set by :func:`build`.
    truth : TruthAnalysis or None
        The design judged on the scenario's truth plant, set by :func:`build`.
    series : pandas.DataFrame or None
        Time series at the loop rate, set by :func:`execute`: the whole run; for a streamed run only a
        periodic command's steady-state window (None for other commands).
    n_samples : int
        Loop samples of the run.
    wall_s : float
        Wall time of the loop, s.
    verify_s : float
        Settling verification window of this run, s (from the loop's slowest pole).
    max_pole_magnitude : float
        Largest |z| of the sampled loop on the truth's linear part (with the computation delay).
    unbounded_at_s : float or None
        When the response left ``bounds``, s (the loop stopped there); None for a run that stayed bounded.
    streamed : bool
        The run was longer than :data:`STREAM_MIN_SAMPLES`: scored while it ran.
    scores : dict or None
        A streamed run's scores (the keys of :func:`~.scoring.score_run`).
    digest : str or None
        A streamed run's :func:`~.output.frame_digest`, computed while it ran.
    csv_tmp : pathlib.Path or None
        A streamed run's time series, written while it ran (renamed into ``runs/`` by the write stage).
    row : dict or None
        Summary row, set by :func:`score`.
    fmu_parameters : dict
        FMU parameters set before the run (``FmuPlant.parameters``; empty: the FMU's start values).
    bounds : tuple of float
        ``(max_abs_y_um, max_abs_V_eff_V)``: the loop stops when the response leaves them
        (:class:`~piezobench.testbench.cosim.Loop`); ``inf`` = no check.
    engine_demanded : bool
        The scenario's ``[loop] engine`` was demanded (``--engine``): a run that cannot go native is an error
        (:class:`~piezobench.testbench.native.NativeUnavailable`) instead of a notice and the python engine.
    """

    scenario: Scenario
    controller: str
    design: CompiledDesign | None = None
    fmu_path: Path | None = None
    truth: TruthAnalysis | None = None
    series: pd.DataFrame | None = field(default=None, repr=False)
    n_samples: int = 0
    wall_s: float = 0.0
    verify_s: float = D.SETTLING_VERIFY_S
    max_pole_magnitude: float = math.nan
    unbounded_at_s: float | None = None
    streamed: bool = False
    scores: dict | None = field(default=None, repr=False)
    digest: str | None = None
    csv_tmp: Path | None = None
    row: dict | None = None
    fmu_parameters: dict = field(default_factory=dict)
    bounds: tuple[float, float] = (math.inf, math.inf)
    engine_demanded: bool = False

    @property
    def label(self) -> str:
        """``<scenario>__<controller>``: the run's file stem."""
        return f"{self.scenario.name}__{self.controller}"


def load(paths=None) -> list[Scenario]:
    """Stage 1: parse and validate scenario files and folders (default: the paper's suite).

    ``paths`` may also hold shipped names (a suite, ``paper``; a scenario, ``step_100um`` or
    ``paper/step_100um``; an existing path wins: :mod:`.catalog`) and :class:`Scenario` objects (built in
    code), which are validated as files are.
    """
    from piezobench.testbench.catalog import shipped
    from piezobench.testbench.scenario import validate
    items = list(paths) if isinstance(paths, (list, tuple)) else [paths] if paths is not None else [PAPER_SUITE]
    scenarios = []
    for item in items:
        scenarios += [validate(item)] if isinstance(item, Scenario) else load_scenarios(
            [shipped().scenario_target(item, "piezobench.run: scenarios")])
    names = [sc.name for sc in scenarios]
    for i, name in enumerate(names):
        if names.index(name) != i:
            raise ScenarioError(str(scenarios[i].source or name), "name", f"{name!r}, the name of another scenario "
                                "of this run too", "a name no other scenario of the run has")
    return scenarios


def plan(scenarios: list[Scenario]) -> list[Run]:
    """Stage 2: one :class:`Run` per scenario x listed controller."""
    return [Run(sc, name) for sc in scenarios for name in sc.controllers]


def design(runs: list[Run], progress=None) -> dict[str, CompiledDesign]:
    """Stage 3: the designs of each distinct (plant, loop rate, controller options), shared by the runs that use it.

    ``progress`` (a callable, or None) gets one line per distinct design: from the cache, or being designed.
    """
    designs: dict[tuple, CompiledDesign] = {}
    for run in runs:
        sc = run.scenario
        key = (sc.plant, sc.loop_rate_hz, kinds.designed_options(sc.controller_options, sc.controllers))
        if key not in designs:
            what = f"plant {run.scenario.plant.key()} at {run.scenario.loop_rate_hz:g} Hz"
            cached = cache_file("designs", design_key(*key)).is_file()
            _say(progress, f"designs for {what} from the cache" if cached else f"designing the controllers for {what}")
            designs[key] = design_of(run.scenario)
        run.design = designs[key]
    return {d.key: d for d in designs.values()}


def design_of(sc: Scenario, controllers: tuple[str, ...] | None = None) -> CompiledDesign:
    """The scenario's designs; a design that cannot be made for the user's data or options
    (:class:`~piezobench.errors.SynthesisError`, :class:`~piezobench.errors.DesignError`) is reported against the
    scenario's keys; so is a listed controller whose kind could not be designed on the design model
    (``CompiledDesign.undesignable``; ``controllers``: the ones to check, default the scenario's list, e.g.
    the one an exporter writes). Any other exception is a bug and propagates."""
    listed = sc.controllers if controllers is None else controllers
    try:
        compiled = compiled_design(sc.plant, sc.loop_rate_hz,
                                   kinds.designed_options(sc.controller_options, (*sc.controllers, *listed)))
        compiled.require(listed)
        return compiled
    except SynthesisError as exc:
        if exc.key is None:
            raise ScenarioError(str(sc.source or sc.name), "plant.design", f"a design that cannot be made ({exc})",
                                "design options nearer the defaults (scenarios/README.md)") from exc
        where, value = _option_of(sc, exc.key)
        raise ScenarioError(str(sc.source or sc.name), where, f"{value!r}, which the design cannot honour",
                            str(exc)) from exc
    except DesignError as exc:
        raise _plant_error(sc, exc) from exc
    except IdentificationRefused as exc:
        raise ScenarioError(str(sc.source or sc.name), "plant.design.max_fit_error_pct",
                            f"{exc.limit_pct:g} %, below the identification's {exc.what}",
                            "a fit within the limit (the identified model is no model of the plant; raise the "
                            "limit only if the fitted modes are right)") from exc


def _plant_error(sc: Scenario, exc: DesignError) -> ScenarioError:
    """A truth or design model that cannot be built from the scenario's data, as the scenario's error."""
    holdout = (" (the design model's hold-out, plant.design.preisach_data = \"holdout20\", keeps every other "
               "grid line and the last)"
               if sc.plant.design.preisach_data == "holdout20" else "")
    return ScenarioError(str(sc.source or sc.name), "plant", f"{exc.found}, from which the truth or the design "
                         f"model cannot be built{holdout}", exc.expected)


def _option_of(sc: Scenario, key: str) -> tuple[str, object]:
    """The scenario key of a design option a design could not honour, and its value: a controller kind's
    option (``controller_options.<id>.<key>``), else a design-model key (``plant.design.<key>``), a plant key
    (``plant.<key>``, e.g. ``damping``) or a top-level key (``loop_rate_hz``)."""
    for name, options in sc.controller_options:
        if hasattr(options, key):
            return f"controller_options.{name}.{key}", getattr(options, key)
    for where, section in (("plant.design.", sc.plant.design), ("plant.", sc.plant), ("", sc)):
        if hasattr(section, key):
            return where + key, getattr(section, key)
    return f"plant.design.{key}", None


def truth_of(sc: Scenario, design: CompiledDesign) -> TruthAnalysis:
    """The scenario's design judged on its truth plant (:func:`~.truth.truth_analysis`, cached); a truth that
    cannot be built from the scenario's data (:class:`~piezobench.errors.DesignError`) is the scenario's error."""
    try:
        return truth_analysis(sc.plant, design)
    except DesignError as exc:
        raise _plant_error(sc, exc) from exc


def plant_fmu(cfg: PlantConfig, truth: TruthAnalysis) -> Path:
    """The truth plant's FMU: the user's (``[plant] fmu``, checked when the scenario was loaded), or the
    truth exported once per truth plant into the cache folder."""
    return truth_fmu(cfg, truth.spec)


def build(runs: list[Run], progress=None) -> dict[str, Path]:
    """Stage 4: the truth plants: one plant FMU per distinct truth plant, each design judged on its truth.

    ``progress`` (a callable, or None) gets one line per plant FMU: built now, from the cache, or the
    scenario's own.
    """
    fmus: dict[str, Path] = {}
    truths: dict[tuple, TruthAnalysis] = {}
    for run in runs:
        cfg = run.scenario.plant
        pair = (cfg, run.design.key)
        if pair not in truths:
            truths[pair] = truth_of(run.scenario, run.design)
        run.truth = truths[pair]
        key = cfg.truth_key()
        if key not in fmus:
            started_ns, t0 = time.time_ns(), time.perf_counter()
            fmus[key] = plant_fmu(cfg, run.truth)
            if cfg.fmu is not None:
                _say(progress, f"plant FMU {cfg.fmu} (the scenario's own)")
            elif fmus[key].stat().st_mtime_ns >= started_ns:  # written now: exported and compiled
                _say(progress, f"built the plant FMU {key} in {time.perf_counter() - t0:.1f} s")
            else:
                _say(progress, f"plant FMU {key} from the cache")
        run.fmu_path = fmus[key]
    return fmus


def controller_matrices(sc: Scenario, name: str, design: CompiledDesign) -> tuple | None:
    """The discrete feedback matrices ``(A, B, C, D)`` of a controller (None for a feed-forward one).

    A custom ``tf`` controller is discretised by Tustin through a balanced state-space realisation
    (:func:`~piezobench.testbench.discretise.tustin_ss`: exact to round-off, where polynomials in z lose
    the low-frequency poles); an ``ss_discrete`` one is taken as given. Both are brought to their canonical
    rounded realisation (:func:`~piezobench.testbench.canonical.canonical_ss`), as the built-in designs are.
    """
    spec = sc.controller_spec(name)
    if spec is None:
        return design.feedback.get(name)  # None for a feed-forward kind
    if spec.kind == "tf":
        from piezobench.testbench.discretise import tustin_ss  # only custom controllers need discretising
        Kd = tustin_ss(spec.num, spec.den, sc.loop_period_s)
        return canonical_ss(Kd.A, Kd.B, Kd.C, Kd.D)
    return canonical_ss(spec.A, spec.B, spec.C, spec.D)


def build_controller(sc: Scenario, name: str, design: CompiledDesign, amplifier: Amplifier | None = None,
                     feedback: tuple | None = None):
    """A fresh controller block for a built-in id or one of the scenario's own controllers.

    A canceller models ``amplifier`` (the loop's), so its memory follows the voltage applied. ``feedback``:
    the custom controller's :func:`controller_matrices`, when the caller has them already.
    """
    spec = sc.controller_spec(name)
    if spec is None:
        return design.controller(name, amplifier, kinds.scenario_canceller(sc, name))
    canceller = design.canceller(amplifier) if spec.cancel else None
    matrices = feedback if feedback is not None else controller_matrices(sc, name, design)
    return FeedbackController(DiscreteStateSpace(*matrices), canceller)


#: FMU instances of this process, one per FMU file, reused across runs (each run's ``Loop`` resets them).
_PLANTS: dict[Path, FmuPlant] = {}


def _plant(fmu_path: Path, cfg: PlantConfig, parameters: dict | None = None) -> FmuPlant:
    """This process's instance of ``fmu_path``, with the parameters its next reset applies: ``hysteresis``
    and ``parameters`` (a sweep's sample), or for a user FMU its own variable names, output unit and
    parameters (``cfg.parameters``, then ``parameters``) and no ``hysteresis``."""
    options = truth_plant_options(cfg)
    plant = _PLANTS.get(fmu_path)
    if plant is None:
        plant = _PLANTS[fmu_path] = FmuPlant(fmu_path, instance_name="piezobench", **options)
    plant.hysteresis = options["hysteresis"]
    plant.parameters = {**options.get("parameters", {}), **(parameters or {})}
    return plant


def _close_plants() -> None:
    while _PLANTS:
        _PLANTS.popitem()[1].close()


def why_not_native_run(sc: Scenario, controller: str, design: CompiledDesign, fmu_path: Path) -> str | None:
    """Why a run of ``controller`` cannot go native (:func:`~.native.why_not_native`), before any loop is made."""
    amplifier = Amplifier(sc.loop_period_s, **asdict(sc.amplifier))
    block = build_controller(sc, controller, design, amplifier)
    return why_not_native(fmu_path, block, Sensor(sc.loop_period_s, 1, **asdict(sc.sensor)), amplifier)


def require_native(runs: list[Run]) -> None:
    """Check, before any loop runs, that every run can go native ("native" demanded: ``--engine native``), and
    mark each run demanded (a run that still cannot is then an error, never a fallback).

    Raises
    ------
    NativeUnavailable
        For the first run that cannot, saying why (the command line's exit 2).
    """
    for run in runs:
        reason = why_not_native_run(run.scenario, run.controller, run.design, run.fmu_path)
        if reason is not None:
            raise NativeUnavailable(f"--engine native: {run.label}: {reason}")
        run.engine_demanded = True


def _score_params(sc: Scenario, n_samples: int, verify_s: float) -> ScoreParams:
    """What a run of ``n_samples`` is scored with (the command's end clipped to the run's)."""
    return replace(score_params(sc), end_s=min(sc.command.end_s, n_samples * sc.loop_period_s),
                   settling_verify_s=verify_s)


def _loop(run: Run, runs_dir: Path | None = None) -> dict:
    """The co-simulation loop of one run: the :class:`Run` fields it sets (``series``, ``n_samples``,
    ``wall_s``, ``verify_s``; for a streamed run also ``streamed``, ``scores``, ``digest``, ``csv_tmp``).

    A step without an explicit ``duration_s`` is continued to a longer record (doubling, up to
    :data:`piezobench.defaults.STEP_MAX_DURATION_S`; the loop goes on from where it stopped, which gives
    the samples a longer run from the start would) until its settling is verified: the response must
    stay in the band for the verification window, max(20 ms, 3 time constants of the loop's slowest
    pole on the truth's linear part), before the record ends. A run of more than
    :data:`STREAM_MIN_SAMPLES` samples (never a step) is streamed: scored chunk by chunk, its CSV written
    into ``runs_dir`` as it runs (nothing written without ``runs_dir`` or with ``time_series = "none"``).
    Both run on one :class:`~.cosim.Loop` with the run's FMU parameters and bounds. A run that leaves
    ``run.bounds`` stops there (``unbounded_at_s``) and is not extended, nor is a run whose linear loop is
    unstable (an infinite verification window).
    """
    sc = run.scenario
    dt, delay = sc.loop_period_s, sc.loop.computation_delay_samples
    amplifier = Amplifier(dt, **asdict(sc.amplifier))
    feedback = controller_matrices(sc, run.controller, run.design)  # discretised once: for the block and the poles
    controller = build_controller(sc, run.controller, run.design, amplifier, feedback)
    poles = run.truth.closed_loop_poles(feedback, delay)
    verify_s = verify_window_s(poles, dt)
    pole_magnitude = float(np.max(np.abs(poles))) if len(poles) else 0.0
    extendable = sc.command.type == "step" and not sc.duration_explicit
    duration_s = sc.duration_s
    n_max = int(round(max(duration_s, D.STEP_MAX_DURATION_S if extendable else 0.0) * sc.loop_rate_hz))
    loop = make_loop(sc.loop.engine, _plant(run.fmu_path, sc.plant, run.fmu_parameters), controller,
                     Sensor(dt, n_max, **asdict(sc.sensor)), amplifier, dt, delay, demanded=run.engine_demanded,
                     max_abs_y_um=run.bounds[0], max_abs_V_eff_V=run.bounds[1])
    if sc.command.type != "step" and sc.n_samples > STREAM_MIN_SAMPLES:
        n = sc.n_samples
        scorer = StreamScore(_score_params(sc, n, verify_s), n, dt)
        path = runs_dir / f"{run.label}.csv" if runs_dir is not None and sc.output.time_series == "csv" else None
        with CsvStream(path, LOOP_COLUMNS, sc.output.decimate) as csv:
            def sink(chunk: dict) -> None:
                scorer.add(chunk)
                csv.add(chunk)
            loop.advance(sc.command.reference, n, sink)
        return dict(series=scorer.steady, n_samples=loop.samples, wall_s=loop.wall_s, verify_s=verify_s,
                    max_pole_magnitude=pole_magnitude, unbounded_at_s=loop.unbounded_at_s, streamed=True,
                    scores=scorer.result(), digest=csv.digest, csv_tmp=csv.tmp)
    chunks: list[dict] = []
    while True:  # a step's record is continued (not run again) until its settling is verified
        loop.advance(sc.command.reference, int(round(duration_s * sc.loop_rate_hz)) - loop.samples, chunks.append)
        if not extendable or loop.unbounded_at_s is not None or not math.isfinite(verify_s):
            break  # an unstable loop's settling can never be verified
        cmd = sc.command
        t, y = (np.concatenate([chunk[c] for chunk in chunks]) for c in ("t_s", "y_um"))
        result = settling(t, y, cmd.start_s, cmd.offset_um + cmd.amplitude_um, cmd.amplitude_um,
                          sc.scoring.settling_band_pct, verify_s)
        longer = next_step_duration_s(result, duration_s, verify_s, D.STEP_MAX_DURATION_S)
        if longer is None:
            break
        duration_s = longer
    series = loop_frame(chunks, loop)
    return dict(series=series, n_samples=len(series), wall_s=loop.wall_s, verify_s=verify_s,
                max_pole_magnitude=pole_magnitude, unbounded_at_s=loop.unbounded_at_s)


def _worker_init() -> None:
    """Worker processes end with their parent (Linux: PR_SET_PDEATHSIG), never left blocked."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    atexit.register(_close_plants)


def execute(runs: list[Run], jobs: int = 1, progress=None, runs_dir: Path | None = None) -> None:
    """Stage 5: run every loop (``jobs`` local processes, at most one per run; results do not depend on it).

    ``runs_dir`` is the output's ``runs/`` folder, where streamed runs write their time series as they run
    (None: they write none).
    """
    t0 = time.perf_counter()
    jobs = min(jobs, len(runs))  # at most one process per run
    if jobs > 1:
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init) as pool:
            futures = {pool.submit(_loop, run, runs_dir): run for run in runs}
            for done, fut in enumerate(concurrent.futures.as_completed(futures), 1):
                run = futures[fut]
                for name, value in fut.result().items():
                    setattr(run, name, value)
                _progress(progress, done, len(runs), run, t0)
        return
    try:
        for done, run in enumerate(runs, 1):
            for name, value in _loop(run, runs_dir).items():
                setattr(run, name, value)
            _progress(progress, done, len(runs), run, t0)
    finally:
        _close_plants()


def score(runs: list[Run]) -> pd.DataFrame:
    """Stage 6: one summary row per run (scores, then the design mismatch); the summary table.

    Each row gives the loop's verdict (``stable``: bounded and ``max_pole_magnitude``, the largest |z| of the
    loop on the truth with the computation delay, below 1; an unstable run's ``settling_note`` says so),
    the scenario's ``[criteria]`` judged (``pass``: True or False, None without criteria; ``failed_criteria``:
    what failed, ``; ``-separated), how long the run was (``duration_s``), whether the runner extended a
    step's record to verify its settling (``duration_extended``) and the verification window used
    (``settling_verify_s``).
    """
    score_rows(runs)
    return pd.DataFrame([run.row for run in runs])


def score_rows(runs: list[Run]) -> None:
    """Set each run's summary row (``Run.row``) without building the table (a sweep scores run by run)."""
    for run in runs:
        sc = run.scenario
        n = run.n_samples
        duration_s = n * sc.loop_period_s
        raw = run.scores if run.streamed else score_run(run.series, _score_params(sc, n, run.verify_s))
        # a score that overflowed (e.g. an overshoot over a vanishing step) is not a number: NaN, never inf
        scores = {k: (v if not isinstance(v, float) or math.isfinite(v) else math.nan) for k, v in raw.items()}
        stable = loop_stable(run.max_pole_magnitude, run.unbounded_at_s)
        if not stable:  # the verdict first: an unstable loop's settling is no question of time
            scores["settling_note"] = unstable_note(run.max_pole_magnitude, run.unbounded_at_s)
        run.row = {"scenario": sc.name, "controller": run.controller, "command": sc.command.type,
                   "frequency_hz": sc.command.frequency_hz if sc.command.is_periodic else np.nan,
                   "stable": stable, "max_pole_magnitude": run.max_pole_magnitude, "pass": None,
                   "failed_criteria": "", **scores, "steps": n, "duration_s": duration_s,
                   "duration_extended": n != sc.n_samples, "settling_verify_s": run.verify_s,
                   "computation_delay_samples": sc.loop.computation_delay_samples, "wall_s": run.wall_s,
                   **{f"mismatch_{k}": v for k, v in mismatch(run.design, run.truth).items()},
                   "mismatch_canceller": kinds.scenario_canceller(sc, run.controller),
                   **sc.plant.provenance()}
        criteria = sc.criteria_of(run.controller)
        if criteria is not None:
            failures = failed_criteria({**run.row, "unbounded_at_s": run.unbounded_at_s}, criteria)
            run.row.update({"pass": not failures, "failed_criteria": "; ".join(failures)})


@dataclass(frozen=True)
class DesignReport:
    """A design as the results show it: judged on the truth of the scenarios that ran it.

    Attributes
    ----------
    key : str
        ``<design key>-<truth analysis key>``.
    plant : PlantConfig
        The scenario's plant configuration.
    report : dict
        :func:`~.truth.design_report`: the design report with the margins on the truth.
    robustness : tuple
        The design's robustness curves (``CompiledDesign.robustness``).
    """

    key: str
    plant: PlantConfig
    report: dict
    robustness: tuple = field(repr=False)


def design_reports(runs: list[Run]) -> dict[str, DesignReport]:
    """One :class:`DesignReport` per distinct (design, truth) of the runs, in the runs' order."""
    reports: dict[str, DesignReport] = {}
    for run in runs:
        key = f"{run.design.key}-{run.truth.key}"
        if key not in reports:
            entry = design_report(run.design, run.truth)
            if run.scenario.uncertainty is not None:  # [uncertainty]: the robustness analysis (report.md)
                from piezobench.testbench.robust import design_robustness, uncertainty_of
                entry["robustness"] = design_robustness(run.design, run.truth, uncertainty_of(run.scenario))
            reports[key] = DesignReport(key, run.scenario.plant, entry, run.design.robustness)
    return reports


@dataclass
class Results:
    """What a run of scenarios produced: the summary, every run's time series, the scenarios and designs.

    Attributes
    ----------
    summary : pandas.DataFrame
        One row per scenario x controller (the columns of ``summary.csv``).
    runs : list of Run
        The runs, with their time series (``Run.series``) and summary rows.
    scenarios : list of Scenario
    designs : dict of str to DesignReport
        The designs used, each judged on its truth plant, by key.
    """

    summary: pd.DataFrame
    runs: list[Run]
    scenarios: list[Scenario]
    designs: dict

    def series(self, scenario: str, controller: str) -> pd.DataFrame | None:
        """The time series of one run (columns ``t_s, r_um, y_um, y_meas_um, V_hat_V, V_cmd_V, V_V, V_eff_V``).

        Of a streamed run (:data:`STREAM_MIN_SAMPLES`) only a periodic command's steady-state window is
        kept (None for other commands): the whole series is in ``runs/`` of the output folder it was run
        with (``run(..., out_dir=...)``; a streamed run without one writes none, not even later through
        :meth:`write`).
        """
        for run in self.runs:
            if run.scenario.name == scenario and run.controller == controller:
                return run.series
        raise KeyError(f"no run {scenario!r} / {controller!r}; runs: {[r.label for r in self.runs]}")

    def _of(self, scenario: str) -> tuple[Scenario, dict]:
        sc = next((s for s in self.scenarios if s.name == scenario), None)
        if sc is None:
            raise KeyError(f"no scenario {scenario!r}; scenarios: {[s.name for s in self.scenarios]}")
        return sc, {run.controller: run.series for run in self.runs if run.scenario is sc}

    def plot(self, scenario: str):
        """The scenario's response figure: step response, or tracking for other commands (a Figure)."""
        from piezobench.testbench import report
        from piezobench.testbench.scoring import score_params, steady_window
        sc, series = self._of(scenario)
        title = sc.description or sc.name
        if any(df is None for df in series.values()):
            raise ValueError(f"scenario {scenario!r}: its runs were streamed (over {STREAM_MIN_SAMPLES} samples) "
                             "and only their scores were kept; the time series are in runs/ of the output folder")
        if sc.command.type == "step":
            settling_s = {run.controller: run.row["settling_time_s"] for run in self.runs if run.scenario is sc}
            return report.figure_step(series, title, sc.command, sc.scoring.settling_band_pct, settling_s)
        window = steady_window(score_params(sc), sc.duration_s) if sc.command.is_periodic else None
        return report.figure_tracking(series, window, title)

    def plot_loops(self, scenario: str):
        """The scenario's steady-state loops (voltage- and command-displacement; periodic commands)."""
        from piezobench.testbench import report
        from piezobench.testbench.scoring import score_params, steady_window
        sc, series = self._of(scenario)
        if not sc.command.is_periodic:
            raise ValueError(f"scenario {scenario!r} has a {sc.command.type} command: loops need a periodic one")
        return report.figure_loops(series, steady_window(score_params(sc), sc.duration_s), sc.description or sc.name)

    def write(self, out_dir, jobs: int = 1) -> list[str]:
        """Write the result files into ``out_dir`` (as ``piezobench run --out``); returns them (relative)."""
        from piezobench.testbench import output
        with output.prepare(out_dir) as folder:
            return output.write(folder, self.scenarios, self.runs, self.summary, self.designs, jobs)


def run(scenarios=None, out_dir=None, jobs: int = 1, progress: bool = False, engine: str | None = None) -> Results:
    """Run scenarios: the one-call API (``from piezobench import run``).

    Parameters
    ----------
    scenarios : path, Scenario, or list of them, optional
        Scenario files, folders, shipped names (``"realistic"``, ``"step_100um"``: :func:`load`) or
        :class:`Scenario` objects (default: the paper's suite).
    out_dir : str or Path, optional
        Also write the result files there (as ``piezobench run --out``); None (default): write nothing.
    jobs : int
        Parallel worker processes (results do not depend on it).
    progress : bool
        Print what is happening on stderr.
    engine : {"python", "native"}, optional
        Every scenario's ``[loop] engine`` replaced, and demanded: with "native", a run that cannot go native
        is an error (:class:`~.native.NativeUnavailable`) before any loop runs. None (default): each
        scenario's key, where "native" falls back to "python" with a one-line notice.

    Returns
    -------
    Results
        The summary DataFrame, each run's time series, the scenarios and designs, and figures.

    Examples
    --------
    >>> from piezobench import run
    >>> results = run("step_100um")                               # doctest: +SKIP
    >>> results.summary[["controller", "settling_time_s"]]        # doctest: +SKIP
    >>> results.plot("step_100um")                               # doctest: +SKIP
    """
    from piezobench.testbench import output

    say = _stderr if progress else None
    scenarios = native.with_engine(load(scenarios), engine)
    runs = plan(scenarios)
    design(runs, say)
    build(runs, say)
    margincheck.require_margins(runs)
    if engine == "native":
        require_native(runs)
    designs = design_reports(runs)
    if out_dir is None:
        execute(runs, jobs, say)
        return Results(score(runs), runs, scenarios, designs)
    with output.prepare(out_dir) as folder:  # writable and locked before any loop runs
        execute(runs, jobs, say, folder.path / "runs")
        results = Results(score(runs), runs, scenarios, designs)
        _say(say, f"writing results to {folder.path}")
        output.write(folder, scenarios, runs, results.summary, designs, jobs, say)
    return results


def run_suite(paths=None, out_dir="results", jobs: int = 1, progress=True, engine: str | None = None) -> pd.DataFrame:
    """Run scenarios and write the results (``piezobench run``); returns the summary table of this run.

    Parameters
    ----------
    paths : list of str or Path, optional
        Scenario files or folders, or shipped names (default: the paper's suite).
    out_dir : str or Path
        Output folder (created). Only the files of the scenarios run now are replaced; results of other
        scenarios in the folder are kept (:mod:`.output`).
    jobs : int
        Parallel worker processes (results do not depend on it).
    progress : bool
        Print what is happening, and one line per finished run, on stderr.
    engine : {"python", "native"}, optional
        As :func:`run` (``piezobench run --engine``).
    """
    return run(paths, out_dir=out_dir, jobs=jobs, progress=progress, engine=engine).summary


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _say(progress, message: str) -> None:
    if progress is not None:
        progress(message)


def _progress(progress, done: int, total: int, run: Run, t0: float) -> None:
    _say(progress, f"[{done}/{total}] {run.scenario.name} / {run.controller}: {run.n_samples} steps in "
                   f"{run.wall_s:.1f} s (elapsed {time.perf_counter() - t0:.1f} s)")
