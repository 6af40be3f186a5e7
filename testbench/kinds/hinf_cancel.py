"""``hinf_cancel``: H-infinity feedback K(z) behind the hysteresis canceller (sections 5-6, Eqs 28-39).

K(z) on e = r - y_meas gives V_hat, the wanted effective voltage; the canceller (Eq 28) solves
V = V_hat - 0.5 h_p alphaP_hat(V) on the design model's Everett table. K is the reduced (``order``)
mixed-sensitivity design of :func:`piezobench.testbench.hinf.hinf_design` on the design model's linear part,
with W_e (Eq 33, ``eps_e``; its closed-loop natural frequency ``wn = 40 Hz x f1 / f1_ref``, f1 the design
model's first mode and f1_ref = 150.1 Hz the Table 1 FE beam's), W_u (Eq 34, ``eps_u``) and W_a from the
identification error (``weights = "derived"``, Eqs 29a-31b) or Eq 32 verbatim (``"paper"``).

Options: ``[controller_options.hinf_cancel]`` ``order``, ``eps_e``, ``eps_u``, ``weights``, and ``canceller``
(``"preisach"``, ``"prandtl_ishlinskii"`` or ``"none"``: which canceller K runs behind; it does not change K).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezobench import defaults as D
from piezobench.testbench.config import config_field
from piezobench.testbench.controllers import CANCELLERS
from piezobench.testbench.kinds.base import ControllerKind

__all__ = ["KIND", "WEIGHT_SOURCES", "HinfOptions"]

#: Source of the H-infinity uncertainty weight W_a.
WEIGHT_SOURCES = ("derived", "paper")


@dataclass(frozen=True)
class HinfOptions:
    """Options of ``hinf_cancel`` (``[controller_options.hinf_cancel]``).

    Attributes
    ----------
    order : int
        Reduced order of the H-infinity controller (the paper: 7).
    eps_e, eps_u : float
        Parameters of W_e (Eq 33) and W_u (Eq 34).
    weights : str
        ``derived`` (W_a from the identification error, Eqs 29a-31b) or ``paper`` (Eq 32 verbatim).
    canceller : str
        The canceller K runs behind (:data:`~piezobench.testbench.controllers.CANCELLERS`).
    """

    order: int = config_field(D.HINF_ORDER, "integer", "", 1, 64)
    eps_e: float = config_field(D.EPS_E, "number", "", 0.0, 0.5, open_low=True)
    eps_u: float = config_field(D.EPS_U, "number", "", 0.0, 1.0, open_low=True)
    weights: str = config_field(D.WEIGHTS, "string", choices=WEIGHT_SOURCES)
    canceller: str = config_field(D.CANCELLER, "string", choices=CANCELLERS, design=False)


def design(model, options: HinfOptions, fs_hz: float):
    """The H-infinity design (:class:`~piezobench.testbench.hinf.HinfDesign`) on the design model."""
    from piezobench.testbench.hinf import hinf_design  # the design stack, only when designing
    from piezobench.testbench.weights import weight_a_paper
    weights = {"Wa": weight_a_paper()} if options.weights == "paper" else None  # others: Eqs 33-35
    wn = 2 * np.pi * D.HINF_WN_HZ * model.first_mode_scale
    return hinf_design(model.G0, weights=weights, order=options.order, fs=fs_hz, delta_bound=model.delta_bound,
                       eps_e=options.eps_e, eps_u=options.eps_u, wn=wn)


def curves(hinf, G0) -> tuple[np.ndarray, dict]:
    """|S|, |KS|, and the inverse weights 1/|W_e|, 1/|W_u|, 1/|W_a| on a log grid (Fig 12, Eqs 38-39).

    Returns
    -------
    freq_hz : numpy.ndarray, shape (600,)
        0.1 Hz to 5 kHz.
    curves : dict of str to numpy.ndarray
        Magnitudes (|KS| in V/um), one per label.
    """
    import control as ct
    f = np.logspace(-1, np.log10(5000), 600)
    w = 2 * np.pi * f

    def response(sys):  # plain arrays: python-control's NamedSignal would tie the cache to control
        return np.asarray(np.squeeze(ct.frequency_response(sys, w).complex), dtype=complex)

    def mag(sys):
        return np.abs(response(sys))

    L, k = response(G0 * hinf.K), response(hinf.K)
    S = 1.0 / (1.0 + L)
    W = hinf.weights
    return f, {"|S|": np.abs(S), "|KS| (V/um)": np.abs(k * S), "1/|W_e|": 1 / mag(W["We"]),
               "1/|W_u|": 1 / mag(W["Wu"]), "1/|W_a|": 1 / mag(W["Wa"])}


KIND = ControllerKind(
    id="hinf_cancel", position=10,
    summary="H-infinity feedback K(z) on e = r - y_meas, behind the hysteresis canceller", default=True,
    cancels=True, options=HinfOptions, moved_options=("order", "eps_e", "eps_u", "weights"),
    design=design, controller=lambda hinf: hinf.K_d,
    design_modules=("piezobench.testbench.kinds.hinf_cancel", "piezobench.testbench.hinf",
                    "piezobench.testbench.weights", "piezobench.testbench.loopanalysis",
                    "piezobench.testbench.discretise"),
    report_name="hinf", report=lambda hinf: hinf.to_dict(), curves=curves,
    mismatch=lambda options: {"weights": options.weights})
