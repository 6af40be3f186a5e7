"""Robust H-infinity tracking controller of Chao et al. (2011), section 6: the synthesis.

Everything here works in micrometres and volts: the nominal plant ``G0`` maps
the effective actuator voltage V (volts) to the tip displacement (um), so a
controller ``K`` maps a tracking error (um) to a voltage (V), units V/um.
The weights (Eqs 32-35) are in :mod:`piezobench.testbench.weights`, the loop
analysis (margins, norms) in :mod:`piezobench.testbench.loopanalysis`.

Sign convention
---------------
The generalized plant of Eq 36 has the measurement ``y = -p - W_n n - G0 u``
and :func:`control.hinfsyn` (or ``slycot.sb10fd``) returns ``u = K y``.  With
``p`` playing the role of the reference/output disturbance, ``y`` is the
tracking error ``e = r - y_meas``, so the synthesised ``K`` is used directly
as ``u = K e`` in a negative-feedback loop: ``L = G0 K``, ``S = 1/(1 + L)``.

Main entry points
-----------------
* :func:`generalized_plant` (Eq 36), :func:`check_synthesis_conditions`;
* :func:`hinf_design` -> :class:`HinfDesign`;
* :func:`paper_controller` (Eq 37).

Measured pitfalls (python-control 0.10.2 + slycot 0.7.1, docs/design_notes.md,
"Solver pitfalls"): ``hinfsyn``'s near-optimal controller can be numerically
useless (reported gamma 0.887, true closed-loop norm 1.29, a pole at -1.8e10
rad/s), so the synthesis here bisects the optimal level with ``slycot.sb10fd``
and then solves at ``gamma_margin`` (1.03) times the optimum; the closed-loop
norm is always recomputed.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Optional

import control as ct
import numpy as np

from piezobench.defaults import EPS_E, EPS_U, HINF_ORDER, HINF_WN_HZ, LOOP_RATE_HZ
from piezobench.errors import SynthesisError
from piezobench.testbench.loopanalysis import (
    LTI, DesignResult, as_siso_ss, hinf_norm_grid, is_stable, margins_dense, settling_time,
)
from piezobench.testbench.weights import check_weights, default_weights

__all__ = [
    "NMEAS", "NCON", "generalized_plant", "check_synthesis_conditions", "hinf_design",
    "HinfDesign", "paper_controller",
]

#: partition sizes of the generalized plant of Eq 36 (one measurement y,
#: one control input u)
NMEAS = 1
NCON = 1


def _vstack(*systems: LTI) -> ct.StateSpace:
    """Stack SISO systems sharing one input into a column system."""
    ss_list = [as_siso_ss(s) for s in systems]
    n = [s.nstates for s in ss_list]
    N = sum(n)
    A = np.zeros((N, N)); B = np.zeros((N, 1))
    C = np.zeros((len(ss_list), N)); D = np.zeros((len(ss_list), 1))
    k = 0
    for i, s in enumerate(ss_list):
        A[k:k + n[i], k:k + n[i]] = s.A
        B[k:k + n[i], :] = s.B
        C[i, k:k + n[i]] = s.C
        D[i, :] = s.D
        k += n[i]
    return ct.ss(A, B, C, D)


def generalized_plant(G0: LTI, We: LTI, Wu: LTI, Wn: LTI, Wa: LTI,
                      check: bool = True) -> ct.StateSpace:
    """Generalized plant M(s) of Eq 36, built with :func:`control.interconnect`.

    Inputs ``[p, n, u]`` (output disturbance/reference um, sensor noise um,
    voltage V); outputs ``[z, u_hat, e, y]`` with ``z = W_a u``,
    ``u_hat = W_u u``, ``e = W_e (p + G0 u)``, ``y = -p - W_n n - G0 u``.
    The last input/output pair is the control partition: ``nmeas = NMEAS = 1``,
    ``ncon = NCON = 1``.

    Parameters
    ----------
    G0 : LTI
        Nominal plant, um/V (SISO, continuous).
    We, Wu, Wn, Wa : LTI
        Weights of Eqs 33, 34, 35, 32.
    check : bool
        Run :func:`check_weights` first.

    Returns
    -------
    control.StateSpace
        4 outputs x 3 inputs, named as above.
    """
    if check:
        check_weights(We, Wu, Wn, Wa)
    G = ct.ss(as_siso_ss(G0), inputs="u", outputs="yg", name="G0")
    sWe = ct.ss(as_siso_ss(We), inputs="ep", outputs="e", name="We")
    sWu = ct.ss(as_siso_ss(Wu), inputs="u", outputs="u_hat", name="Wu")
    sWn = ct.ss(as_siso_ss(Wn), inputs="n", outputs="nw", name="Wn")
    sWa = ct.ss(as_siso_ss(Wa), inputs="u", outputs="z", name="Wa")
    sp = ct.summing_junction(["p", "yg"], "ep", name="sum_e")
    sy = ct.summing_junction(["-p", "-nw", "-yg"], "y", name="sum_y")
    P = ct.interconnect([G, sWe, sWu, sWn, sWa, sp, sy],
                        inplist=["p", "n", "u"], outlist=["z", "u_hat", "e", "y"],
                        name="M")
    return ct.ss(P)


def check_synthesis_conditions(P: ct.StateSpace, nmeas: int = NMEAS, ncon: int = NCON,
                               n_grid: int = 400, tol: float = 1e-9) -> None:
    """Check the standard H-infinity assumptions; raise :class:`SynthesisError`.

    (A1) (A, B2) stabilizable, (C2, A) detectable (PBH test at eigenvalues with
    Re >= 0); (A2) D12 full column rank, D21 full row rank; (A3)/(A4) the
    jw-axis rank conditions, checked on a log grid plus w = 0 and the
    imaginary parts of A's eigenvalues (a cheap, not exhaustive test); and
    D22 = 0 (required by the SLICOT formulas used here: G0 strictly proper).
    Rank-deficient problems can hang ``hinfsyn`` for minutes, so this is run
    before any synthesis.
    """
    A, B, C, D = (np.asarray(x, float) for x in (P.A, P.B, P.C, P.D))
    n = A.shape[0]
    m1 = B.shape[1] - ncon
    p1 = C.shape[0] - nmeas
    B1, B2 = B[:, :m1], B[:, m1:]
    C1, C2 = C[:p1, :], C[p1:, :]
    D12, D21, D22 = D[:p1, m1:], D[p1:, :m1], D[p1:, m1:]

    def rank(M):
        if M.size == 0:
            return 0
        s = np.linalg.svd(M, compute_uv=False)
        return int(np.sum(s > tol * max(1.0, s[0])))

    if rank(D12) < ncon:
        raise SynthesisError("D12 is rank-deficient: W_u must be biproper (eps_u > 0)")
    if rank(D21) < nmeas:
        raise SynthesisError("D21 is rank-deficient: the measurement needs direct "
                             "exogenous noise/disturbance feedthrough")
    if np.any(np.abs(D22) > 1e-12):
        raise SynthesisError("D22 != 0: G0 must be strictly proper")
    ev = np.linalg.eigvals(A)
    scale = max(1.0, np.max(np.abs(ev)) if ev.size else 1.0)
    for lam in ev[ev.real >= -1e-9 * scale]:
        if rank(np.hstack([A - lam * np.eye(n), B2])) < n:
            raise SynthesisError("(A, B2) is not stabilizable: mode at %s" % lam)
        if rank(np.vstack([A - lam * np.eye(n), C2])) < n:
            raise SynthesisError("(C2, A) is not detectable: mode at %s (a weight with a "
                                 "pole on the jw axis, e.g. eps_e = 0?)" % lam)
    nz = np.abs(ev[np.abs(ev) > 0])
    lo = 1e-3 * (np.min(nz) if nz.size else 1.0)
    ws = np.concatenate([[0.0], np.abs(ev.imag),
                         np.geomspace(lo, 1e3 * scale, n_grid)])
    for wk in ws:
        M3 = np.block([[A - 1j * wk * np.eye(n), B2], [C1, D12]])
        if rank(M3) < n + ncon:
            raise SynthesisError("jw-axis condition (A3) fails at w = %.4g rad/s: "
                                 "[A - jwI, B2; C1, D12] loses column rank" % wk)
        M4 = np.block([[A - 1j * wk * np.eye(n), B1], [C2, D21]])
        if rank(M4) < n + nmeas:
            raise SynthesisError("jw-axis condition (A4) fails at w = %.4g rad/s: "
                                 "[A - jwI, B1; C2, D21] loses row rank" % wk)


def _sb10fd(P: ct.StateSpace, gamma: float, nmeas: int, ncon: int):
    import slycot
    n = P.nstates
    m = P.ninputs
    p = P.noutputs
    try:
        Ak, Bk, Ck, Dk, rcond = slycot.sb10fd(n, m, p, ncon, nmeas, gamma,
                                               P.A, P.B, P.C, P.D)
    except Exception:  # SlycotArithmeticError / ValueError: gamma not admissible
        return None
    return ct.ss(Ak, Bk, Ck, Dk), np.asarray(rcond)


def _admissible(P, gamma, nmeas, ncon):
    """Central controller at gamma if it exists AND stabilises P, else None.

    sb10fd alone is not a reliable test: on the measured plant it "succeeds"
    for gamma in [0.82, 0.885] although the optimum is 0.887 - the returned
    controllers destabilise the loop (a closed-loop pole that comes in from
    +infinity as gamma rises to the optimum).  Internal stability of
    ``P.lft(K)`` is therefore part of admissibility.
    """
    res = _sb10fd(P, gamma, nmeas, ncon)
    if res is None:
        return None
    if not is_stable(ct.ss(P.lft(res[0]))):
        return None
    return res


def _bisect_gamma(P, nmeas, ncon, rtol=1e-3, g0=1.0):
    """Smallest admissible gamma (see :func:`_admissible`), relative tol rtol."""
    hi = g0
    for _ in range(60):
        if _admissible(P, hi, nmeas, ncon) is not None:
            break
        hi *= 2.0
    else:
        raise SynthesisError("no admissible gamma found up to %.3g" % hi)
    lo = hi / 1.25
    for _ in range(100):
        if _admissible(P, lo, nmeas, ncon) is None:
            break
        hi, lo = lo, lo / 1.25
    else:
        return hi
    while hi / lo - 1.0 > rtol:
        mid = math.sqrt(hi * lo)
        if _admissible(P, mid, nmeas, ncon) is None:
            lo = mid
        else:
            hi = mid
    return hi


def paper_controller() -> ct.TransferFunction:
    """The paper's reduced 7th-order controller, Eq 37, V/um.

    Stable, minimum phase, no integrator (DC gain 25.5), notches at 103.1 Hz
    (zeta 0.045) and 647.3 Hz (zeta 0.025): the paper's beam had its first two modes
    there (docs/design_notes.md, "What Eq 37 says about the beam").
    """
    num = [56.742, 1.1028e6, 1.2854e9, 1.8534e13, 2.125e15, 7.5876e18, 2.371e20]
    den = [1.0, 6398.2, 3.3974e7, 1.168e11, 1.692e14, 2.601e17, 7.609e17, 9.297e18]
    return ct.tf(num, den)


@dataclass(frozen=True)
class HinfDesign(DesignResult):
    """Result of :func:`hinf_design` (the common fields: :class:`DesignResult`).

    ``K`` is the reduced continuous controller, ``K_full`` the full-order one;
    Eq 38/39 norms use the reduced ``K`` (``*_full``: the full one).
    """
    K_full: ct.StateSpace = field(repr=False)
    gamma: float
    gamma_recomputed: float
    gamma_opt: float
    gamma_grid: float
    order_full: int
    order_reduced: int
    robust_stability_norm: float
    robust_performance_norm: float
    robust_stability_norm_full: float
    robust_performance_norm_full: float
    discretisation: str
    weights: dict = field(repr=False)
    weight_params: dict = field(repr=False)
    P: ct.StateSpace = field(repr=False)

    def to_dict(self) -> dict:
        """JSON-friendly summary (floats/ints/bools/str only)."""
        return {
            "gamma": float(self.gamma),
            "gamma_recomputed": float(self.gamma_recomputed),
            "order_full": int(self.order_full),
            "order_reduced": int(self.order_reduced),
            "robust_stability_norm": float(self.robust_stability_norm),
            "robust_performance_norm": float(self.robust_performance_norm),
            **super().to_dict(),
            "gamma_opt": float(self.gamma_opt),
            "gamma_grid": float(self.gamma_grid),
            "controller_dc_gain_V_per_um": float(np.real(np.squeeze(ct.ss(self.K)(0j)))),
            "discretisation": self.discretisation,
            **{k: float(v) for k, v in self.weight_params.items()},
        }


def hinf_design(G0: LTI, weights: Optional[dict] = None, order: int = HINF_ORDER,
                gamma_margin: float = 1.03, fs: float = LOOP_RATE_HZ,
                wn: float = 2 * math.pi * HINF_WN_HZ, zeta: float = 0.8,
                eps_e: float = EPS_E, eps_u: float = EPS_U,
                delta_bound: float = 0.1,
                norm_rtol: float = 0.01) -> HinfDesign:
    """H-infinity tracking controller of section 6 (Eqs 33-39), reduced and sampled.

    Steps: weights (defaults below) -> generalized plant (Eq 36) -> rank and
    jw-axis checks -> optimal level gamma_opt by bisection of
    ``slycot.sb10fd`` -> central controller at ``gamma = gamma_margin *
    gamma_opt`` (well conditioned, unlike hinfsyn's near-optimal one) ->
    independent recomputation of ||T_zw||_inf (``control.linfnorm`` and a
    dense grid); raise if the recomputed norm exceeds gamma by more than
    ``norm_rtol``, falls below gamma_opt by more than ``norm_rtol``, or the
    two recomputations disagree by more than ``norm_rtol`` -> balanced
    truncation to ``order`` -> stability checks -> Tustin discretisation.

    Discretisation: Tustin (bilinear) in state space, prewarped at the loop
    crossover (~38 Hz by default). It maps the stable controller to a stable one
    of the same order and matches K exactly at the crossover, so the phase margin
    is kept. Elsewhere Tustin compresses frequencies: a continuous feature at f
    appears at (fs/pi) atan(pi f/fs), 0.81 % low at 1 kHz for 20 kHz sampling, so
    K's mode-2 notch moves from 940.8 to 934.0 Hz (6.8 Hz, a third of the notch's
    half-power width 2 zeta f = 19 Hz). Prewarping at mode 2 instead was measured
    *worse* on the truth plant (|S| peak 1.19 vs 1.10, input-disturbance peak 510
    vs 443 um/V) and shifts the crossover, so the crossover stays the match point
    (docs/design_notes.md, "Tustin"). ZOH would add roughly half a sample of delay
    to the controller. The plant is sampled with ZOH (exact for the DAC hold) when
    checking the discrete loop.

    Default performance specification: closed-loop wn = 2 pi 40 Hz, zeta =
    0.8, which for a second-order loop gives a 2 % settling time of about
    4/(zeta wn) = 20 ms, well inside the paper's 0.05 s; W_e follows the
    paper's rule (w_b = wn/sqrt 2, M_s from zeta) with eps_e = 1e-3.
    ``delta_bound`` = 0.1: a 10 % relative cancellation error (the paper's
    W_a of Eq 32 is ~1.6 um/V at DC on a ~14-16 um/V plant, i.e. ~11 %).

    Parameters
    ----------
    G0 : LTI
        Nominal SISO plant, um/V, strictly proper, continuous.
    weights : dict, optional
        ``{"We", "Wu", "Wn", "Wa"}``; missing entries use the defaults.
    order : int
        Reduced controller order (paper: 7).
    gamma_margin : float
        Suboptimality factor (>= 1) applied to the optimal gamma.
    fs : float
        Controller sampling rate, Hz (paper: 20 kHz, dSPACE).
    wn, zeta : float
        Desired closed-loop natural frequency (rad/s) and damping for W_e.
    eps_e, eps_u : float
        Weight parameters of Eqs 33, 34 (both must be > 0).
    delta_bound : float
        Relative cancellation-error bound for
        :func:`piezobench.testbench.weights.weight_a_from_error`.
    norm_rtol : float
        Tolerance of the norm consistency checks.

    Returns
    -------
    HinfDesign

    Raises
    ------
    SynthesisError
        Ill-posed weights or synthesis conditions, no admissible gamma, inconsistent
        recomputed norms, or a reduced/sampled controller that does not stabilise the loop.
    """
    G = as_siso_ss(G0)
    if G.isdtime(strict=True):
        raise SynthesisError("G0 must be continuous-time: give the continuous design model (um/V)")
    if gamma_margin < 1.0:
        raise SynthesisError("gamma_margin must be >= 1 (1.03 gives a well-conditioned "
                             "controller), got %r" % (gamma_margin,))
    dflt, params = default_weights(G, wn=wn, zeta=zeta, eps_e=eps_e,
                                   delta_bound=delta_bound, eps_u=eps_u)
    W = dict(dflt)
    if weights:
        unknown = set(weights) - set(W)
        if unknown:
            raise SynthesisError("unknown weight names %s (use We, Wu, Wn, Wa)" % sorted(unknown))
        W.update(weights)
        for k in weights:  # parameters of overridden weights no longer apply
            for pk in {"We": ("wb_rad_s", "ms", "eps_e"), "Wu": ("eps_u", "mu_V", "wbc_rad_s"),
                       "Wn": ("wnc_rad_s",), "Wa": ("delta_bound",)}[k]:
                params.pop(pk, None)
    P = generalized_plant(G, W["We"], W["Wu"], W["Wn"], W["Wa"])
    check_synthesis_conditions(P, NMEAS, NCON)

    # optimal level: bisection with sb10fd, seeded by hinfsyn's estimate
    try:
        _, _, g_seed, _ = ct.hinfsyn(P, NMEAS, NCON)
        g_seed = float(g_seed) if np.isfinite(g_seed) and g_seed > 0 else 1.0
    except Exception:
        g_seed = 1.0
    gamma_opt = _bisect_gamma(P, NMEAS, NCON, rtol=1e-3, g0=g_seed)
    gamma = gamma_margin * gamma_opt
    res = _admissible(P, gamma, NMEAS, NCON)
    if res is None:
        raise SynthesisError("sb10fd gave no stabilising controller at gamma = %.4g" % gamma)
    K_full, _rcond = res
    cl = ct.ss(P.lft(K_full))
    if not is_stable(cl):
        raise SynthesisError("full-order controller does not stabilise the generalized plant")
    g_rec = float(ct.linfnorm(cl)[0])
    g_grid = hinf_norm_grid(cl)[0]
    if abs(g_grid - g_rec) > norm_rtol * g_rec:
        raise SynthesisError("||T_zw||: linfnorm %.5g and dense grid %.5g disagree"
                             % (g_rec, g_grid))
    if g_rec > gamma * (1 + norm_rtol) or g_rec < gamma_opt * (1 - norm_rtol):
        raise SynthesisError("recomputed ||T_zw||_inf = %.5g inconsistent with gamma = %.5g "
                             "(optimal %.5g)" % (g_rec, gamma, gamma_opt))

    # reduction
    order_full = K_full.nstates
    if order is not None and order > order_full:
        raise SynthesisError(f"order {order} is above the full controller's order {order_full}: ask for at most "
                             f"{order_full} (the paper reduces to 7)", key="order")
    if order is None or order == order_full:
        K = K_full
    else:
        with warnings.catch_warnings():  # slycot warns when the order exceeds the minimal realisation's
            warnings.simplefilter("ignore")
            K = ct.ss(ct.balred(K_full, order))
        if K.nstates != order:
            raise SynthesisError(f"order {order} is above the order {K.nstates} of a minimal realisation of the "
                                 f"full controller (order {order_full}): ask for at most {K.nstates} or for "
                                 f"{order_full} (no reduction)", key="order")
    Lc = ct.ss(G * K)
    stable_c = is_stable(ct.feedback(Lc, 1))
    if not stable_c:
        raise SynthesisError("reduced controller (order %d) does not stabilise the "
                             "nominal continuous loop" % K.nstates)
    mc = margins_dense(Lc)
    wc = 2 * math.pi * mc.crossover_hz
    if not np.isfinite(wc) or wc >= math.pi * fs:
        raise SynthesisError("the loop has no gain crossover below Nyquist (%.4g Hz): ask for "
                             "a slower closed loop (smaller wn) or sample faster" % (fs / 2))
    # K is a state space: python-control's Tustin stays in state space (exact to ~1e-11, as
    # testbench.discretise.bilinear_ss); only a transfer-function input would go through
    # polynomials in z (docs/design_notes.md, "Tustin")
    K_d = ct.ss(ct.sample_system(K, 1.0 / fs, method="tustin", prewarp_frequency=wc))
    Gd = ct.sample_system(G, 1.0 / fs, "zoh")
    Ld = ct.ss(Gd * K_d)
    stable_d = is_stable(ct.feedback(Ld, 1))
    if not stable_d:
        raise SynthesisError("discretised controller does not stabilise the sampled loop")
    md = margins_dense(Ld, fs=fs)

    def eq38_39(Kx):
        S = ct.feedback(ct.ss([], [], [], [[1.0]]), G * Kx)
        KS = ct.ss(Kx * S)
        rs = float(ct.linfnorm(ct.ss(as_siso_ss(W["Wa"]) * KS))[0])
        rp = float(ct.linfnorm(_vstack(as_siso_ss(W["We"]) * S, as_siso_ss(W["Wu"]) * KS))[0])
        return rs, rp

    rs, rp = eq38_39(K)
    rs_f, rp_f = eq38_39(K_full)
    T = ct.feedback(Lc, 1)
    ts = settling_time(T, 0.02, t_end=0.5)
    return HinfDesign(
        K_full=K_full, K=K, K_d=K_d, gamma=float(gamma), gamma_recomputed=g_rec,
        gamma_opt=float(gamma_opt), gamma_grid=float(g_grid),
        order_full=int(order_full), order_reduced=int(K.nstates),
        robust_stability_norm=rs, robust_performance_norm=rp,
        robust_stability_norm_full=rs_f, robust_performance_norm_full=rp_f,
        closed_loop_stable=bool(stable_c and stable_d),
        closed_loop_stable_continuous=bool(stable_c), closed_loop_stable_discrete=bool(stable_d),
        crossover_hz=md.crossover_hz, phase_margin_deg=md.phase_margin_deg,
        gain_margin_db=md.gain_margin_db, margins_continuous=mc, margins_discrete=md,
        settling_time_2pct_s=ts, fs=float(fs),
        discretisation="tustin, prewarp at %.4g Hz" % mc.crossover_hz,
        weights=W, weight_params=params, P=P, G0=G)
