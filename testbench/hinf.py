"""Robust H-infinity tracking controller of Chao et al. (2011), section 6.

Everything here works in micrometres and volts: the nominal plant ``G0`` maps
the effective actuator voltage V (volts) to the tip displacement (um), so a
controller ``K`` maps a tracking error (um) to a voltage (V), units V/um.

Sign convention
---------------
The generalized plant of Eq 36 has the measurement ``y = -p - W_n n - G0 u``
and :func:`control.hinfsyn` (or ``slycot.sb10fd``) returns ``u = K y``.  With
``p`` playing the role of the reference/output disturbance, ``y`` is the
tracking error ``e = r - y_meas``, so the synthesised ``K`` is used directly
as ``u = K e`` in a negative-feedback loop: ``L = G0 K``, ``S = 1/(1 + L)``.

Main entry points
-----------------
* weights: :func:`weight_e` (Eq 33), :func:`performance_weight_params`
  (rule under Eq 33), :func:`weight_u` (Eq 34), :func:`weight_n` (Eq 35),
  :func:`weight_a_paper` (Eq 32), :func:`weight_a_from_error` (Eqs 29a, 31b);
* :func:`generalized_plant` (Eq 36), :func:`check_synthesis_conditions`;
* :func:`hinf_design` -> :class:`HinfDesign`;
* :func:`paper_controller` (Eq 37);
* :func:`margins_dense` (dense-grid margins, shared with ``pidlead``).

Measured pitfalls (python-control 0.10.2 + slycot 0.7.1), see PAPER_NOTES:
``hinfsyn``'s near-optimal controller can be numerically useless (reported
gamma 0.887, true closed-loop norm 1.29, a pole at -1.8e10 rad/s), so the
synthesis here bisects the optimal level with ``slycot.sb10fd`` and then
solves at ``gamma_margin`` (1.03) times the optimum; the closed-loop norm is
always recomputed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Union

import numpy as np
import control as ct
import scipy.optimize as so

from piezobench.errors import SynthesisError

__all__ = [
    "SynthesisError", "NMEAS", "NCON",
    "weight_e", "performance_weight_params", "weight_u", "weight_n",
    "weight_a_paper", "weight_a_from_error", "generalized_plant",
    "check_weights", "check_synthesis_conditions", "hinf_design",
    "HinfDesign", "paper_controller", "margins_dense", "Margins",
    "hinf_norm_grid", "settling_time", "is_stable", "default_weights",
]

#: partition sizes of the generalized plant of Eq 36 (one measurement y,
#: one control input u)
NMEAS = 1
NCON = 1

LTI = Union[ct.StateSpace, ct.TransferFunction]


# ---------------------------------------------------------------------------
# small utilities
# ---------------------------------------------------------------------------

def _as_ss(sys: LTI) -> ct.StateSpace:
    if isinstance(sys, (int, float, np.floating)):
        return ct.ss([], [], [], [[float(sys)]])
    out = ct.ss(sys)
    if out.ninputs != 1 or out.noutputs != 1:
        raise ValueError("expected a SISO system, got %d inputs, %d outputs"
                         % (out.ninputs, out.noutputs))
    return out


def _freqresp(sys: LTI, w: np.ndarray) -> np.ndarray:
    """Complex frequency response (all outputs x inputs x len(w)) at w rad/s."""
    w = np.asarray(w, float)
    resp = ct.frequency_response(sys, w)
    return np.asarray(resp.complex).reshape(sys.noutputs, sys.ninputs, w.size)


def _eval1(sys: LTI, w: float) -> complex:
    """SISO frequency response at one frequency w (rad/s), any time base."""
    x = 1j * w if not sys.isdtime(strict=True) else np.exp(1j * w * sys.dt)
    return complex(np.squeeze(sys(x)))


def is_stable(sys: LTI, tol: float = 0.0) -> bool:
    """True if all poles are strictly stable (Re < -tol, or |z| < 1 - tol)."""
    p = ct.ss(sys).poles()
    if p.size == 0:
        return True
    if ct.ss(sys).isdtime(strict=True):
        return bool(np.all(np.abs(p) < 1.0 - tol))
    return bool(np.all(p.real < -tol))


def _vstack(*systems: LTI) -> ct.StateSpace:
    """Stack SISO systems sharing one input into a column system."""
    ss_list = [_as_ss(s) for s in systems]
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


def _default_grid(systems, n=4000, fs=None) -> np.ndarray:
    """Log grid covering all pole/zero magnitudes by two decades each side."""
    mags = []
    for s in systems:
        s = ct.ss(s)
        if s.isdtime(strict=True):
            continue
        for v in (s.poles(), s.zeros()):
            v = np.abs(v[np.isfinite(v)])
            mags.extend(v[v > 0])
    lo = 1e-2 * min(mags + [1.0])
    hi = 1e2 * max(mags + [1.0])
    if fs is not None:
        hi = math.pi * fs * (1 - 1e-9)
        lo = min(lo, hi * 1e-7)
    return np.geomspace(lo, hi, n)


def hinf_norm_grid(sys: LTI, w: Optional[np.ndarray] = None,
                   n: int = 4000) -> tuple[float, float]:
    """Peak largest singular value of ``sys(jw)`` on a dense grid, refined.

    Independent of SLICOT's ``ab13dd`` (used by :func:`control.linfnorm`):
    evaluate sigma_max on a log grid, then refine the best grid point with a
    bounded scalar search between its neighbours.

    Returns
    -------
    (peak, w_peak) : (float, float)
        Peak gain (absolute) and its frequency, rad/s.
    """
    sys = ct.ss(sys)
    if w is None:
        w = _default_grid([sys], n=n, fs=(1 / sys.dt if sys.isdtime(strict=True) else None))
    H = _freqresp(sys, w)
    sig = np.array([np.linalg.svd(H[:, :, k], compute_uv=False)[0]
                    for k in range(w.size)])
    k = int(np.argmax(sig))

    def neg(lw):
        x = 1j * np.exp(lw) if not sys.isdtime(strict=True) else np.exp(1j * np.exp(lw) * sys.dt)
        M = np.atleast_2d(sys(x))
        return -np.linalg.svd(M, compute_uv=False)[0]

    a = np.log(w[max(k - 1, 0)]); b = np.log(w[min(k + 1, w.size - 1)])
    best, wbest = sig[k], w[k]
    if b > a:
        r = so.minimize_scalar(neg, bounds=(a, b), method="bounded",
                               options={"xatol": 1e-10})
        if -r.fun > best:
            best, wbest = -r.fun, float(np.exp(r.x))
    # DC (and Nyquist) are not on a log grid
    for wx in ([0.0] if not sys.isdtime(strict=True) else [0.0, math.pi / sys.dt]):
        x = 1j * wx if not sys.isdtime(strict=True) else np.exp(1j * wx * sys.dt)
        try:
            v = np.linalg.svd(np.atleast_2d(sys(x)), compute_uv=False)[0]
        except Exception:  # pole exactly at the point
            continue
        if np.isfinite(v) and v > best:
            best, wbest = float(v), wx
    return float(best), float(wbest)


# ---------------------------------------------------------------------------
# dense-grid margins (shared with testbench.pidlead)
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Margins:
    """Loop margins found on a dense frequency grid.

    Attributes
    ----------
    gain_margin_db : float
        Gain margin, dB, at the negative-real-axis crossing closest to the
        critical point in dB (positive: the gain may rise by that much; a
        negative value means the loop is conditionally stable and the gain
        may only fall by that much).  ``inf`` if the loop never crosses the
        negative real axis.
    phase_margin_deg : float
        Smallest phase margin over all gain crossovers, deg
        (``180 - |angle L(jwc)|``).  ``inf`` if |L| never crosses 1.
    crossover_hz : float
        Lowest gain-crossover frequency, Hz (nan if none).
    phase_margin_at_crossover_deg : float
        Phase margin at that lowest crossover, deg.
    phase_crossover_hz : float
        Frequency of the negative-real-axis crossing that sets the gain margin, Hz.
    gain_crossovers_hz, phase_crossovers_hz : tuple of float
        All crossings found, Hz.
    sensitivity_peak : float
        max |1/(1 + L)| on the grid (1/modulus margin).
    """
    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float
    phase_margin_at_crossover_deg: float
    phase_crossover_hz: float
    gain_crossovers_hz: tuple = ()
    phase_crossovers_hz: tuple = ()
    sensitivity_peak: float = float("nan")


def margins_dense(L: LTI, fs: Optional[float] = None,
                  w: Optional[np.ndarray] = None, n: int = 20000) -> Margins:
    """Gain and phase margins of a SISO loop on a dense grid, root-refined.

    :func:`control.stability_margins` gave wrong margins on high-order
    discrete loops (PAPER_NOTES), so this evaluates ``L`` on ``n``
    log-spaced frequencies, brackets every sign change of ``|L| - 1`` (gain
    crossovers) and of ``Im L`` with ``Re L < 0`` (phase crossovers) and
    refines each with Brent's method, so the result is accurate far beyond
    the grid spacing as long as no two crossings share one grid interval.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Loop transfer function (negative feedback), continuous or discrete.
    fs : float, optional
        Sampling rate, Hz, for a discrete ``L`` (default ``1/L.dt``); the grid
        then ends at the Nyquist frequency, which is checked exactly.
    w : array, optional
        Grid, rad/s (default: two decades around all pole magnitudes, or up
        to Nyquist).
    n : int
        Number of grid points for the default grid.

    Returns
    -------
    Margins
    """
    L = ct.ss(L)
    discrete = L.isdtime(strict=True)
    if discrete:
        fs = 1.0 / L.dt if fs is None else fs
        if not np.isclose(fs * L.dt, 1.0):
            raise ValueError("fs=%g does not match L.dt=%g" % (fs, L.dt))
    if w is None:
        w = _default_grid([L], n=n, fs=fs if discrete else None)
        # an integrating loop has |L| -> inf at DC: make sure the grid starts
        # below the lowest crossover
        p = L.poles()
        integ = np.any(np.abs(p - (1.0 if discrete else 0.0)) < 1e-9)
        lo = w[0]
        for _ in range(12):
            if not integ or abs(_eval1(L, lo)) > 2.0:
                break
            lo /= 10.0
        if lo < w[0]:
            w = np.concatenate([np.geomspace(lo, w[0], 200, endpoint=False), w])
    w = np.asarray(w, float)
    H = _freqresp(L, w)[0, 0]
    mag = np.abs(H)

    def f_gain(x):
        return abs(_eval1(L, x)) - 1.0

    def f_im(x):
        return _eval1(L, x).imag

    wc = []
    g = mag - 1.0
    for k in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0]:
        wc.append(so.brentq(f_gain, w[k], w[k + 1], xtol=1e-12 * w[k], maxiter=200))
    wp = []
    im = H.imag
    for k in np.nonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0)
                        & (H.real[:-1] < 0) & (H.real[1:] < 0))[0]:
        wp.append(so.brentq(f_im, w[k], w[k + 1], xtol=1e-12 * w[k], maxiter=200))
    if discrete:  # L(e^{j pi}) is real: a crossing sits exactly at Nyquist
        wny = math.pi * fs
        val = _eval1(L, wny)
        if val.real < 0 and abs(val.imag) <= 1e-9 * abs(val) + 1e-300:
            wp.append(wny)

    pms = [180.0 - abs(math.degrees(np.angle(_eval1(L, x)))) for x in wc]
    if wc:
        i = int(np.argmin(pms))
        pm = pms[i]
        wc_lo = min(wc)
        pm_lo = pms[int(np.argmin(wc))]
    else:
        pm, wc_lo, pm_lo = math.inf, math.nan, math.inf
    gms = [-20 * math.log10(abs(_eval1(L, x))) for x in wp]
    if gms:
        j = int(np.argmin(np.abs(gms)))
        gm, wgm = gms[j], wp[j]
    else:
        gm, wgm = math.inf, math.nan
    speak = float(np.max(1.0 / np.abs(1.0 + H)))
    return Margins(gain_margin_db=float(gm), phase_margin_deg=float(pm),
                   crossover_hz=float(wc_lo / (2 * math.pi)),
                   phase_margin_at_crossover_deg=float(pm_lo),
                   phase_crossover_hz=float(wgm / (2 * math.pi)),
                   gain_crossovers_hz=tuple(float(x / (2 * math.pi)) for x in sorted(wc)),
                   phase_crossovers_hz=tuple(float(x / (2 * math.pi)) for x in sorted(wp)),
                   sensitivity_peak=speak)


def settling_time(T: LTI, tol: float = 0.02, t_end: float = 0.5,
                  n: int = 50001) -> float:
    """2 % (``tol``) settling time of the step response of ``T``, s.

    The last instant at which ``|y(t) - y(inf)| > tol |y(inf)|`` with
    ``y(inf)`` the DC gain (continuous) or ``T(1)`` (discrete).  ``t_end``
    must be long enough for the response to settle (nan if it is not).
    """
    T = ct.ss(T)
    if T.isdtime(strict=True):
        t = np.arange(0.0, t_end, T.dt)
    else:
        t = np.linspace(0.0, t_end, n)
    resp = ct.step_response(T, t)
    y = np.squeeze(resp.outputs)
    yf = float(np.real(ct.dcgain(T)))
    out = np.nonzero(np.abs(y - yf) > tol * abs(yf))[0]
    if out.size == 0:
        return 0.0
    if out[-1] >= t.size - 1:
        return math.nan
    return float(t[out[-1] + 1])


# ---------------------------------------------------------------------------
# weights (Eqs 32-35)
# ---------------------------------------------------------------------------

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
        raise ValueError("wn and zeta must be positive")
    Om = math.sqrt(0.5 + 0.5 * math.sqrt(1 + 8 * zeta ** 2))
    ms = Om * math.sqrt(Om ** 2 + 4 * zeta ** 2) / math.sqrt(
        (1 - Om ** 2) ** 2 + 4 * zeta ** 2 * Om ** 2)
    return {"wb": wn / math.sqrt(2.0), "Omega": Om, "w_max": Om * wn, "ms": ms}


def weight_e(ms: float, wb: float, eps_e: float = 1e-3) -> ct.TransferFunction:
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
        raise ValueError("ms and wb must be positive")
    return ct.tf([1.0 / ms, wb], [1.0, wb * eps_e])


def weight_u(mu: float = 60.0, wbc: float = 1000.0,
             eps_u: float = 0.05) -> ct.TransferFunction:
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
        raise ValueError("wnc must be positive")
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
    G = _as_ss(G0)
    p = G.poles()
    z = G.zeros()
    z = z[np.isfinite(z)]
    z = np.where(z.real > 0, -z.conj(), z)  # reflection keeps |.| on jw
    z = np.where(np.abs(z.real) < 1e-12 * np.maximum(np.abs(z), 1), z - 1e-6 * np.abs(z), z)
    return z, p


def _real_factors(roots):
    """Real polynomials (degree 1 or 2, monic) whose roots are ``roots``."""
    roots = list(np.asarray(roots, complex))
    out = []
    used = [False] * len(roots)
    for i, r in enumerate(roots):
        if used[i]:
            continue
        used[i] = True
        if abs(r.imag) <= 1e-9 * max(abs(r), 1.0):
            out.append(np.array([1.0, -r.real]))
            continue
        # find conjugate partner
        j = min((k for k in range(len(roots)) if not used[k]),
                key=lambda k: abs(roots[k] - r.conjugate()), default=None)
        if j is None:
            raise ValueError("complex root without conjugate")
        used[j] = True
        out.append(np.array([1.0, -2 * r.real, abs(r) ** 2]))
    return out


def _zpk_ss(z, p) -> ct.StateSpace:
    """Cascade of real sections with zeros z, poles p, unit DC-normalised sections.

    Each section is normalised to unit gain at DC (or at |root| for roots at
    the origin), which keeps the cascade well scaled for modal frequencies in
    the kHz range.
    """
    zf = sorted(_real_factors(z), key=len, reverse=True)
    pf = sorted(_real_factors(p), key=len, reverse=True)
    sys = ct.ss([], [], [], [[1.0]])
    for i, den in enumerate(pf):
        num = zf[i] if i < len(zf) else np.array([1.0])
        # degree of num must not exceed degree of den
        if len(num) > len(den):
            raise ValueError("improper section")
        gn = num[-1] if abs(num[-1]) > 0 else 1.0
        gd = den[-1] if abs(den[-1]) > 0 else 1.0
        sec = ct.tf(num / gn, den / gd)
        sys = sys * ct.ss(sec)
    if len(zf) > len(pf):
        raise ValueError("more zero sections than pole sections")
    return ct.ss(sys)


def weight_a_from_error(G0: LTI, delta_bound: Union[float, Callable] = 0.1,
                        w: Optional[np.ndarray] = None, zeta_min: Optional[float] = None,
                        correction_order: int = 1, margin: float = 1.02,
                        hf_floor: float = 0.0) -> ct.StateSpace:
    """Additive-uncertainty weight W_a from the cancellation-error bound.

    The paper's procedure (Eqs 29a, 31b): the hysteresis-cancellation error
    acts as ``Delta B = B (0.5 h_p delta_hat)``, hence
    ``Delta G = G0 * 0.5 h_p delta_hat`` and the envelope to cover is
    ``E(w) = |G0(jw)| delta_bound(w)`` with ``delta_bound`` the bound on the
    relative error ``|0.5 h_p delta_hat|``.  W_a is shaped from G0's own
    modes: ``W_a = k C(s) B(s)`` where ``B`` is the minimum-phase version of
    G0 (right-half-plane zeros reflected, so |B| = |G0| on the jw axis),
    optionally with its pole damping raised to ``zeta_min``, and ``C`` is a
    stable minimum-phase lead/lag of ``correction_order`` fitted by least
    squares on log magnitude to ``delta_bound(w)`` (C = 1 for a constant
    bound).  Finally ``k`` is set so that ``|W_a| >= margin * E`` on the
    whole grid, and the bound is re-verified (raises ``ValueError`` if not).

    Parameters
    ----------
    G0 : LTI
        Nominal SISO plant, um/V.
    delta_bound : float or callable
        Relative bound (dimensionless), constant or ``delta_bound(w)`` with w
        in rad/s (vectorised over a numpy array).
    w : array, optional
        Verification/fit grid, rad/s (default: 4000 log points, two decades
        around G0's poles).
    zeta_min : float, optional
        Raise lightly damped weight poles to this damping (smoother weight,
        more conservative between resonances).  Default: keep G0's damping,
        which makes the bound tight for a constant ``delta_bound``.
    correction_order : int
        Order of the fitted frequency correction C(s) (0: constant).
    margin : float
        Multiplicative safety factor over the envelope (>= 1).
    hf_floor : float
        Optional constant added in magnitude, um/V, i.e. W_a += hf_floor as
        a biproper term (covers unmodelled high-frequency dynamics).  0 by
        default.

    Returns
    -------
    control.StateSpace
        Stable, minimum-phase W_a, um/V.
    """
    G = _as_ss(G0)
    if G.isdtime(strict=True):
        raise ValueError("G0 must be continuous-time")
    if not is_stable(G):
        raise ValueError("G0 must be stable to shape W_a from its modes")
    if w is None:
        w = _default_grid([G], n=4000)
    w = np.asarray(w, float)
    if callable(delta_bound):
        dlt = np.broadcast_to(np.asarray(delta_bound(w), float), w.shape)
    else:
        dlt = np.full(w.shape, float(delta_bound))
    if np.any(dlt < 0) or not np.all(np.isfinite(dlt)):
        raise ValueError("delta_bound must be finite and >= 0")
    env = np.abs(_freqresp(G, w)[0, 0]) * dlt

    z, p = _minimum_phase_zpk(G)
    if zeta_min is not None:
        wn_p = np.abs(p)
        zet = -p.real / np.maximum(wn_p, 1e-300)
        low = (zet < zeta_min) & (np.abs(p.imag) > 0)
        newz = np.where(low, zeta_min, zet)
        p = np.where(low, -newz * wn_p + 1j * np.sign(p.imag) * wn_p * np.sqrt(1 - newz ** 2), p)
    base = _zpk_ss(z, p)

    # frequency correction C(s) fitted to the relative bound
    corr = ct.ss([], [], [], [[1.0]])
    if callable(delta_bound) and correction_order > 0 and np.ptp(np.log(dlt + 1e-300)) > 1e-6:
        lw = np.log(w)
        target = np.log(np.maximum(dlt, 1e-300))

        def model(theta):
            c = theta[0]
            out = np.full(w.shape, c)
            for i in range(correction_order):
                lz, lp = theta[1 + 2 * i], theta[2 + 2 * i]
                out = out + 0.5 * np.log1p((w / np.exp(lz)) ** 2) \
                    - 0.5 * np.log1p((w / np.exp(lp)) ** 2)
            return out

        th0 = [float(np.median(target))]
        for i in range(correction_order):
            th0 += [float(np.median(lw)), float(np.median(lw)) + 0.1]
        sol = so.least_squares(lambda th: model(th) - target, th0,
                               bounds=([-np.inf] + [lw[0] - 5, lw[0] - 5] * correction_order,
                                       [np.inf] + [lw[-1] + 5, lw[-1] + 5] * correction_order))
        num, den = [1.0], [1.0]
        for i in range(correction_order):
            zc, pc = np.exp(sol.x[1 + 2 * i]), np.exp(sol.x[2 + 2 * i])
            num = np.polymul(num, [1.0 / zc, 1.0])
            den = np.polymul(den, [1.0 / pc, 1.0])
        corr = ct.ss(ct.tf(np.exp(sol.x[0]) * num, den))
    shape = base * corr
    smag = np.abs(_freqresp(shape, w)[0, 0])
    k = float(np.max(margin * env / np.maximum(smag, 1e-300)))
    if not np.isfinite(k) or k <= 0:
        raise ValueError("could not scale W_a (envelope identically zero?)")
    Wa = ct.ss(k * shape)
    if hf_floor > 0:
        Wa = ct.ss(ct.parallel(Wa, ct.ss([], [], [], [[hf_floor]])))
    wam = np.abs(_freqresp(Wa, w)[0, 0])
    if np.any(wam < env * (1 - 1e-9)):
        raise ValueError("W_a fails to upper-bound |G0| delta on %d grid points"
                         % int(np.sum(wam < env)))
    if not is_stable(Wa):
        raise ValueError("fitted W_a is not stable")
    return Wa


# ---------------------------------------------------------------------------
# generalized plant (Eq 36) and well-posedness
# ---------------------------------------------------------------------------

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
        S = _as_ss(Wx)
        if S.isdtime(strict=True):
            raise SynthesisError("%s must be continuous-time" % name)
        if not is_stable(S):
            raise SynthesisError("%s must be strictly stable (a pole on or right of the "
                                 "jw axis is undetectable from y)" % name)
    if abs(float(np.squeeze(_as_ss(Wu).D))) < 1e-12:
        raise SynthesisError("D12 is rank-deficient: W_u must be biproper (eps_u > 0)")
    prod = abs(_dc(We) * _dc(Wn))
    if prod >= 1.0:
        raise SynthesisError("W_e(0) W_n(0) = %.3g >= 1: the noise weight must be a "
                             "high-pass (W_e S and W_e T W_n cannot both be < 1 at DC)"
                             % prod)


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
    G = ct.ss(_as_ss(G0), inputs="u", outputs="yg", name="G0")
    sWe = ct.ss(_as_ss(We), inputs="ep", outputs="e", name="We")
    sWu = ct.ss(_as_ss(Wu), inputs="u", outputs="u_hat", name="Wu")
    sWn = ct.ss(_as_ss(Wn), inputs="n", outputs="nw", name="Wn")
    sWa = ct.ss(_as_ss(Wa), inputs="u", outputs="z", name="Wa")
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


# ---------------------------------------------------------------------------
# synthesis
# ---------------------------------------------------------------------------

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

    Stable, minimum phase, DC gain 25.5, notches at ~103 and ~647 Hz (the
    paper's beam modes, see PAPER_NOTES).
    """
    num = [56.742, 1.1028e6, 1.2854e9, 1.8534e13, 2.125e15, 7.5876e18, 2.371e20]
    den = [1.0, 6398.2, 3.3974e7, 1.168e11, 1.692e14, 2.601e17, 7.609e17, 9.297e18]
    return ct.tf(num, den)


@dataclass(frozen=True)
class HinfDesign:
    """Result of :func:`hinf_design`.

    Controllers act on the tracking error: ``u = K e``, ``e = r - y`` (um -> V).
    Loop quantities (``crossover_hz``, ``phase_margin_deg``,
    ``gain_margin_db``) are those of the implemented discrete loop
    ``G0_zoh(z) K_d(z)`` on a dense grid; ``margins_continuous`` holds the
    continuous-time loop ``G0 K``.  Eq 38/39 norms use the reduced
    continuous ``K``.
    """
    K_full: ct.StateSpace
    K: ct.StateSpace
    K_d: ct.StateSpace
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
    closed_loop_stable: bool
    closed_loop_stable_continuous: bool
    closed_loop_stable_discrete: bool
    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float
    margins_continuous: Margins
    margins_discrete: Margins
    settling_time_2pct_s: float
    fs: float
    discretisation: str
    weights: dict = field(repr=False)
    weight_params: dict = field(repr=False)
    P: ct.StateSpace = field(repr=False)
    G0: ct.StateSpace = field(repr=False)

    def loop(self, discrete: bool = False) -> ct.StateSpace:
        """Loop transfer G0 K (continuous) or G0_zoh K_d (discrete)."""
        if discrete:
            return ct.ss(ct.sample_system(self.G0, 1.0 / self.fs, "zoh") * self.K_d)
        return ct.ss(self.G0 * self.K)

    def to_dict(self) -> dict:
        """JSON-friendly summary (floats/ints/bools/str only)."""
        return {
            "gamma": float(self.gamma),
            "gamma_recomputed": float(self.gamma_recomputed),
            "order_full": int(self.order_full),
            "order_reduced": int(self.order_reduced),
            "robust_stability_norm": float(self.robust_stability_norm),
            "robust_performance_norm": float(self.robust_performance_norm),
            "closed_loop_stable": bool(self.closed_loop_stable),
            "crossover_hz": float(self.crossover_hz),
            "phase_margin_deg": float(self.phase_margin_deg),
            "gain_margin_db": float(self.gain_margin_db),
            "gamma_opt": float(self.gamma_opt),
            "gamma_grid": float(self.gamma_grid),
            "closed_loop_stable_continuous": bool(self.closed_loop_stable_continuous),
            "closed_loop_stable_discrete": bool(self.closed_loop_stable_discrete),
            "crossover_hz_continuous": float(self.margins_continuous.crossover_hz),
            "phase_margin_deg_continuous": float(self.margins_continuous.phase_margin_deg),
            "gain_margin_db_continuous": float(self.margins_continuous.gain_margin_db),
            "settling_time_2pct_s": float(self.settling_time_2pct_s),
            "controller_dc_gain_V_per_um": float(_dc(self.K)),
            "fs_hz": float(self.fs),
            "discretisation": self.discretisation,
            **{k: float(v) for k, v in self.weight_params.items()},
        }


def default_weights(G0: LTI, wn: float = 2 * math.pi * 40.0, zeta: float = 0.8,
                    eps_e: float = 1e-3, delta_bound: Union[float, Callable] = 0.1,
                    mu: float = 60.0, wbc: float = 1000.0, eps_u: float = 0.05,
                    wnc: float = 2 * math.pi * 60.0):
    """Weights of Eqs 33-35 plus W_a from the error bound; returns (dict, params)."""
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
    if not callable(delta_bound):
        params["delta_bound"] = float(delta_bound)
    return weights, params


def hinf_design(G0: LTI, weights: Optional[dict] = None, order: int = 7,
                gamma_margin: float = 1.03, fs: float = 20000.0,
                wn: float = 2 * math.pi * 40.0, zeta: float = 0.8,
                eps_e: float = 1e-3, eps_u: float = 0.05,
                delta_bound: Union[float, Callable] = 0.1,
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

    Discretisation: Tustin (bilinear) with prewarping at the loop crossover.
    It maps the stable controller to a stable one of the same order, matches
    K's frequency response exactly at the crossover (so the phase margin is
    preserved) and distorts the notch frequencies only by ~(wT/2)^2/3
    (< 0.1 % at 1 kHz for 20 kHz sampling).  ZOH would add roughly half a
    sample of delay to the controller.  The plant is sampled with ZOH (exact
    for the DAC hold) when checking the discrete loop.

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
    delta_bound : float or callable
        Relative cancellation-error bound for :func:`weight_a_from_error`.
    norm_rtol : float
        Tolerance of the norm consistency checks.

    Returns
    -------
    HinfDesign
    """
    G = _as_ss(G0)
    if G.isdtime(strict=True):
        raise ValueError("G0 must be continuous-time")
    if gamma_margin < 1.0:
        raise ValueError("gamma_margin must be >= 1")
    dflt, params = default_weights(G, wn=wn, zeta=zeta, eps_e=eps_e,
                                   delta_bound=delta_bound, eps_u=eps_u)
    W = dict(dflt)
    if weights:
        unknown = set(weights) - set(W)
        if unknown:
            raise ValueError("unknown weight names %s (use We, Wu, Wn, Wa)" % sorted(unknown))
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
    if order is None or order >= order_full:
        K = K_full
    else:
        K = ct.ss(ct.balred(K_full, order))
    Lc = ct.ss(G * K)
    stable_c = is_stable(ct.feedback(Lc, 1))
    if not stable_c:
        raise SynthesisError("reduced controller (order %d) does not stabilise the "
                             "nominal continuous loop" % K.nstates)
    mc = margins_dense(Lc)
    wc = 2 * math.pi * mc.crossover_hz
    if not np.isfinite(wc) or wc >= math.pi * fs:
        raise SynthesisError("no usable crossover below Nyquist")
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
        rs = float(ct.linfnorm(ct.ss(_as_ss(W["Wa"]) * KS))[0])
        rp = float(ct.linfnorm(_vstack(_as_ss(W["We"]) * S, _as_ss(W["Wu"]) * KS))[0])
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
