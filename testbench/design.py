"""From a plant configuration to the design model and the controllers designed on it.

No inverse crime. The *truth* is the plant FMU built from ``PlantConfig`` (4 modes by
default, Everett table from all 28 points of Table 2) in the runner's build stage
(:mod:`piezobench.testbench.truth`), where the designs are also judged on it. The controllers only see a
*design model*: fewer modes (2 by default) and an Everett table identified from other
data than the truth's:

* ``holdout20`` (default): the 20 V sub-grid of Table 2 (10 of 28 points; its prediction
  error on the other 18 points is the identification report's hold-out error, ~2.9 % of
  range at most);
* ``perturbed``: all of Table 2 plus seeded Gaussian errors of ``perturbation_um``;
* ``exact``: the truth's own table: an inverse crime, allowed for studies and flagged in
  every result (``mismatch`` says so).

Every registered controller kind with a design (:mod:`piezobench.testbench.kinds`: the H-infinity
controller of ``hinf_cancel``, the PI + double-lead) is designed on the design model's linear part G0
(um/V, :class:`DesignModel`); the canceller uses the design model's Everett table; the feed-forward
kinds (``open_loop``, ``cancel_only``) use its static gain. The design reads the truth's data files (the
hold-out error of their identification sets the uncertainty weight) but never builds the truth, except to
run the identification experiments through its FMU when the design model is identified (``from =
"identified"``), as on a bench.

The user's data. ``[plant] bimorph_file`` / ``forc_file`` replace Table 1 / Table 2 for the truth,
``[plant.design]``'s for the design model (default: the truth's files); the hold-out sub-grid is every
other line of the design model's grid (:func:`~piezobench.models.identify.holdout_subgrid`; Table 2:
the 20 V sub-grid). With ``[plant.design] from = "identified"`` the design model is identified through
the truth plant's FMU (the user's or the exported one) by :mod:`piezobench.testbench.experiments`, on
the grid ``[plant.design] grid_V`` (default 7 lines over the plant's input range), the mismatch rules
applied to the measured table.

Scaling with the beam. The PI + double-lead crossover is 1.1 x the design model's first mode
(:mod:`piezobench.testbench.pidlead`); the H-infinity performance weight W_e's closed-loop natural
frequency is ``wn = 40 Hz x f1 / f1_ref`` with f1 the design model's first mode and f1_ref = 150.1 Hz
the Table 1 FE beam's (the paper suite's 40 Hz, a quarter of the first mode, on any beam). W_u and W_n
describe the amplifier and the sensor and are not scaled.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import control as ct
import numpy as np

from piezobench.errors import SynthesisError
from piezobench.models.identify import holdout_subgrid, perturbed
from piezobench.models.plant import PlantSpec, build_plant
from piezobench.models.tables import ForcData, load_bimorph, load_forc
from piezobench.testbench import kinds
from piezobench.testbench.canonical import canonical_ss
from piezobench.testbench.config import PlantConfig, options_of
from piezobench.testbench.controllers import make_canceller
from piezobench.testbench.loopanalysis import loop_margins
from piezobench.testbench.truth import build_truth, truth_fmu, truth_plant_options
from piezobench import defaults as D

__all__ = ["DesignModel", "DesignSet", "IdentificationWarning", "design_controllers", "design_model"]


class IdentificationWarning(UserWarning):
    """An identification whose modal fit is between the warning level and the limit of its fit error."""


@dataclass(frozen=True)
class DesignModel:
    """What the controllers are designed on (``ControllerKind.design``'s first argument).

    Attributes
    ----------
    spec : PlantSpec
        The design model (fewer modes, its own Everett table).
    G0 : control.StateSpace
        Its linear part, V_eff (V) to the tip (um).
    delta_bound : float
        Relative cancellation-error bound (Eqs 29a-31b): twice the identification's hold-out error.
    first_mode_scale : float
        The design model's first mode over the Table 1 FE beam's (:func:`reference_first_mode_hz`).
    """

    spec: PlantSpec
    G0: ct.StateSpace
    delta_bound: float
    first_mode_scale: float


@dataclass(frozen=True)
class DesignSet:
    """The design model and the designs of the registered controller kinds on it (the truth is not here:
    it is the build stage's, :mod:`piezobench.testbench.truth`).

    Attributes
    ----------
    designs : dict
        ``{id: design}`` of every registered kind that is designed (``ControllerKind.design``).
    options : tuple of (str, options)
        The kinds' options the designs were made with.
    identification : dict or None
        With ``from = "identified"``: ``report`` (the experiments') and ``model`` (the identified plant with
        all its fitted modes).
    undesignable : dict
        ``{id: (message, key)}`` of the kinds whose design cannot be made on this design model (the
        :class:`~piezobench.errors.SynthesisError`'s text and option key), e.g. PI + double-lead on
        over-damped modes: a run of such a kind is refused, the other kinds' runs go on.
    """

    plant: PlantConfig
    fs_hz: float
    design_model: DesignModel
    options: tuple
    designs: dict
    mismatch: dict = field(default_factory=dict)
    identification: dict | None = None
    undesignable: dict = field(default_factory=dict)

    @property
    def model(self) -> PlantSpec:
        """The design model."""
        return self.design_model.spec

    @property
    def G0(self) -> ct.StateSpace:
        """The design model's linear part (um/V)."""
        return self.design_model.G0

    @property
    def g0_um_per_V(self) -> float:
        return self.model.static_gain_m_per_V * 1e6

    @cached_property
    def feedback(self) -> dict:
        """``{id: (A, B, C, D)}``: each designed kind's discrete controller as matrices."""
        return {name: _matrices(kinds.get(name).controller(d)) for name, d in self.designs.items()}

    def report(self) -> dict:
        """JSON-friendly designs, judged on the design model.

        Each designed kind with a report entry (``ControllerKind.report_name``: ``hinf``, ``pi_double_lead``)
        keeps its design tool's summary (``ControllerKind.report``; ``closed_loop_stable_design_model`` is
        the tool's own verdict) and adds ``design_model``: :func:`piezobench.testbench.loopanalysis.loop_margins`
        of its discrete controller on the design model, as the tool saw it. The margins on the truth and the
        verdict ``closed_loop_stable`` on it are added where the truth is known
        (:func:`piezobench.testbench.truth.design_report`). With ``from = "identified"`` ``identification``
        holds the experiments' report.
        """
        out = {}
        for name, d in self.designs.items():
            kind = kinds.get(name)
            if kind.report_name is None:
                continue
            r = kind.report(d)
            r["closed_loop_stable_design_model"] = r["closed_loop_stable"]
            r["design_model"] = loop_margins(self.G0, kind.controller(d), self.fs_hz)
            out[kind.report_name] = r
        extra = {"identification": self.identification["report"]} if self.identification else {}
        return {**out, "mismatch": self.mismatch, "delta_bound": self.design_model.delta_bound,
                "versions": _design_stack_versions(), **extra}

    def canceller(self, amplifier=None, kind: str = D.CANCELLER):
        """A fresh hysteresis canceller of ``kind`` on the design model (see ``CompiledDesign``)."""
        return make_canceller(kind, self.model, amplifier)

    def controller(self, name: str, amplifier=None, canceller: str | None = None):
        """A fresh controller block of a registered kind (:func:`piezobench.testbench.kinds.block`)."""
        return kinds.block(name, self, amplifier, canceller)

    def robustness_curves(self) -> tuple[np.ndarray, dict]:
        """The robustness curves of the first designed kind that draws them (``ControllerKind.curves``;
        the H-infinity loop's |S|, |KS| and inverse weights, Fig 12); empty if none does."""
        for name, d in self.designs.items():
            kind = kinds.get(name)
            if kind.curves is not None:
                return kind.curves(d, self.G0)
        return np.zeros(0), {}


def _matrices(K) -> tuple[np.ndarray, ...]:
    """The controller the loop runs: K's canonical rounded realisation (the same bits on every machine)."""
    K = ct.ss(K)
    return canonical_ss(K.A, K.B, K.C, K.D)


@lru_cache(maxsize=1)
def reference_first_mode_hz() -> float:
    """First mode of the Table 1 FE beam as the default design model sees it, Hz (150.1 Hz)."""
    return float(build_plant(n_modes=D.DESIGN_MODES).modal.frequencies_hz[0])


def _design_forc(cfg: PlantConfig, forc: ForcData) -> ForcData:
    design = cfg.design
    if design.preisach_data == "holdout20":
        return holdout_subgrid(forc)
    if design.preisach_data == "perturbed":
        return perturbed(forc, design.perturbation_um, design.seed)
    return forc


def _truth_data_identification(cfg: PlantConfig):
    """The identification of the truth's data (its beam and FORC files), as the truth's own is made (the
    truth's hold-out error; its modes, density, creep and hysteresis switch play no part)."""
    return build_plant(**cfg.modal_kwargs(cfg.design.modes), bimorph=load_bimorph(cfg.bimorph_file),
                       forc=load_forc(cfg.forc_file)).identification


def identification_grid_V(cfg: PlantConfig) -> np.ndarray:
    """The FORC grid of the identification experiments: ``[plant.design] grid_V``, else 7 lines (6 steps)
    over the plant's input range (:func:`piezobench.testbench.scenario.input_range_V`, 0-60 V if unknown)."""
    if cfg.design.grid_V is not None:
        return np.asarray(cfg.design.grid_V, dtype=float)
    from piezobench.testbench.scenario import input_range_V
    low, high = input_range_V(cfg) or (D.AMPLIFIER_MIN_V, D.AMPLIFIER_MAX_V)
    return np.linspace(low, high, 7)


def identify_truth(cfg: PlantConfig, fs_hz: float):
    """Run the identification experiments through the truth plant's FMU, as on a bench (the one place the
    design stage needs the truth: its FMU, :func:`piezobench.testbench.truth.truth_fmu`): (report, ModalFit,
    ForcData); a fit above ``[plant.design] max_fit_error_pct`` raises
    :class:`~piezobench.errors.IdentificationRefused`, one above the warning level warns
    (:class:`IdentificationWarning`)."""
    from piezobench.testbench.cosim import FmuPlant
    from piezobench.testbench.experiments import identify_fmu
    fmu = truth_fmu(cfg, build_truth(cfg))
    with FmuPlant(fmu, instance_name="identification", **truth_plant_options(cfg)) as plant:
        report, fit, forc = identify_fmu(plant, identification_grid_V(cfg), 1.0 / fs_hz,
                                         max_fit_error_pct=cfg.design.max_fit_error_pct)
    if report["fit_verdict"] == "warning":
        warnings.warn(f"identification of {fmu}: fit error {report['fit_error_pct']:.3g} % of the measured frequency "
                      f"response, above {report['fit_error_warning_pct']:g} % (refused above "
                      f"{report['fit_error_limit_pct']:g} %, [plant.design] max_fit_error_pct): the design model "
                      "may be far from the plant", IdentificationWarning, stacklevel=2)
    return report, fit, forc


def design_controllers(cfg: PlantConfig, fs_hz: float = D.LOOP_RATE_HZ, options: tuple | None = None) -> DesignSet:
    """Build the design model, and design every registered kind on it.

    Designs are cached per process by (configuration, rate, options): the same call again is free.

    Parameters
    ----------
    cfg : PlantConfig
    fs_hz : float
        Loop (controller sampling) rate, Hz.
    options : tuple of (str, options), optional
        The options of the kinds to design (a kind with options is designed when it is a default kind or has
        an entry); default: every kind, with its defaults.
    """
    return _design_controllers(cfg, float(fs_hz),
                               kinds.complete_options(options or (), ids=None if options is None else ()))


def design_model(cfg: PlantConfig, fs_hz: float) -> tuple[DesignModel, dict, dict | None]:
    """The design model of a plant configuration: ``(DesignModel, mismatch, identification)`` (the mismatch's
    design side; the truth's is :func:`piezobench.testbench.truth.truth_analysis`'s)."""
    design = cfg.design
    identification = None
    if design.model_from == "identified":
        from piezobench.testbench.experiments import identified_plant
        report, fit, measured = identify_truth(cfg, fs_hz)
        model = identified_plant(fit, _design_forc(cfg, measured), design.modes)
        full = identified_plant(fit, measured)
        identification = {"report": report, "model": full}
    else:
        model = build_plant(**cfg.modal_kwargs(design.modes), bimorph=load_bimorph(cfg.design_bimorph_file),
                            forc=_design_forc(cfg, load_forc(cfg.design_forc_file)))
    G0 = model.modal.state_space(unit="um")
    # Eqs 29a-31b: the relative cancellation-error bound from the identification method's
    # validation on the measured data (the hold-out error of every other grid line, % of range -- for
    # Table 2 the 20 V sub-grid -- as the identification of the whole table reports it), doubled to
    # refer it to mid-range outputs. The table is the truth's data, or the one measured on the FMU.
    if identification is not None:
        validation = identification["model"].identification.report
    elif cfg.fmu is None:
        validation = _truth_data_identification(cfg).report
    else:
        validation = model.identification.report
    delta = 2.0 * validation["holdout_max_error_pct"] / 100.0
    scale = float(model.modal.frequencies_hz[0]) / reference_first_mode_hz()
    mismatch = {
        "design_modes": design.modes,
        "preisach_data": design.preisach_data,
        "inverse_crime": design.preisach_data == "exact",
        "design_gain_um_per_V": model.static_gain_m_per_V * 1e6,
        "identification_holdout_max_error_pct": validation["holdout_max_error_pct"],
    }
    return DesignModel(model, G0, delta, scale), mismatch, identification


@lru_cache(maxsize=16)
def _design_controllers(cfg: PlantConfig, fs_hz: float, options: tuple) -> DesignSet:
    model, mismatch, identification = design_model(cfg, fs_hz)
    designs, undesignable = {}, {}
    given = dict(options)
    for kind in kinds.kinds():
        if kind.design is not None and (kind.options is None or kind.id in given):
            kind_options = options_of(options, kind.id)
            try:
                designs[kind.id] = kind.design(model, kind_options, fs_hz)
            except SynthesisError as exc:  # only the runs of this kind fail (runner.design_of)
                undesignable[kind.id] = (str(exc), exc.key)
                continue
            if kind.mismatch is not None:
                mismatch.update(kind.mismatch(kind_options))
    return DesignSet(cfg, fs_hz, model, options, designs, mismatch, identification, undesignable)


def _design_stack_versions() -> dict:
    """The versions of the libraries a design is made with (kept with it in the design cache)."""
    import scipy
    import slycot
    return {"numpy": np.__version__, "scipy": scipy.__version__, "control": ct.__version__, "slycot": slycot.__version__}
