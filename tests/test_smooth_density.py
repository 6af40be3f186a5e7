"""The smooth non-negative Preisach density (models.smooth_density): fit to Table 2, positivity by
construction, an exact inverse, and Rayleigh-like small-signal hysteresis in the plant."""

import json

import numpy as np
import pytest

from piezobench.models.identify import forc_response, linear_gain_m_per_V
from piezobench.models.plant import build_plant
from piezobench.models.preisach import PreisachOperator
from piezobench.models.reference import ReferencePlant
from piezobench.models.smooth_density import QUANTUM_UM, everett_from_masses, fit_smooth_density
from piezobench.models.tables import load_forc
from piezobench.testbench.cli import main


@pytest.fixture(scope="module")
def fit():
    forc = load_forc()
    return fit_smooth_density(forc, linear_gain_m_per_V(forc, 0.0, "measured"))


def test_fit_reproduces_table2_within_its_quantisation(fit):
    # the bound: RMS grid error <= one quantum (3.1 um); the discrepancy target is half of it
    assert fit.rms_error_um <= QUANTUM_UM / 2 + 1e-9 and fit.target_met
    assert fit.max_error_um < 2 * QUANTUM_UM
    # the table's own FORC responses are the fitted values (the fit is made on the table's cells)
    forc = load_forc()
    g_um = linear_gain_m_per_V(forc, 0.0, "measured") * 1e6
    alpha, beta, y = forc.points()
    pred = np.array([forc_response(fit.everett, a, b) for a, b in zip(alpha, beta)]) * g_um
    np.testing.assert_allclose(pred - y, fit.residual_um, atol=1e-9)


def test_density_is_non_negative_by_construction(fit):
    assert fit.mass_um.min() >= 0.0
    masses = fit.everett.cell_masses()
    assert masses.min() > -1e-12 * masses.max()   # recomputed from the Everett values: round-off only


def test_everett_from_masses_matches_the_definition():
    rng = np.random.default_rng(0)
    mass = np.tril(rng.uniform(0, 1, (5, 5)))
    values = everett_from_masses(mass)
    for k in range(6):
        for ell in range(k):
            assert values[k, ell] == pytest.approx(sum(mass[p, q] for p in range(ell, k) for q in range(ell, p + 1)))


def test_inverse_stays_exact_on_the_smooth_table(fit):
    op = PreisachOperator(fit.everett)
    rng = np.random.default_rng(1)
    for v in rng.uniform(0, 60, 200):
        target = op.output + rng.normal(0, 3)
        u = op.inverse(target)
        if 0 < u < 60:
            assert op.step(u) == pytest.approx(target, abs=1e-12)
        else:
            op.step(u)


def test_identify_cli_reports_the_smooth_fit(capsys):
    assert main(["identify", "--json", "--preisach-density", "smooth"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["preisach_density"] == "smooth"
    assert report["rms_grid_error_um"] <= 3.1 and report["max_grid_error_um"] < 2 * 3.10058
    assert report["negative_density_cells"] == []


def _minor_loop_area(spec, centre_um, range_um, f_hz=1.0, samples=20000):
    """Voltage-loop area (V um) of an open-loop 1 Hz minor loop of range_um around centre_um on the
    first ascending branch: rise to the loop's top, then two periods of a cosine between the top and
    the bottom found by the exact inverse (the second period is measured). 20000 samples per period:
    the zero-order hold's half-sample lag traces its own ellipse, pi f h of the loop's extent in
    phase, which at 2000 samples is ~15 % of a 20 um loop's area and here ~1.5 %."""
    plant = ReferencePlant(spec)
    op = PreisachOperator(spec.everett)
    g_um = spec.static_gain_m_per_V * 1e6
    top = op.inverse((centre_um + range_um / 2) / g_um)
    op.step(top)
    bottom = op.inverse((centre_um - range_um / 2) / g_um)
    h = 1 / (f_hz * samples)
    rise = np.linspace(0, top, samples)
    t = np.arange(2 * samples + 1) * h
    cycle = bottom + (top - bottom) * 0.5 * (1 + np.cos(2 * np.pi * f_hz * t))
    for v in rise:
        plant.do_step(v, h)
    y = np.array([plant.do_step(v, h)[0] for v in cycle]) * 1e6
    last = slice(samples, 2 * samples + 1)
    return abs(np.trapezoid(y[last], cycle[last]))


def test_rayleigh_minor_loops_at_1hz():
    # The test: open-loop minor loops at 1 Hz around 300 um with 20 and 40 um range; the
    # Rayleigh law (area ~ a^3) gives log2(area ratio) = 3, within +-0.5 (the density varies over the
    # loop, the 0.5 V table makes O((0.5 V / 2 V)^2) of the smaller loop's area, and the beam's own lag
    # at 1 Hz adds an ellipse ~ a^2 of a few % of it).
    spec = build_plant(preisach_density="smooth")
    small, large = _minor_loop_area(spec, 300.0, 20.0), _minor_loop_area(spec, 300.0, 40.0)
    assert small > 0
    assert np.log2(large / small) == pytest.approx(3.0, abs=0.5)
    # the paper's density has no hysteresis inside a 10 V cell: only the beam's and the hold's lag
    # ellipses (each ~ 2e-4 rad of phase at 1 Hz: about 1 % of the smooth loop's area)
    paper = build_plant()
    assert _minor_loop_area(paper, 300.0, 20.0) < 0.05 * small
