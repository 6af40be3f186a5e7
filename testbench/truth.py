"""The truth plant, built where it is known (the runner's build stage), and what is judged on it.

The design stage sees only the design model (:mod:`piezobench.testbench.design`); the truth plant -- the
FMU's data, or the user's own FMU -- is the build stage's (:func:`piezobench.testbench.runner.build`):

* :func:`build_truth`: the truth's :class:`~piezobench.models.plant.PlantSpec` from its data files
  (None for a user FMU);
* :func:`truth_fmu`: its FMU, exported once per truth plant into the cache folder, or the user's;
* :func:`truth_analysis`: a design judged on the truth -- its loop margins on the truth's linear model
  (all its modes; for a user FMU the identified model, else the design model, stands in), the sampled
  truth the loop's poles are computed on, and the truth's side of the mismatch -- cached on disk by the
  whole plant configuration, the design's key and the bytes of the code and files it reads, as designs are.

A design identified through the truth's FMU (``[plant.design] from = "identified"``) runs its experiments on
:func:`truth_fmu` too, as on a bench.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from piezobench import defaults as D
from piezobench.models.exact import round_significant
from piezobench.models.plant import PlantSpec
from piezobench.testbench import kinds
from piezobench.testbench.config import PlantConfig, config_hash
from piezobench.testbench.designcache import disk_cached, sources_digest, user_files_digest

#: What a user FMU's margins on the truth are measured on (by :mod:`piezobench.testbench.measuredloop`).
MEASURED_ON = "fmu_frequency_response"

__all__ = ["MEASURED_ON", "TRUTH_MODULES", "TruthAnalysis", "build_truth", "design_report", "margins_on_truth",
           "mismatch", "truth_analysis", "truth_fmu", "truth_plant_options"]

_FORMAT = 2
#: The modules a truth analysis is made with (hashed into its cache key).
TRUTH_MODULES = ("piezobench.testbench.truth", "piezobench.testbench.loopanalysis", "piezobench.testbench.config",
                 "piezobench.testbench.kinds.base", "piezobench.models", "piezobench.defaults",
                 "piezobench.testbench.measuredloop", "piezobench.testbench.experiments")
#: The mismatch entries of the truth (the others are the design's), in the order of the summary's columns.
_TRUTH_MISMATCH = ("truth_modes", "gain_reading", "truth_gain_um_per_V")
_MISMATCH_ORDER = ("truth_modes", "design_modes", "preisach_data", "inverse_crime", "gain_reading",
                   "truth_gain_um_per_V")


@dataclass(frozen=True)
class TruthAnalysis:
    """A design judged on the truth plant of a configuration.

    Attributes
    ----------
    key : str
        Cache key (whole plant configuration, the design's key, code and user files).
    spec : PlantSpec or None
        The truth plant (what its FMU bakes in); None for a user FMU.
    zoh : tuple
        ``(A, B, C)`` of the truth's linear part sampled with a zero-order hold at the loop rate, from V_eff
        (V) to the tip (um): what the closed-loop poles of a run are computed on (for a user FMU, whose model
        is unknown, the design model's).
    mismatch : dict
        The truth's side of the design mismatch: ``truth_modes``, ``gain_reading``, ``truth_gain_um_per_V``.
    report : dict
        Per report entry (``ControllerKind.report_name``): ``closed_loop_stable`` and
        ``truth_max_pole_magnitude`` (the loop's poles on ``closed_loop_stable_on``: the truth model, or for a
        user FMU the model that stands in for it), ``truth`` and ``truth_delay_1`` (the margins on the truth,
        without and with one sample of computation delay: :func:`~piezobench.testbench.loopanalysis.loop_margins`
        on the truth model; for a user FMU :func:`~piezobench.testbench.measuredloop.measured_margins` on the
        FMU's own measured response, ``measured_on`` saying so) and, for a user FMU with an identified design
        model, ``identified`` and ``identified_delay_1`` (``loop_margins`` on the identified model). Then
        ``truth_model``: ``truth``, ``identified`` or ``design_model`` (what the poles are computed on) and
        ``truth_margins_on``: ``truth_model`` or :data:`MEASURED_ON`.
    """

    key: str
    spec: PlantSpec | None
    zoh: tuple = field(repr=False)
    mismatch: dict
    report: dict

    def closed_loop_poles(self, feedback: tuple | None = None,
                          delay_samples: int = D.COMPUTATION_DELAY_SAMPLES) -> np.ndarray:
        """Poles (z) of the sampled loop on the truth's linear part, the canceller taken as exact.

        Parameters
        ----------
        feedback : tuple (A, B, C, D) or None
            Discrete controller from the tracking error (um) to the voltage (V); None: no feedback (a
            feed-forward controller), the truth's own poles.
        delay_samples : int
            Computation delay: the command computed at sample k is applied from sample k + d.

        Returns
        -------
        numpy.ndarray
            The closed loop's eigenvalues, real and imaginary parts rounded to
            ``piezobench.defaults.CANONICAL_BITS`` (:func:`~piezobench.models.exact.round_significant`):
            LAPACK's last bits differ between BLAS kernels, the verification windows built on them must not.
        """
        poles = self._poles(feedback, delay_samples)
        return round_significant(poles.real) + 1j * round_significant(poles.imag)

    def _poles(self, feedback: tuple | None, delay_samples: int) -> np.ndarray:
        Ad, Bd, Cd = self.zoh
        if feedback is None:
            return np.linalg.eigvals(Ad)
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in feedback)
        n, m, d = Ad.shape[0], A.shape[0], int(delay_samples)
        u_cmd = np.hstack([-(D @ Cd), C, np.zeros((1, d))])  # u_k = C xc_k + D (r_k - y_k), r = 0
        M = np.zeros((n + m + d, n + m + d))
        M[:n, :n] = Ad
        M[n:n + m, :n], M[n:n + m, n:n + m] = -B @ Cd, A
        if d == 0:
            M[:n] += Bd @ u_cmd
        else:  # a shift register of the d commands not yet applied, the oldest first
            M[:n, n + m] = Bd[:, 0]
            M[n + m:n + m + d - 1, n + m + 1:] = np.eye(d - 1)
            M[n + m + d - 1] = u_cmd[0]
        return np.linalg.eigvals(M)


@lru_cache(maxsize=8)
def build_truth(cfg: PlantConfig) -> PlantSpec | None:
    """The truth plant built from the data files; None for a user FMU (the same object for the same
    configuration in one process)."""
    if cfg.fmu is not None:
        return None
    from piezobench.models.plant import build_plant  # the FE stack, only when building
    from piezobench.models.tables import load_bimorph, load_forc
    return build_plant(**cfg.modal_kwargs(cfg.modes), bimorph=load_bimorph(cfg.bimorph_file),
                       forc=load_forc(cfg.forc_file), preisach_density=cfg.preisach_density,
                       creep_pct_per_decade=cfg.creep_pct_per_decade)


def truth_analysis_key(cfg: PlantConfig, design) -> str:
    """Cache key of :func:`truth_analysis`: the whole plant configuration, the design's key, code and files."""
    key = {"format": _FORMAT, "plant": cfg, "design": design.key, "code": sources_digest(TRUTH_MODULES),
           "files": user_files_digest(cfg)}
    return config_hash(key)


def truth_analysis(cfg: PlantConfig, design, cache: bool = True) -> TruthAnalysis:
    """A design (``CompiledDesign``) judged on the truth plant of ``cfg``, from the disk cache or made now.

    Parameters
    ----------
    cfg : PlantConfig
        The scenario's plant configuration (the truth and the design model).
    design : CompiledDesign
        Its designs (:func:`piezobench.testbench.designcache.compiled_design`).
    cache : bool
        Read and write ``<cache>/truths/<key>.pkl`` (:func:`piezobench.defaults.cache_dir`).
    """
    key = truth_analysis_key(cfg, design)
    return disk_cached("truths", key, TruthAnalysis, lambda: _analyse(key, cfg, design), cache)


def _analyse(key: str, cfg: PlantConfig, design) -> TruthAnalysis:
    import control as ct  # the design stack, only when analysing
    from piezobench.testbench.loopanalysis import loop_margins
    spec = build_truth(cfg)
    stand_in, truth_model = _stand_in(spec, design)
    G_truth = stand_in.modal.state_space(unit="um")
    dt = 1.0 / design.fs_hz
    report = {}
    for name, matrices in design.feedback.items():
        kind = kinds.get(name)
        if kind is None or kind.report_name is None:
            continue
        K_d = ct.ss(*matrices, dt)
        truth = loop_margins(G_truth, K_d, design.fs_hz)
        entry = {"closed_loop_stable": truth["closed_loop_stable"],
                 "truth_max_pole_magnitude": truth["max_pole_magnitude"],
                 "closed_loop_stable_on": truth_model}
        if spec is not None:
            entry.update(truth=truth, truth_delay_1=loop_margins(G_truth, K_d, design.fs_hz, 1))
        else:  # a user FMU: margins measured on its own response, the stand-in's beside them under its name
            entry.update(_measured_entries(cfg, design, kind, K_d, G_truth))
            if truth_model == "identified":
                entry.update(identified=truth, identified_delay_1=loop_margins(G_truth, K_d, design.fs_hz, 1))
        report[kind.report_name] = entry
    report["truth_model"] = truth_model
    report["truth_margins_on"] = "truth_model" if spec is not None else MEASURED_ON
    known = spec if spec is not None else design.model  # the loop's poles: for a user FMU, on the design model
    zoh = ct.sample_system(known.modal.state_space(unit="um"), dt, "zoh")
    mismatch_truth = {"truth_modes": cfg.modes,
                      "gain_reading": spec.gain_reading if spec is not None else "(user FMU)",
                      "truth_gain_um_per_V": spec.static_gain_m_per_V * 1e6 if spec is not None else float("nan")}
    return TruthAnalysis(key, spec, tuple(np.asarray(M, dtype=float) for M in (zoh.A, zoh.B, zoh.C)),
                         mismatch_truth, report)


def _stand_in(spec: PlantSpec | None, design) -> tuple[PlantSpec, str]:
    """The plant a design's loop is judged on, and its name: the truth, else (a user FMU) the identified
    model, else the design model."""
    if spec is not None:
        return spec, "truth"
    if design.identified is not None:
        return design.identified, "identified"
    return design.model, "design_model"


def margins_on_truth(truth: TruthAnalysis, design, name: str, delay_samples: int) -> dict:
    """:func:`~piezobench.testbench.loopanalysis.loop_margins` of a designed kind's controller on the truth
    (``truth.report["truth_model"]`` says what stood in for it) with ``delay_samples`` of computation delay:
    the truth analysis' own entry for 0 or 1 sample, else computed now."""
    entry = truth.report.get(kinds.get(name).report_name, {})
    cached = {0: "truth", 1: "truth_delay_1"}.get(delay_samples)
    if cached in entry:
        return entry[cached]
    import control as ct  # the design stack, only when analysing
    from piezobench.testbench.loopanalysis import loop_margins
    G = _stand_in(truth.spec, design)[0].modal.state_space(unit="um")
    return loop_margins(G, ct.ss(*design.feedback[name], 1.0 / design.fs_hz), design.fs_hz, delay_samples)


def _measured_entries(cfg: PlantConfig, design, kind, K_d, model) -> dict:
    """``truth`` and ``truth_delay_1`` of a user FMU: :func:`~piezobench.testbench.measuredloop.measured_margins`
    on its measured response (through a fresh canceller of the design when the kind cancels), ``model`` (the
    stand-in, um/V) interpolating between the lines."""
    from piezobench.testbench.measuredloop import fmu_response, measured_margins
    frf = fmu_response(cfg, design.fs_hz, design.canceller() if kind.cancels else None)
    return {"truth": measured_margins(frf, K_d, 0, model), "truth_delay_1": measured_margins(frf, K_d, 1, model)}


def mismatch(design, truth: TruthAnalysis) -> dict:
    """What the design model gets wrong about the truth: the truth's entries and the design's, in one order
    (``truth_modes, design_modes, preisach_data, inverse_crime, gain_reading, truth_gain_um_per_V``, then the
    design's others: the design model's gain, its identification error, the kinds' entries)."""
    both = {**design.mismatch, **truth.mismatch}
    return {**{k: both[k] for k in _MISMATCH_ORDER}, **{k: v for k, v in design.mismatch.items()
                                                         if k not in _MISMATCH_ORDER}}


def design_report(design, truth: TruthAnalysis) -> dict:
    """The design report of a run (manifest, report.md, ``piezobench design``): the design's, each entry with
    its margins on the truth (for a user FMU measured on its own response, and on the identified model beside
    them: :class:`TruthAnalysis`), ``closed_loop_stable`` with the model it is judged on, the whole mismatch,
    ``truth_model`` and ``truth_margins_on``."""
    out = {}
    for name, entry in design.report.items():
        extra = truth.report.get(name) if isinstance(entry, dict) else None
        out[name] = {**entry, **extra} if extra is not None else entry
    out["mismatch"] = mismatch(design, truth)
    out["truth_model"] = truth.report["truth_model"]
    out["truth_margins_on"] = truth.report.get("truth_margins_on", "truth_model")
    return out


def truth_plant_options(cfg: PlantConfig) -> dict:
    """``FmuPlant``'s keyword arguments for the truth's FMU: the project's, with its ``hysteresis``; or the
    user's (``[plant] fmu``), with its variable names, output unit and parameters and no ``hysteresis``."""
    if cfg.fmu is None:
        return {"hysteresis": cfg.hysteresis}
    return {"hysteresis": None, "input_name": cfg.input, "output_name": cfg.output, "output_unit": cfg.output_unit,
            "parameters": dict(cfg.parameters), "require_effective_input": False}


def truth_fmu(cfg: PlantConfig, truth: PlantSpec | None) -> Path:
    """The truth plant's FMU file: the user's (``[plant] fmu``), or the truth exported once per truth plant
    into the cache folder (``<cache>/<truth key>/BimorphPlant.fmu``)."""
    if cfg.fmu is not None:
        return Path(cfg.fmu)
    from piezobench.fmus.export import export_fmu
    return export_fmu(truth, D.cache_dir() / cfg.truth_key() / "BimorphPlant.fmu")
