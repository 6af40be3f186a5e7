"""Modal reduction of the bimorph FE model (Chao et al. 2011, section 6, Eqs 24-27).

With the mass-normalised modes phi_i of ``K phi = omega^2 M phi`` (Eq 24, Q = U eta), each modal coordinate
obeys ``eta_i'' + 2 zeta_i w_i eta_i' + w_i^2 eta_i = phi_i^T c_F V_eff`` (Eq 25; the paper's sign, -u_i^T F,
depends only on its sign convention for F). This module works with the tip displacement of each mode,
``y_i = phi_i[tip] eta_i``, so that

    y_i'' + 2 zeta_i w_i y_i' + w_i^2 y_i = w_i^2 g_i V_eff,     g_i = phi_i[tip] phi_i^T c_F / w_i^2,

g_i being the static tip deflection per volt of V_eff carried by mode i; the tip displacement is
``y = sum y_i``. The spectral expansion of K^-1 makes the sum of g_i over all modes equal to the FE static
gain; the axial modes of the symmetric bimorph carry no tip motion and are skipped. The state is
``x = [y_1, y_1', y_2, y_2', ...]`` (Eq 27 up to the scaling of each modal coordinate by phi_i[tip]), the input
is V_eff = V + 0.5 h_p alphaP(V) (Eq 26, in volts) and the output the tip displacement.

Damping: the paper gives no zeta_i. The default is zeta = 0.015 for mode 1 and 0.01 for the higher modes,
typical of a clamped piezo bender in air (bonded layers add some damping to the fundamental).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from piezobench import defaults as D

from .bimorph import BimorphFE

if TYPE_CHECKING:
    import control

DEFAULT_ZETA_MODE1 = 0.015
DEFAULT_ZETA_HIGHER = 0.01
_OUTPUT_SCALE = {"m": 1.0, "um": 1e6}


def default_damping(n_modes: int) -> np.ndarray:
    """Documented default damping ratios: 0.015 for mode 1, 0.01 for the others, shape (n_modes,)."""
    zeta = np.full(n_modes, DEFAULT_ZETA_HIGHER)
    zeta[:1] = DEFAULT_ZETA_MODE1
    return zeta


def _vector(name: str, value, n: int | None = None) -> np.ndarray:
    """A finite 1-D float array (of length n if given), else ValueError naming the argument."""
    try:
        array = np.array(value, dtype=float)  # a copy: the caller's array is never frozen or aliased
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric, got {value!r}") from None
    if array.ndim > 1 or array.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence, got {value!r}")
    array = array.reshape(-1)
    if n is not None and array.size != n:
        raise ValueError(f"{name} must have {n} entries (one per mode), got {array.size}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array


@dataclass(frozen=True, eq=False)
class ModalPlant:
    """Sum of second-order modes from V_eff (V) to the tip displacement (m).

    Attributes
    ----------
    frequencies_hz : ndarray, shape (n,)
        Natural frequencies f_i (Hz), positive.
    damping : ndarray, shape (n,)
        Damping ratios zeta_i (-), non-negative.
    mode_gains_m_per_V : ndarray, shape (n,)
        Static tip deflection per volt of V_eff of each mode, g_i (m/V).
    """

    frequencies_hz: np.ndarray
    damping: np.ndarray
    mode_gains_m_per_V: np.ndarray

    def __post_init__(self):
        frequencies = _vector("frequencies_hz", self.frequencies_hz)
        n = frequencies.size
        damping = _vector("damping", self.damping, n)
        gains = _vector("mode_gains_m_per_V", self.mode_gains_m_per_V, n)
        if np.any(frequencies <= 0):
            raise ValueError(f"frequencies_hz must be positive, got {frequencies}")
        if np.any(damping < 0):
            raise ValueError(f"damping must be non-negative, got {damping}")
        for name, array in (("frequencies_hz", frequencies), ("damping", damping), ("mode_gains_m_per_V", gains)):
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    @property
    def n_modes(self) -> int:
        """Number of modes n."""
        return self.frequencies_hz.size

    @property
    def omega(self) -> np.ndarray:
        """Natural angular frequencies w_i (rad/s), shape (n,)."""
        return 2 * np.pi * self.frequencies_hz

    @property
    def static_gain_m_per_V(self) -> float:
        """DC gain from V_eff to the tip, ``sum g_i`` (m/V)."""
        return float(self.mode_gains_m_per_V.sum())

    @property
    def A(self) -> np.ndarray:
        """State matrix, shape (2n, 2n): blocks ``[[0, 1], [-w_i^2, -2 zeta_i w_i]]`` (Eq 27)."""
        A = np.zeros((2 * self.n_modes, 2 * self.n_modes))
        for i, (w, zeta) in enumerate(zip(self.omega, self.damping)):
            A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, 1.0], [-w**2, -2 * zeta * w]]
        return A

    @property
    def B(self) -> np.ndarray:
        """Input matrix, shape (2n, 1): ``[0, w_i^2 g_i]`` per mode (m/s^2 per V of V_eff)."""
        B = np.zeros((2 * self.n_modes, 1))
        B[1::2, 0] = self.omega**2 * self.mode_gains_m_per_V
        return B

    @property
    def C(self) -> np.ndarray:
        """Output matrix, shape (1, 2n): the tip displacement (m) is ``sum y_i``."""
        C = np.zeros((1, 2 * self.n_modes))
        C[0, 0::2] = 1.0
        return C

    def state_space(self, unit: str = "m") -> control.StateSpace:
        """The plant as a continuous-time state-space system, scaled for numerical work.

        The realization is Eq 27's with the velocity state divided by w_i and both states
        in the output unit: per mode ``x = [y_i, y_i'/w_i]``, ``A_i = [[0, w_i], [-w_i,
        -2 zeta_i w_i]]``, ``B_i = [0, w_i g_i]``, ``C_i = [1, 0]``. It has the same
        transfer function as ``(A, B, C)`` but entries of order w_i instead of w_i^2 and
        1e6, which the H-infinity rank tests and Riccati solvers need.

        Parameters
        ----------
        unit : {"m", "um"}
            Unit of the output (the tip displacement) and of the states.

        Returns
        -------
        control.StateSpace
            States ``[y_1, y_1'/w_1, ..., y_n, y_n'/w_n]``, input ``V_eff`` (V), output ``y`` (``unit``).
        """
        if unit not in _OUTPUT_SCALE:
            raise ValueError(f"unit must be one of {sorted(_OUTPUT_SCALE)}, got {unit!r}")
        n = self.n_modes
        A, B, C = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, 1)), np.zeros((1, 2 * n))
        for i, (w, zeta, g) in enumerate(zip(self.omega, self.damping, self.mode_gains_m_per_V)):
            A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, w], [-w, -2 * zeta * w]]
            B[2 * i + 1, 0] = w * g * _OUTPUT_SCALE[unit]
            C[0, 2 * i] = 1.0
        states = [name for i in range(1, n + 1) for name in (f"y{i}", f"y{i}_dot_per_w{i}")]
        import control  # python-control only when a state space is asked for (it takes ~1 s to import)
        return control.ss(A, B, C, np.zeros((1, 1)), inputs=["V_eff"], outputs=["y"], states=states)

    def truncated(self, n: int) -> ModalPlant:
        """The first n modes (1 <= n <= n_modes)."""
        if not 1 <= n <= self.n_modes:
            raise ValueError(f"n must be between 1 and n_modes = {self.n_modes}, got {n}")
        return ModalPlant(self.frequencies_hz[:n], self.damping[:n], self.mode_gains_m_per_V[:n])

    def with_gain(self, static_gain_m_per_V: float) -> ModalPlant:
        """Scale every g_i by one factor so that the DC gain is ``static_gain_m_per_V`` (m/V)."""
        target = float(static_gain_m_per_V)
        if not np.isfinite(target) or target <= 0:
            raise ValueError(f"static_gain_m_per_V must be positive and finite, got {static_gain_m_per_V!r}")
        current = self.static_gain_m_per_V
        if current <= 0:
            raise ValueError(f"cannot rescale a plant whose static gain is {current} m/V")
        return ModalPlant(self.frequencies_hz, self.damping, self.mode_gains_m_per_V * (target / current))

    def calibrated(self, frequencies_hz=None, damping=None, static_gain_m_per_V: float | None = None) -> ModalPlant:
        """Match the plant to a measured beam.

        New frequencies keep each mode's participation ``b_i = g_i w_i^2`` (the FE modal force and tip
        shape), so ``g_i = b_i / w_i,new^2``; then, if ``static_gain_m_per_V`` is given, one global factor
        makes the DC gain equal to it.

        Parameters
        ----------
        frequencies_hz : array_like, shape (n,), optional
            Measured natural frequencies (Hz), positive; default: unchanged.
        damping : array_like, shape (n,), optional
            Damping ratios, non-negative; default: unchanged.
        static_gain_m_per_V : float, optional
            Measured DC gain from V_eff to the tip (m/V), positive; default: as implied by the frequencies.

        Returns
        -------
        ModalPlant
        """
        frequencies, gains = self.frequencies_hz, self.mode_gains_m_per_V
        if frequencies_hz is not None:
            new = _vector("frequencies_hz", frequencies_hz, self.n_modes)
            if np.any(new <= 0):
                raise ValueError(f"frequencies_hz must be positive, got {new}")
            gains = gains * (frequencies / new) ** 2  # b_i = g_i w_i^2 kept
            frequencies = new
        zeta = self.damping
        if damping is not None:
            zeta = _vector("damping", damping, self.n_modes)
            if np.any(zeta < 0):
                raise ValueError(f"damping must be non-negative, got {zeta}")
        plant = ModalPlant(frequencies, zeta, gains)
        return plant if static_gain_m_per_V is None else plant.with_gain(static_gain_m_per_V)


def modal_plant(fe: BimorphFE, n_modes: int | None = D.PLANT_MODES, damping=None) -> ModalPlant:
    """Modal plant of the lowest bending modes of an FE model (Eqs 24-27).

    Parameters
    ----------
    fe : BimorphFE
    n_modes : int or None, optional
        Number of bending modes (default ``piezobench.defaults.PLANT_MODES``, 4); None keeps all of them.
    damping : array_like, shape (n_modes,), optional
        Damping ratios; default :func:`default_damping`.

    Returns
    -------
    ModalPlant
        ``g_i = phi_i[tip] phi_i^T c_F / w_i^2`` for the mass-normalised modes, skipping the modes without
        tip participation (the axial modes).
    """
    omega, phi = fe.eigen(exact_modes=())
    bending = np.abs(_participation(fe, phi)) > 1e-9 * np.abs(_participation(fe, phi)).max()
    n_bending = int(bending.sum())
    n = n_bending if n_modes is None else int(n_modes)
    if not 1 <= n <= n_bending:
        raise ValueError(f"n_modes must be between 1 and the {n_bending} bending modes of the FE model, got {n_modes}")
    used = np.flatnonzero(bending)[:n]
    omega, phi = fe.eigen(exact_modes=used)  # the modes kept, exact to float64 (models.exact)
    omega, participation = omega[used], _participation(fe, phi[:, used])
    zeta = default_damping(n) if damping is None else damping
    return ModalPlant(omega / (2 * np.pi), zeta, participation / omega**2)


def _participation(fe: BimorphFE, phi: np.ndarray) -> np.ndarray:
    """``b_i = phi_i[tip] phi_i^T c_F = g_i w_i^2`` (m/s^2 per V), with correctly rounded sums (no BLAS)."""
    return np.array([phi[fe.tip_dof, i] * math.fsum(phi[:, i] * fe.load_per_volt) for i in range(phi.shape[1])])


def dc_gain_error(fe: BimorphFE, n_modes: int) -> float:
    """Fraction of the static tip deflection missed by an n-mode truncation.

    Parameters
    ----------
    fe : BimorphFE
    n_modes : int

    Returns
    -------
    float
        ``1 - sum_{i<=n} g_i / fe.static_tip_per_volt()`` (-); positive when the truncated plant is too soft.
    """
    return 1.0 - modal_plant(fe, n_modes).static_gain_m_per_V / fe.static_tip_per_volt()
