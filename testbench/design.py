"""From a plant configuration to the truth plant, the design model and the controllers.

No inverse crime. The *truth* is the plant FMU built from ``PlantConfig`` (4 modes by
default, Everett table from all 28 points of Table 2). The controllers only see a
*design model*: fewer modes (2 by default) and an Everett table identified from other
data than the truth's:

* ``holdout20`` (default): the 20 V sub-grid of Table 2 (10 of 28 points; its prediction
  error on the other 18 points is the identification report's hold-out error, ~2.9 % of
  range at most);
* ``perturbed``: all of Table 2 plus seeded Gaussian errors of ``perturbation_um``;
* ``exact``: the truth's own table: an inverse crime, allowed for studies and flagged in
  every result (``mismatch`` says so).

The H-infinity controller (``testbench.hinf``) and the PI + double-lead
(``testbench.pidlead``) are designed on the design model's linear part G0 (um/V); the
canceller uses the design model's Everett table; ``open_loop`` and ``cancel_only`` use its
static gain.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import control as ct
import numpy as np

from piezobench.models.identify import perturbed, subgrid
from piezobench.models.plant import PlantSpec, build_plant
from piezobench.models.tables import load_forc
from piezobench.testbench.controllers import HysteresisCanceller
from piezobench.testbench.designcache import CompiledDesign
from piezobench.testbench.hinf import HinfDesign, hinf_design
from piezobench.testbench.weights import weight_a_paper
from piezobench.testbench.pidlead import PIDoubleLeadDesign, pi_double_lead_design
from piezobench.testbench.config import PlantConfig
from piezobench import defaults as D

__all__ = ["DesignSet", "design_controllers"]


@dataclass(frozen=True)
class DesignSet:
    """The truth plant, the design model and the designs made on it."""

    plant: PlantConfig
    truth: PlantSpec
    model: PlantSpec
    G0: ct.StateSpace
    hinf: HinfDesign
    pi_double_lead: PIDoubleLeadDesign
    delta_bound: float
    mismatch: dict = field(default_factory=dict)

    @property
    def g0_um_per_V(self) -> float:
        return self.model.static_gain_m_per_V * 1e6

    def report(self) -> dict:
        """JSON-friendly designs; ``closed_loop_stable`` is judged on the truth plant.

        Each built-in design (``hinf``, ``pi_double_lead``) keeps its design tool's summary
        (``to_dict``; ``closed_loop_stable_design_model`` is the tool's own verdict) and adds
        :func:`piezobench.testbench.loopanalysis.loop_margins` of its discrete controller on
        three plants: ``design_model`` (the design model, as the tool saw it), ``truth`` (the
        FMU plant's linear model, all its modes, ZOH-sampled) and ``truth_delay_1`` (the same
        with one sample of computation delay). ``closed_loop_stable`` and
        ``truth_max_pole_magnitude`` are those of ``truth``.
        """
        G_truth = self.truth.modal.state_space(unit="um")
        out = {}
        for key, d in (("hinf", self.hinf), ("pi_double_lead", self.pi_double_lead)):
            r = d.to_dict()
            truth = d.margins(G_truth)
            r["closed_loop_stable_design_model"] = r["closed_loop_stable"]
            r["closed_loop_stable"] = truth["closed_loop_stable"]
            r["truth_max_pole_magnitude"] = truth["max_pole_magnitude"]
            r["design_model"] = d.margins()
            r["truth"] = truth
            r["truth_delay_1"] = d.margins(G_truth, delay_samples=1)
            out[key] = r
        return {**out, "mismatch": self.mismatch, "delta_bound": self.delta_bound}

    def compile(self, key: str = "") -> CompiledDesign:
        """The designs as numbers (:class:`~piezobench.testbench.designcache.CompiledDesign`)."""
        feedback = {"hinf_cancel": _matrices(self.hinf.K_d), "pi_double_lead": _matrices(self.pi_double_lead.K_d)}
        return CompiledDesign(key, self.plant, float(self.hinf.fs), self.truth, self.model, feedback,
                              dict(self.mismatch), self.report(), self.robustness_curves())

    @cached_property
    def _compiled(self) -> CompiledDesign:
        return self.compile()

    def canceller(self) -> HysteresisCanceller:
        """A fresh hysteresis canceller on the design model's Everett table."""
        return self._compiled.canceller()

    def controller(self, name: str):
        """A fresh controller block by its identifier (``testbench.controllers``)."""
        return self._compiled.controller(name)

    def robustness_curves(self) -> tuple[np.ndarray, dict]:
        """|S|, |KS|, and the inverse weights 1/|W_e|, 1/|W_u|, 1/|W_a| on a log grid (Fig 12, Eqs 38-39).

        Returns
        -------
        freq_hz : numpy.ndarray, shape (600,)
            0.1 Hz to 5 kHz.
        curves : dict of str to numpy.ndarray
            Magnitudes (|KS| in V/um), one per label.
        """
        f = np.logspace(-1, np.log10(5000), 600)
        w = 2 * np.pi * f

        def response(sys):  # plain arrays: python-control's NamedSignal would tie the cache to control
            return np.asarray(np.squeeze(ct.frequency_response(sys, w).complex), dtype=complex)

        def mag(sys):
            return np.abs(response(sys))

        L, k = response(self.G0 * self.hinf.K), response(self.hinf.K)
        S = 1.0 / (1.0 + L)
        W = self.hinf.weights
        return f, {"|S|": np.abs(S), "|KS| (V/um)": np.abs(k * S), "1/|W_e|": 1 / mag(W["We"]),
                   "1/|W_u|": 1 / mag(W["Wu"]), "1/|W_a|": 1 / mag(W["Wa"])}


def _matrices(K) -> tuple[np.ndarray, ...]:
    K = ct.ss(K)
    return tuple(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))


def _design_forc(cfg: PlantConfig):
    forc, design = load_forc(), cfg.design
    if design.preisach_data == "holdout20":
        return subgrid(forc, 20.0)
    if design.preisach_data == "perturbed":
        return perturbed(forc, design.perturbation_um, design.seed)
    return forc


def design_controllers(cfg: PlantConfig, fs_hz: float = D.LOOP_RATE_HZ) -> DesignSet:
    """Build the truth plant and the design model, and design all controllers on the latter.

    Designs are cached per process by (configuration, rate): the same call again is free.

    Parameters
    ----------
    cfg : PlantConfig
    fs_hz : float
        Loop (controller sampling) rate, Hz.
    """
    return _design_controllers(cfg, float(fs_hz))


@lru_cache(maxsize=16)
def _design_controllers(cfg: PlantConfig, fs_hz: float) -> DesignSet:
    design = cfg.design
    truth = build_plant(**cfg.modal_kwargs(cfg.modes), preisach_density=cfg.preisach_density,
                        creep_pct_per_decade=cfg.creep_pct_per_decade)
    model = build_plant(**cfg.modal_kwargs(design.modes), forc=_design_forc(cfg))
    G0 = model.modal.state_space(unit="um")
    # Eqs 29a-31b: the relative cancellation-error bound from the identification method's
    # validation on the measured data (Table 2's 20 V hold-out error, % of range, as the
    # identification of all of Table 2 reports it), doubled to refer it to mid-range outputs.
    validation = truth.identification.report
    delta = 2.0 * validation["holdout_max_error_pct"] / 100.0
    weights = {"Wa": weight_a_paper()} if design.weights == "paper" else None  # others: Eqs 33-35
    hinf = hinf_design(G0, weights=weights, order=design.order, fs=fs_hz, delta_bound=delta,
                       eps_e=design.eps_e, eps_u=design.eps_u)
    pid = pi_double_lead_design(G0, fs=fs_hz)
    mismatch = {
        "truth_modes": cfg.modes,
        "design_modes": design.modes,
        "preisach_data": design.preisach_data,
        "inverse_crime": design.preisach_data == "exact",
        "gain_reading": truth.gain_reading,
        "truth_gain_um_per_V": truth.static_gain_m_per_V * 1e6,
        "design_gain_um_per_V": model.static_gain_m_per_V * 1e6,
        "identification_holdout_max_error_pct": validation["holdout_max_error_pct"],
        "weights": design.weights,
    }
    return DesignSet(cfg, truth, model, G0, hinf, pid, delta, mismatch)

