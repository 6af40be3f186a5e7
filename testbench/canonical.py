"""Canonical controller realisations: the same bits on every CPU, BLAS kernel and thread count.

A design tool returns a controller whose matrices carry the round-off of the LAPACK and BLAS kernels
it ran on: slycot's H-infinity synthesis, the balanced reduction and the bilinear map differ by
~2e-13 (relative to the largest entry) between OpenBLAS kernels, and any realisation, once its state
is transformed, differs in the last bits. The loop's sensor quantises to 0.1 um, so such round-off
flips a reading now and then and shows in the scores (~1e-6 relative). :func:`canonical_ss` maps a
controller to one realisation and rounds it:

* distinct poles (the eigenvector matrix well conditioned): the real modal form, one block per pole
  or complex pair, ordered by pole (complex pairs by decreasing frequency, then real poles
  ascending), each block fixed by its pole and residue ``r`` alone: a real pole
  ``a = p, b = sqrt|r|, c = sign(r) sqrt|r|``; a complex pair ``p = s + j w`` (``w > 0``)
  ``A = [[s, w], [-w, s]], B = [beta, 0], C = [2 Re r, 2 Im r] / beta`` with ``beta = sqrt(2 |r|)``
  (``r / (z - p) + conj``);
* repeated or nearly defective poles (a PI + double-lead's two lead poles): the given realisation.

Every coefficient is then rounded to ``bits`` significant bits
(:func:`~piezobench.models.exact.round_significant`). Rounding
maps every input within half a quantum of the same grid point to the same bits: with the default
28 bits (quantum 3.7e-9 relative) the kernels' round-off in the paper's H-infinity design is at most
1.9e-4 of a quantum (1.2e-3 summed over its 24 coefficients: the chance that one of them rounds apart). The rounding itself moves the slowest H-infinity pole (z = 1 - 1.3e-5) by < 1.5e-4
of its distance to 1 and every other coefficient by < 2e-9 relative. docs/design_notes.md, "Same
numbers on every machine", gives the measurements.
"""

from __future__ import annotations

import numpy as np

from piezobench import defaults as D
from piezobench.models.exact import round_significant

__all__ = ["canonical_ss", "modal_form"]

#: Largest condition number of the eigenvector matrix for which the modal form is used.
_MODAL_MAX_COND = 1e6


def modal_form(A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The canonical real modal form (module docstring) of a controller with distinct poles, unrounded, or None.

    Parameters
    ----------
    A, B, C : ndarray, shapes (n, n), (n, 1), (1, n)

    Returns
    -------
    (A, B, C) : tuple of ndarray, the same shapes; None if the poles are repeated or nearly so (the
    eigenvector matrix's condition number above 1e6).
    """
    n = A.shape[0]
    lam, V = np.linalg.eig(A)
    if not np.all(np.isfinite(lam)) or np.linalg.cond(V) > _MODAL_MAX_COND:
        return None
    W = np.linalg.inv(V)
    residues = (C @ V).ravel() * (W @ B).ravel()
    pairs, reals, used = [], [], np.zeros(n, bool)
    for i in range(n):
        if used[i]:
            continue
        used[i] = True
        if abs(lam[i].imag) > 1e-12 * max(1.0, abs(lam[i])):
            j = min((k for k in range(n) if not used[k]), key=lambda k: abs(lam[k] - lam[i].conjugate()))
            used[j] = True
            k = i if lam[i].imag > 0 else j
            pairs.append((lam[k], residues[k]))
        else:
            reals.append((lam[i].real, residues[i].real))
    pairs.sort(key=lambda pr: (-pr[0].imag, pr[0].real))
    reals.sort(key=lambda pr: pr[0])
    Am, Bm, Cm = np.zeros((n, n)), np.zeros(n), np.zeros(n)
    k = 0
    for p, r in pairs:
        beta = np.sqrt(2.0 * abs(r))
        Am[k:k + 2, k:k + 2] = [[p.real, p.imag], [-p.imag, p.real]]
        Bm[k] = beta
        Cm[k:k + 2] = (2.0 * r.real / beta, 2.0 * r.imag / beta) if beta > 0 else (0.0, 0.0)
        k += 2
    for p, r in reals:
        Am[k, k], Bm[k], Cm[k] = p, np.sqrt(abs(r)), np.copysign(np.sqrt(abs(r)), r)
        k += 1
    return Am, Bm.reshape(n, 1), Cm.reshape(1, n)


def canonical_ss(A, B, C, D_, bits: int = D.CANONICAL_BITS) -> tuple[np.ndarray, ...]:
    """The canonical, rounded realisation of a SISO discrete controller (module docstring).

    Parameters
    ----------
    A, B, C, D_ : array_like
        Shapes (n, n), (n, 1), (1, n), (1, 1).
    bits : int
        Significant bits of every coefficient (``piezobench.defaults.CANONICAL_BITS``).

    Returns
    -------
    (A, B, C, D) : tuple of ndarray
        The same transfer function (to the rounding), shapes as given.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0] if A.size else 0
    A = A.reshape(n, n)
    B = np.asarray(B, dtype=float).reshape(n, 1)
    C = np.asarray(C, dtype=float).reshape(1, n)
    D_ = np.asarray(D_, dtype=float).reshape(1, 1)
    modal = modal_form(A, B, C) if n else None
    if modal is not None:
        A, B, C = modal
    return tuple(round_significant(M, bits) for M in (A, B, C, D_))
