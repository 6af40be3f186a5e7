"""Tests of testbench.experiments' frequency-response fit on synthetic responses (no FMU: known answers)."""

import numpy as np
import pytest

from piezobench import defaults as D
from piezobench.errors import IdentificationRefused
from piezobench.testbench.experiments import FrfData, _mode_basis, fit_modes, fit_verdict, identify_fmu

DT_S = 1.0 / D.LOOP_RATE_HZ
#: A second beam whose last mode lies between 8 kHz (the old excitation's top line) and Nyquist (10 kHz).
SECOND_BEAM_HZ = np.array([254.0, 1592.0, 4457.0, 8736.0])
SECOND_BEAM_ZETA = np.array([0.015, 0.01, 0.01, 0.01])
SECOND_BEAM_GAINS = np.array([9.86, 0.872, 0.183, 0.0666])  # um/V, the fitted shares of a 10.98 um/V beam


def exact_frf(frequencies_hz, damping, gains_um_per_V, top_hz, resolution_hz=2.0, residual_um_per_V=0.0):
    """The exact ZOH-sampled response of a sum of modes (plus a static residual) at the multisine's lines."""
    f = np.arange(resolution_hz, top_hz + resolution_hz / 2, resolution_hz)
    z = np.exp(2j * np.pi * f * DT_S)
    H = sum(g * _mode_basis(2 * np.pi * fn, zeta, z, DT_S)
            for fn, zeta, g in zip(frequencies_hz, damping, gains_um_per_V))
    return FrfData(f, H + residual_um_per_V / z, DT_S, 30.0, 0.6, 2)


def test_a_mode_between_8_khz_and_nyquist_is_found_and_fitted_when_the_band_reaches_nyquist():
    fit = fit_modes(exact_frf(SECOND_BEAM_HZ, SECOND_BEAM_ZETA, SECOND_BEAM_GAINS, 9998.0))
    # noise-free data of the model's own form: the least squares land on the answer to its tolerances
    # (xtol 1e-12) and the 28-bit rounding (4e-9 relative); 1e-6 leaves room for neither more
    np.testing.assert_allclose(fit.frequencies_hz, SECOND_BEAM_HZ, rtol=1e-6)
    np.testing.assert_allclose(fit.damping, SECOND_BEAM_ZETA, rtol=1e-6)
    np.testing.assert_allclose(fit.mode_gains_um_per_V, SECOND_BEAM_GAINS, rtol=1e-6)
    assert fit.static_gain_um_per_V == pytest.approx(fit.lowest_line_gain_um_per_V, rel=1e-3)  # 2 Hz: (2/254)^2
    assert fit.fit_error_pct < 1e-4 and fit_verdict(fit.fit_error_pct) == "ok"


def test_the_same_beam_excited_only_to_8_khz_is_not_a_silent_success():
    # the failure: the 8.7 kHz mode shapes the band's top; the fit is either right or refused
    fit = fit_modes(exact_frf(SECOND_BEAM_HZ, SECOND_BEAM_ZETA, SECOND_BEAM_GAINS, 8000.0))
    right = np.allclose(fit.frequencies_hz, SECOND_BEAM_HZ[:fit.frequencies_hz.size], rtol=0.01)
    assert (right and fit.fit_error_pct <= D.IDENTIFY_MAX_FIT_ERROR_PCT) or fit_verdict(fit.fit_error_pct) == "refused"


def test_a_resonance_at_the_band_top_counts_as_a_mode():
    # a mode at 9.9 kHz: its peak is the band's top lines; find_peaks alone sees interior maxima only
    frf = exact_frf([254.0, 9990.0], [0.015, 0.01], [10.0, 0.05], 9998.0)
    fit = fit_modes(frf)
    assert fit.frequencies_hz.size == 2
    np.testing.assert_allclose(fit.frequencies_hz, [254.0, 9990.0], rtol=1e-4)  # as above, a looser start


def test_modes_kept_fold_the_others_into_the_static_residual():
    frf = exact_frf(SECOND_BEAM_HZ, SECOND_BEAM_ZETA, SECOND_BEAM_GAINS, 9998.0)
    fit = fit_modes(frf, 2)
    np.testing.assert_allclose(fit.frequencies_hz, SECOND_BEAM_HZ[:2], rtol=1e-6)  # all four fitted, two kept
    # the static gain is kept whole: the dropped modes' static gains are the residual
    assert fit.residual_um_per_V == pytest.approx(SECOND_BEAM_GAINS[2:].sum(), rel=1e-6)
    assert fit.static_gain_um_per_V == pytest.approx(SECOND_BEAM_GAINS.sum(), rel=1e-6)
    # the dropped peaks are the error: mode 3 (4457 Hz, 1/(2 zeta) x 0.183 um/V = 9.2 um/V) against the
    # response's norm, dominated by mode 1's peak (33 x 9.86 um/V): a few %
    assert 1.0 < fit.fit_error_pct < D.IDENTIFY_MAX_FIT_ERROR_PCT


@pytest.mark.parametrize("error_pct, verdict", [(0.5, "ok"), (D.IDENTIFY_WARN_FIT_ERROR_PCT + 0.1, "warning"),
                                                (D.IDENTIFY_MAX_FIT_ERROR_PCT, "warning"),
                                                (D.IDENTIFY_MAX_FIT_ERROR_PCT + 0.1, "refused"), (np.nan, "refused")])
def test_fit_verdict(error_pct, verdict):
    assert fit_verdict(error_pct) == verdict


class _LinearBeam:
    """A plant stepped exactly: the modes' ZOH recursion (the stand-in of an FMU without hysteresis)."""

    def __init__(self, frequencies_hz, damping, gains_um_per_V):
        import control as ct
        G = sum(ct.tf([g * (2 * np.pi * f) ** 2], [1, 2 * z * 2 * np.pi * f, (2 * np.pi * f) ** 2])
                for f, z, g in zip(frequencies_hz, damping, gains_um_per_V))
        self.sys = ct.ss(ct.sample_system(ct.ss(G), DT_S, "zoh"))
        self.reset()

    def reset(self):
        self.x = np.zeros(self.sys.nstates)

    def do_step(self, V, h):
        self.x = self.sys.A @ self.x + self.sys.B[:, 0] * V
        return float(self.sys.C[0] @ self.x) * 1e-6, None


def test_identify_fmu_refuses_before_the_forc_experiment():
    beam = _LinearBeam(SECOND_BEAM_HZ, SECOND_BEAM_ZETA, SECOND_BEAM_GAINS)
    with pytest.raises(IdentificationRefused) as info:  # --modes 1 leaves modes 2-4 as error, above 1 %
        identify_fmu(beam, np.array([0.0, 30.0, 60.0]), n_modes=1, max_fit_error_pct=1.0)
    assert info.value.limit_pct == 1.0 and info.value.fit_error_pct > 1.0
    assert "above the limit 1 %" in str(info.value) and "lines up to 9998 Hz" in str(info.value)
