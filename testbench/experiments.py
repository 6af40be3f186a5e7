"""Identification experiments through any plant FMU, as on a bench: drive the input, read the output.

Nothing here reads an FMU's internals (no parameters, no states, no Everett table): the plant is any
object with ``reset()`` and ``do_step(V, h) -> (tip_m, anything)``, in practice a
:class:`~piezobench.testbench.cosim.FmuPlant`, stepped at the loop rate with the input held over each
step. Two experiments:

(b) small-signal frequency response (:func:`frf_experiment`), run first: the input rises smoothly to a
    bias (the middle of the grid) and dwells there; then a periodic multisine (every line k / period_s
    from 1 / period_s up to the last line below the Nyquist frequency, Schroeder phases, peak
    ``amplitude_V``) is repeated until two consecutive periods of the output agree to 1e-4 of its range
    (the transient has died out, measured), and the next ``averages`` periods are averaged. Input and
    output spectra at the excited lines give the FRF, in um/V. :func:`fit_modes` fits modes to it
    (frequencies, damping ratios, static gains / residues) by variable-projection least squares on the
    complex FRF (scipy): the model is the *exact* zero-order-hold sampled sum of second-order modes plus
    a static residual, so the half-sample delay of the held input does not bias the damping. The whole
    band up to Nyquist is excited because a mode the multisine does not reach still shapes the top of the
    band, where neither a mode nor the static residual can follow it (a 4-mode beam with its last mode at
    8.7 kHz, excited to 8 kHz: 75 % fit error); a response still rising at the band's top line counts as a
    resonance there too, and what lies above Nyquist is left to the static residual. The fit is judged
    (:func:`fit_verdict`): above ``max_fit_error_pct`` the identification is refused, above the warning
    level it is flagged;
(a) the quasi-static FORC experiment (:func:`forc_experiment`) of the paper: for each row alpha, reset
    the FMU (the bench's "start from the reference state"), move to the grid's lowest voltage, rise to
    alpha, then descend through every beta <= alpha, each move a raised-cosine ramp of ``ramp_s``
    (default 10 periods of the first mode found by (b)) followed by a dwell that lasts until the output
    has settled: its peak-to-peak over a window of two first-mode periods below ``settle_tol_um``
    (measured, not assumed; at most ``max_dwell_s``). The value is the mean over that last window.

:func:`identify_fmu` runs both and gives the JSON-friendly report of ``piezobench identify-fmu`` and a
:class:`~piezobench.models.plant.PlantSpec` the controllers can be designed on
(``[plant.design] from = "identified"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from piezobench import defaults as D
from piezobench.errors import IdentificationRefused, PiezobenchError
from piezobench.models.exact import round_significant
from piezobench.models.identify import identify
from piezobench.models.modal import ModalPlant
from piezobench.models.plant import PlantSpec
from piezobench.models.tables import ForcData

__all__ = ["FrfData", "ModalFit", "forc_experiment", "frf_experiment", "fit_modes", "fit_verdict",
           "identify_fmu", "identified_plant", "resonance_peaks"]

#: Most modes :func:`fit_modes` looks for.
MAX_FIT_MODES = 8


class _Bench:
    """The plant, stepped at a fixed rate, counting the simulated time (s)."""

    def __init__(self, plant, dt_s: float):
        self.plant, self.dt_s, self.simulated_s = plant, float(dt_s), 0.0
        self.V, self._last_um = 0.0, 0.0

    def reset(self) -> None:
        """Back to the plant's initial state (``fmi2Reset``); its input and output taken as 0."""
        self.plant.reset()
        self.V, self._last_um = 0.0, 0.0

    def hold(self, V: np.ndarray) -> np.ndarray:
        """Apply the samples V (each held one step); the output before each step, um."""
        step, h = self.plant.do_step, self.dt_s
        y = np.empty(len(V))
        last = self._last_um
        for k, v in enumerate(V.tolist()):
            y[k] = last
            last = step(v, h)[0] * 1e6
        self._last_um = last
        self.simulated_s += len(V) * h
        if len(V):
            self.V = float(V[-1])
        return y

    def ramp(self, V1: float, duration_s: float) -> None:
        """Raised-cosine move from the current input to V1 over duration_s."""
        n = max(1, int(round(duration_s / self.dt_s)))
        s = (1.0 - np.cos(np.pi * np.arange(1, n + 1) / n)) / 2.0
        self.hold(self.V + (V1 - self.V) * s)

    def settle(self, window_s: float, tol_um: float, max_s: float) -> tuple[float, bool]:
        """Hold the input until the output's peak-to-peak over one window is below tol_um; (mean um, settled)."""
        n = max(2, int(round(window_s / self.dt_s)))
        held = 0.0
        while True:
            y = self.hold(np.full(n, self.V))
            held += n * self.dt_s
            if np.ptp(y) <= tol_um:
                return float(np.mean(y)), True
            if held >= max_s:
                return float(np.mean(y)), False


@dataclass(frozen=True)
class FrfData:
    """A measured frequency response.

    Attributes
    ----------
    frequency_hz : ndarray
        Excited lines, Hz.
    response_um_per_V : ndarray of complex
        Output / input spectra at those lines (um/V), the sampled loop's view (input held, output at
        the sample instants).
    dt_s : float
        Sample time, s.
    bias_V, amplitude_V : float
        Bias and multisine peak, V.
    periods_to_settle : int
        Periods run before the output repeated (the transient).
    """

    frequency_hz: np.ndarray
    response_um_per_V: np.ndarray
    dt_s: float
    bias_V: float
    amplitude_V: float
    periods_to_settle: int


def frf_experiment(bench: _Bench, bias_V: float, amplitude_V: float, period_s: float = 0.5,
                   averages: int = 4, max_periods: int = 40, f_max_hz: float | None = None) -> FrfData:
    """Small-signal FRF around ``bias_V`` with a periodic multisine (module docstring).

    Parameters
    ----------
    bench : _Bench
    bias_V, amplitude_V : float
        Bias and peak of the multisine, V.
    period_s : float
        Multisine period (frequency resolution 1 / period_s), s.
    averages : int
        Periods averaged once settled.
    max_periods : int
        Give up settling after this many periods (PiezobenchError).
    f_max_hz : float, optional
        Highest line, Hz (default: the last line below the Nyquist frequency; the Nyquist line itself
        carries no phase).
    """
    dt = bench.dt_s
    n = int(round(period_s / dt))
    top = (n - 1) // 2 if f_max_hz is None else min(int(f_max_hz * n * dt), (n - 1) // 2)
    k = np.arange(1, top + 1)
    phase = -np.pi * k * (k - 1) / k.size  # Schroeder: low crest factor
    t = np.arange(n) * dt
    u = np.cos(2 * np.pi * np.outer(t, k / (n * dt)) + phase).sum(axis=1)
    u *= amplitude_V / np.max(np.abs(u))
    bench.reset()
    bench.ramp(bias_V, 0.1)
    bench.hold(np.full(int(round(0.05 / dt)), bias_V))
    previous = bench.hold(bias_V + u)
    for periods in range(2, max_periods + 1):
        y = bench.hold(bias_V + u)
        if np.max(np.abs(y - previous)) <= 1e-4 * max(np.ptp(y), 1e-12):
            break
        previous = y
    else:
        raise PiezobenchError(f"frequency response: the output did not repeat within {max_periods} periods "
                              f"of {period_s:g} s (unstable plant or a drifting output?)")
    y_sum = y.copy()
    for _ in range(averages - 1):
        y_sum += bench.hold(bias_V + u)
    Y = np.fft.rfft(y_sum / averages)[k]
    U = np.fft.rfft(u)[k]
    return FrfData(k / (n * dt), Y / U, dt, float(bias_V), float(amplitude_V), periods)


def _mode_basis(omega: float, zeta: float, z: np.ndarray, dt: float) -> np.ndarray:
    """Exact ZOH-sampled response of w^2 / (s^2 + 2 zeta w s + w^2) at z = exp(j w T) (unit static gain)."""
    A = np.array([[0.0, 1.0], [-omega ** 2, -2.0 * zeta * omega]])
    Ad = scipy.linalg.expm(A * dt)
    Bd = np.linalg.solve(A, (Ad - np.eye(2)) @ np.array([0.0, omega ** 2]))
    a, b, c, d = Ad[0, 0] - z, Ad[0, 1], Ad[1, 0], Ad[1, 1] - z  # (Ad - zI); C = [1, 0]
    det = a * d - b * c
    return -(d * Bd[0] - b * Bd[1]) / det  # C (zI - Ad)^-1 Bd


@dataclass(frozen=True)
class ModalFit:
    """N modes fitted to a measured FRF.

    Attributes
    ----------
    frequencies_hz, damping : ndarray
        Natural frequencies (Hz) and damping ratios.
    mode_gains_um_per_V : ndarray
        Static gain of each mode, um/V (the residue is w_i^2 times it, ``residues_um_per_V_s2``).
    residual_um_per_V : float
        Static residual of the modes above the band and of the modes fitted but not kept, um/V.
    fit_error_pct : float
        ``100 ||H_fit - H|| / ||H||`` over the lines, % (H the measured response, H_fit the kept model's).
    lowest_line_gain_um_per_V : float
        |H| measured at the lowest line, um/V: the static gain the fit must reproduce when that line is far
        below the first mode.
    """

    frequencies_hz: np.ndarray
    damping: np.ndarray
    mode_gains_um_per_V: np.ndarray
    residual_um_per_V: float
    fit_error_pct: float
    lowest_line_gain_um_per_V: float

    @property
    def residues_um_per_V_s2(self) -> np.ndarray:
        """Residues r_i = w_i^2 g_i of H(s) = sum r_i / (s^2 + 2 zeta_i w_i s + w_i^2), um/(V s^2)."""
        return (2 * np.pi * self.frequencies_hz) ** 2 * self.mode_gains_um_per_V

    @property
    def static_gain_um_per_V(self) -> float:
        """Small-signal static gain, um/V."""
        return float(self.mode_gains_um_per_V.sum() + self.residual_um_per_V)


def resonance_peaks(mag_db: np.ndarray, prominence_db: float = D.IDENTIFY_PEAK_PROMINENCE_DB) -> np.ndarray:
    """Line indices of the resonances of a measured |H| (dB), ascending.

    The peaks of ``prominence_db`` prominence (scipy.signal.find_peaks), and the band's top line when the
    response still rises there, by ``prominence_db`` over its lowest value since the last peak: a mode at
    or just above the last line below Nyquist, which find_peaks (interior maxima only) cannot see.
    """
    peaks, _ = scipy.signal.find_peaks(mag_db, prominence=prominence_db)
    tail = mag_db[peaks[-1] if peaks.size else 0:]
    if mag_db.size > 2 and mag_db[-1] > mag_db[-2] and mag_db[-1] - tail.min() >= prominence_db:
        peaks = np.append(peaks, mag_db.size - 1)
    return peaks


def fit_modes(frf: FrfData, n_modes: int | None = None) -> ModalFit:
    """Fit modes to an FRF: variable projection, least squares on the relative complex error.

    Every resonance found (:func:`resonance_peaks`, at most :data:`MAX_FIT_MODES`: the highest) is fitted,
    whatever ``n_modes``: a resonance left out of the fit would be fitted by the others (the relative
    error there is large), pulling them off their own peaks. Starting values: the peaks' frequencies,
    damping from each peak's half-power width. For given frequencies and damping ratios the mode gains and
    the static residual enter linearly and are solved for exactly; scipy.optimize.least_squares adjusts
    the frequencies and damping ratios (in logarithms). With ``n_modes`` below the resonances found, the
    ``n_modes`` lowest are kept and the static gains of the others join the static residual (the static
    correction of a truncated modal model), so the kept model's static gain is the fitted one.

    Parameters
    ----------
    frf : FrfData
    n_modes : int, optional
        Modes kept (default: every resonance found).

    Returns
    -------
    ModalFit
        Its ``fit_error_pct`` is the kept model's (the dropped modes' peaks count as error).
    """
    f, H, dt = frf.frequency_hz, frf.response_um_per_V, frf.dt_s
    z = np.exp(2j * np.pi * f * dt)
    mag_db = 20 * np.log10(np.abs(H))
    peaks = resonance_peaks(mag_db)
    peaks = np.sort(peaks[np.argsort(mag_db[peaks])[::-1][:MAX_FIT_MODES]])
    n_fit = len(peaks)
    n_keep = n_fit if n_modes is None else int(n_modes)
    if not 1 <= n_keep <= n_fit:
        raise PiezobenchError(f"frequency response: found {n_fit} resonance peaks up to {f[-1]:g} Hz, "
                              f"{max(n_keep, 1)} modes asked for")
    zeta0 = []
    for p in peaks:  # half-power width of the peak
        half = mag_db[p] - 3.0
        lo, hi = p, p
        while lo > 0 and mag_db[lo] > half:
            lo -= 1
        while hi < len(f) - 1 and mag_db[hi] > half:
            hi += 1
        zeta0.append(min(max((f[hi] - f[lo]) / (2 * f[p]), 1e-3), 0.3))
    weight = 1.0 / np.abs(H)

    def basis(theta):
        w, zeta = np.exp(theta[:n_fit]), np.exp(theta[n_fit:])
        columns = [_mode_basis(wi, zi, z, dt) for wi, zi in zip(w, zeta)] + [1.0 / z]
        return np.stack(columns, axis=1)

    def solve(theta):
        Bm = basis(theta) * weight[:, None]
        A = np.vstack([Bm.real, Bm.imag])
        rhs = np.concatenate([(H * weight).real, (H * weight).imag])
        coef = np.linalg.lstsq(A, rhs, rcond=None)[0]
        return coef, A @ coef - rhs

    theta0 = np.concatenate([np.log(2 * np.pi * f[peaks]), np.log(zeta0)])
    result = scipy.optimize.least_squares(lambda th: solve(th)[1], theta0, x_scale=1.0, xtol=1e-12, ftol=1e-12)
    coef, _ = solve(result.x)
    order = np.argsort(result.x[:n_fit])
    kept, dropped = order[:n_keep], order[n_keep:]
    residual = coef[-1] + coef[dropped].sum()  # the dropped modes' static gains (they are the higher ones)
    H_fit = basis(result.x)[:, kept] @ coef[kept] + residual / z
    w = np.exp(result.x[:n_fit])[kept]
    zeta = np.exp(result.x[n_fit:])[kept]
    # rounded to 28 bits: the fit's round-off (its iterations, LAPACK) differs between BLAS kernels, the
    # design model made of it must not (docs/design_notes.md, "Same numbers on every machine")
    return ModalFit(round_significant(w / (2 * np.pi)), round_significant(zeta),
                    round_significant(coef[kept]), float(round_significant(residual)),
                    float(100 * np.linalg.norm(H_fit - H) / np.linalg.norm(H)), float(abs(H[0])))


def fit_verdict(fit_error_pct: float, max_fit_error_pct: float = D.IDENTIFY_MAX_FIT_ERROR_PCT,
                warn_fit_error_pct: float = D.IDENTIFY_WARN_FIT_ERROR_PCT) -> str:
    """``"refused"`` above ``max_fit_error_pct`` (or a NaN error), ``"warning"`` above ``warn_fit_error_pct``
    (at most the limit), else ``"ok"`` (errors in % of the measured frequency response, ``ModalFit``)."""
    if not fit_error_pct <= max_fit_error_pct:
        return "refused"
    return "warning" if fit_error_pct > min(warn_fit_error_pct, max_fit_error_pct) else "ok"


def forc_experiment(bench: _Bench, grid_V: np.ndarray, ramp_s: float, window_s: float,
                    settle_tol_um: float = 0.01, max_dwell_s: float = 2.0) -> tuple[ForcData, dict]:
    """The paper's FORC experiment on the grid (module docstring).

    Returns
    -------
    forc : ForcData
        Rows alpha, columns beta, um.
    info : dict
        ``dwell_s_max`` (longest dwell needed, s), ``unsettled_points`` (dwells that hit ``max_dwell_s``).
    """
    grid = np.asarray(grid_V, dtype=float)
    n = grid.size
    table = np.full((n, n), np.nan)
    longest, unsettled = 0.0, 0
    for i, alpha in enumerate(grid):
        bench.reset()
        bench.ramp(grid[0], ramp_s)
        for j, target in [(i, alpha)] + [(j, grid[j]) for j in range(i - 1, -1, -1)]:
            bench.ramp(target, ramp_s)
            start = bench.simulated_s
            table[i, j], settled = bench.settle(window_s, settle_tol_um, max_dwell_s)
            longest = max(longest, bench.simulated_s - start)
            unsettled += not settled
    for array in (grid, table):
        array.flags.writeable = False
    return ForcData(grid, grid.copy(), table), {"dwell_s_max": longest, "unsettled_points": unsettled}


def identify_fmu(plant, grid_V, dt_s: float = 1.0 / D.LOOP_RATE_HZ, n_modes: int | None = None,
                 amplitude_V: float | None = None,
                 max_fit_error_pct: float = D.IDENTIFY_MAX_FIT_ERROR_PCT) -> tuple[dict, ModalFit, ForcData]:
    """Run both experiments on a plant and report them; refuse a modal fit the measurement contradicts.

    Parameters
    ----------
    plant : FmuPlant or any object with ``reset()`` and ``do_step(V, h) -> (tip_m, ...)``
    grid_V : array_like
        FORC grid, V (strictly ascending, at least 2 voltages).
    dt_s : float
        Step (the loop period), s.
    n_modes : int, optional
        Modes to fit (default: every resonance found).
    amplitude_V : float, optional
        Multisine peak (default 1 % of the grid's span).
    max_fit_error_pct : float
        Largest fit error accepted, % of the measured response (:func:`fit_verdict`; the warning level is
        ``piezobench.defaults.IDENTIFY_WARN_FIT_ERROR_PCT``).

    Returns
    -------
    report : dict
        ``natural_frequencies_hz``, ``damping``, ``mode_gains_um_per_V``, ``residues_um_per_V_s2``,
        ``static_gain_um_per_V`` (the secant of the quasi-static rise over the grid),
        ``small_signal_gain_um_per_V`` (the FRF fit's, at the bias), ``lowest_line_gain_um_per_V`` (|H|
        measured at the lowest line), ``fit_error_pct``, ``fit_error_limit_pct``, ``fit_error_warning_pct``,
        ``fit_verdict`` (``ok`` or ``warning``), ``frf`` (bias, amplitude, lines, resolution, top line, periods
        to settle), ``forc`` (``grid_V``, ``displacement_um``: rows alpha,
        columns beta, None above the diagonal), ``forc_dwell_s_max``, ``forc_unsettled_points``,
        ``simulated_s``.
    fit : ModalFit
    forc : ForcData

    Raises
    ------
    IdentificationRefused
        When the fit error exceeds ``max_fit_error_pct`` (before the FORC experiment is run).
    """
    grid = np.asarray(grid_V, dtype=float)
    if grid.ndim != 1 or grid.size < 2 or np.any(np.diff(grid) <= 0):
        raise PiezobenchError(f"FORC grid {grid.tolist()}: expected at least 2 strictly ascending voltages")
    bench = _Bench(plant, dt_s)
    span = grid[-1] - grid[0]
    amplitude = 0.01 * span if amplitude_V is None else float(amplitude_V)
    frf = frf_experiment(bench, 0.5 * (grid[0] + grid[-1]), amplitude)
    fit = fit_modes(frf, n_modes)
    verdict = fit_verdict(fit.fit_error_pct, max_fit_error_pct)
    if verdict == "refused":
        raise IdentificationRefused(fit.fit_error_pct, max_fit_error_pct, fit.frequencies_hz, frf.frequency_hz[-1])
    period_s = 1.0 / fit.frequencies_hz[0]
    forc, info = forc_experiment(bench, grid, ramp_s=10 * period_s, window_s=2 * period_s)
    secant = (forc.displacement_um[-1, -1] - forc.displacement_um[0, 0]) / span
    rows = [[None if np.isnan(v) else float(v) for v in row] for row in forc.displacement_um]
    report = {
        "natural_frequencies_hz": fit.frequencies_hz.tolist(),
        "damping": fit.damping.tolist(),
        "mode_gains_um_per_V": fit.mode_gains_um_per_V.tolist(),
        "residues_um_per_V_s2": fit.residues_um_per_V_s2.tolist(),
        "static_residual_um_per_V": fit.residual_um_per_V,
        "static_gain_um_per_V": float(secant),
        "small_signal_gain_um_per_V": fit.static_gain_um_per_V,
        "lowest_line_gain_um_per_V": fit.lowest_line_gain_um_per_V,
        "fit_error_pct": fit.fit_error_pct,
        "fit_error_limit_pct": float(max_fit_error_pct),
        "fit_error_warning_pct": float(min(D.IDENTIFY_WARN_FIT_ERROR_PCT, max_fit_error_pct)),
        "fit_verdict": verdict,
        "frf": {"bias_V": frf.bias_V, "amplitude_V": frf.amplitude_V, "lines": int(frf.frequency_hz.size),
                "resolution_hz": float(frf.frequency_hz[0]), "top_line_hz": float(frf.frequency_hz[-1]),
                "periods_to_settle": frf.periods_to_settle},
        "forc": {"grid_V": grid.tolist(), "displacement_um": rows},
        "forc_dwell_s_max": info["dwell_s_max"],
        "forc_unsettled_points": info["unsettled_points"],
        "simulated_s": bench.simulated_s,
    }
    return report, fit, forc


def identified_plant(fit: ModalFit, forc: ForcData, n_modes: int | None = None,
                     deadband_V: float = D.PREISACH_DEADBAND_V,
                     memory_capacity: int = D.PREISACH_MEMORY_CAPACITY) -> PlantSpec:
    """A plant model from the experiments: the fitted modes, the Everett table of the measured FORC data.

    The linear gain g is the secant of the measured rise (``gain_reading = "measured"``); the first
    ``n_modes`` fitted modes keep their shares of the small-signal gain and are scaled by one factor to g
    (the static correction of :mod:`piezobench.models.plant`), so quasi-static sweeps of the model
    reproduce the measured FORC table.

    Parameters
    ----------
    fit : ModalFit
    forc : ForcData
        Measured (or sub-sampled) FORC data, um.
    n_modes : int, optional
        Modes kept (default all).
    """
    n = fit.frequencies_hz.size if n_modes is None else min(int(n_modes), fit.frequencies_hz.size)
    ident = identify(forc, math.nan, "measured")
    shares = fit.mode_gains_um_per_V[:n] / fit.mode_gains_um_per_V[:n].sum()
    modal = ModalPlant(fit.frequencies_hz[:n], fit.damping[:n], shares * ident.gain_m_per_V)
    truncation = 1.0 - fit.mode_gains_um_per_V[:n].sum() / fit.static_gain_um_per_V
    return PlantSpec(modal, ident.everett, deadband_V, memory_capacity, "identified", float(truncation), ident)
