"""Tests of models.identify: Table 2 through the static FE gain (Eqs 22-23)."""

import numpy as np
import pytest

from piezobench.models.bimorph import BimorphFE
from piezobench.models.identify import (branches_monotone, everett_from_forc, forc_response, identify, perturbed,
                             subgrid)
from piezobench.models.tables import load_bimorph, load_forc

FORC = load_forc()
FE_GAIN = BimorphFE(load_bimorph()).static_tip_per_volt()
QUANTUM_UM = 3.10058  # every Table 2 entry is an integer multiple of this


@pytest.mark.parametrize("reading", ["fe", "measured"])
def test_all_28_points_reproduced(reading):
    rep = identify(FORC, FE_GAIN, reading).report
    assert rep["n_points"] == 28
    assert rep["max_grid_error_um"] < 0.01  # the bound; exact up to rounding


def test_fe_reading_puts_three_quarters_into_polarization():
    # linear part at 60 V is g_FE * 60 V = 3.688 um/V * 60 V = 221.3 um of 855.76 um
    rep = identify(FORC, FE_GAIN, "fe").report
    assert rep["linear_part_at_top_um"] == pytest.approx(FE_GAIN * 60e6, rel=1e-12)
    assert rep["polarization_share_at_top"] == pytest.approx(1 - FE_GAIN * 60e6 / 855.76, rel=1e-12)
    assert 0.73 < rep["polarization_share_at_top"] < 0.75


def test_measured_reading_leaves_only_the_loop():
    ident = identify(FORC, FE_GAIN, "measured")
    assert ident.gain_m_per_V == pytest.approx(855.76e-6 / 60, rel=1e-12)
    assert ident.report["polarization_share_at_top"] == pytest.approx(0.0, abs=1e-12)
    # the polarization term V_eff - V is the loop: negative on the ascending branch, positive descending
    table = ident.everett
    assert forc_response(table, 20.0, 20.0) - 20.0 < 0
    assert forc_response(table, 60.0, 20.0) - 20.0 > 0


def test_negative_density_cells_are_the_three_next_to_the_diagonal():
    cells = identify(FORC, FE_GAIN, "fe").report["negative_density_cells"]
    assert [(c["alpha_V"], c["beta_V"]) for c in cells] == [
        ([30.0, 40.0], [20.0, 30.0]), ([40.0, 50.0], [30.0, 40.0]), ([50.0, 60.0], [40.0, 50.0])]
    for c in cells:  # each is three quantisation steps: -9.30 um
        assert c["mass_um"] == pytest.approx(-3 * QUANTUM_UM, abs=0.01)


def test_branches_stay_monotone_so_the_inverse_is_unique():
    assert branches_monotone(everett_from_forc(FORC, FE_GAIN))


def test_clip_option_gives_nonnegative_density_at_a_price():
    table = everett_from_forc(FORC, FE_GAIN, negative_density="clip")
    assert table.cell_masses().min() >= -1e-12  # zero up to the rounding of the re-summation
    rep = identify(FORC, FE_GAIN, "fe", negative_density="clip").report
    # removing the negative mass (3 x 9.3 um, plus a -0.01 um rounding cell) moves a point
    # by at most the total removed
    masses_um = everett_from_forc(FORC, FE_GAIN).cell_masses() * FE_GAIN * 1e6
    removed_um = -masses_um[masses_um < 0].sum()
    assert 1.0 < rep["max_grid_error_um"] <= removed_um + 1e-9


def test_holdout_error_within_the_papers_three_percent():
    rep = identify(FORC, FE_GAIN, "fe").report
    assert rep["holdout_points"] == 28 - 10  # the 20 V sub-grid holds 10 of the 28 points
    # the paper reports prediction errors "within 3 %"; interpolating 20 V cells over data
    # with a 12 % loop must do no better than a few tenths of a percent RMS
    assert rep["holdout_max_error_pct"] < 3.0
    assert 0.1 < rep["holdout_rms_error_pct"] < rep["holdout_max_error_pct"]


def test_holdout_does_not_depend_on_gain_reading():
    # the operator V -> y = g V_eff is independent of how y is split into g and V_eff
    a = identify(FORC, FE_GAIN, "fe").report
    b = identify(FORC, FE_GAIN, "measured").report
    assert a["holdout_max_error_pct"] == pytest.approx(b["holdout_max_error_pct"], rel=1e-9)


def test_subgrid_and_perturbed():
    coarse = subgrid(FORC, 20.0)
    np.testing.assert_array_equal(coarse.alpha_V, [0, 20, 40, 60])
    noisy = perturbed(FORC, 3.1, seed=5)
    diff = noisy.displacement_um - FORC.displacement_um
    assert diff[0, 0] == 0.0 and np.all(np.isnan(diff) == np.isnan(FORC.displacement_um))
    assert 1.0 < np.nanstd(diff) < 6.0
    again = perturbed(FORC, 3.1, seed=5)
    np.testing.assert_array_equal(noisy.displacement_um, again.displacement_um)


def test_bad_arguments():
    with pytest.raises(ValueError, match="gain_reading"):
        identify(FORC, FE_GAIN, "nominal")
    with pytest.raises(ValueError, match="negative_density"):
        everett_from_forc(FORC, FE_GAIN, negative_density="drop")
