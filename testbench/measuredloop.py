"""Loop margins of a design on a plant FMU's own measured frequency response (a user's FMU, whose model is unknown).

For a user FMU (``[plant] fmu``) there is no truth model to analyse: the identified model (or the design model)
is the controllers' view of the plant, not the plant. So the margins "on the truth" are measured, as on a bench:
the FMU is excited by the identification's multisine (:func:`~piezobench.testbench.experiments.frf_experiment`:
every line up to Nyquist, around the middle of the input range, 1 % of the range) -- behind the design's own
hysteresis canceller for the kinds that cancel, so that the response is the one their linear controller sees --
and the loop ``L(z_k) = H(z_k) K(z_k) z_k^-d`` is formed at the measured lines z_k = exp(j 2 pi f_k T). ``H`` is
the sampled loop's view (input held, output at the sample instants), what ``G_zoh`` is for a model.

Between the lines (2 Hz apart) ``H`` is interpolated as ``H_model(z) R(f)``: ``R = H / H_model`` on the lines,
linear in f between them, with ``H_model`` a model of the plant (the identified one) evaluated exactly. A
resonance narrower than the line spacing then keeps its shape from the model and its level from the measurement;
without a model (or where the two disagree) the interpolation is linear in H itself. The margins are only those
of the measured band (its lowest line to its highest, ``band_hz``); whether the loop is stable is not decided from
a response (that needs the open loop's unstable poles and the response everywhere): the stability verdict stays
with the model that stands in for the plant, and says so.
"""

from __future__ import annotations

import math
from functools import lru_cache

import control as ct
import numpy as np
import scipy.optimize

from piezobench import defaults as D
from piezobench.testbench.config import PlantConfig
from piezobench.testbench.truth import MEASURED_ON

__all__ = ["fmu_response", "measured_margins"]


class _BehindCanceller:
    """A plant driven through a hysteresis canceller: ``do_step(V_hat, h)`` applies ``canceller.step(V_hat)``."""

    def __init__(self, plant, canceller):
        self.plant, self.canceller = plant, canceller

    def reset(self) -> None:
        self.plant.reset()
        self.canceller.reset()

    def do_step(self, V_hat: float, h: float):
        return self.plant.do_step(self.canceller.step(V_hat), h)


def fmu_response(cfg: PlantConfig, fs_hz: float, canceller=None):
    """The user FMU's small-signal frequency response (:class:`~piezobench.testbench.experiments.FrfData`, um/V),
    measured around the middle of the identification grid with a multisine of 1 % of its span, through
    ``canceller`` (a fresh :class:`~piezobench.testbench.controllers.HysteresisCanceller`) when one is given."""
    if canceller is None:
        return _plain_response(cfg, float(fs_hz))
    return _measure(cfg, float(fs_hz), canceller)


@lru_cache(maxsize=4)
def _plain_response(cfg: PlantConfig, fs_hz: float):
    return _measure(cfg, fs_hz, None)


def _measure(cfg: PlantConfig, fs_hz: float, canceller):
    from piezobench.testbench.cosim import FmuPlant
    from piezobench.testbench.design import identification_grid_V
    from piezobench.testbench.experiments import _Bench, frf_experiment
    from piezobench.testbench.truth import truth_fmu, truth_plant_options
    grid = identification_grid_V(cfg)
    span = float(grid[-1] - grid[0])
    with FmuPlant(truth_fmu(cfg, None), instance_name="truth_response", **truth_plant_options(cfg)) as plant:
        driven = plant if canceller is None else _BehindCanceller(plant, canceller)
        return frf_experiment(_Bench(driven, 1.0 / fs_hz), 0.5 * float(grid[0] + grid[-1]), 0.01 * span)


def _response(sys: ct.StateSpace, z: np.ndarray) -> np.ndarray:
    """SISO discrete ``sys`` at the points ``z``: ``C (z I - A)^-1 B + D``, one batched solve."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    if A.shape[0] == 0:
        return np.full(z.shape, D[0, 0], dtype=complex)
    b = np.broadcast_to(B[:, :1], (z.size,) + B[:, :1].shape)
    x = np.linalg.solve(z[:, None, None] * np.eye(A.shape[0]) - A, b)
    return (C[:1] @ x)[:, 0, 0] + D[0, 0]


def _crossings(f: np.ndarray, g: np.ndarray) -> list[int]:
    """Indices k with a sign change of ``g`` (sampled at f) between f[k] and f[k + 1]."""
    return list(np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0])


def measured_margins(frf, K_d: ct.StateSpace, delay_samples: int = D.COMPUTATION_DELAY_SAMPLES,
                     model: ct.StateSpace | None = None, points_per_line: int = 8) -> dict:
    """Margins of a discrete controller on a measured frequency response (module docstring).

    Parameters
    ----------
    frf : FrfData
        The plant's measured response (um/V), at lines ``frf.frequency_hz`` (Hz), sampled at ``frf.dt_s``.
    K_d : control.StateSpace
        Discrete SISO controller (V/um) at the same sample time.
    delay_samples : int
        Computation delay d, samples.
    model : control.StateSpace, optional
        A continuous model of the plant (um/V), ZOH-sampled here, to interpolate between the lines.
    points_per_line : int
        Evaluation points per line interval.

    Returns
    -------
    dict
        ``measured_on`` (:data:`MEASURED_ON`), ``band_hz`` ([lowest, highest line]), ``delay_samples``,
        ``crossover_hz`` (lowest gain crossover; nan if none), ``gain_crossovers_hz`` (all), ``phase_margin_deg``
        (smallest over them) at ``phase_margin_min_at_hz``, ``gain_margin_db`` (smallest gain increase to a
        negative-real-axis crossing, dB; inf if none) at ``phase_crossover_hz``, ``gain_margin_down_db`` (the
        gain decrease of a conditionally stable loop, negative; -inf if none), ``sensitivity_peak`` (max
        1 / |1 + L| over the band) and ``closed_loop_stable``, ``max_pole_magnitude``: None (not measured).
    """
    f_lines, H, dt = np.asarray(frf.frequency_hz), np.asarray(frf.response_um_per_V), float(frf.dt_s)
    d = int(delay_samples)
    K_d = ct.ss(K_d)
    G_zoh = None if model is None else ct.ss(ct.sample_system(model, dt, "zoh"))
    ratio = H if G_zoh is None else H / _response(G_zoh, np.exp(2j * np.pi * f_lines * dt))

    def loop(f: np.ndarray) -> np.ndarray:
        """L at the frequencies f (Hz) of the measured band: the interpolated response times K z^-d."""
        z = np.exp(2j * np.pi * f * dt)
        H_f = np.interp(f, f_lines, ratio.real) + 1j * np.interp(f, f_lines, ratio.imag)
        if G_zoh is not None:
            H_f = H_f * _response(G_zoh, z)
        return H_f * _response(K_d, z) * z ** (-d)

    step = np.arange(points_per_line) / points_per_line
    f = np.append((f_lines[:-1, None] + np.diff(f_lines)[:, None] * step[None, :]).reshape(-1), f_lines[-1])
    L = loop(f)

    def at(k: int, g) -> tuple[float, complex]:
        """Frequency and L where g(L) crosses zero between f[k] and f[k + 1] (Brent's method)."""
        fx = scipy.optimize.brentq(lambda x: g(loop(np.array([x]))[0]), f[k], f[k + 1], xtol=1e-9 * f[k])
        return float(fx), complex(loop(np.array([fx]))[0])

    def gain(l):
        return np.abs(l) - 1.0

    def imag(l):
        return np.imag(l)

    gain_x = [at(k, gain) for k in _crossings(f, gain(L))]
    phase_x = [at(k, imag) for k in _crossings(f, L.imag) if L.real[k] < 0 and L.real[k + 1] < 0]
    pms = [(180.0 - abs(math.degrees(np.angle(l))), fx) for fx, l in gain_x]
    pm, f_pm = min(pms) if pms else (math.inf, math.nan)
    up, f_up, down = math.inf, math.nan, -math.inf
    for fx, l in phase_x:
        g_db = -20.0 * math.log10(abs(l))
        if 0 < g_db < up:
            up, f_up = g_db, fx
        if down < g_db < 0:
            down = g_db
    return {
        "measured_on": MEASURED_ON,
        "band_hz": [float(f_lines[0]), float(f_lines[-1])],
        "delay_samples": d,
        "closed_loop_stable": None,
        "max_pole_magnitude": None,
        "crossover_hz": gain_x[0][0] if gain_x else math.nan,
        "gain_crossovers_hz": [fx for fx, _ in gain_x],
        "phase_margin_deg": float(pm),
        "phase_margin_min_at_hz": float(f_pm),
        "gain_margin_db": float(up),
        "phase_crossover_hz": float(f_up),
        "gain_margin_down_db": float(down),
        "sensitivity_peak": float(np.max(1.0 / np.abs(1.0 + L))),
    }
