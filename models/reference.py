"""Python reference plant: the model the FMU is checked against, step by step.

Each step holds the input voltage V over the step, maps it through the Preisach operator
to V_eff (Eq 23) and advances the modal state with the exact zero-order-hold solution
(Eq 26): x+ = Phi x + Gamma V_eff with [[Phi, Gamma], [0, 1]] = expm([[A, B], [0, 0]] h),
computed here with ``scipy.linalg.expm`` (the C code uses the closed form of each 2x2
mode block, so the comparison is between two independent derivations).

With creep (``models.creep``) the Preisach output u = V_eff_qs is held over the step and the
actuation that drives the modes is ``c0 u + sum_k c_k z_k`` with ``z_k' = (u - z_k) / tau_k``:
the modes and the relaxation states form one linear system driven by the held u, stepped
exactly with the ``expm`` of its augmented matrix (the C code: closed-form exponentials per
mode and relaxation). ``V_eff`` reports the actuation at the end of the step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from piezobench.models.plant import PlantSpec
from piezobench.models.preisach import PreisachOperator

__all__ = ["ReferencePlant"]


class ReferencePlant:
    """Modal dynamics + Preisach, stepped exactly for any step size.

    Parameters
    ----------
    spec : PlantSpec
        The plant.
    hysteresis : bool
        With the Preisach operator (True) or V_eff = V clamped to the input range.
    """

    def __init__(self, spec: PlantSpec, hysteresis: bool = True):
        self.spec = spec
        self.hysteresis = hysteresis
        m = spec.modal
        self._A, self._B, self._C = np.asarray(m.A), np.asarray(m.B).reshape(-1), np.asarray(m.C).reshape(-1)
        self._preisach = PreisachOperator(spec.everett, spec.deadband_V, spec.memory_capacity)
        creep = spec.creep
        self._tau = np.asarray(creep.tau_s) if creep.active else np.zeros(0)
        self._c = np.asarray(creep.weights) if creep.active else np.zeros(0)
        self._c0 = creep.instantaneous if creep.active else 1.0
        self._h = None
        self.reset()

    def reset(self) -> None:
        """Initial state: at rest, V = 0, Preisach memory at its initial state."""
        self._x = np.zeros(self._A.shape[0] + self._tau.size)   # modal state, then relaxations z_k
        self._preisach.reset()
        self.V_eff = 0.0
        self.tip_m = 0.0

    def _discretise(self, h: float) -> None:
        n, k = self._A.shape[0], self._tau.size
        rate = 1.0 / self._tau
        block = np.zeros((n + k + 1, n + k + 1))
        block[:n, :n] = self._A * h
        block[:n, n:n + k] = np.outer(self._B, self._c) * h          # modes driven by sum c_k z_k
        block[:n, -1] = self._B * self._c0 * h                        # ... and by c0 u
        block[n:n + k, n:n + k] = -np.diag(rate) * h                  # z_k' = (u - z_k) / tau_k
        block[n:n + k, -1] = rate * h
        e = expm(block)
        self._Phi, self._Gamma, self._h = e[:-1, :-1], e[:-1, -1], h

    def do_step(self, V: float, h: float) -> tuple[float, float]:
        """Advance one step of ``h`` seconds with V held; returns (tip displacement m, V_eff V)."""
        if not (math.isfinite(V) and math.isfinite(h) and h > 0):
            raise ValueError(f"need finite V and h > 0, got V={V!r}, h={h!r}")
        if h != self._h:
            self._discretise(h)
        ev = self.spec.everett
        u = self._preisach.step(V) if self.hysteresis else min(max(V, ev.input_min_V), ev.input_max_V)
        self._x = self._Phi @ self._x + self._Gamma * u
        n = self._A.shape[0]
        self.V_eff = self._c0 * u + float(self._c @ self._x[n:])
        self.tip_m = float(self._C @ self._x[:n])
        return self.tip_m, self.V_eff
