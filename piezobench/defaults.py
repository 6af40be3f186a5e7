"""Every default of piezobench, in one place (as python-control's ``config.defaults``).

This module imports nothing but the standard library, so the scenario parser, the command line and
the FMU exporter can read it without pulling in the design stack. Quantities are SI unless the name
carries another unit (``_um``, ``_V``, ``_hz``, ...), as at the user-facing edges.
"""

from __future__ import annotations

import os
from pathlib import Path

# --- the loop -------------------------------------------------------------------------------------
#: Loop (controller sampling and FMU communication) rate, Hz: the paper's 20 kHz dSPACE loop.
LOOP_RATE_HZ = 20000.0

# --- the amplifier (the paper's 0-60 V unipolar drive; Table 2 is identified on 0-60 V) ------------
AMPLIFIER_MIN_V = 0.0
AMPLIFIER_MAX_V = 60.0
AMPLIFIER_SLEW_V_PER_S = None  # unlimited

# --- the sensor (the paper's laser sensor: 0.1-0.2 um resolution) ---------------------------------
SENSOR_NOISE_RMS_UM = 0.05
SENSOR_RESOLUTION_UM = 0.1
SENSOR_SEED = 1
SENSOR_BANDWIDTH_HZ = None  # ideal

# --- the FE model and the truth plant -------------------------------------------------------------
FE_ELEMENTS = 16
#: Elements of an FE mesh: at least one per segment [0, x1], [x1, x2], [x2, L]; at most this many (the
#: model is dense and solved whole: 128 elements, 384 degrees of freedom, take ~10 s for ``plant``).
FE_MIN_ELEMENTS = 3
FE_MAX_ELEMENTS = 128
EP_READING = "short_circuit"
NEGATIVE_DENSITY = "keep"
PLANT_MODES = 4
PLANT_HYSTERESIS = True
GAIN_READING = "measured"
#: Lowest mode frequency accepted (``plant.frequencies_hz``, ``--frequencies-hz``), Hz: a bending mode of a
#: positioning actuator is tens of Hz and up; a calibration to far below scales the mode's gain by
#: (f_FE / f)^2, which overflows (1e-300 Hz) long before it means anything.
MIN_MODE_FREQUENCY_HZ = 1.0
#: Largest modal damping ratio accepted: critically (1) and over-damped (> 1) modes are exact in the FMU's
#: and models.reference's closed-form discretisation (series near 1, combined exponentials above).
MAX_DAMPING = 10.0
#: Preisach memory: minor loops narrower than this are forgotten, V; and the stack's capacity.
PREISACH_DEADBAND_V = 1e-3
PREISACH_MEMORY_CAPACITY = 64
#: Preisach density of the truth plant: "paper" (Eqs 8-9 on Table 2) or "smooth" (models.smooth_density).
PREISACH_DENSITY = "paper"
#: The smooth density: node spacing of its Everett table and knot spacing of its hat functions, V.
SMOOTH_STEP_V = 0.5
SMOOTH_KNOT_STEP_V = 5.0
#: Creep of the truth plant, % per decade of time after a step (0 = off; models.creep).
CREEP_PCT_PER_DECADE = 0.0
#: Largest creep accepted, % per decade (PZT: 1-2; the weights stay positive far beyond).
CREEP_MAX_PCT_PER_DECADE = 10.0
#: Reference time of the vendors' log law dL(t) = dL(t0) (1 + gamma log10(t / t0)), s.
CREEP_T0_S = 0.1
#: The relaxation spectrum: log-spaced times from CREEP_TAU_MIN_S to CREEP_TAU_MAX_S, s.
CREEP_TAU_MIN_S = 1e-3
CREEP_TAU_MAX_S = 100.0
CREEP_TAUS_PER_DECADE = 2

# --- the design model and the designs -------------------------------------------------------------
DESIGN_MODES = 2
PREISACH_DATA = "holdout20"
PERTURBATION_UM = 3.1
DESIGN_SEED = 1
WEIGHTS = "derived"
#: Hysteresis canceller of the cancelling kinds (hinf_cancel, cancel_only): "preisach" (Eq 28),
#: "prandtl_ishlinskii" (models.prandtl_ishlinskii's modified operator) or "none".
CANCELLER = "preisach"
#: The Prandtl-Ishlinskii canceller's fit: output dead-zones of the modified operator (Kuhnen 2003), its
#: alternations, and the floor of the linear play's weight (V_eff per V), which keeps the inverse defined.
PI_DEAD_ZONES = 4
PI_FIT_ITERATIONS = 30
PI_MIN_LINEAR_WEIGHT = 0.05
HINF_ORDER = 7
#: W_e's closed-loop natural frequency on the Table 1 beam, Hz (scaled by the beam's first mode for others).
HINF_WN_HZ = 40.0
EPS_E = 1e-3   # W_e's low-frequency parameter (Eq 33)
EPS_U = 0.05   # W_u's high-frequency parameter (Eq 34)
#: PI + double-lead's rule (testbench.pidlead): the design crossover starts at this many times the design
#: model's first mode and steps down by PIDL_CROSSOVER_STEP (to PIDL_MIN_CROSSOVER_PER_FIRST_MODE at least)
#: until the loop on the design model, with PIDL_DELAY_SAMPLES of computation delay, keeps the minimum margins.
PIDL_CROSSOVER_PER_FIRST_MODE = 1.1
PIDL_CROSSOVER_STEP = 0.01
PIDL_MIN_CROSSOVER_PER_FIRST_MODE = 1.01
#: Phase margin at the design crossover, deg, with the delays budgeted; crossover / PI-zero ratio.
PIDL_PHASE_MARGIN_DEG = 30.0
PIDL_PI_RATIO = 1.5
#: Computation delay budgeted in the leads' phase and in the margin check, samples.
PIDL_DELAY_SAMPLES = 1
#: The minimum margins of every feedback loop on the truth, with the run's computation delay (a run whose
#: loop keeps less is refused: testbench.runner), and the margins PI + double-lead's rule designs for.
MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 15.0
#: hinf_robust (testbench.kinds.hinf_robust): the design model's first mode placed this far below its nominal, %
#: (below the lowest first mode of the robustness sweep's +-10 %, with margin).
ROBUST_MODE1_LOW_PCT = 13.0
#: hinf_robust: corner of the effort weight's shelf over the design model's first mode (300 Hz on Table 1's beam).
ROBUST_EFFORT_CORNER_RATIO = 2.0
#: hinf_robust: the shelf's upper corner over its lower one (the weight rises by this ratio squared).
ROBUST_EFFORT_SHELF_RATIO = 33.0
#: hinf_robust: reduced order of its controller (the full one has 13 states).
ROBUST_HINF_ORDER = 9
#: Significant bits of every coefficient of a controller the loop runs (testbench.canonical): the
#: rounding that makes a design the same bits on every CPU and BLAS kernel.
CANONICAL_BITS = 28

# --- custom [[controller]] kind = "tf" (testbench.discretise.tustin_ss works on its roots) -----------
#: Highest degree of a custom tf's denominator (the roots of a longer polynomial lose their accuracy).
TF_MAX_ORDER = 20
#: A pole beyond this many times 2 fs (a negligible leading coefficient: a near-improper K) is refused.
TF_MAX_POLE_FACTOR = 1e6
#: A pole within this relative distance of s = 2 fs is the Tustin map's singular point.
TF_TUSTIN_POLE_CLEARANCE = 1e-9

# --- identification of a plant FMU (piezobench identify-fmu) ----------------------------------------
#: Most voltages of a FORC grid: a 1 V grid over the 0-60 V drive, 1891 reversal points (~70 times the
#: 28 points of Table 2's 7-line grid, minutes of simulation).
FORC_MAX_GRID_POINTS = 61
#: The identification's frequency-response fit (testbench.experiments.fit_verdict), % of the measured response
#: (100 ||H_fit - H|| / ||H||): above IDENTIFY_MAX_FIT_ERROR_PCT the identification is refused (exit 2;
#: ``identify-fmu --max-fit-error-pct``, ``[plant.design] max_fit_error_pct``), above
#: IDENTIFY_WARN_FIT_ERROR_PCT it is flagged. A linear FMU is fitted to round-off; the project's FMU with its
#: hysteresis to 0.56 % (Table 1 beam) and 0.72 % (a second beam): the small-signal slope changes at the bias.
#: The Bouc-Wen fixture's hysteresis makes its small-signal response amplitude dependent (5.5 % at the
#: multisine's 1 % of the range, 0.6 % at 0.1 %): flagged, as a linear model of it is. 10 % is a loop gain off by ~1 dB where the response is largest, the
#: order of the margins a design keeps; 75 % (a mode the multisine never reached) is no model of the plant.
IDENTIFY_MAX_FIT_ERROR_PCT = 10.0
IDENTIFY_WARN_FIT_ERROR_PCT = 3.0
#: Prominence of a resonance peak of the measured |H|, dB (a mode's peak; ripple of the fit is far below).
IDENTIFY_PEAK_PROMINENCE_DB = 3.0
#: Largest user FMU read, bytes (a plant FMU is a few hundred kB; its sources and binaries stay far below).
USER_FMU_MAX_BYTES = 2**30

# --- commands and scoring -------------------------------------------------------------------------
#: Samples between a measurement and the application of the command computed from it.
COMPUTATION_DELAY_SAMPLES = 0
#: The loop engine ([loop] engine): "python" (the co-simulation blocks, testbench.cosim) or "native" (the whole
#: loop compiled with the plant FMU's sources, testbench.native; the same numbers).
LOOP_ENGINE = "python"
#: First record length of a step run without an explicit duration_s, s; the runner doubles it until
#: the settling is verified, up to STEP_MAX_DURATION_S.
STEP_DURATION_S = 0.1
STEP_MAX_DURATION_S = 1.0
#: Shortest settling verification window, s (longer when the slowest closed-loop mode needs it).
SETTLING_VERIFY_S = 0.02
STEP_START_S = 0.005
SETTLING_BAND_PCT = 2.0
#: The step plot's time axis ends this many slowest settling times after the step, and begins this
#: fraction of its span before it (the whole record when no run settled).
STEP_PLOT_SETTLING_TIMES = 2.0
STEP_PLOT_LEAD_FRACTION = 0.1
#: Half-height of the step plot's panel near the target, in settling band half-widths.
STEP_PLOT_NEAR_BANDS = 4.0
STEADY_PERIODS = 2
SETTLE_PERIODS = 1

# --- where generated files go ---------------------------------------------------------------------
CACHE_ENV = "PIEZOBENCH_CACHE"


#: Longest name (one path component) and path the file systems in use accept, bytes (NAME_MAX and PATH_MAX
#: of Linux; a longer ``--out`` or ``-o`` is refused before anything runs).
MAX_NAME_BYTES = 255
MAX_PATH_BYTES = 4095
#: Bytes the atomic writers add to a file's name for their temporary file ``.<name>.<12 hex digits>.tmp``.
TMP_NAME_EXTRA_BYTES = 18


def cache_dir() -> Path:
    """Folder of generated FMUs and cached designs.

    ``$PIEZOBENCH_CACHE`` if set, else ``$XDG_CACHE_HOME/piezobench``, else ``~/.cache/piezobench``.
    Nothing is ever written inside the installed package.
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "piezobench"

# --- sweeps (piezobench sweep) ----------------------------------------------------------------------
SWEEP_SAMPLES = 100
#: Most samples (runs per controller) of one sweep.
SWEEP_MAX_SAMPLES = 1_000_000
#: Most worker processes ``piezobench run --jobs`` and ``sweep --workers`` accept; a run starts at most one
#: per run (scenario x controller), a sweep at most one per chunk of samples.
MAX_PROCESSES = 1024
SWEEP_SEED = 1
#: Bounded-response check: a run whose |tip| or |V_eff| leaves these bounds stops, scored unstable.
#: (the |tip| bound is this factor times the command's largest |value|, unless the sweep file sets one)
SWEEP_Y_BOUND_FACTOR = 5.0
SWEEP_MAX_ABS_V_EFF_V = 1000.0
#: Loop samples between two bounded-response checks (the check costs nothing in between).
BOUND_CHECK_SAMPLES = 256
#: Seconds ``sweep --scheduler`` waits for the scheduler to answer before it gives up (one line, exit 2).
DASK_CONNECT_TIMEOUT_S = 20.0
#: Seconds the sweep's Dask client, then its local cluster, may take to close at the end.
DASK_CLOSE_TIMEOUT_S = 10.0
#: Samples per committed chunk of a sweep's results (a kill loses at most the chunks in flight).
SWEEP_CHUNK_SAMPLES = 4

# --- robustness analysis (piezobench design --robust, testbench/robust.py) ----------------------------
#: The uncertainty set without a scenario's [uncertainty]: the shipped sweep's ranges (robustness_step.toml)
#: and computation delays 0..1 sample.
ROBUST_FREQUENCY_PCT = (-10.0, 10.0)
ROBUST_DAMPING = (0.005, 0.03)
ROBUST_STATIC_GAIN_PCT = (-10.0, 10.0)
ROBUST_MAX_DELAY_SAMPLES = 1
#: Largest scale of the set the worst-case search tries (it stops earlier where a plant stops being physical).
ROBUST_MAX_SCALE = 10.0
#: Worst-case search: random points besides the set's corners, the best ones refined, the refinement's budget
#: (closed-loop pole computations per refinement), and the points of the performance search.
ROBUST_RANDOM_POINTS = 64
ROBUST_REFINE_STARTS = 3
ROBUST_REFINE_EVALUATIONS = 150
ROBUST_PERFORMANCE_POINTS = 24
#: Loops evaluated by each refinement of the worst sensitivity peak and delay margin.
ROBUST_PERFORMANCE_REFINE = 40
#: Grid points of the sensitivity peak and delay margin of one loop in the search.
ROBUST_GRID_POINTS = 5000
#: mu sweep: log-spaced points from 1 Hz to 0.45 fs, and points over each mode's frequency range.
ROBUST_MU_LOG_POINTS = 80
ROBUST_MU_MODE_POINTS = 30
#: At most this many frequencies get ab13md's real (D-G) bound (where the complex one could raise the peak: ~40 of
#: 200 on the paper's loops); the others keep the complex bound, an upper bound too and cheaper.
ROBUST_MU_REAL_POINTS = 100
#: Seed of the worst-case search's random points.
ROBUST_SEED = 19

# --- the output folder (piezobench run / sweep --out) -------------------------------------------------
#: Largest manifest.json or sweep.json read back, bytes (a suite's manifest is a few tens of kB).
OUTPUT_MANIFEST_MAX_BYTES = 16 * 2**20
#: Seconds a ``git`` query for the manifest's source commit may take before it is given up.
GIT_TIMEOUT_S = 5.0

# --- FMU export (piezobench export-fmu / export-controller --fmi) -----------------------------------
#: The FMI version the exporters write unless told otherwise (2 or 3: fmus/fmi3.py).
FMI_VERSION = 2
#: Where ``export-ssp`` feeds the reference: the controller FMU's own input (no system connectors; ecos
#: and fmpy.ssp load it) or "system" (a system input connector; ecos 0.7.2 refuses it): fmus/ssp.py.
SSP_REFERENCE_INPUT = "controller"
