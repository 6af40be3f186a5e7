"""Weights of the H-infinity design (Chao et al. 2011, Eqs 32-35) and their well-posedness.

* :func:`performance_weight_params` (the rule under Eq 33), :func:`weight_e` (Eq 33),
  :func:`weight_u` (Eq 34), :func:`weight_n` (Eq 35, labelled W_e in the paper),
  :func:`weight_a_paper` (Eq 32 verbatim), :func:`weight_a_from_error` (Eqs 29a, 31b);
* :func:`default_weights` (the set :func:`piezobench.testbench.hinf.hinf_design` uses);
* :func:`check_weights` (weights that make the generalized plant of Eq 36 ill-posed).

Units: W_e, W_n dimensionless (um -> um), W_u in 1/V, W_a in um/V; frequencies in rad/s.
The paper's typos in these equations and their fixes: docs/design_notes.md, "The weights".
"""
from __future__ import annotations

import math
from typing import Optional

import control as ct
import numpy as np

from piezobench.defaults import AMPLIFIER_MAX_V, EPS_E, EPS_U, HINF_WN_HZ
from piezobench.errors import SynthesisError
from piezobench.testbench.discretise import real_factors
from piezobench.testbench.loopanalysis import LTI, as_siso_ss, freqresp, is_stable, log_grid

__all__ = [
    "performance_weight_params", "weight_e", "weight_u", "weight_n", "weight_a_paper",
    "weight_a_from_error", "default_weights", "check_weights",
]


def performance_weight_params(wn: float, zeta: float) -> dict:
    """Paper's rule (text under Eq 33) for the performance weight.

    Parameters
    ----------
    wn : float
        Desired closed-loop natural frequency, rad/s.
    zeta : float
        Desired closed-loop damping ratio.

    Returns
    -------
    dict
        ``wb`` = wn/sqrt(2) (rad/s); ``Omega`` = sqrt(0.5 + 0.5 sqrt(1 + 8 zeta^2));
        ``w_max`` = Omega wn (rad/s), where |S| of the second-order loop peaks;
        ``ms`` = |S(j w_max)| = Omega sqrt(Omega^2 + 4 zeta^2) /
        sqrt((1 - Omega^2)^2 + 4 zeta^2 Omega^2).
    """
    if wn <= 0 or zeta <= 0:
        raise SynthesisError("wn and zeta must be positive (wn in rad/s), got wn=%r, zeta=%r" % (wn, zeta))
    Om = math.sqrt(0.5 + 0.5 * math.sqrt(1 + 8 * zeta ** 2))
    ms = Om * math.sqrt(Om ** 2 + 4 * zeta ** 2) / math.sqrt(
        (1 - Om ** 2) ** 2 + 4 * zeta ** 2 * Om ** 2)
    return {"wb": wn / math.sqrt(2.0), "Omega": Om, "w_max": Om * wn, "ms": ms}


def weight_e(ms: float, wb: float, eps_e: float = EPS_E) -> ct.TransferFunction:
    """Performance weight, Eq 33: ``W_e = (s/M_s + w_b) / (s + w_b eps_e)``.

    Parameters
    ----------
    ms : float
        Allowed sensitivity peak M_s (>= 1), dimensionless: |W_e(inf)| = 1/M_s.
    wb : float
        Sensitivity bandwidth w_b, rad/s.
    eps_e : float
        Allowed low-frequency sensitivity, dimensionless (|W_e(0)| = 1/eps_e).
        Not given in the paper; must be > 0 (eps_e = 0 puts a pole at s = 0,
        which no controller can stabilise: the problem is ill-posed).

    Returns
    -------
    control.TransferFunction
        Dimensionless (weights the tracking error in um -> um).
    """
    if not eps_e > 0:
        raise SynthesisError("eps_e must be > 0: eps_e = 0 puts a W_e pole at s = 0 "
                             "(undetectable from y, the H-infinity problem is ill-posed)")
    if ms <= 0 or wb <= 0:
        raise SynthesisError("ms and wb must be positive (wb in rad/s), got ms=%r, wb=%r" % (ms, wb))
    return ct.tf([1.0 / ms, wb], [1.0, wb * eps_e])


def weight_u(mu: float = AMPLIFIER_MAX_V, wbc: float = 1000.0,
             eps_u: float = EPS_U) -> ct.TransferFunction:
    """Control-effort weight, Eq 34: ``W_u = (s + w_bc/M_u) / (eps_u s + w_bc)``.

    Parameters
    ----------
    mu : float
        M_u, largest actuator voltage, V (paper: 60 V).
    wbc : float
        Controller bandwidth w_bc, rad/s (paper: 1000 rad/s).
    eps_u : float
        High-frequency parameter (paper: 0.05): |W_u(inf)| = 1/eps_u.  Must be
        > 0, otherwise W_u is improper and D12 loses rank.

    Returns
    -------
    control.TransferFunction
        Units 1/V x V = dimensionless on u_hat = W_u u.
    """
    if not eps_u > 0:
        raise SynthesisError("D12 is rank-deficient: W_u must be biproper (eps_u > 0)")
    return ct.tf([1.0, wbc / mu], [eps_u, wbc])


def weight_n(wnc: float = 2 * math.pi * 60.0) -> ct.TransferFunction:
    """Sensor-noise weight, Eq 35 (labelled W_e in the paper): ``s / (s + w_nc)``.

    Parameters
    ----------
    wnc : float
        Sensor cut-off, rad/s (paper: 60 Hz = 377 rad/s).  A high-pass is
        essential: it keeps W_e(0) W_n(0) < 1 (see :func:`check_weights`).
    """
    if wnc <= 0:
        raise SynthesisError("wnc must be positive (rad/s), got %r" % (wnc,))
    return ct.tf([1.0, 0.0], [1.0, wnc])


def weight_a_paper() -> ct.TransferFunction:
    """Additive-uncertainty weight of Eq 32, verbatim (um/V).

    ``W_a = 3.0795 (s + 975.2)(s^2 + 659 s + 1.593e6) /
    ((s + 7117)(s^2 + 62.17 s + 4.164e5))``; pole pair at 102.7 Hz, i.e.
    shaped for the paper's beam (modes near 103 and 647 Hz), not ours.
    """
    num = 3.0795 * np.polymul([1.0, 975.2], [1.0, 659.0, 1.593e6])
    den = np.polymul([1.0, 7117.0], [1.0, 62.17, 4.164e5])
    return ct.tf(num, den)


def _minimum_phase_zpk(G0: LTI):
    """Zeros (reflected into the LHP), poles and gain with |B| = |G0| on jw."""
    G = as_siso_ss(G0)
    p = G.poles()
    z = G.zeros()
    z = z[np.isfinite(z)]
    z = np.where(z.real > 0, -z.conj(), z)  # reflection keeps |.| on jw
    z = np.where(np.abs(z.real) < 1e-12 * np.maximum(np.abs(z), 1), z - 1e-6 * np.abs(z), z)
    return z, p


def _quadratic_sections(roots) -> list[np.ndarray]:
    """Real sections of ``roots``: conjugate pairs as they are, real roots paired (in order of magnitude) into
    quadratics, so that at most one first-order section is left.

    Critically or over-damped modes (damping >= 1) give real poles; paired, every zero section of a proper G0
    then finds a pole section of at least its degree (lightly damped modes have no real root: nothing changes).
    """
    factors = real_factors(roots)
    quadratic = [f for f in factors if len(f) == 3]
    linear = sorted((f for f in factors if len(f) == 2), key=lambda f: abs(f[1]))
    quadratic += [np.polymul(linear[i], linear[i + 1]) for i in range(0, len(linear) - 1, 2)]
    return quadratic + linear[len(linear) - len(linear) % 2:]


def _zpk_ss(z, p) -> ct.StateSpace:
    """Cascade of real sections with zeros z, poles p, unit DC-normalised sections.

    Each section is normalised to unit gain at DC (or at |root| for roots at
    the origin), which keeps the cascade well scaled for modal frequencies in
    the kHz range.
    """
    zf = sorted(_quadratic_sections(z), key=len, reverse=True)
    pf = sorted(_quadratic_sections(p), key=len, reverse=True)
    sys = ct.ss([], [], [], [[1.0]])
    for i, den in enumerate(pf):
        num = zf[i] if i < len(zf) else np.array([1.0])
        # degree of num must not exceed degree of den
        if len(num) > len(den):
            raise SynthesisError("W_a: improper section (more zeros than poles in G0?)")
        gn = num[-1] if abs(num[-1]) > 0 else 1.0
        gd = den[-1] if abs(den[-1]) > 0 else 1.0
        sec = ct.tf(num / gn, den / gd)
        sys = sys * ct.ss(sec)
    if len(zf) > len(pf):
        raise SynthesisError("W_a: more zero sections than pole sections (G0 improper?)")
    return ct.ss(sys)


def weight_a_from_error(G0: LTI, delta_bound: float = 0.1, w: Optional[np.ndarray] = None,
                        margin: float = 1.02) -> ct.StateSpace:
    """Additive-uncertainty weight W_a from the cancellation-error bound (Eqs 29a, 31b).

    The hysteresis-cancellation error acts as ``Delta B = B (0.5 h_p delta_hat)``, hence
    ``Delta G = G0 * 0.5 h_p delta_hat`` and the envelope to cover is
    ``E(w) = |G0(jw)| delta_bound`` with ``delta_bound`` the bound on the relative error
    ``|0.5 h_p delta_hat|``. W_a is shaped from G0's own modes: ``W_a = k B(s)`` with ``B`` the
    minimum-phase version of G0 (right-half-plane zeros reflected, so |B| = |G0| on the jw
    axis) and ``k`` set so that ``|W_a| >= margin * E`` on the whole grid (then
    ``|W_a| = margin |G0| delta_bound`` exactly, since |B| / |G0| is constant).

    Parameters
    ----------
    G0 : LTI
        Nominal SISO plant, um/V, continuous and stable.
    delta_bound : float
        Relative bound (dimensionless, >= 0).
    w : array, optional
        Verification grid, rad/s (default: 4000 log points, two decades around G0's poles).
    margin : float
        Multiplicative safety factor over the envelope (>= 1).

    Returns
    -------
    control.StateSpace
        Stable, minimum-phase W_a, um/V.

    Raises
    ------
    SynthesisError
        A discrete or unstable G0, a negative or non-finite bound, or a weight that fails to
        cover the envelope.
    """
    G = as_siso_ss(G0)
    if G.isdtime(strict=True):
        raise SynthesisError("G0 must be continuous-time to shape W_a (give the continuous design model)")
    if not is_stable(G):
        raise SynthesisError("G0 must be stable to shape W_a from its modes")
    dlt = float(delta_bound)
    if not (math.isfinite(dlt) and dlt >= 0):
        raise SynthesisError("delta_bound must be a finite number >= 0, got %r" % (delta_bound,))
    w = log_grid([G], n=4000) if w is None else np.asarray(w, float)
    env = np.abs(freqresp(G, w)[0, 0]) * dlt
    z, p = _minimum_phase_zpk(G)
    shape = _zpk_ss(z, p)
    smag = np.abs(freqresp(shape, w)[0, 0])
    k = float(np.max(margin * env / np.maximum(smag, 1e-300)))
    if not np.isfinite(k) or k <= 0:
        raise SynthesisError("could not scale W_a: the envelope |G0| delta_bound is zero (delta_bound = 0?)")
    Wa = ct.ss(k * shape)
    wam = np.abs(freqresp(Wa, w)[0, 0])
    if np.any(wam < env * (1 - 1e-9)):
        raise SynthesisError("W_a fails to upper-bound |G0| delta on %d grid points" % int(np.sum(wam < env)))
    return Wa


def _dc(sys: LTI) -> float:
    return float(np.real(np.squeeze(ct.ss(sys)(0j))))


def check_weights(We: LTI, Wu: LTI, Wn: LTI, Wa: LTI) -> None:
    """Raise :class:`SynthesisError` for weights that make Eq 36 ill-posed.

    * every weight must be proper and strictly stable (weight states are not
      seen by y, so an unstable or marginal weight, e.g. W_e with eps_e = 0,
      is undetectable);
    * W_u must be biproper (else D12 = 0);
    * W_e(0) W_n(0) < 1: at DC the controller cannot make both W_e S and
      W_e T W_n small (S + T = 1).  With a constant W_n = 1 the synthesis
      silently reported gamma 0.05 while the true norm was 98.
    """
    names = {"W_e": We, "W_u": Wu, "W_n": Wn, "W_a": Wa}
    for name, Wx in names.items():
        if isinstance(Wx, ct.TransferFunction):
            num, den = np.trim_zeros(Wx.num[0][0], "f"), np.trim_zeros(Wx.den[0][0], "f")
            if len(num) > len(den):
                raise SynthesisError("%s is improper" % name)
        try:
            S = as_siso_ss(Wx)
        except ArithmeticError as exc:  # slycot: a leading coefficient that underflows, e.g. eps_u = 1e-300
            raise SynthesisError(f"{name} cannot be realised as a state space: a leading coefficient too small "
                                 f"against the others ({type(exc).__name__})",
                                 key={"W_e": "eps_e", "W_u": "eps_u"}.get(name)) from exc
        if S.isdtime(strict=True):
            raise SynthesisError("%s must be continuous-time" % name)
        if not is_stable(S):
            raise SynthesisError("%s must be strictly stable (a pole on or right of the "
                                 "jw axis is undetectable from y)" % name)
    if abs(float(np.squeeze(as_siso_ss(Wu).D))) < 1e-12:
        raise SynthesisError("D12 is rank-deficient: W_u must be biproper (eps_u > 0)")
    prod = abs(_dc(We) * _dc(Wn))
    if prod >= 1.0:
        raise SynthesisError("W_e(0) W_n(0) = %.3g >= 1: the noise weight must be a "
                             "high-pass (W_e S and W_e T W_n cannot both be < 1 at DC)"
                             % prod)


def default_weights(G0: LTI, wn: float = 2 * math.pi * HINF_WN_HZ, zeta: float = 0.8,
                    eps_e: float = EPS_E, delta_bound: float = 0.1,
                    mu: float = AMPLIFIER_MAX_V, wbc: float = 1000.0, eps_u: float = EPS_U,
                    wnc: float = 2 * math.pi * 60.0) -> tuple[dict, dict]:
    """Weights of Eqs 33-35 plus W_a from the error bound.

    Parameters
    ----------
    G0 : LTI
        Design model, um/V.
    wn, zeta : float
        Desired closed-loop natural frequency, rad/s, and damping (W_e, :func:`performance_weight_params`).
    eps_e, eps_u : float
        Parameters of Eqs 33 and 34.
    delta_bound : float
        Relative cancellation-error bound for :func:`weight_a_from_error`.
    mu : float
        Largest actuator voltage, V (Eq 34's M_u).
    wbc, wnc : float
        Controller bandwidth of W_u and sensor cut-off of W_n, rad/s.

    Returns
    -------
    (weights, params) : (dict, dict)
        ``{"We", "Wu", "Wn", "Wa"}`` and the parameters (unit-suffixed names).
    """
    prm = performance_weight_params(wn, zeta)
    weights = {
        "We": weight_e(prm["ms"], prm["wb"], eps_e),
        "Wu": weight_u(mu, wbc, eps_u),
        "Wn": weight_n(wnc),
        "Wa": weight_a_from_error(G0, delta_bound),
    }
    params = {"wn_rad_s": wn, "zeta": zeta, "wb_rad_s": prm["wb"], "ms": prm["ms"],
              "eps_e": eps_e, "eps_u": eps_u, "mu_V": mu, "wbc_rad_s": wbc,
              "wnc_rad_s": wnc}
    params["delta_bound"] = float(delta_bound)
    return weights, params
