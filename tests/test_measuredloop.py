"""Tests of testbench.measuredloop: margins on a measured frequency response against the model's own margins."""

import control as ct
import numpy as np
import pytest

from piezobench import defaults as D
from piezobench.testbench.experiments import FrfData
from piezobench.testbench.loopanalysis import loop_margins
from piezobench.testbench.measuredloop import measured_margins
from piezobench.testbench.report import margins_table

DT_S = 1.0 / D.LOOP_RATE_HZ


def beam(frequencies_hz, damping, gains_um_per_V):
    """A continuous sum of modes, um/V."""
    return ct.ss(sum(ct.tf([g * (2 * np.pi * f) ** 2], [1, 2 * z * 2 * np.pi * f, (2 * np.pi * f) ** 2])
                     for f, z, g in zip(frequencies_hz, damping, gains_um_per_V)))


G = beam([254.0, 1592.0, 4457.0, 8736.0], [0.015, 0.01, 0.01, 0.01], [9.86, 0.872, 0.183, 0.0666])
#: An integral controller with a lag (V/um): crossover ~3 Hz, its phase crossover at the first mode (~8 dB).
K = ct.ss(ct.sample_system(ct.tf([2 * np.pi * 3 / 9.86], [1, 0]) * ct.tf([1], [1 / (2 * np.pi * 2000), 1]),
                           DT_S, "tustin"))


def sampled_response(G, resolution_hz=2.0):
    """G's ZOH-sampled response at the multisine's lines, as frf_experiment measures it."""
    f = np.arange(resolution_hz, 10000.0 - resolution_hz / 2, resolution_hz)
    Gd = ct.sample_system(G, DT_S, "zoh")
    H = np.asarray(ct.frequency_response(Gd, 2 * np.pi * f).complex).reshape(-1)
    return FrfData(f, H, DT_S, 30.0, 0.6, 2)


@pytest.mark.parametrize("delay", [0, 1])
def test_margins_on_a_measured_response_are_the_models(delay):
    expected = loop_margins(G, K, D.LOOP_RATE_HZ, delay)
    frf = sampled_response(G)
    for model in (G, None):
        got = measured_margins(frf, K, delay, model)
        # with the model interpolating, the lines' ratio is 1 and the crossings are refined by Brent to 1e-9
        # relative: the model's margins to ~1e-6. Without it H itself is interpolated between lines 2 Hz apart
        # across a first mode of half-power half-width zeta f = 3.8 Hz: H moves ~0.5 rad along the resonance
        # circle per line, and the chord sags up to ~6 % of |H| below the arc (0.5 dB) -- why a model interpolates
        tol = 1e-4 if model is not None else 0.6
        assert got["phase_margin_deg"] == pytest.approx(expected["phase_margin_deg"], abs=tol)
        assert got["gain_margin_db"] == pytest.approx(expected["gain_margin_db"], abs=tol)
        assert got["crossover_hz"] == pytest.approx(expected["crossover_hz"], rel=1e-3)
        assert got["measured_on"] == "fmu_frequency_response" and got["closed_loop_stable"] is None
        assert got["band_hz"] == [2.0, 9998.0]


def test_a_plant_other_than_the_model_is_measured_not_modelled():
    # the FMU's response 2 dB below the model (a Preisach slope below the secant): the gain margin rises by
    # 2 dB whatever the model says, the interpolation taking the level from the lines
    frf = sampled_response(G)
    lower = FrfData(frf.frequency_hz, frf.response_um_per_V * 10 ** (-2 / 20), DT_S, 30.0, 0.6, 2)
    on_model = loop_margins(G, K, D.LOOP_RATE_HZ)["gain_margin_db"]
    assert measured_margins(lower, K, 0, G)["gain_margin_db"] == pytest.approx(on_model + 2.0, abs=1e-3)


def test_report_labels_the_fmus_own_rows_and_the_identified_models():
    frf = sampled_response(G)
    entry = {"identified": loop_margins(G, K, D.LOOP_RATE_HZ), "truth": measured_margins(frf, K, 0, G),
             "truth_delay_1": measured_margins(frf, K, 1, G)}
    labels = margins_table([{"hinf": entry}])["loop on"].tolist()
    assert labels == ["the FMU itself (its measured response)",
                      "the FMU itself (its measured response), 1 sample of delay", "identified model (not the FMU)"]
    truth_rows = margins_table([{"hinf": {"truth": loop_margins(G, K, D.LOOP_RATE_HZ)}}])
    assert truth_rows["loop on"].tolist() == ["truth (all its modes)"]
