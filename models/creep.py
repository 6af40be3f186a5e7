"""Creep and rate dependence: the actuation relaxes through a spectrum of first-order relaxations.

Physics (docs/physics_notes.md#creep). After a voltage step a piezo actuator keeps moving for
decades of time (domain walls creeping over a broad distribution of pinning barriers); vendors
publish it as a log law, dL(t) = dL(t0) (1 + gamma log10(t / t0)) with t0 = 0.1 s and gamma about
0.01-0.02 for PZT. A broad distribution of relaxation times, uniform in log tau, gives exactly such a
law between its ends. Here the actuation that drives the beam is

    V_act = c0 u + sum_k c_k z_k,     dz_k/dt = (u - z_k) / tau_k,     c0 + sum_k c_k = 1,

where u = V_eff is the quasi-static (Preisach) effective voltage and the tau_k are log-spaced,
``CREEP_TAUS_PER_DECADE`` per decade from ``CREEP_TAU_MIN_S`` to ``CREEP_TAU_MAX_S`` (1 ms-100 s).
Fully relaxed, V_act = u: Table 2 is read as the relaxed loop, reproduced by FORC sweeps whose
dwells are long against the slowest relaxation (``TABLE2_DWELL_S``). The same relaxations make
the loop rate dependent: a fast cycle sees only c0 and the fast terms.

Weights. With equal weights c_k = c and m relaxations per decade, the step response is
V_act(t) / u = 1 - c S(t), S(t) = sum_k exp(-t / tau_k), whose slope per decade of t is c m for
tau_min << t << tau_max (sum over a log-spaced grid of x e^{-x}, x = t / tau_k: m / ln 10 times
the integral of e^{s - e^s} ds, which is 1, times ln 10). The log law asks for a slope of
gamma V_act(t0) / u = gamma (1 - c S(t0)), so

    c = gamma / (m + gamma S(t0)).

Exact stepping. With u held over a step h, z_k(t0 + h) = u + (z_k - u) exp(-h / tau_k) (closed
form for any h); the modal response to the exponentials is exact as well (``models.reference``
and ``fmus/src/model.c``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezobench import defaults as D

__all__ = ["TABLE2_DWELL_S", "CreepSpectrum", "creep_spectrum", "creep_taus_s", "relax"]

#: Dwell at each FORC point with which the creeping plant reproduces Table 2 (the relaxed loop), s: five
#: times the slowest relaxation, which has then decayed to e^-5 of its share.
TABLE2_DWELL_S = 5.0 * D.CREEP_TAU_MAX_S


@dataclass(frozen=True)
class CreepSpectrum:
    """Relaxation times and weights of the creep model.

    Attributes
    ----------
    tau_s : ndarray, shape (K,)
        Relaxation times, s (log-spaced).
    weights : ndarray, shape (K,)
        c_k (dimensionless, >= 0).
    instantaneous : float
        c0 = 1 - sum(c_k), the share of the actuation that follows u at once.
    pct_per_decade : float
        The vendor's creep coefficient gamma, % per decade.
    """

    tau_s: np.ndarray
    weights: np.ndarray
    instantaneous: float
    pct_per_decade: float

    def step_response(self, t_s: np.ndarray) -> np.ndarray:
        """V_act(t) / u after a step of u from a relaxed state at t = 0 (dimensionless)."""
        t = np.asarray(t_s, dtype=float)[..., None]
        return 1.0 - np.sum(self.weights * np.exp(-t / self.tau_s), axis=-1)

    @property
    def active(self) -> bool:
        """True when there is any creep."""
        return self.pct_per_decade > 0.0


def creep_taus_s() -> np.ndarray:
    """The relaxation times, s: ``CREEP_TAUS_PER_DECADE`` per decade, both ends included."""
    decades = math.log10(D.CREEP_TAU_MAX_S / D.CREEP_TAU_MIN_S)
    n = int(round(decades * D.CREEP_TAUS_PER_DECADE)) + 1
    return np.logspace(math.log10(D.CREEP_TAU_MIN_S), math.log10(D.CREEP_TAU_MAX_S), n)


def creep_spectrum(pct_per_decade: float) -> CreepSpectrum:
    """The spectrum whose step response follows the log law with gamma = ``pct_per_decade`` / 100.

    Parameters
    ----------
    pct_per_decade : float
        Creep per decade of time after a step, %, in [0, ``CREEP_MAX_PCT_PER_DECADE``].

    Returns
    -------
    CreepSpectrum
        Equal weights ``c = gamma / (m + gamma S(t0))`` (module docstring); all zero for 0.
    """
    pct = float(pct_per_decade)
    if not (0.0 <= pct <= D.CREEP_MAX_PCT_PER_DECADE):
        raise ValueError(f"creep_pct_per_decade must be in [0, {D.CREEP_MAX_PCT_PER_DECADE}], got {pct_per_decade!r}")
    tau = creep_taus_s()
    gamma = pct / 100.0
    s_t0 = float(np.sum(np.exp(-D.CREEP_T0_S / tau)))
    c = gamma / (D.CREEP_TAUS_PER_DECADE + gamma * s_t0)
    weights = np.full(tau.size, c)
    tau.setflags(write=False)
    weights.setflags(write=False)
    return CreepSpectrum(tau, weights, 1.0 - float(weights.sum()), pct)


def relax(z: np.ndarray, u: float, h_s: float, tau_s: np.ndarray) -> np.ndarray:
    """Relaxation states after ``h_s`` seconds with u held: ``u + (z - u) exp(-h / tau)`` (exact)."""
    return u + (np.asarray(z, dtype=float) - u) * np.exp(-h_s / tau_s)
