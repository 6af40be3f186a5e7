"""Exact Tustin discretisation of SISO controllers through a well-conditioned realisation.

Why not ``control.sample_system(control.tf(num, den), dt, "tustin")``: scipy discretises a
transfer function through its companion realisation and returns *polynomials in z*. A
controller with poles near 1 Hz sampled at 20 kHz has z-poles within 3e-4 of z = 1, and
polynomial coefficients cannot hold them: for the paper's Eq 37 K(s) that route is 1.1 %
wrong near 0.9 Hz and 0.44 % at DC (docs/design_notes.md, "Tustin"). Here the continuous
controller is realised as a cascade of real first- and second-order sections (built from its
poles and zeros, each section normalised to unit gain), the cascade is balanced by a diagonal
similarity (before and after the map), and the bilinear map is applied to the state-space matrices: nothing goes back
through polynomials. The result's frequency response is the Tustin map of the continuous one,
``K_d(e^{j w T}) = K_c(j (2/T) tan(w T / 2))`` (with prewarping: ``K_c(j w_p tan(w T/2) /
tan(w_p T/2))``), to ~1e-9 relative for Eq 37 (``tests/test_loopanalysis.py``).
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import control as ct
import numpy as np
import scipy.linalg as sla

from piezobench.errors import SynthesisError

__all__ = ["tustin_ss", "tustin_zpk", "bilinear_ss", "balance_ss", "zpk_sections_ss", "real_factors"]


def real_factors(roots) -> list[np.ndarray]:
    """Monic real polynomials of degree 1 or 2 whose roots are ``roots`` (conjugates paired)."""
    roots = list(np.asarray(roots, complex))
    out, used = [], [False] * len(roots)
    for i, r in enumerate(roots):
        if used[i]:
            continue
        used[i] = True
        if abs(r.imag) <= 1e-9 * max(abs(r), 1.0):
            out.append(np.array([1.0, -r.real]))
            continue
        j = min((k for k in range(len(roots)) if not used[k]),
                key=lambda k: abs(roots[k] - r.conjugate()), default=None)
        if j is None:
            raise SynthesisError(f"complex root {r} has no conjugate partner: the polynomial must be real")
        used[j] = True
        out.append(np.array([1.0, -2.0 * r.real, abs(r) ** 2]))
    return out


def _unit(poly: np.ndarray) -> np.ndarray:
    """``poly`` scaled to unit constant term (or, for a root at 0, to unit linear term)."""
    c = poly[-1] if abs(poly[-1]) > 0 else poly[-2]
    return poly / c


def zpk_sections_ss(zeros, poles, gain: float = 1.0) -> ct.StateSpace:
    """Cascade of real first/second-order sections with these zeros and poles, times ``gain``.

    Each section (a pole factor with at most as many zeros) is scaled to unit constant term, so
    the cascade is well scaled for roots from mHz to tens of kHz; the returned system is
    ``gain * prod(num_i / num_i(0)) / prod(den_i / den_i(0))`` (a root at 0 uses its linear
    coefficient instead).

    Parameters
    ----------
    zeros, poles : array_like of complex
        Roots, rad/s (continuous); complex roots in conjugate pairs; ``len(zeros) <= len(poles)``.
    gain : float
        Gain of the normalised cascade.

    Returns
    -------
    control.StateSpace
    """
    zf, pf = _quadratics(real_factors(zeros)), _quadratics(real_factors(poles))
    if sum(len(f) - 1 for f in zf) > sum(len(f) - 1 for f in pf):
        raise SynthesisError("more zeros than poles: the system must be proper")
    # quadratic zero factors into quadratic pole sections first, a lone first-order zero last
    nums = [np.array([1.0])] * len(pf)
    free = list(range(len(pf)))
    for zq in sorted(zf, key=len, reverse=True):
        i = next(i for i in free if len(pf[i]) >= len(zq))
        nums[i] = _unit(zq)
        free.remove(i)
    sys = ct.ss([], [], [], [[float(gain)]])
    for num, den in zip(nums, pf):
        sys = sys * ct.ss(ct.tf(num, _unit(den)))
    return ct.ss(sys)


def _quadratics(factors: list[np.ndarray]) -> list[np.ndarray]:
    """Pairs of first-order factors multiplied into quadratics (at most one first-order left)."""
    quads = [f for f in factors if len(f) == 3]
    lin = sorted((f for f in factors if len(f) == 2), key=lambda f: abs(f[1]))
    for i in range(0, len(lin) - 1, 2):
        quads.append(np.polymul(lin[i], lin[i + 1]))
    return quads + ([lin[-1]] if len(lin) % 2 else [])


def balance_ss(sys: ct.StateSpace) -> ct.StateSpace:
    """Diagonal (power-of-two) state similarity that balances ``[A B; C 0]`` (MATLAB's ``ssbal``).

    Exact in floating point (powers of two); it keeps evaluations of the frequency response,
    and of products with other systems, accurate when states have very different scales.
    """
    A, B, C, D = (np.asarray(x, float) for x in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return sys
    M = np.block([[A, B], [C, np.zeros((C.shape[0], B.shape[1]))]])
    _, (scale, _perm) = sla.matrix_balance(M, permute=False, separate=True)
    t = scale[:n] / scale[n]
    return ct.ss(A * t[None, :] / t[:, None], B / t[:, None], C * t[None, :], D, sys.dt)


def bilinear_ss(sys: ct.StateSpace, dt_s: float, prewarp_hz: Optional[float] = None) -> ct.StateSpace:
    """Tustin map ``s = c (z - 1)/(z + 1)`` of a continuous state-space system, in state space.

    ``c = 2/dt_s``, or ``c = w_p / tan(w_p dt_s / 2)`` with ``w_p = 2 pi prewarp_hz`` (exact
    match at w_p). With ``M = (c I - A)^-1``: ``A_d = M (c I + A)``, ``B_d = sqrt(2c) M B``,
    ``C_d = sqrt(2c) C M``, ``D_d = D + C M B`` (the symmetric split keeps B_d, C_d scaled).

    Parameters
    ----------
    sys : control.StateSpace
        Continuous system.
    dt_s : float
        Sampling period, s.
    prewarp_hz : float, optional
        Frequency, Hz (below Nyquist), where the discrete response equals the continuous one.

    Returns
    -------
    control.StateSpace
        Discrete, ``dt = dt_s``.
    """
    if not dt_s > 0:
        raise SynthesisError(f"dt_s must be > 0, got {dt_s!r}")
    if prewarp_hz is None:
        c = 2.0 / dt_s
    else:
        wp = 2.0 * math.pi * float(prewarp_hz)
        if not 0.0 < wp * dt_s / 2.0 < math.pi / 2.0:
            raise SynthesisError(f"prewarp_hz = {prewarp_hz!r} must lie between 0 and the Nyquist "
                                 f"frequency {0.5 / dt_s:g} Hz")
        c = wp / math.tan(wp * dt_s / 2.0)
    A, B, C, D = (np.asarray(x, float) for x in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return ct.ss([], [], [], D, dt_s)
    lu = sla.lu_factor(c * np.eye(n) - A)
    MA = sla.lu_solve(lu, c * np.eye(n) + A)
    MB = sla.lu_solve(lu, B)
    CM = sla.lu_solve(lu, C.T, trans=1).T
    r = math.sqrt(2.0 * c)
    return ct.ss(MA, r * MB, r * CM, D + C @ MB, dt_s)


def tustin_ss(num: Sequence[float], den: Sequence[float], dt_s: float,
              prewarp_hz: Optional[float] = None) -> ct.StateSpace:
    """Discretise a continuous SISO controller ``num(s)/den(s)`` by Tustin, in state space.

    The polynomials are used once, for their roots and leading coefficients; the controller
    is realised as balanced real sections (:func:`zpk_sections_ss`) and mapped by
    :func:`bilinear_ss`. Compare ``control.sample_system(control.tf(num, den), dt, "tustin")``,
    which returns polynomials in z and loses the low-frequency poles (module docstring).

    Parameters
    ----------
    num, den : sequence of float
        Coefficients in descending powers of s (MATLAB order); ``len(num) <= len(den)`` after
        leading zeros are removed (proper).
    dt_s : float
        Sampling period, s.
    prewarp_hz : float, optional
        Match frequency, Hz (default: none, plain Tustin with c = 2/dt_s).

    Returns
    -------
    control.StateSpace
        Discrete controller, ``dt = dt_s``, of order ``len(den) - 1``.

    Raises
    ------
    SynthesisError
        Improper or empty polynomials, a zero denominator, or a bad ``dt_s``/``prewarp_hz``.
    """
    num = np.trim_zeros(np.atleast_1d(np.asarray(num, float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, float)), "f")
    if den.size == 0:
        raise SynthesisError("the denominator is zero: give at least one non-zero coefficient")
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise SynthesisError("num and den must be finite numbers")
    if num.size == 0:  # K = 0
        return ct.ss([], [], [], [[0.0]], dt_s)
    if num.size > den.size:
        raise SynthesisError(f"the controller is improper (numerator degree {num.size - 1} > "
                             f"denominator degree {den.size - 1}): add poles")
    return tustin_zpk(np.roots(num), np.roots(den), num[0] / den[0], dt_s, prewarp_hz)


def tustin_zpk(zeros, poles, leading_ratio: float, dt_s: float,
               prewarp_hz: Optional[float] = None) -> ct.StateSpace:
    """:func:`tustin_ss` of a controller given by its roots: ``k prod(s - z_i) / prod(s - p_i)``.

    Where the roots are known (a design that places them), this route finds none: a repeated root
    (a double lead) stays exactly repeated, where the roots of the product polynomial split by ~1e-8.

    Parameters
    ----------
    zeros, poles : array_like of complex
        Roots, rad/s; complex ones in conjugate pairs; no more zeros than poles.
    leading_ratio : float
        ``k``: the ratio of the leading (highest-power) coefficients of numerator and denominator.
    dt_s : float
        Sampling period, s.
    prewarp_hz : float, optional
        Match frequency, Hz.

    Returns
    -------
    control.StateSpace
        Discrete controller, ``dt = dt_s``, of order ``len(poles)``.
    """
    shape = zpk_sections_ss(zeros, poles)
    # gain: the normalised cascade's leading (highest-power) ratio against the controller's
    k_shape = _leading_ratio(zeros, poles)
    sys = balance_ss(ct.ss(shape * (float(leading_ratio) / k_shape)))
    return balance_ss(bilinear_ss(sys, dt_s, prewarp_hz))


def _leading_ratio(zeros, poles) -> float:
    """Coefficient ratio of s^(m) / s^(n) of the unit-normalised cascade of these roots."""
    k = 1.0
    for f in _quadratics(real_factors(zeros)):
        k *= _unit(f)[0]
    for f in _quadratics(real_factors(poles)):
        k /= _unit(f)[0]
    return k
