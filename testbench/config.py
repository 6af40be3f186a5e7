"""A scenario's configuration: one frozen dataclass per TOML section.

These classes are the one form the configuration takes from the scenario file to the plant build, the
designs and the loop. The TOML keys a section accepts are its fields (:func:`toml_keys`); each field's
metadata gives its TOML type, its unit and its documented physical range, which the parser
(:mod:`piezobench.testbench.scenario`) checks generically, naming the file and the key. Defaults come
from :mod:`piezobench.defaults`. This module imports only numpy and the standard library.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from piezobench import defaults as D
from piezobench.models.identify import GAIN_READINGS

#: Preisach densities of the truth plant (``models.plant.PREISACH_DENSITIES``, without importing the FE stack).
PREISACH_DENSITIES = ("paper", "smooth")

__all__ = [
    "COMMAND_TYPES", "CONTROLLER_KINDS", "MAX_RUN_SAMPLES",
    "MAX_STEP_SAMPLES", "MODEL_SOURCES", "NAME_PATTERN", "OUTPUT_UNITS", "PERIODIC_TYPES", "PREISACH_DATA",
    "TIME_SERIES_FORMATS", "LOOP_ENGINES", "AmplifierConfig", "Command", "ControllerSpec", "DesignConfig",
    "LoopConfig", "OutputConfig", "PlantConfig", "Scenario",
    "ScoringConfig", "SensorConfig", "UncertaintyConfig", "config_field", "config_hash", "options_of", "toml_keys",
]

#: Command types of ``[command] type``.
COMMAND_TYPES = ("step", "staircase", "sine", "triangle", "csv")
PERIODIC_TYPES = ("sine", "triangle")
#: Kinds of a custom ``[[controller]]``.
CONTROLLER_KINDS = ("tf", "ss_discrete")
#: Data the design model's Everett table is identified from (``testbench.design``).
PREISACH_DATA = ("holdout20", "perturbed", "exact")
#: What the design model is built from (``[plant.design] from``): the data files, or the identification
#: experiments run through the truth plant's FMU (:mod:`piezobench.testbench.experiments`).
MODEL_SOURCES = ("files", "identified")
#: Units a user FMU's output may be in (``[plant] output_unit``), with the factor to metres.
OUTPUT_UNITS = {"m": 1.0, "um": 1e-6}
#: Scenario and controller names: they become file names, so letters, digits, ``_``, ``-`` and ``.``,
#: starting with a letter or digit, at most 64 characters.
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"
#: Most loop samples one run may take: one hour of simulated time at 20 kHz.
MAX_RUN_SAMPLES = 72_000_000
#: Most loop samples of a step run with an explicit ``duration_s``: 60 s at 20 kHz. A step's record is
#: kept whole in memory (its settling is found on it), 64 bytes a sample: at most 77 MB.
MAX_STEP_SAMPLES = 1_200_000
#: What ``[output] time_series`` may ask for.
TIME_SERIES_FORMATS = ("csv", "none")
#: The loop engines of ``[loop] engine`` (:mod:`~piezobench.testbench.native`).
LOOP_ENGINES = ("python", "native")
#: Bending modes of the FE model: the most a plant may keep.
MAX_MODES = 32
#: Most modes of a design model: the H-infinity generalized plant has 2 states per mode plus the weights'.
MAX_DESIGN_MODES = 8


def config_field(default: Any, kind: str, unit: str = "", low: float | None = None, high: float | None = None, *,
                 open_low: bool = False, types: tuple[str, ...] = (), choices: tuple[str, ...] = (), doc: str = "",
                 toml: str | None = None, design: bool = True) -> Any:
    """A config field with its TOML kind, unit and documented range ``[low, high]`` (``(low`` if open_low).

    ``design=False``: a controller kind's option that does not change its design (the canceller it runs
    behind): left out of the design cache key (:mod:`piezobench.testbench.designcache`).

    ``toml`` is the TOML key when it cannot be the field's name (``from``, a Python keyword). The sections
    of this module and a controller kind's options (:mod:`piezobench.testbench.kinds`) are made of them.
    """
    meta = {"kind": kind, "unit": unit, "low": low, "high": high, "open_low": open_low, "types": types,
            "choices": choices, "doc": doc, "design": design}
    if toml is not None:
        meta["toml"] = toml
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable default")
    return field(default=default, metadata=meta)


_f = config_field  # the short name this module's sections use


def toml_key(f: dataclasses.Field) -> str:
    """The TOML key of a config field (its name, unless the metadata gives another)."""
    return f.metadata.get("toml", f.name)


def toml_keys(cls: type, variant: str | None = None) -> tuple[str, ...]:
    """The TOML keys of a section class (for ``variant``, only the fields that variant uses)."""
    return tuple(toml_key(f) for f in dataclasses.fields(cls) if "kind" in f.metadata
                 and (variant is None or not f.metadata["types"] or variant in f.metadata["types"]))


@dataclass(frozen=True)
class Command:
    """The reference position r(t) the loop follows (``[command]``).

    Attributes
    ----------
    type : str
        One of ``step``, ``staircase``, ``sine``, ``triangle``, ``csv``.
    amplitude_um : float or None
        Step size (step) or peak-to-peak amplitude (sine, triangle), um.
    offset_um : float
        Position the command starts from and returns to, um.
    frequency_hz : float or None
        Frequency of sine and triangle commands, Hz.
    start_s : float
        Time the command starts, s (default 5 ms for a step, else 0).
    duration_s : float or None
        How long the command is active, s; ``None`` = until the end of the run.
    levels_um : tuple of float
        Staircase levels above ``offset_um``, um.
    dwell_s : float or None
        Time on each staircase level, s.
    file : pathlib.Path or None
        CSV file of a ``csv`` command (columns ``time_s``, ``position_um``), relative to the scenario.
    file_sha256 : str or None
        SHA-256 of the CSV file bytes.
    samples_time_s, samples_position_um : tuple of float
        The CSV samples, s and um (not written to the manifest; ``file_sha256`` identifies them).

    Notes
    -----
    With ``tau = t - start_s`` and ``A = amplitude_um``, inside the active window
    ``start_s <= t < start_s + duration_s``:

    - step: ``r = offset_um + A``;
    - staircase: ``r = offset_um + levels_um[k]`` for ``k dwell_s <= tau < (k+1) dwell_s``, the last
      level held after;
    - sine: ``r = offset_um + A/2 (1 - cos(2 pi f tau))`` (starts at ``offset_um`` with zero slope, peaks
      at ``offset_um + A`` at half a period);
    - triangle: ``r = offset_um + A (1 - |1 - 2 frac(f tau)|)``;
    - csv: ``r = offset_um + interp(tau, time_s, position_um)``, end samples held.

    Outside the window ``r = offset_um``.
    """

    type: str = _f(None, "string", choices=COMMAND_TYPES)
    amplitude_um: float | None = _f(None, "number", "um", -1e4, 1e4, types=("step", "sine", "triangle"))
    offset_um: float = _f(0.0, "number", "um", -1e4, 1e4)
    frequency_hz: float | None = _f(None, "number", "Hz", 0.0, 1e5, open_low=True, types=PERIODIC_TYPES)
    start_s: float = _f(0.0, "number", "s", 0.0, 3600.0)
    duration_s: float | None = _f(None, "number", "s", 0.0, 3600.0, open_low=True)
    levels_um: tuple[float, ...] = _f((), "numbers", "um", -1e4, 1e4, types=("staircase",))
    dwell_s: float | None = _f(None, "number", "s", 0.0, 3600.0, open_low=True, types=("staircase",))
    file: Path | None = _f(None, "path", types=("csv",))
    file_sha256: str | None = None
    samples_time_s: tuple[float, ...] = field(default=(), repr=False, metadata={"manifest": False})
    samples_position_um: tuple[float, ...] = field(default=(), repr=False, metadata={"manifest": False})

    @property
    def end_s(self) -> float:
        """End of the active window, s (``inf`` when ``duration_s`` is None)."""
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    @property
    def is_periodic(self) -> bool:
        """True for sine and triangle commands."""
        return self.type in PERIODIC_TYPES

    def _active(self, tau: np.ndarray) -> np.ndarray:
        """Command relative to ``offset_um`` inside the active window, um."""
        if self.type == "step":
            return np.full_like(tau, self.amplitude_um)
        if self.type == "staircase":
            k = np.clip(np.floor(tau / self.dwell_s).astype(int), 0, len(self.levels_um) - 1)
            return np.asarray(self.levels_um, dtype=float)[k]
        if self.type == "sine":
            return 0.5 * self.amplitude_um * (1.0 - np.cos(2.0 * np.pi * self.frequency_hz * tau))
        if self.type == "triangle":
            phase = np.mod(self.frequency_hz * tau, 1.0)
            return self.amplitude_um * (1.0 - np.abs(1.0 - 2.0 * phase))
        return np.interp(tau, self.samples_time_s, self.samples_position_um)

    def reference(self, t_s: np.ndarray) -> np.ndarray:
        """Reference position at the given times.

        Parameters
        ----------
        t_s : array_like
            Times, s.

        Returns
        -------
        numpy.ndarray
            Reference position r, um, same shape as ``t_s``.
        """
        t = np.asarray(t_s, dtype=float)
        active = (t >= self.start_s) & (t < self.end_s)
        return np.where(active, self.offset_um + self._active(t - self.start_s), self.offset_um)

    def _extremes(self) -> tuple[float, float]:
        if self.type in ("step", "sine", "triangle"):
            values = [0.0, self.amplitude_um]
        elif self.type == "staircase":
            values = list(self.levels_um)
        else:
            values = list(self.samples_position_um)
        if self.start_s > 0.0 or self.duration_s is not None:
            values.append(0.0)
        return self.offset_um + min(values), self.offset_um + max(values)

    @property
    def min_um(self) -> float:
        """Smallest value the command takes, um."""
        return self._extremes()[0]

    @property
    def max_um(self) -> float:
        """Largest value the command takes, um."""
        return self._extremes()[1]

    @property
    def range_um(self) -> float:
        """Range of the command, ``max_um - min_um``, um."""
        low, high = self._extremes()
        return high - low


@dataclass(frozen=True)
class SensorConfig:
    """Tip displacement sensor (``[sensor]``; the paper's laser sensor, 0.1-0.2 um resolution).

    Attributes
    ----------
    noise_rms_um : float
        RMS of the white measurement noise, um (below 100 um: noise is a fraction of the range).
    resolution_um : float
        Quantisation step of the measurement, um (0 = none).
    seed : int
        Seed of the noise generator.
    bandwidth_hz : float or None
        First-order low-pass bandwidth of the sensor, Hz; ``None`` = ideal.
    """

    noise_rms_um: float = _f(D.SENSOR_NOISE_RMS_UM, "number", "um", 0.0, 100.0)
    resolution_um: float = _f(D.SENSOR_RESOLUTION_UM, "number", "um", 0.0, 100.0)
    seed: int = _f(D.SENSOR_SEED, "integer", "", 0, 2**63 - 1)
    bandwidth_hz: float | None = _f(D.SENSOR_BANDWIDTH_HZ, "number", "Hz", 0.0, 1e6, open_low=True)


@dataclass(frozen=True)
class AmplifierConfig:
    """Power amplifier between the controller and the plant (``[amplifier]``).

    Attributes
    ----------
    min_V, max_V : float
        Output voltage limits, V; they must lie in the range the plant's hysteresis was identified on
        (0-60 V for Table 2).
    slew_V_per_s : float or None
        Slew-rate limit, V/s; ``None`` = unlimited.
    """

    min_V: float = _f(D.AMPLIFIER_MIN_V, "number", "V", -1e4, 1e4)
    max_V: float = _f(D.AMPLIFIER_MAX_V, "number", "V", -1e4, 1e4)
    slew_V_per_s: float | None = _f(D.AMPLIFIER_SLEW_V_PER_S, "number", "V/s", 0.0, 1e9, open_low=True)


@dataclass(frozen=True)
class DesignConfig:
    """The model the controllers are designed on (``[plant.design]``).

    Attributes
    ----------
    modes : int
        Beam modes of the design model (at most the truth's, and at most 8).
    preisach_data : str
        Everett table of the hysteresis canceller: ``holdout20`` (identified from the 20 V sub-grid of
        Table 2), ``perturbed`` (Table 2 plus seeded noise of ``perturbation_um``), ``exact`` (the
        plant's own table; an inverse crime, flagged in :attr:`Scenario.flags`).
    perturbation_um : float
        RMS of the noise added to Table 2 for ``perturbed``, um.
    seed : int
        Seed of that noise.
    bimorph_file, forc_file : pathlib.Path or None
        The design model's beam and FORC data (resolved against the scenario file); ``None`` = the
        truth's. The mismatch rules (fewer modes, ``preisach_data``) apply to these files too.
    model_from : str
        TOML key ``from``: ``files`` (the design model is built from the data files) or ``identified``
        (from the identification experiments run through the truth plant's FMU, as on a bench).
    grid_V : tuple of float or None
        FORC grid of those experiments, V (strictly ascending); ``None`` = 7 lines over the plant's input
        range.
    max_fit_error_pct : float
        Largest error of the identification's modal fit to the measured frequency response, % (above it
        the identification, and so the design, is refused; :func:`~piezobench.testbench.experiments.fit_verdict`).
    """

    modes: int = _f(D.DESIGN_MODES, "integer", "", 1, MAX_DESIGN_MODES)
    preisach_data: str = _f(D.PREISACH_DATA, "string", choices=PREISACH_DATA)
    perturbation_um: float = _f(D.PERTURBATION_UM, "number", "um", 0.0, 100.0)
    seed: int = _f(D.DESIGN_SEED, "integer", "", 0, 2**63 - 1)
    bimorph_file: Path | None = _f(None, "path")
    forc_file: Path | None = _f(None, "path")
    model_from: str = _f("files", "string", choices=MODEL_SOURCES, toml="from")
    grid_V: tuple[float, ...] | None = _f(None, "numbers", "V", -1e4, 1e4)
    max_fit_error_pct: float = _f(D.IDENTIFY_MAX_FIT_ERROR_PCT, "number", "%", 0.0, 100.0, open_low=True)


@dataclass(frozen=True)
class PlantConfig:
    """The simulated plant, the truth (``[plant]``), with the design model it is paired with.

    Attributes
    ----------
    modes : int
        Beam modes of the truth plant (the FMU).
    hysteresis : bool
        Whether the Preisach hysteresis is simulated.
    gain_reading : str
        ``measured`` (linear gain calibrated to Table 2) or ``fe`` (the FE gain of Table 1).
    frequencies_hz : tuple of float or None
        Natural frequencies of the modes, Hz (one per mode); ``None`` = the FE model's.
    damping : tuple of float or None
        Damping ratios (one, or one per mode; 0 < zeta < 1); ``None`` = the modal model's defaults.
    static_gain_um_per_V : float or None
        Static gain to calibrate the beam to, um/V; ``None`` = from ``gain_reading``.
    bimorph_file, forc_file : pathlib.Path or None
        The user's beam (TOML, the format of ``models/data/apc856_bimorph.toml``) and FORC table (CSV, the
        format of Table 2, any grid), resolved against the scenario file; ``None`` = Table 1 / Table 2.
    fmu : pathlib.Path or None
        A plant FMU the user brings (FMI 2.0 Co-Simulation), resolved against the scenario file; it
        replaces the exported plant and the keys above that build one (modes, files, calibration).
    fmu_sha256 : str or None
        SHA-256 of the FMU file's bytes (set by the parser).
    input, output : str
        Names of the FMU's voltage input (V) and tip displacement output.
    output_unit : str
        Unit of that output: ``m`` or ``um``.
    parameters : tuple of (str, float or bool)
        Start values of FMU parameters, ``{ name = value }`` in the file.
    creep_pct_per_decade : float
        Creep of the truth, % per decade of time after a step (``models.creep``); 0 = off.
    preisach_density : str
        The truth's Preisach density: ``paper`` (Eqs 8-9 on Table 2) or ``smooth`` (non-negative,
        fitted to Table 2: small-signal hysteresis; ``models.smooth_density``). The design model
        keeps the paper's.
    design : DesignConfig
        The design model (``[plant.design]``).
    """

    modes: int = _f(D.PLANT_MODES, "integer", "", 1, MAX_MODES)
    hysteresis: bool = _f(D.PLANT_HYSTERESIS, "boolean")
    gain_reading: str = _f(D.GAIN_READING, "string", choices=GAIN_READINGS)
    frequencies_hz: tuple[float, ...] | None = _f(None, "numbers", "Hz", D.MIN_MODE_FREQUENCY_HZ, 1e6)
    damping: tuple[float, ...] | None = _f(None, "numbers_or_number", "", 0.0, D.MAX_DAMPING, open_low=True)
    static_gain_um_per_V: float | None = _f(None, "number", "um/V", 0.0, 1e4, open_low=True)
    bimorph_file: Path | None = _f(None, "path")
    forc_file: Path | None = _f(None, "path")
    fmu: Path | None = _f(None, "path")
    input: str = _f("V", "string")
    output: str = _f("tip_displacement", "string")
    output_unit: str = _f("m", "string", choices=tuple(OUTPUT_UNITS))
    parameters: tuple[tuple[str, float | bool], ...] = _f((), "parameters")
    fmu_sha256: str | None = None
    creep_pct_per_decade: float = _f(D.CREEP_PCT_PER_DECADE, "number", "%/decade", 0.0, D.CREEP_MAX_PCT_PER_DECADE)
    preisach_density: str = _f(D.PREISACH_DENSITY, "string", choices=PREISACH_DENSITIES)
    design: DesignConfig = field(default=DesignConfig(), metadata={"section": DesignConfig})

    def __post_init__(self):
        for name in ("frequencies_hz", "damping"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(x) for x in value))

    def modal_kwargs(self, n_modes: int) -> dict:
        """``models.plant.build_plant`` arguments for a model of the first ``n_modes`` modes.

        One damping ratio is used for every mode; per-mode lists are cut to ``n_modes``.
        """
        damping = self.damping
        if damping is not None:
            damping = (damping * n_modes if len(damping) == 1 else damping)[:n_modes]
        return dict(n_modes=n_modes, gain_reading=self.gain_reading, damping=damping,
                    frequencies_hz=None if self.frequencies_hz is None else self.frequencies_hz[:n_modes],
                    static_gain_um_per_V=self.static_gain_um_per_V)

    @property
    def design_bimorph_file(self) -> Path | None:
        """The design model's beam file: its own, else the truth's (None: Table 1)."""
        return self.design.bimorph_file or self.bimorph_file

    @property
    def design_forc_file(self) -> Path | None:
        """The design model's FORC file: its own, else the truth's (None: Table 2)."""
        return self.design.forc_file or self.forc_file

    def provenance(self) -> dict:
        """Where the plant and the design model come from, for every result row.

        Returns
        -------
        dict
            ``plant_source`` (``"files"`` or ``"fmu"``), ``plant_bimorph_file`` and ``plant_forc_file``
            (paths, ``"(Table 1)"`` / ``"(Table 2)"`` for the shipped data; empty for an FMU plant),
            ``plant_fmu`` and ``plant_fmu_sha256`` (empty unless the user brought the FMU),
            ``design_model`` (``"given"``: built from the files; ``"identified"``: from the
            experiments through the plant FMU).
        """
        fmu = self.fmu is not None
        return {"plant_source": "fmu" if fmu else "files",
                "plant_bimorph_file": "" if fmu else str(self.bimorph_file or "(Table 1)"),
                "plant_forc_file": "" if fmu else str(self.forc_file or "(Table 2)"),
                "plant_fmu": str(self.fmu) if fmu else "", "plant_fmu_sha256": self.fmu_sha256 or "",
                "design_model": "identified" if self.design.model_from == "identified" else "given"}

    def user_files(self) -> tuple[Path, ...]:
        """The user's files this configuration reads (beam, FORC, FMU; the design model's too)."""
        paths = (self.bimorph_file, self.forc_file, self.fmu, self.design.bimorph_file, self.design.forc_file)
        return tuple(p for p in paths if p is not None)

    def truth_key(self) -> str:
        """Hash of what defines the truth plant (the FMU's content; not the design model)."""
        return config_hash({k: v for k, v in dataclasses.asdict(self).items() if k not in ("design", "hysteresis")})

    def key(self) -> str:
        """Hash of the whole plant configuration, design model included."""
        return config_hash(dataclasses.asdict(self))


@dataclass(frozen=True)
class ScoringConfig:
    """Scoring settings (``[scoring]``).

    Attributes
    ----------
    settling_band_pct : float
        Settling band, percent of the step size.
    steady_periods : int
        Number of full periods scored at the end of a periodic command.
    settle_periods : int
        Periods discarded before the steady state (they set the default run length).
    """

    settling_band_pct: float = _f(D.SETTLING_BAND_PCT, "number", "%", 0.0, 50.0, open_low=True)
    steady_periods: int = _f(D.STEADY_PERIODS, "integer", "", 1, 1000)
    settle_periods: int = _f(D.SETTLE_PERIODS, "integer", "", 0, 1000)


@dataclass(frozen=True)
class LoopConfig:
    """The sampled loop (``[loop]``).

    Attributes
    ----------
    computation_delay_samples : int
        Samples between the measurement and the application of the command computed from it
        (0: applied in the same sample; 1: dSPACE-like hardware, applied one sample later).
    min_gain_margin_db, min_phase_margin_deg : float
        The least gain (dB) and phase (deg) margin a designed controller's loop must keep on the truth with
        ``computation_delay_samples``, or its run is refused (0 accepts any stable loop).
    engine : str
        ``python``: the co-simulation blocks step the plant FMU through fmpy (default; a user's own Python
        block runs there); ``native``: the built-in blocks and the plant's C sources in one compiled loop
        (:mod:`~piezobench.testbench.native`), the same numbers; a run that cannot go native says why and
        runs on ``python``.
    """

    computation_delay_samples: int = _f(D.COMPUTATION_DELAY_SAMPLES, "integer", "", 0, 1000)
    min_gain_margin_db: float = _f(D.MIN_GAIN_MARGIN_DB, "number", "dB", 0.0, 60.0)
    min_phase_margin_deg: float = _f(D.MIN_PHASE_MARGIN_DEG, "number", "deg", 0.0, 90.0)
    engine: str = _f(D.LOOP_ENGINE, "string", choices=LOOP_ENGINES)


@dataclass(frozen=True)
class UncertaintyConfig:
    """The set of plants a design's robustness is analysed on (``[uncertainty]``,
    :mod:`piezobench.testbench.robust`; ``piezobench design --robust``). Defaults: the shipped sweep's ranges.

    Attributes
    ----------
    frequency_pct : (float, float)
        Every mode's frequency range, % off the truth's (each mode its own value in it, or all together).
    damping : (float, float)
        Every mode's damping ratio range (widened to hold the mode's nominal damping).
    static_gain_pct : (float, float)
        The static gain's range, % off the truth's.
    min_delay_samples, max_delay_samples : int
        Computation delays analysed, samples (each one from min to max).
    modes : str
        ``each``: every mode's frequency moves on its own; ``together``: one factor on every mode (a beam's
        length or modulus).
    """

    frequency_pct: tuple[float, ...] = _f(D.ROBUST_FREQUENCY_PCT, "numbers", "%", -50.0, 50.0)
    damping: tuple[float, ...] = _f(D.ROBUST_DAMPING, "numbers", "", 0.0, 10.0)
    static_gain_pct: tuple[float, ...] = _f(D.ROBUST_STATIC_GAIN_PCT, "numbers", "%", -90.0, 900.0)
    min_delay_samples: int = _f(0, "integer", "", 0, 1000)
    max_delay_samples: int = _f(D.ROBUST_MAX_DELAY_SAMPLES, "integer", "", 0, 1000)
    modes: str = _f("each", "string", choices=("each", "together"))


@dataclass(frozen=True)
class OutputConfig:
    """What a run writes of its time series (``[output]``).

    Attributes
    ----------
    time_series : str
        ``csv``: ``runs/<scenario>__<controller>.csv`` (default); ``none``: no time-series file (the run is
        still scored and plotted). Parquet is not offered: pyarrow is not a dependency.
    decimate : int
        Every ``decimate``-th loop sample is written (rows k = 0, N, 2N, ...); 1 = every sample. Scores
        and plots always use every sample.
    """

    time_series: str = _f("csv", "string", choices=TIME_SERIES_FORMATS)
    decimate: int = _f(1, "integer", "", 1, MAX_RUN_SAMPLES)


@dataclass(frozen=True)
class ControllerSpec:
    """A custom controller of a ``[[controller]]`` entry.

    Attributes
    ----------
    name : str
        Id used in ``controllers`` (letters, digits, ``_``, ``-``, ``.``).
    kind : str
        ``tf`` (continuous transfer function, discretised by the testbench) or ``ss_discrete``
        (discrete state space, sample time = loop period).
    num, den : tuple of float
        Numerator and denominator coefficients in descending powers of s, V/um (``tf``).
    A, B, C, D : tuple of tuple of float
        Discrete state-space matrices, input um, output V (``ss_discrete``).
    cancel : bool
        Whether the controller sits behind the hysteresis canceller (its output is V_hat).
    """

    name: str = _f(None, "name")
    kind: str = _f(None, "string", choices=CONTROLLER_KINDS)
    num: tuple[float, ...] = _f((), "numbers", "", -1e300, 1e300, types=("tf",))
    den: tuple[float, ...] = _f((), "numbers", "", -1e300, 1e300, types=("tf",))
    A: tuple[tuple[float, ...], ...] = _f((), "matrix", "", -1e12, 1e12, types=("ss_discrete",))
    B: tuple[tuple[float, ...], ...] = _f((), "matrix", "", -1e12, 1e12, types=("ss_discrete",))
    C: tuple[tuple[float, ...], ...] = _f((), "matrix", "", -1e12, 1e12, types=("ss_discrete",))
    D: tuple[tuple[float, ...], ...] = _f((), "matrix", "", -1e12, 1e12, types=("ss_discrete",))
    cancel: bool = _f(False, "boolean")


@dataclass(frozen=True)
class Scenario:
    """A parsed and validated scenario file.

    Attributes
    ----------
    name : str
        Scenario name (default: the file stem); names the result files.
    description : str
        Free text (plain text in plots).
    controllers : tuple of str
        Controller ids to run (the parser's default: the registry's default set, :mod:`.kinds`, and the
        ``[[controller]]`` entries).
    loop_rate_hz : float
        Sampling rate of the controller loop, Hz.
    duration_s : float
        Length of each run, s (for a step without an explicit ``duration_s``: the first try; the
        runner extends it until settling is verified, see :attr:`duration_explicit`).
    duration_explicit : bool
        Whether ``duration_s`` was given in the file.
    command : Command
    sensor : SensorConfig
    amplifier : AmplifierConfig
    plant : PlantConfig
    scoring : ScoringConfig
    loop : LoopConfig
    output : OutputConfig
    uncertainty : UncertaintyConfig or None
        The robustness analysis' set (``[uncertainty]``; None without one: ``design --robust`` then uses the
        defaults, and report.md has no robustness section).
    custom_controllers : tuple of ControllerSpec
        The ``[[controller]]`` entries.
    controller_options : tuple of (str, options)
        Each registered controller kind's options (``[controller_options.<id>]``, defaults filled in), by id,
        for every kind that has options.
    source : pathlib.Path or None
        The scenario file.
    scenario_hash : str
        SHA-256 (hex) of the scenario file bytes.
    flags : tuple of str
        Warnings that do not stop the run (e.g. an inverse crime).
    criteria : tuple of (str, Criteria)
        The pass criteria of each controller (``[criteria]``, overridden per controller by
        ``[criteria.<controller>]``; :class:`~.criteria.Criteria`), by controller; empty without ``[criteria]``.
    """

    name: str = _f(None, "name")
    command: Command = field(default=None, metadata={"section": Command})
    description: str = _f("", "text")
    controllers: tuple[str, ...] = _f((), "names")
    loop_rate_hz: float = _f(D.LOOP_RATE_HZ, "number", "Hz", 1000.0, 1e6)
    duration_s: float = _f(D.STEP_DURATION_S, "number", "s", 0.0, 3600.0, open_low=True)
    sensor: SensorConfig = field(default=SensorConfig(), metadata={"section": SensorConfig})
    amplifier: AmplifierConfig = field(default=AmplifierConfig(), metadata={"section": AmplifierConfig})
    plant: PlantConfig = field(default=PlantConfig(), metadata={"section": PlantConfig})
    scoring: ScoringConfig = field(default=ScoringConfig(), metadata={"section": ScoringConfig})
    loop: LoopConfig = field(default=LoopConfig(), metadata={"section": LoopConfig})
    output: OutputConfig = field(default=OutputConfig(), metadata={"section": OutputConfig})
    uncertainty: UncertaintyConfig | None = field(default=None, metadata={"section": UncertaintyConfig})
    custom_controllers: tuple[ControllerSpec, ...] = ()
    controller_options: tuple[tuple[str, Any], ...] = ()
    duration_explicit: bool = False
    source: Path | None = None
    scenario_hash: str = ""
    flags: tuple[str, ...] = ()
    criteria: tuple[tuple[str, Any], ...] = ()

    @property
    def loop_period_s(self) -> float:
        """Loop sample time, s."""
        return 1.0 / self.loop_rate_hz

    @property
    def n_samples(self) -> int:
        """Loop samples of one run."""
        return int(round(self.duration_s * self.loop_rate_hz))

    def controller_spec(self, name: str) -> ControllerSpec | None:
        """The custom controller called ``name``, or None for a built-in id."""
        return next((c for c in self.custom_controllers if c.name == name), None)

    def criteria_of(self, name: str) -> Any:
        """The pass criteria of controller ``name`` (None: the scenario has no ``[criteria]``)."""
        return options_of(self.criteria, name)

    def options(self, kind_id: str) -> Any:
        """The options of controller kind ``kind_id`` (None for a kind without options)."""
        return options_of(self.controller_options, kind_id)

    def to_dict(self) -> dict[str, Any]:
        """Plain (JSON-serialisable) nested dict of the scenario, for the run manifest.

        Every field with defaults filled in; paths as strings, tuples as lists; the CSV samples are
        left out (``command.file_sha256`` identifies them).
        """
        return _plain(self)


def options_of(controller_options: tuple[tuple[str, Any], ...], kind_id: str) -> Any:
    """The options of ``kind_id`` in a ``((id, options), ...)`` tuple (None if it has none)."""
    return next((options for name, options in controller_options if name == kind_id), None)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.metadata.get("manifest", True)}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def config_hash(value: Any) -> str:
    """Short SHA-256 (16 hex digits) of a configuration's canonical JSON (cache keys)."""
    text = json.dumps(_plain(value), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
