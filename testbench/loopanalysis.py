"""Loop analysis shared by the designs: margins, norms, stability, closed-loop numbers.

Public helpers used by :mod:`piezobench.testbench.hinf` and :mod:`piezobench.testbench.pidlead`
and by the design report (``DesignSet.report``):

* frequency responses: :func:`as_siso_ss`, :func:`freqresp`, :func:`evalfr` (MATLAB names),
  :func:`log_grid`;
* :func:`is_stable`, :func:`max_pole_magnitude`, :func:`settling_time` (step of a closed loop);
* :func:`hinf_norm_grid` (dense-grid H-infinity norm, independent of SLICOT's ab13dd);
* :class:`Margins`, :func:`margins_dense` (every crossover, root-refined);
* :func:`gain_margins_by_poles` (scale the gain until a closed-loop pole reaches the stability
  boundary) and :func:`loop_margins` (a continuous plant ZOH-sampled, a discrete controller, a
  computation delay of d samples: the numbers of the design report);
* :func:`sensitivity_peak_db` and :func:`delay_margin_samples` of one loop (the robustness analysis,
  :mod:`piezobench.testbench.robust`, and the sweep's per-sample criteria use them);
* :class:`DesignResult`, the base of both design results.

Units: plants in um/V, controllers in V/um, loops dimensionless, frequencies in Hz unless a
name says rad/s (``w``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Union

import control as ct
import numpy as np
import scipy.optimize as so

from piezobench import defaults as D
from piezobench.errors import SynthesisError

__all__ = [
    "LTI", "as_siso_ss", "freqresp", "evalfr", "log_grid", "is_stable", "max_pole_magnitude",
    "hinf_norm_grid", "Margins", "margins_dense", "settling_time", "gain_margins_by_poles",
    "loop_margins", "sensitivity_peak_db", "delay_margin_samples", "sampled_loop", "DesignResult",
]

LTI = Union[ct.StateSpace, ct.TransferFunction]


def as_siso_ss(sys: LTI) -> ct.StateSpace:
    """``sys`` (a number, a transfer function or a state space) as a SISO state space.

    Raises
    ------
    SynthesisError
        If ``sys`` is not single-input single-output.
    """
    if isinstance(sys, (int, float, np.floating)):
        return ct.ss([], [], [], [[float(sys)]])
    out = ct.ss(sys)
    if out.ninputs != 1 or out.noutputs != 1:
        raise SynthesisError("expected a SISO system (one input, one output), got %d inputs, "
                             "%d outputs" % (out.ninputs, out.noutputs))
    return out


def freqresp(sys: LTI, w: np.ndarray) -> np.ndarray:
    """Complex frequency response, shape (outputs, inputs, len(w)), at ``w`` rad/s (MATLAB's name)."""
    w = np.asarray(w, float)
    resp = ct.frequency_response(sys, w)
    return np.asarray(resp.complex).reshape(sys.noutputs, sys.ninputs, w.size)


def evalfr(sys: LTI, w: float) -> complex:
    """SISO frequency response at one frequency ``w`` (rad/s): ``sys(jw)`` or ``sys(e^{jwT})``."""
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


def max_pole_magnitude(sys: LTI) -> float:
    """Largest |pole| of a discrete system (0 for a static gain)."""
    p = ct.ss(sys).poles()
    return float(np.max(np.abs(p))) if p.size else 0.0


def log_grid(systems, n: int = 4000, fs: Optional[float] = None) -> np.ndarray:
    """Log grid, rad/s, covering all continuous pole/zero magnitudes by two decades each side.

    With ``fs`` (Hz) the grid ends just below the Nyquist frequency and spans at least 7 decades.
    """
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
        w = log_grid([sys], n=n, fs=(1 / sys.dt if sys.isdtime(strict=True) else None))
    H = freqresp(sys, w)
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
# dense-grid margins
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
    discrete loops (docs/design_notes.md, "Solver pitfalls"), so this evaluates ``L`` on ``n``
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
            raise SynthesisError("fs=%g Hz does not match the loop's sampling period L.dt=%g s" % (fs, L.dt))
    if w is None:
        w = log_grid([L], n=n, fs=fs if discrete else None)
        # an integrating loop has |L| -> inf at DC: make sure the grid starts
        # below the lowest crossover
        p = L.poles()
        integ = np.any(np.abs(p - (1.0 if discrete else 0.0)) < 1e-9)
        lo = w[0]
        for _ in range(12):
            if not integ or abs(evalfr(L, lo)) > 2.0:
                break
            lo /= 10.0
        if lo < w[0]:
            w = np.concatenate([np.geomspace(lo, w[0], 200, endpoint=False), w])
    w = np.asarray(w, float)
    H = freqresp(L, w)[0, 0]
    mag = np.abs(H)

    def f_gain(x):
        return abs(evalfr(L, x)) - 1.0

    def f_im(x):
        return evalfr(L, x).imag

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
        val = evalfr(L, wny)
        if val.real < 0 and abs(val.imag) <= 1e-9 * abs(val) + 1e-300:
            wp.append(wny)

    pms = [180.0 - abs(math.degrees(np.angle(evalfr(L, x)))) for x in wc]
    if wc:
        i = int(np.argmin(pms))
        pm = pms[i]
        wc_lo = min(wc)
        pm_lo = pms[int(np.argmin(wc))]
    else:
        pm, wc_lo, pm_lo = math.inf, math.nan, math.inf
    gms = [-20 * math.log10(abs(evalfr(L, x))) for x in wp]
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
    """2 % (``tol``) settling time of the step response of a closed loop ``T``, s.

    A design-time estimate on a linear model (the scored settling time of a simulated run is
    ``testbench.scoring``'s).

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


def _closed_loop_A(A, B, C, D, k: float) -> np.ndarray:
    """State matrix of ``k L`` in unit negative feedback (SISO, ``1 + k D != 0``)."""
    return A - k * B @ C / (1.0 + k * float(D[0, 0]))


def gain_margins_by_poles(L: LTI, k_max: float = 1e4, step: float = 1.01,
                          rtol: float = 1e-9) -> tuple[float, float]:
    """Gain margins, dB, found from closed-loop poles, not from the frequency response.

    Scales the loop gain ``k`` from 1 up (and down) by factors of ``step`` until a closed-loop
    pole of ``k L / (1 + k L)`` reaches the stability boundary (|z| = 1, or Re s = 0), then
    bisects that interval to ``rtol``. A stability window narrower than ``step`` could be
    stepped over; the default 1 % is far finer than any margin quoted.

    Parameters
    ----------
    L : LTI
        SISO loop transfer function (negative feedback), stable in closed loop at k = 1.
    k_max : float
        Largest factor tried each way (1/k_max down).
    step, rtol : float
        Scan factor and bisection tolerance (relative on k).

    Returns
    -------
    (up_db, down_db) : (float, float)
        ``20 log10 k`` of the first destabilising gain above 1 (``inf`` if none up to k_max) and
        below 1 (negative; ``-inf`` if none down to 1/k_max). ``nan`` for both if the loop is
        unstable at k = 1.
    """
    L = as_siso_ss(L)
    A, B, C, D = (np.asarray(x, float) for x in (L.A, L.B, L.C, L.D))
    discrete = L.isdtime(strict=True)

    def radius(k):  # > 0: unstable
        ev = np.linalg.eigvals(_closed_loop_A(A, B, C, D, k))
        if ev.size == 0:
            return -1.0
        return float(np.max(np.abs(ev)) - 1.0) if discrete else float(np.max(ev.real))

    if radius(1.0) >= 0:
        return math.nan, math.nan
    out = []
    for factor in (step, 1.0 / step):
        k_prev, k = 1.0, factor
        found = math.inf
        while (k <= k_max) if factor > 1 else (k >= 1.0 / k_max):
            if radius(k) >= 0:
                found = so.brentq(radius, min(k_prev, k), max(k_prev, k), rtol=rtol, maxiter=200)
                break
            k_prev, k = k, k * factor
        out.append(20 * math.log10(found) if math.isfinite(found) else (math.inf if factor > 1 else -math.inf))
    return out[0], out[1]


def loop_margins(G: LTI, K_d: LTI, fs_hz: float, delay_samples: int = D.COMPUTATION_DELAY_SAMPLES,
                 n: int = 20000) -> dict:
    """Margins of a discrete controller on a continuous plant, with a computation delay.

    The plant is sampled with ZOH (exact for the DAC hold), the loop is
    ``L(z) = G_zoh(z) K_d(z) z^-d``: the command computed at sample k is applied from sample
    k + d. Margins come from a dense grid (:func:`margins_dense`) and the gain margins are
    cross-checked on the closed-loop poles (:func:`gain_margins_by_poles`).

    Parameters
    ----------
    G : LTI
        Continuous SISO plant, um/V (e.g. the truth's ``modal.state_space(unit="um")``).
    K_d : LTI
        Discrete SISO controller, V/um, sampled at ``fs_hz``.
    fs_hz : float
        Loop rate, Hz.
    delay_samples : int
        Computation delay d >= 0, samples.
    n : int
        Grid points of :func:`margins_dense`.

    Returns
    -------
    dict
        ``closed_loop_stable`` (bool), ``max_pole_magnitude`` (max |z| of the closed loop),
        ``crossover_hz`` (lowest gain crossover), ``gain_crossovers_hz`` (all),
        ``phase_margin_deg`` (smallest over all gain crossovers) at ``phase_margin_min_at_hz``,
        ``gain_margin_db`` (gain increase to instability, from the grid) at
        ``phase_crossover_hz``, ``gain_margin_db_poles`` (the same from the closed-loop poles),
        ``gain_margin_down_db`` / ``gain_margin_down_db_poles`` (gain decrease to instability of
        a conditionally stable loop, negative; -inf if none), ``sensitivity_peak`` (max |S|),
        ``input_disturbance_peak_um_per_V`` (peak of |G/(1 + G K)|, the plant input to the
        output), ``plant_peak_um_per_V`` (peak of |G|, the same open loop) and
        ``delay_samples``. Margins of an unstable loop are not defined: they are nan.
    """
    d = int(delay_samples)
    if d < 0 or d != delay_samples:
        raise SynthesisError(f"delay_samples must be an integer >= 0, got {delay_samples!r}")
    dt = 1.0 / float(fs_hz)
    G = as_siso_ss(G)
    if G.isdtime(strict=True):
        raise SynthesisError("G must be the continuous plant (it is ZOH-sampled here)")
    K_d = as_siso_ss(K_d)
    if not (K_d.isdtime(strict=True) and np.isclose(K_d.dt, dt)):
        raise SynthesisError("K_d must be discrete with dt = 1/fs_hz = %g s" % dt)
    Gd = ct.ss(ct.sample_system(G, dt, "zoh"))
    Dz = ct.ss(ct.tf([1.0], [1.0] + [0.0] * d, dt)) if d else ct.ss([], [], [], [[1.0]], dt)
    L = sampled_loop(Gd, K_d, fs_hz, d)
    cl = ct.feedback(L, 1)
    rho = max_pole_magnitude(cl)
    stable = rho < 1.0
    m = margins_dense(L, fs=fs_hz, n=n)
    up, down, f_up = math.inf, -math.inf, math.nan
    for f in m.phase_crossovers_hz:
        g_db = -20 * math.log10(abs(evalfr(L, 2 * math.pi * f)))
        if g_db > 0 and g_db < up:
            up, f_up = g_db, f
        if g_db < 0 and g_db > down:
            down = g_db
    up_p, down_p = gain_margins_by_poles(L)
    pms = {f: 180.0 - abs(math.degrees(np.angle(evalfr(L, 2 * math.pi * f)))) for f in m.gain_crossovers_hz}
    f_pm = min(pms, key=pms.get) if pms else math.nan
    nan = math.nan
    return {
        "delay_samples": d,
        "closed_loop_stable": bool(stable),
        "max_pole_magnitude": rho,
        "crossover_hz": m.crossover_hz,
        "gain_crossovers_hz": list(m.gain_crossovers_hz),
        "phase_margin_deg": m.phase_margin_deg if stable else nan,
        "phase_margin_min_at_hz": float(f_pm) if stable else nan,
        "gain_margin_db": up if stable else nan,
        "phase_crossover_hz": f_up if stable else nan,
        "gain_margin_db_poles": up_p,
        "gain_margin_down_db": down if stable else nan,
        "gain_margin_down_db_poles": down_p,
        "sensitivity_peak": m.sensitivity_peak,
        "input_disturbance_peak_um_per_V": hinf_norm_grid(ct.feedback(Gd, K_d * Dz))[0] if stable else math.inf,
        "plant_peak_um_per_V": hinf_norm_grid(G)[0],
    }


def sampled_loop(G: LTI, K_d: LTI, fs_hz: float,
                 delay_samples: int = D.COMPUTATION_DELAY_SAMPLES) -> ct.StateSpace:
    """``L(z) = G_zoh(z) K_d(z) z^-d``: a continuous plant ZOH-sampled at ``fs_hz``, a discrete controller and a
    computation delay of ``d`` samples (the loop of :func:`loop_margins`).

    Parameters
    ----------
    G : LTI
        Continuous SISO plant (um/V), or one already sampled at ``fs_hz`` (used as is).
    K_d : LTI
        Discrete SISO controller (V/um) with ``dt = 1/fs_hz``.
    fs_hz : float
        Loop rate, Hz.
    delay_samples : int
        Computation delay d >= 0, samples.
    """
    dt = 1.0 / float(fs_hz)
    G = as_siso_ss(G)
    Gd = G if G.isdtime(strict=True) else ct.ss(ct.sample_system(G, dt, "zoh"))
    d = int(delay_samples)
    Dz = ct.ss(ct.tf([1.0], [1.0] + [0.0] * d, dt)) if d else ct.ss([], [], [], [[1.0]], dt)
    return ct.ss(Gd * as_siso_ss(K_d) * Dz)


def sensitivity_peak_db(L: LTI, n: int = D.ROBUST_GRID_POINTS) -> float:
    """Peak of the sensitivity ``|S| = |1 / (1 + L)|``, dB (``inf`` if the closed loop is unstable).

    Parameters
    ----------
    L : LTI
        SISO loop (negative feedback), continuous or discrete.
    n : int
        Grid points of :func:`hinf_norm_grid` (refined around the grid's peak).
    """
    L = as_siso_ss(L)
    S = ct.feedback(ct.ss([], [], [], [[1.0]], L.dt), L)
    if not is_stable(S):
        return math.inf
    return 20.0 * math.log10(hinf_norm_grid(S, n=n)[0])


def delay_margin_samples(L: LTI, n: int = 20000) -> float:
    """Smallest extra loop delay that destabilises a stable loop, in samples of ``L.dt`` (s if continuous).

    At each gain crossover ``w_c`` with ``angle L(jw_c) = phi`` in (-180, 180] deg, a delay ``tau`` adds the lag
    ``w_c tau``; the loop reaches -1 when the lag is ``180 + phi`` deg, so the delay margin is
    ``min_c (pi + phi_c) / w_c`` over every crossover (:func:`margins_dense` finds them all). A delay of a
    fraction of a sample is taken as the pure phase lag ``e^{-j w tau}``; for whole samples it is exact:
    the loop with ``z^-m`` is stable for every integer ``m`` below the margin.

    Returns
    -------
    float
        The margin (``inf`` if ``|L|`` never crosses 1; 0 if the closed loop is unstable).
    """
    L = as_siso_ss(L)
    if not is_stable(ct.feedback(L, 1)):
        return 0.0
    m = margins_dense(L, n=n)
    if not m.gain_crossovers_hz:
        return math.inf
    out = math.inf
    for f in m.gain_crossovers_hz:
        w = 2 * math.pi * f
        lag = math.pi + float(np.angle(evalfr(L, w)))  # (0, 2 pi]
        out = min(out, lag / w)
    return out / L.dt if L.isdtime(strict=True) else out


@dataclass(frozen=True)
class DesignResult:
    """What every design returns: controller, its sampled form and its loop on the design model.

    Controllers act on the tracking error, ``u = K e`` with ``e = r - y`` (um -> V, so K in
    V/um), in negative feedback: ``L = G0 K``. ``crossover_hz``, ``phase_margin_deg`` and
    ``gain_margin_db`` are those of the implemented discrete loop ``G0_zoh(z) K_d(z)``
    (``margins_discrete``); ``margins_continuous`` is the continuous loop ``G0 K``.

    Attributes
    ----------
    K, K_d : control.StateSpace or control.TransferFunction
        Continuous controller and its discretisation at ``fs``, V/um.
    fs : float
        Loop rate, Hz.
    G0 : control.StateSpace
        Design model, um/V.
    settling_time_2pct_s : float
        2 % settling time of the continuous nominal closed loop, s.
    """
    K: LTI
    K_d: LTI
    fs: float
    G0: ct.StateSpace
    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float
    closed_loop_stable: bool
    closed_loop_stable_continuous: bool
    closed_loop_stable_discrete: bool
    settling_time_2pct_s: float
    margins_continuous: Margins
    margins_discrete: Margins

    def loop(self, discrete: bool = False) -> ct.StateSpace:
        """Loop transfer ``G0 K`` (continuous) or ``G0_zoh K_d`` (discrete)."""
        if discrete:
            return ct.ss(ct.sample_system(self.G0, 1.0 / self.fs, "zoh") * ct.ss(self.K_d))
        return ct.ss(self.G0 * ct.ss(self.K))

    def margins(self, G: Optional[LTI] = None, delay_samples: int = D.COMPUTATION_DELAY_SAMPLES) -> dict:
        """:func:`loop_margins` of ``K_d`` on ``G`` (default: the design model ``G0``)."""
        return loop_margins(self.G0 if G is None else G, self.K_d, self.fs, delay_samples)

    def to_dict(self) -> dict:
        """JSON-friendly numbers common to every design (subclasses add their own)."""
        return {
            "crossover_hz": float(self.crossover_hz),
            "phase_margin_deg": float(self.phase_margin_deg),
            "gain_margin_db": float(self.gain_margin_db),
            "closed_loop_stable": bool(self.closed_loop_stable),
            "closed_loop_stable_continuous": bool(self.closed_loop_stable_continuous),
            "closed_loop_stable_discrete": bool(self.closed_loop_stable_discrete),
            "crossover_hz_continuous": float(self.margins_continuous.crossover_hz),
            "phase_margin_deg_continuous": float(self.margins_continuous.phase_margin_deg),
            "gain_margin_db_continuous": float(self.margins_continuous.gain_margin_db),
            "settling_time_2pct_s": float(self.settling_time_2pct_s),
            "fs_hz": float(self.fs),
        }
