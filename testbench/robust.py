"""Robustness of a feedback design over a set of plants (MATLAB's ``robstab`` / ``wcgain``, in Python).

The uncertainty set (:class:`UncertaintySet`) is what a sweep file's ``[vary]`` ranges or a scenario's
``[uncertainty]`` table describe: per mode a frequency range (percent off the nominal) and a damping range,
the static gain's range, optionally one frequency factor shared by all modes (a beam's length or modulus:
``frequency_scale_pct``), and a computation delay of ``0..N`` samples. Every interval holds the nominal
plant; the set *scaled by k* keeps the nominal and multiplies each interval's distance from it by ``k``
(the delay is not scaled: every delay of its range is analysed and the smallest margin kept).

:func:`analyse` reports for one loop:

* the **robust-stability margin** ``k``: the largest scale of the set whose every plant is stable in
  closed loop, bracketed by

  - a **lower bound** from an upper bound on the structured singular value mu (SLICOT ``ab13md``, real
    scalar blocks) of the loop with real parametric uncertainty, built here as a linear fractional
    transformation (:func:`uncertain_loop`). Exact: each mode ``y'' + c y' + a y = b V`` is affine in its
    stiffness ``a = w^2`` and damping ``c = 2 zeta w``, and the output in the gain factor, so the LFT is
    exact for a box in ``(a, c, gain)``; that box is the smallest one centred on the nominal holding the
    scaled set (frequency and damping ranges map to a curved region inside it; the shared frequency factor
    and the static-gain normalisation of a frequency shift are covered by independent parameters): the
    cover is conservative, never optimistic. Approximated: the sampled-data loop is replaced by a continuous
    one, the discrete controller and delay ``z^-d`` by their bilinear (Tustin) equivalents and the
    zero-order hold by a half-sample first-order Pade delay (accurate where ``w T << 1``: the first mode,
    ``w T ~ 0.05`` at 20 kHz, is where the margins are decided; the higher modes are warped a little), and
    mu is bounded on a frequency grid made dense around every mode's range (real mu can peak between grid
    points). The bound is therefore certified for that continuous loop on that grid; the worst-case search
    below checks it on the exact loop (``consistent``: lower <= upper);
  - an **upper bound** from a **worst-case search** on the exact sampled loop the sweep's ``stable`` is
    judged on (the truth's modes ZOH-sampled, :func:`piezobench.testbench.sweep.modal_zoh`, the closed
    loop's poles of :meth:`piezobench.testbench.truth.TruthAnalysis.closed_loop_poles`): the largest pole
    magnitude is maximised over the set's corners, random points and each parameter's own range, then
    the first destabilising scale along the best direction is bisected and refined; the plant found is
    reported (a plant of the set scaled by the upper bound whose loop has a pole on the unit circle);
* each parameter's own margin (the others nominal): the smallest one is the parameter that matters most;
* the worst-case sensitivity peak (dB) and the smallest delay margin (samples) over the set (``inf`` and
  0 if the set holds an unstable plant), searched on the exact loop.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize as so

from piezobench import defaults as D
from piezobench.models.modal import ModalPlant

__all__ = ["Parameter", "UncertaintySet", "analyse", "design_robustness", "loop_robustness", "robustness_section",
           "summary_lines", "sweep_robustness", "uncertain_loop", "uncertainty_of"]


@dataclass(frozen=True)
class Parameter:
    """One uncertain parameter: its sweep column name, nominal value and range (the scale-1 set).

    Attributes
    ----------
    name : str
        ``frequency_pct_<i>``, ``damping_<i>``, ``frequency_scale_pct`` or ``static_gain_pct``.
    nominal, low, high : float
        In the parameter's unit (% or -), ``low <= nominal <= high``.
    """

    name: str
    nominal: float
    low: float
    high: float

    def at(self, theta: float, k: float) -> float:
        """The value at normalised position ``theta`` in [-1, 1] of the set scaled by ``k``."""
        return self.nominal + k * theta * ((self.high - self.nominal) if theta >= 0 else (self.nominal - self.low))

    def interval(self, k: float) -> tuple[float, float]:
        """The range of the set scaled by ``k``."""
        return self.at(-1.0, k), self.at(1.0, k)


@dataclass(frozen=True)
class UncertaintySet:
    """A set of truth plants around a nominal one, and the computation delays.

    Attributes
    ----------
    nominal : ModalPlant
        The nominal truth (all its modes).
    frequency_pct : tuple of (float, float)
        Per mode, the frequency range, % off the nominal ((0, 0): fixed).
    damping : tuple of (float, float)
        Per mode, the damping ratio range (holding the nominal damping).
    static_gain_pct : (float, float)
        The static gain's range, % off the nominal.
    frequency_scale_pct : (float, float)
        One factor on every mode's frequency, % (the modes moving together), on top of ``frequency_pct``.
    delay_samples : (int, int)
        Computation delays analysed, samples (every one from low to high).
    """

    nominal: ModalPlant
    frequency_pct: tuple
    damping: tuple
    static_gain_pct: tuple = (0.0, 0.0)
    frequency_scale_pct: tuple = (0.0, 0.0)
    delay_samples: tuple = (0, 0)

    def __post_init__(self):
        n = self.nominal.n_modes
        if len(self.frequency_pct) != n or len(self.damping) != n:
            raise ValueError(f"frequency_pct and damping need one range per mode ({n})")
        for name, (low, high), nominal in ([(f"frequency_pct_{i + 1}", r, 0.0) for i, r in enumerate(self.frequency_pct)]
                                           + [(f"damping_{i + 1}", r, z) for i, (r, z) in
                                              enumerate(zip(self.damping, self.nominal.damping))]
                                           + [("static_gain_pct", self.static_gain_pct, 0.0),
                                              ("frequency_scale_pct", self.frequency_scale_pct, 0.0)]):
            if not low <= nominal <= high:
                raise ValueError(f"{name}: the range [{low:g}, {high:g}] must hold the nominal value {nominal:g}")

    @property
    def parameters(self) -> tuple[Parameter, ...]:
        """The parameters that vary (a fixed one is left out)."""
        out = [Parameter(f"frequency_pct_{i + 1}", 0.0, *r) for i, r in enumerate(self.frequency_pct)]
        out += [Parameter("frequency_scale_pct", 0.0, *self.frequency_scale_pct)]
        out += [Parameter(f"damping_{i + 1}", float(z), *r) for i, (r, z) in enumerate(zip(self.damping,
                                                                                         self.nominal.damping))]
        out += [Parameter("static_gain_pct", 0.0, *self.static_gain_pct)]
        return tuple(p for p in out if p.high > p.low)

    def values(self, theta, k: float) -> dict:
        """The sweep columns (:func:`~piezobench.testbench.sweep.sample_plant`) of the point ``theta`` of the set
        scaled by ``k`` (every per-mode column given: fixed ones at their nominal)."""
        n = self.nominal.n_modes
        out = {**{f"frequency_pct_{i}": 0.0 for i in range(1, n + 1)},
               **{f"damping_{i}": float(self.nominal.damping[i - 1]) for i in range(1, n + 1)},
               "static_gain_pct": 0.0, "frequency_scale_pct": 0.0}
        for p, t in zip(self.parameters, theta):
            out[p.name] = p.at(float(t), k)
        return out

    def max_scale(self) -> float:
        """The largest scale whose plants are physical: damping >= 0, frequencies and gain > 0 (and within the
        sweep's own ranges: frequency shifts within +-50 %, gain above -90 %)."""
        k = D.ROBUST_MAX_SCALE
        for p in self.parameters:
            floor, ceiling = ((0.0, math.inf) if p.name.startswith("damping") else
                              (-90.0, 900.0) if p.name == "static_gain_pct" else (-50.0, 50.0))
            if p.low < p.nominal:
                k = min(k, (p.nominal - floor) / (p.nominal - p.low))
            if p.high > p.nominal:
                k = min(k, (ceiling - p.nominal) / (p.high - p.nominal))
        return float(k)

    @classmethod
    def from_sweep(cls, sweep, nominal: ModalPlant, delay_samples: int) -> UncertaintySet:
        """The set of a sweep file's ``[vary]`` ranges: the extremes of each draw, widened to hold the nominal (a
        parameter the sweep does not vary stays nominal; ``frequency_pct`` with ``modes = "all"`` is the shared
        factor, composed with ``frequency_scale_pct``; damping varies mode by mode even with ``modes = "all"``, a
        superset); ``delay_samples`` is the base scenario's delay unless the sweep varies it."""
        n = nominal.n_modes
        freq, zeta = [(0.0, 0.0)] * n, [(float(z), float(z)) for z in nominal.damping]
        gain, scale, delay = (0.0, 0.0), (0.0, 0.0), (delay_samples, delay_samples)
        def times(a, b):  # two frequency factors, % off 1, composed
            return 100.0 * ((1 + a / 100) * (1 + b / 100) - 1)

        for spec in sweep.vary:
            low, high = (float(x) for x in spec.extremes)
            if spec.name == "frequency_scale_pct" or (spec.name == "frequency_pct" and spec.modes == "all"):
                scale = (times(scale[0], min(low, 0.0)), times(scale[1], max(high, 0.0)))
            elif spec.name == "frequency_pct":
                freq = [(min(low, 0.0), max(high, 0.0))] * n
            elif spec.name == "damping":
                zeta = [(min(low, float(z)), max(high, float(z))) for z in nominal.damping]
            elif spec.name == "static_gain_pct":
                gain = (min(low, 0.0), max(high, 0.0))
            elif spec.name == "computation_delay_samples":
                delay = (int(low), int(high))
        return cls(nominal, tuple(freq), tuple(zeta), gain, scale, delay)

    @classmethod
    def from_config(cls, config, nominal: ModalPlant) -> UncertaintySet:
        """The set of a scenario's ``[uncertainty]`` (:class:`~piezobench.testbench.config.UncertaintyConfig`)."""
        n = nominal.n_modes
        freq = tuple(config.frequency_pct)
        together = config.modes == "together"
        zeta = [(min(config.damping[0], float(z)), max(config.damping[1], float(z))) for z in nominal.damping]
        return cls(nominal, ((0.0, 0.0),) * n if together else (freq,) * n, tuple(zeta), tuple(config.static_gain_pct),
                   freq if together else (0.0, 0.0), (config.min_delay_samples, config.max_delay_samples))


# --------------------------------------------------------------------------------------------------
# The exact sampled loop
# --------------------------------------------------------------------------------------------------


class _ExactLoop:
    """The closed loop of one controller on the set's plants, as the sweep judges it (ZOH truth, delay)."""

    def __init__(self, uset: UncertaintySet, feedback: tuple, fs_hz: float):
        self.uset, self.feedback, self.dt = uset, tuple(np.asarray(m, float) for m in feedback), 1.0 / fs_hz
        self.evaluations = 0

    def plant(self, values: dict):
        from piezobench.testbench.sweep import sample_plant
        return sample_plant(_Nominal(self.uset.nominal), values)[0]

    def radius(self, theta, k: float, delay: int) -> float:
        """Largest |pole| of the closed loop at the point ``theta`` of the set scaled by ``k``."""
        from piezobench.testbench.sweep import modal_zoh
        from piezobench.testbench.truth import TruthAnalysis
        self.evaluations += 1
        zoh = modal_zoh(self.plant(self.uset.values(theta, k)), self.dt)
        poles = TruthAnalysis("", None, zoh, {}, {}).closed_loop_poles(self.feedback, delay)
        return float(np.max(np.abs(poles)))

    def loop(self, values: dict, delay: int):
        """The loop transfer ``G_zoh K z^-d`` of one plant (python-control)."""
        import control as ct
        from piezobench.testbench.loopanalysis import sampled_loop
        G = self.plant(values).state_space(unit="um")
        return sampled_loop(G, ct.ss(*self.feedback, self.dt), 1.0 / self.dt, delay)


@dataclass(frozen=True)
class _Nominal:
    """What :func:`~piezobench.testbench.sweep.sample_plant` reads of the truth: its modal plant."""

    modal: ModalPlant


def _crossing(f, k_hi: float, steps: int = 24, rtol: float = 1e-6) -> float:
    """The first ``k`` in (0, k_hi] with ``f(k) >= 1`` (a scan, then a bisection), ``inf`` if none."""
    previous = 0.0
    for k in np.linspace(k_hi / steps, k_hi, steps):
        if f(k) >= 1.0:
            return float(so.brentq(lambda x: f(x) - 1.0, previous, k, rtol=rtol)) if previous > 0 or f(0.0) < 1 \
                else 0.0
        previous = k
    return math.inf


def _candidates(n: int, rng: np.random.Generator, random_points: int) -> np.ndarray:
    """Normalised search points: every corner (up to 2^10 of them, else random corners) and random points."""
    corners = (np.array(list(itertools.product((-1.0, 1.0), repeat=n))) if n <= 10
               else rng.choice((-1.0, 1.0), size=(1024, n)))
    return np.vstack([corners, rng.uniform(-1.0, 1.0, size=(random_points, n))])


def _worst_case(loop: _ExactLoop, delay: int, rng: np.random.Generator) -> dict:
    """The smallest destabilising scale found, its plant, and each parameter's own margin."""
    params = loop.uset.parameters
    n, k_max = len(params), loop.uset.max_scale()
    single, best_k, best_theta = {}, math.inf, None
    for j, p in enumerate(params):
        single[p.name] = math.inf
        for side in (-1.0, 1.0):
            theta = _unit(n, j, side)
            k = _crossing(lambda s: loop.radius(theta, s, delay), k_max)
            single[p.name] = min(single[p.name], k)
            if k < best_k:  # a single parameter's crossing is a direction too
                best_k, best_theta = k, theta
    if n == 0:
        return {"k": math.inf, "theta": np.zeros(0), "single": single}
    points = _candidates(n, rng, D.ROBUST_RANDOM_POINTS)
    radii = np.array([loop.radius(t, k_max, delay) for t in points])
    order = np.argsort(-radii)[:D.ROBUST_REFINE_STARTS]
    for i in order:
        if radii[i] < 1.0:
            continue
        k = _crossing(lambda s: loop.radius(points[i], s, delay), k_max)
        if k < best_k:
            best_k, best_theta = k, points[i].copy()
    if best_theta is None:
        return {"k": math.inf, "theta": points[order[0]], "single": single}

    def scale_of(theta):  # the destabilising scale along a direction, searched up to the best one so far
        theta = np.clip(theta, -1.0, 1.0)
        return _crossing(lambda s: loop.radius(theta, s, delay), min(1.05 * best_k, k_max), steps=6)

    result = so.minimize(scale_of, best_theta, method="Nelder-Mead",
                         options={"maxfev": D.ROBUST_REFINE_EVALUATIONS, "xatol": 1e-3, "fatol": 1e-5 * best_k})
    if result.fun < best_k:
        best_k, best_theta = float(result.fun), np.clip(result.x, -1.0, 1.0)
    return {"k": best_k, "theta": best_theta, "single": single}


def _unit(n: int, j: int, side: float) -> np.ndarray:
    theta = np.zeros(n)
    theta[j] = side
    return theta


def _worst_performance(loop: _ExactLoop, delay: int, rng: np.random.Generator, found: dict) -> dict:
    """The largest sensitivity peak (dB) and the smallest delay margin (samples) found over the set (scale 1).

    If the stability search found an unstable plant within the set (``found["k"] <= 1``) they are ``inf`` and 0
    there. Else the nominal, each parameter's ends, the search's most critical direction, corners and random
    points are tried, and each worst one refined by a short Nelder-Mead: a search, not a bound.
    """
    from piezobench.testbench.loopanalysis import delay_margin_samples, sensitivity_peak_db
    if found["k"] <= 1.0:
        plant = loop.uset.values(found["theta"], found["k"])
        return {"sensitivity_peak_db": {"value": math.inf, "plant": plant},
                "delay_margin_samples": {"value": 0.0, "plant": plant}}
    n = len(loop.uset.parameters)
    units = [_unit(n, j, side) for j in range(n) for side in (-1.0, 1.0)]
    points = np.vstack([np.zeros((1, n)), *[u[None] for u in units], np.clip(found["theta"], -1, 1)[None],
                        _candidates(n, rng, D.ROBUST_RANDOM_POINTS)[:D.ROBUST_PERFORMANCE_POINTS]])

    def measures(theta):
        L = loop.loop(loop.uset.values(np.clip(theta, -1.0, 1.0), 1.0), delay)
        return (sensitivity_peak_db(L, n=D.ROBUST_GRID_POINTS), delay_margin_samples(L, n=D.ROBUST_GRID_POINTS))

    values = np.array([measures(t) for t in points])
    out = {}
    for key, column, sign in (("sensitivity_peak_db", 0, -1.0), ("delay_margin_samples", 1, 1.0)):
        j = int(np.argmin(sign * values[:, column]))
        best, theta = float(values[j, column]), points[j]
        if n and math.isfinite(best):
            result = so.minimize(lambda t: sign * measures(t)[column], theta, method="Nelder-Mead",
                                 options={"maxfev": D.ROBUST_PERFORMANCE_REFINE, "xatol": 1e-2})
            if result.fun < sign * best:
                best, theta = float(result.fun) * sign, np.clip(result.x, -1.0, 1.0)
        out[key] = {"value": best, "plant": loop.uset.values(np.clip(theta, -1.0, 1.0), 1.0)}
    return out


# --------------------------------------------------------------------------------------------------
# The mu bound
# --------------------------------------------------------------------------------------------------


def _tustin_continuous(A, B, C, Dm, dt: float):
    """The continuous system ``K(s) = K_d(z)`` with ``z = (1 + s T/2) / (1 - s T/2)`` (exact change of variable)."""
    A, B, C, Dm = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, Dm))
    alpha = 2.0 / dt
    if A.size == 0:
        return A, B, C, Dm
    E = np.linalg.inv(np.eye(A.shape[0]) + A)
    Ac = alpha * (A - np.eye(A.shape[0])) @ E
    return Ac, E @ B, C @ (alpha * np.eye(A.shape[0]) - Ac), Dm - C @ E @ B


def _covers(uset: UncertaintySet, k: float) -> list[tuple[str, int, float]]:
    """The LFT's parameters for the set scaled by ``k``: ``(kind, mode, radius)`` with kind ``a`` (stiffness
    w^2, rad^2/s^2), ``c`` (2 zeta w, rad/s) or ``g`` (the output's factor), each a box centred on the nominal."""
    params = {p.name: p for p in uset.parameters}
    nominal = uset.nominal

    def interval(name, default):
        return params[name].interval(k) if name in params else (default, default)

    s_lo, s_hi = interval("frequency_scale_pct", 0.0)
    out, a_lo_all, a_hi_all = [], [], []
    for i in range(nominal.n_modes):
        w0, z0 = float(nominal.omega[i]), float(nominal.damping[i])
        f_lo, f_hi = interval(f"frequency_pct_{i + 1}", 0.0)
        m_lo, m_hi = (1 + f_lo / 100) * (1 + s_lo / 100), (1 + f_hi / 100) * (1 + s_hi / 100)
        z_lo, z_hi = interval(f"damping_{i + 1}", z0)
        a0, c0 = w0 ** 2, 2 * z0 * w0
        a_lo_all.append(a0 * m_lo ** 2)
        a_hi_all.append(a0 * m_hi ** 2)
        out.append(("a", i, max(a0 - a_lo_all[-1], a_hi_all[-1] - a0)))
        out.append(("c", i, max(c0 - 2 * z_lo * w0 * m_lo, 2 * z_hi * w0 * m_hi - c0)))
    # the output factor: the static-gain change, and the renormalisation that keeps the static gain when the
    # frequencies move (sample_plant: g_i = b_i / w_i^2, then one factor restores sum g_i)
    b = nominal.mode_gains_m_per_V * nominal.omega ** 2
    g0 = float(np.sum(b / nominal.omega ** 2))
    g_lo, g_hi = interval("static_gain_pct", 0.0)
    lam_lo = (1 + g_lo / 100) * g0 / float(np.sum(b / np.array(a_lo_all)))
    lam_hi = (1 + g_hi / 100) * g0 / float(np.sum(b / np.array(a_hi_all)))
    out.append(("g", -1, max(1.0 - lam_lo, lam_hi - 1.0, 0.0)))
    return [entry for entry in out if entry[2] > 0.0]


def uncertain_loop(uset: UncertaintySet, feedback: tuple, fs_hz: float, delay: int, k: float = 1.0):
    """The loop as ``M(s)``: from the perturbations' outputs ``w`` to their inputs ``z`` (``w = Delta z``,
    ``Delta = diag(delta_j)``, real ``|delta_j| <= 1``), the continuous equivalent of the sampled loop closed.

    Returns
    -------
    M : control.StateSpace
        ``len(channels)`` inputs and outputs.
    channels : list of (str, int, float)
        :func:`_covers`' parameters, in M's order.
    nominal_stable : bool
        Whether the nominal continuous loop is stable (mu says nothing otherwise).
    """
    import control as ct
    channels = _covers(uset, k)
    nominal, n, dt = uset.nominal, uset.nominal.n_modes, 1.0 / fs_hz
    G = nominal.state_space(unit="um")
    A, Bu = np.asarray(G.A), np.asarray(G.B)
    nw = len(channels)
    Bw, Cz, Dyw = np.zeros((2 * n, nw)), np.zeros((nw, 2 * n)), np.zeros((1, nw))
    Cy = np.asarray(G.C)
    for j, (kind, i, radius) in enumerate(channels):
        w0 = float(nominal.omega[i]) if i >= 0 else 1.0
        if kind == "a":  # x2' = ... - (a / w0) x1: delta a enters as -w, with z = (R / w0) x1
            Cz[j, 2 * i], Bw[2 * i + 1, j] = radius / w0, -1.0
        elif kind == "c":  # x2' = ... - c x2
            Cz[j, 2 * i + 1], Bw[2 * i + 1, j] = radius, -1.0
        else:  # y = (1 + R delta) y_n
            Cz[j] = radius * Cy[0]
            Dyw[0, j] = 1.0
    Kc = ct.ss(*_tustin_continuous(*feedback, dt))
    alpha = 2.0 / dt
    lag = ct.tf([-1.0, 2 * alpha], [1.0, 2 * alpha])  # the hold: half a sample, Pade (1, 1)
    for _ in range(int(delay)):
        lag = lag * ct.tf([-1.0, alpha], [1.0, alpha])  # z^-1, exactly under the bilinear map
    C_loop = ct.ss(Kc * ct.ss(lag))
    Ac, Bc, Cc, Dc = (np.atleast_2d(np.asarray(m, float)) for m in (C_loop.A, C_loop.B, C_loop.C, C_loop.D))
    nc = Ac.shape[0]
    # u = -(Cc xc + Dc y), y = Cy x + Dyw w: the loop closed, from w to z = Cz x
    Acl = np.block([[A - Bu @ Dc @ Cy, -Bu @ Cc], [Bc @ Cy, Ac]])
    Bcl = np.vstack([Bw - Bu @ Dc @ Dyw, Bc @ Dyw])
    M = ct.ss(Acl, Bcl, np.hstack([Cz, np.zeros((nw, nc))]), np.zeros((nw, nw)))
    return M, channels, bool(np.all(np.linalg.eigvals(Acl).real < 0))


def mu_grid(uset: UncertaintySet, fs_hz: float) -> np.ndarray:
    """Frequencies of the mu sweep, rad/s: log-spaced from 1 Hz to 0.45 fs, and dense over each mode's range."""
    grid = [np.geomspace(2 * math.pi, 2 * math.pi * 0.45 * fs_hz, D.ROBUST_MU_LOG_POINTS)]
    covers = {(kind, i): r for kind, i, r in _covers(uset, 1.0)}
    for i, w0 in enumerate(uset.nominal.omega):
        spread = math.sqrt(covers.get(("a", i), 0.0) / w0 ** 2 + 1.0) - 1.0
        half = max(spread, 0.05) * w0 * 1.2
        grid.append(np.linspace(max(w0 - half, 1.0), w0 + half, D.ROBUST_MU_MODE_POINTS))
    return np.unique(np.concatenate(grid))


def _scalar_real_mu(M, w: np.ndarray) -> tuple[float, float]:
    """Real mu of a scalar ``M(jw)``: the largest ``|M|`` where ``Im M = 0`` (every sign change on the grid refined,
    and w = 0), with its frequency in Hz."""
    from piezobench.testbench.loopanalysis import evalfr
    H = np.array([evalfr(M, x) for x in w])
    best, at = abs(complex(np.squeeze(M(0j))).real), 0.0
    for j in np.nonzero(np.sign(H.imag[:-1]) * np.sign(H.imag[1:]) < 0)[0]:
        x = so.brentq(lambda v: evalfr(M, v).imag, w[j], w[j + 1], xtol=1e-12 * w[j])
        value = abs(evalfr(M, x).real)
        if value > best:
            best, at = value, x / (2 * math.pi)
    return float(best), float(at)


def _ab13md(Z: np.ndarray, kind: int) -> float:
    """ab13md's upper bound with every block a real (kind 1) or a complex (kind 2) scalar; the largest singular
    value (also an upper bound) if SLICOT fails."""
    from slycot import ab13md
    n = Z.shape[0]
    try:  # no warm start: a previous frequency's scalings sent the bound astray near sharp resonances
        return float(ab13md(np.asarray(Z, dtype=complex), [1] * n, [kind] * n)[0])
    except Exception:  # noqa: BLE001 - SLICOT's arithmetic errors
        return float(np.linalg.svd(Z, compute_uv=False)[0])


def _mixed_mu_peak(H: np.ndarray, w: np.ndarray, nw: int) -> tuple[float, float]:
    """The peak over the grid of an upper bound on real mu, and its frequency (Hz).

    The complex-scalar bound (D scaling) bounds the real one (D-G scaling, several times dearer) from above, so
    the real bound is computed only where the complex one exceeds the largest real bound found so far, highest
    first, at most ``ROBUST_MU_REAL_POINTS`` times; where it is not computed the complex bound stands. The result
    is an upper bound on mu at every grid frequency either way.
    """
    complex_bound = np.array([_ab13md(H[:, :, j], 2) for j in range(w.size)])
    bound = complex_bound.copy()
    real_peak = 0.0
    for count, j in enumerate(np.argsort(-complex_bound)):
        if complex_bound[j] <= real_peak or count >= D.ROBUST_MU_REAL_POINTS:
            break
        bound[j] = min(complex_bound[j], _ab13md(H[:, :, j], 1))
        real_peak = max(real_peak, bound[j])
    j = int(np.argmax(bound))
    return float(bound[j]), float(w[j] / (2 * math.pi))


def mu_bound(uset: UncertaintySet, feedback: tuple, fs_hz: float, delay: int) -> dict:
    """The peak over frequency of ab13md's upper bound on mu, and the certified margin it gives.

    mu is computed for the box covering the scale-1 set (:func:`_covers`): robust stability holds for every box
    centred on the nominal with radii ``R_j(1) / mu_peak``; the certified margin is the largest ``k`` whose
    cover's radii ``R_j(k)`` all lie within them (a bisection on the closed-form radii).

    Returns
    -------
    dict
        ``mu_peak``, ``mu_peak_hz``, ``k_lower`` (0 if the nominal loop is unstable), ``frequencies``.
    """
    M, channels, nominal_stable = uncertain_loop(uset, feedback, fs_hz, delay, 1.0)
    if not channels:
        return {"mu_peak": 0.0, "mu_peak_hz": math.nan, "k_lower": math.inf if nominal_stable else 0.0,
                "frequencies": 0}
    w = mu_grid(uset, fs_hz)
    from piezobench.testbench.loopanalysis import freqresp
    H = freqresp(M, w)
    nw = len(channels)
    if nw == 1:  # one real parameter: mu = |M| where M(jw) is real, else 0 (exact; ab13md would give 0 on a grid)
        peak, at = _scalar_real_mu(M, w)
    else:
        peak, at = _mixed_mu_peak(H, w, nw)
    if not nominal_stable:
        return {"mu_peak": peak, "mu_peak_hz": at, "k_lower": 0.0, "frequencies": int(w.size)}
    if peak <= 0.0:
        return {"mu_peak": peak, "mu_peak_hz": at, "k_lower": uset.max_scale(), "frequencies": int(w.size)}
    allowed = {(kind, i): r / peak for kind, i, r in channels}

    def fits(k):
        return all(r <= allowed[(kind, i)] * (1 + 1e-12) for kind, i, r in _covers(uset, k))

    low, high = 0.0, uset.max_scale()
    if fits(high):
        low = high
    else:
        for _ in range(60):
            mid = 0.5 * (low + high)
            low, high = (mid, high) if fits(mid) else (low, mid)
    return {"mu_peak": peak, "mu_peak_hz": at, "k_lower": low, "frequencies": int(w.size)}


# --------------------------------------------------------------------------------------------------
# The analysis
# --------------------------------------------------------------------------------------------------


def analyse(uset: UncertaintySet, feedback: tuple, fs_hz: float, mu: bool = True, performance: bool = True,
            seed: int = D.ROBUST_SEED) -> dict:
    """The robustness of one discrete controller over the set (module docstring).

    Parameters
    ----------
    uset : UncertaintySet
    feedback : tuple (A, B, C, D)
        The discrete controller from the tracking error (um) to the voltage (V), sample time ``1/fs_hz``.
    fs_hz : float
        Loop rate, Hz.
    mu, performance : bool
        Compute the mu bound; the worst-case sensitivity peak and delay margin.
    seed : int
        Seed of the search's random points (the result does not depend on anything else).

    Returns
    -------
    dict
        ``k_lower`` (certified by mu; None without ``mu``), ``k_upper`` (smallest destabilising scale found; inf
        if none up to the physical limit ``k_max``), ``consistent`` (lower <= upper), ``worst_plant`` (the sweep
        columns of the destabilising plant found, at scale ``k_upper``, with its ``delay_samples``),
        ``parameter_margins`` (each parameter alone), ``most_influential``, ``robustly_stable`` (k_upper > 1 and,
        with mu, k_lower > 1 certified), ``per_delay`` (the same per delay), ``sensitivity_peak_db`` and
        ``delay_margin_samples`` (worst over the scale-1 set, each with its plant), ``evaluations`` (loops
        whose poles were computed).
    """
    loop = _ExactLoop(uset, feedback, fs_hz)
    per_delay = []
    for delay in range(int(uset.delay_samples[0]), int(uset.delay_samples[1]) + 1):
        rng = np.random.default_rng([seed, delay])
        found = _worst_case(loop, delay, rng)
        entry = {"delay_samples": delay, "k_upper": found["k"], "parameter_margins": found["single"],
                 "worst_plant": ({**uset.values(found["theta"], found["k"]), "delay_samples": delay}
                                 if math.isfinite(found["k"]) else None)}
        if mu:
            entry.update({key: v for key, v in mu_bound(uset, feedback, fs_hz, delay).items()})
        if performance:
            entry.update(_worst_performance(loop, delay, rng, found))
        per_delay.append(entry)
    worst = min(per_delay, key=lambda e: e["k_upper"])
    margins = {p.name: min(e["parameter_margins"][p.name] for e in per_delay) for p in uset.parameters}
    out = {"k_upper": worst["k_upper"], "k_max": uset.max_scale(), "worst_plant": worst["worst_plant"],
           "parameter_margins": margins,
           "most_influential": min(margins, key=margins.get) if margins and min(margins.values()) < math.inf else None,
           "per_delay": per_delay, "evaluations": loop.evaluations,
           "parameters": [dataclasses.asdict(p) for p in uset.parameters],
           "delay_samples": list(uset.delay_samples)}
    if mu:
        out["k_lower"] = min(e["k_lower"] for e in per_delay)
        out["consistent"] = bool(out["k_lower"] <= out["k_upper"] * (1 + 1e-9))
        out["robustly_stable"] = bool(out["k_lower"] > 1.0)
    else:
        out["k_lower"] = None
        out["robustly_stable"] = bool(out["k_upper"] > 1.0)
    if performance:
        s = max((e["sensitivity_peak_db"] for e in per_delay), key=lambda v: v["value"])
        dm = min((e["delay_margin_samples"] for e in per_delay), key=lambda v: v["value"])
        out["sensitivity_peak_db"], out["delay_margin_samples"] = s, dm
    return out


def design_robustness(design, truth, uset_of, names=None, **options) -> dict:
    """:func:`analyse` of every designed feedback kind of a compiled design on its truth's set.

    Parameters
    ----------
    design : CompiledDesign
    truth : TruthAnalysis
        Its truth (``spec`` holds the nominal modal plant; a user FMU, without one, cannot be analysed).
    uset_of : callable
        ``ModalPlant -> UncertaintySet``.
    names : iterable of str, optional
        Kind ids (default: every designed feedback kind with a report entry).
    """
    from piezobench.testbench import kinds
    if truth.spec is None:
        return {"error": "a user FMU's truth has no modal model: its robustness cannot be analysed here"}
    uset = uset_of(truth.spec.modal)
    out = {}
    for name, matrices in design.feedback.items():
        kind = kinds.get(name)
        if kind is None or kind.report_name is None or (names is not None and name not in names):
            continue
        out[kind.report_name] = analyse(uset, matrices, design.fs_hz, **options)
    return out


def uncertainty_of(scenario):
    """``ModalPlant -> UncertaintySet`` of a scenario's ``[uncertainty]`` (its defaults without one)."""
    from piezobench.testbench.config import UncertaintyConfig
    config = scenario.uncertainty if scenario.uncertainty is not None else UncertaintyConfig()
    return lambda modal: UncertaintySet.from_config(config, modal)


def robustness_section(designs) -> list[str]:
    """report.md's "Robustness" lines: every design report that carries an analysis (``robustness``)."""
    lines = []
    for i, design in enumerate(designs, 1):
        results = design.get("robustness") if isinstance(design, dict) else None
        if isinstance(results, dict):
            lines += [f"Design {i}:", ""]
            for name, result in results.items():
                lines += summary_lines(name, result) if isinstance(result, dict) else []
            lines.append("")
    if not lines:
        return []
    return ["## Robustness", "", "Robust-stability margin k over the scenario's `[uncertainty]` set (k = 1: the set "
            "itself; lower bound certified by a mu upper bound, upper bound by the destabilising plant a worst-case "
            "search found on the exact sampled loop), each parameter's own margin, and the worst sensitivity peak and "
            "delay margin over the set (docs/design_notes.md, \"Robustness analysis\").", "", *lines]


def _number(value: float, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isinf(value)):
        return "inf (none found)"
    return f"{value:.{digits}g}"


def summary_lines(name: str, result: dict) -> list[str]:
    """Markdown-friendly lines of one loop's :func:`analyse` result (the CLI, report.md and the sweep report)."""
    if "error" in result:
        return [f"- {name}: {result['error']}"]
    lines = [f"- **{name}**: robust-stability margin k in [{_number(result['k_lower'])}, {_number(result['k_upper'])}]"
             f" (lower: mu bound, certified; upper: worst-case search, up to k = {result['k_max']:.3g}); "
             + ("robustly stable on the set" if result["robustly_stable"] else "NOT certified robustly stable on the set")
             + ("" if result.get("consistent", True) else " (the bounds cross: the mu model's approximation failed)")]
    plant = result["worst_plant"]
    if plant is not None:
        moved = {k: v for k, v in plant.items() if k in {p["name"] for p in result["parameters"]}}
        lines.append("  - destabilising plant found: " + ", ".join(f"{k} = {v:.4g}" for k, v in moved.items())
                     + f", delay {plant['delay_samples']} samples")
    if result["most_influential"] is not None:
        margins = sorted(result["parameter_margins"].items(), key=lambda kv: kv[1])
        lines.append("  - each parameter alone: " + ", ".join(f"{k} k = {_number(v)}" for k, v in margins[:4])
                     + f" (matters most: {result['most_influential']})")
    if "sensitivity_peak_db" in result:
        s, dm = result["sensitivity_peak_db"], result["delay_margin_samples"]
        peak = "inf (the set holds an unstable loop)" if math.isinf(s["value"]) else f"{s['value']:.3g} dB"
        lines.append(f"  - over the set: worst sensitivity peak {peak}, smallest delay margin {dm['value']:.3g} samples")
    return lines


def loop_robustness(modal, feedback: tuple | None, sc) -> dict:
    """A sample's ``sensitivity_peak_db`` and ``delay_margin_samples`` on its truth (the sampled modes, the
    scenario's delay; :func:`~piezobench.testbench.loopanalysis.sensitivity_peak_db`,
    :func:`~piezobench.testbench.loopanalysis.delay_margin_samples`): ``inf`` and 0 for an unstable loop, NaN
    without ``feedback`` (a feed-forward controller, or a sweep that sets no loop criterion: they cost ~0.5 s a
    run)."""
    if feedback is None:
        return {"sensitivity_peak_db": math.nan, "delay_margin_samples": math.nan}
    import control as ct
    from piezobench.testbench.loopanalysis import delay_margin_samples, sampled_loop, sensitivity_peak_db
    from piezobench.testbench.sweep import modal_zoh
    A, B, C = modal_zoh(modal, sc.loop_period_s)
    G = ct.ss(A, B, C, np.zeros((1, 1)), sc.loop_period_s)
    L = sampled_loop(G, ct.ss(*feedback, sc.loop_period_s), sc.loop_rate_hz, sc.loop.computation_delay_samples)
    return {"sensitivity_peak_db": sensitivity_peak_db(L, n=D.ROBUST_GRID_POINTS),
            "delay_margin_samples": delay_margin_samples(L, n=D.ROBUST_GRID_POINTS)}


def sweep_robustness(sweep, design, truth, say=None) -> dict | None:
    """With the sweep file's ``robustness = true``: the nominal designs' robustness over its ranges, else None."""
    if not sweep.robustness:
        return None
    if say is not None:
        say("robustness analysis of the nominal designs over the sweep's ranges")
    delay = sweep.scenario.loop.computation_delay_samples
    return design_robustness(design, truth, lambda modal: UncertaintySet.from_sweep(sweep, modal, delay),
                             names=sweep.controllers)
