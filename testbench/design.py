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

import hashlib
import json
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import control as ct

from piezobench.models.identify import perturbed, subgrid
from piezobench.models.plant import PlantSpec, build_plant
from piezobench.models.tables import load_forc
from piezobench.testbench.blocks import DiscreteStateSpace
from piezobench.testbench.controllers import FeedbackController, FeedforwardController, HysteresisCanceller
from piezobench.testbench.hinf import HinfDesign, hinf_design
from piezobench.testbench.weights import weight_a_paper
from piezobench.testbench.pidlead import PIDoubleLeadDesign, pi_double_lead_design

__all__ = ["PlantConfig", "DesignSet", "design_controllers", "PREISACH_DATA", "WEIGHT_SOURCES"]

PREISACH_DATA = ("holdout20", "perturbed", "exact")
WEIGHT_SOURCES = ("derived", "paper")


@dataclass(frozen=True)
class PlantConfig:
    """The truth plant and the design model's mismatch (a scenario's ``[plant]`` table).

    Attributes
    ----------
    modes : int
        Bending modes of the truth plant (FMU).
    hysteresis : bool
        Preisach term on in the truth plant.
    gain_reading : {"measured", "fe"}
        Linear gain carrying V (``models.identify``).
    frequencies_hz, damping : tuple of float or None
        Calibration of the modal model to a measured beam (both plant and design model).
    static_gain_um_per_V : float or None
        Calibrated linear static gain, um/V.
    design_modes : int
        Modes of the design model.
    preisach_data : {"holdout20", "perturbed", "exact"}
        Data the canceller's Everett table is identified from.
    perturbation_um : float
        RMS error added to Table 2 for ``perturbed``, um.
    seed : int
        Seed of that error.
    weights : {"derived", "paper"}
        W_a from our own identification error (Eqs 29a-31b) or the paper's Eq 32 verbatim.
    order : int
        Reduced H-infinity controller order.
    eps_e, eps_u : float
        Parameters of W_e (Eq 33) and W_u (Eq 34).
    """

    modes: int = 4
    hysteresis: bool = True
    gain_reading: str = "measured"
    frequencies_hz: tuple | None = None
    damping: tuple | None = None
    static_gain_um_per_V: float | None = None
    design_modes: int = 2
    preisach_data: str = "holdout20"
    perturbation_um: float = 3.1
    seed: int = 1
    weights: str = "derived"
    order: int = 7
    eps_e: float = 1e-3
    eps_u: float = 0.05

    def __post_init__(self):
        if self.preisach_data not in PREISACH_DATA:
            raise ValueError(f"preisach_data must be one of {PREISACH_DATA}, got {self.preisach_data!r}")
        if self.weights not in WEIGHT_SOURCES:
            raise ValueError(f"weights must be one of {WEIGHT_SOURCES}, got {self.weights!r}")
        for name in ("frequencies_hz", "damping"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, tuple(float(x) for x in v))

    def plant_kwargs(self, n_modes: int) -> dict:
        """``build_plant`` arguments for a model of the first ``n_modes`` modes.

        One damping ratio is used for every mode; per-mode lists are cut to ``n_modes``.
        """
        damping = self.damping
        if damping is not None:
            damping = (damping * n_modes if len(damping) == 1 else damping)[:n_modes]
        return dict(n_modes=n_modes, gain_reading=self.gain_reading, damping=damping,
                    frequencies_hz=None if self.frequencies_hz is None else self.frequencies_hz[:n_modes],
                    static_gain_um_per_V=self.static_gain_um_per_V)

    def plant_key(self) -> str:
        """Hash of what defines the truth plant (the FMU's content)."""
        d = {k: v for k, v in asdict(self).items()
             if k in ("modes", "gain_reading", "frequencies_hz", "damping", "static_gain_um_per_V")}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class DesignSet:
    """The truth plant, the design model and the designs made on it."""

    config: PlantConfig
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

    def canceller(self) -> HysteresisCanceller:
        return HysteresisCanceller(self.model.everett, self.model.deadband_V, self.model.memory_capacity)

    def controller(self, name: str):
        """A fresh controller block by its identifier (``testbench.controllers``)."""
        if name == "hinf_cancel":
            return FeedbackController(_discrete_block(self.hinf.K_d), self.canceller())
        if name == "pi_double_lead":
            return FeedbackController(_discrete_block(self.pi_double_lead.K_d))
        if name == "open_loop":
            return FeedforwardController(self.g0_um_per_V)
        if name == "cancel_only":
            return FeedforwardController(self.g0_um_per_V, self.canceller())
        raise ValueError(f"unknown controller {name!r}")


def _discrete_block(K) -> DiscreteStateSpace:
    K = ct.ss(K)
    return DiscreteStateSpace(K.A, K.B, K.C, K.D)


def _design_forc(cfg: PlantConfig):
    forc = load_forc()
    if cfg.preisach_data == "holdout20":
        return subgrid(forc, 20.0)
    if cfg.preisach_data == "perturbed":
        return perturbed(forc, cfg.perturbation_um, cfg.seed)
    return forc


def design_controllers(cfg: PlantConfig, fs_hz: float = 20000.0) -> DesignSet:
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
    truth = build_plant(**cfg.plant_kwargs(cfg.modes))
    model = build_plant(**cfg.plant_kwargs(cfg.design_modes), forc=_design_forc(cfg))
    G0 = model.modal.state_space(unit="um")
    # Eqs 29a-31b: the relative cancellation-error bound from the identification method's
    # validation on the measured data (Table 2's 20 V hold-out error, % of range, as the
    # identification of all of Table 2 reports it), doubled to refer it to mid-range outputs.
    validation = truth.identification.report
    delta = 2.0 * validation["holdout_max_error_pct"] / 100.0
    weights = {"Wa": weight_a_paper()} if cfg.weights == "paper" else None  # others: Eqs 33-35
    hinf = hinf_design(G0, weights=weights, order=cfg.order, fs=fs_hz, delta_bound=delta,
                       eps_e=cfg.eps_e, eps_u=cfg.eps_u)
    pid = pi_double_lead_design(G0, fs=fs_hz)
    mismatch = {
        "truth_modes": cfg.modes,
        "design_modes": cfg.design_modes,
        "preisach_data": cfg.preisach_data,
        "inverse_crime": cfg.preisach_data == "exact",
        "gain_reading": truth.gain_reading,
        "truth_gain_um_per_V": truth.static_gain_m_per_V * 1e6,
        "design_gain_um_per_V": model.static_gain_m_per_V * 1e6,
        "identification_holdout_max_error_pct": validation["holdout_max_error_pct"],
        "weights": cfg.weights,
    }
    return DesignSet(cfg, truth, model, G0, hinf, pid, delta, mismatch)

