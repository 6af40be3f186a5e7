"""Tests of the data-file loaders (Tables 1 and 2)."""

import math

import numpy as np
import pytest

from piezobench.errors import PiezobenchError
from piezobench.models.tables import BIMORPH_FILE, FORC_FILE, DataFileError, load_bimorph, load_forc

# ---------------------------------------------------------------------------- Table 1


def test_bimorph_round_trips_table1():
    spec = load_bimorph()
    assert spec.length_m == 50e-3 and spec.width_m == 20e-3
    assert (spec.core_youngs_modulus_Pa, spec.core_density_kg_per_m3, spec.core_thickness_m) == (11e10, 8940.0, 0.36e-3)
    assert (spec.piezo_youngs_modulus_Pa, spec.piezo_density_kg_per_m3, spec.piezo_thickness_m) == (5.8e10, 7500.0, 0.24e-3)
    assert spec.h31_N_per_C == -4.698e8 and spec.beta33_V_m_per_C == 3.115e7
    assert (spec.x1_m, spec.x2_m) == (0.0, spec.length_m)


def test_bimorph_explicit_path_equals_default():
    assert load_bimorph(BIMORPH_FILE) == load_bimorph()


def _edited(tmp_path, old, new):
    """Write a copy of the bimorph file with one text substitution; return its path."""
    text = BIMORPH_FILE.read_text()
    assert old in text
    path = tmp_path / "edited_bimorph.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _assert_refused(load, path, key, expected):
    """``load(path)`` raises a DataFileError (a PiezobenchError) naming the file, the key and what was expected."""
    with pytest.raises(DataFileError) as info:
        load(path)
    message = str(info.value)
    assert path.name in message and key in message and expected in message
    assert isinstance(info.value, PiezobenchError)


@pytest.mark.parametrize(
    "old, new, key, expected",
    [
        ("length_m = 50e-3", "", "length_m", "missing key"),                         # missing key
        ("[core]", "[kernel]", "[kernel]", "unknown section"),                       # unknown + missing section
        ("width_m = 20e-3", "width_m = 20e-3\ncolour = 1.0", "colour", "unknown key"),
        ("thickness_m = 0.24e-3", "thickness_mm = 0.24", "thickness_mm", "expected key 'thickness_m'"),
        ("length_m = 50e-3", "length = 50e-3", "length", "expected key 'length_m'"),
        ("density_kg_per_m3 = 8940.0", 'density_kg_per_m3 = "brass"', "density_kg_per_m3", "finite number"),
        ("density_kg_per_m3 = 8940.0", "density_kg_per_m3 = true", "density_kg_per_m3", "finite number"),
        ("density_kg_per_m3 = 8940.0", "density_kg_per_m3 = nan", "density_kg_per_m3", "finite number"),
        ("thickness_m = 0.36e-3", "thickness_m = 0.0", "thickness_m", "positive"),
        ("length_m = 50e-3", "length_m = -50e-3", "length_m", "positive"),
        ("youngs_modulus_Pa = 11e10", "youngs_modulus_Pa = -11e10", "youngs_modulus_Pa", "positive"),
        ("density_kg_per_m3 = 7500.0", "density_kg_per_m3 = 0", "density_kg_per_m3", "positive"),
        ("x2_m = 50e-3", "x2_m = 60e-3", "x2_m", "x1_m < x2_m <= length_m"),        # patch beyond L
        ("x1_m = 0.0", "x1_m = -1e-3", "x1_m", "0 <= x1_m"),                        # patch before 0
        ("x1_m = 0.0", "x1_m = 50e-3", "x1_m", "x1_m < x2_m"),                      # x1 >= x2
        ("[beam]", "[beam", "(file)", "not valid TOML"),
    ],
)
def test_bimorph_malformed_raises_naming_file_and_key(tmp_path, old, new, key, expected):
    path = _edited(tmp_path, old, new)
    _assert_refused(load_bimorph, path, key, expected)


def test_bimorph_patch_order_error_names_x2(tmp_path):
    path = _edited(tmp_path, "x2_m = 50e-3", "x2_m = 0.0")
    with pytest.raises(DataFileError, match="x2_m"):
        load_bimorph(path)


# ---------------------------------------------------------------------------- Table 2


def test_forc_round_trips_table2():
    forc = load_forc()
    grid = np.arange(0.0, 61.0, 10.0)
    np.testing.assert_array_equal(forc.alpha_V, grid)
    np.testing.assert_array_equal(forc.beta_V, grid)
    y = forc.displacement_um
    assert y.shape == (7, 7)
    assert y[6, 6] == 855.76 and y[6, 0] == 62.012 and y[1, 0] == 9.3018 and y[0, 0] == 0.0
    assert y[4, 3] == 381.37 and y[5, 4] == 514.7
    upper = np.triu(np.ones((7, 7), bool), k=1)
    assert np.all(np.isnan(y[upper])) and not np.any(np.isnan(y[~upper]))


def test_forc_points_are_the_28_defined_cells():
    forc = load_forc(FORC_FILE)
    alpha, beta, y = forc.points()
    assert alpha.shape == beta.shape == y.shape == (28,)
    assert np.all(beta <= alpha)
    assert len(set(zip(alpha, beta))) == 28
    assert y[(alpha == 60) & (beta == 60)] == pytest.approx([855.76], abs=0)
    # the paper's data are quantised: every entry is an integer multiple of 3.10058 um (to the printed digits)
    assert np.allclose(y / 3.10058, np.round(y / 3.10058), atol=2e-3)


_HEADER = "alpha_V,beta_V=0,beta_V=10,beta_V=20"
_ROWS = ["0,0,,", "10,9.3,105.4,", "20,12.4,117.8,229.4"]


def _forc_file(tmp_path, header=_HEADER, rows=_ROWS):
    path = tmp_path / "edited_forc.csv"
    path.write_text("# a comment\n" + header + "\n" + "\n".join(rows) + "\n")
    return path


def test_forc_small_valid_file(tmp_path):
    forc = load_forc(_forc_file(tmp_path))
    assert forc.displacement_um[2, 1] == 117.8
    assert math.isnan(forc.displacement_um[1, 2])


@pytest.mark.parametrize(
    "header, rows, key, expected",
    [
        ("alpha,beta_V=0,beta_V=10,beta_V=20", _ROWS, "header", "alpha_V,beta_V="),
        ("alpha_V,beta=0,beta_V=10,beta_V=20", _ROWS, "'beta=0'", "beta_V=<number>"),
        ("alpha_V,beta_V=0,beta_V=x,beta_V=20", _ROWS, "'beta_V=x'", "beta_V=<number>"),
        ("alpha_V,beta_V=0,beta_V=20,beta_V=10", _ROWS, "header", "strictly ascending"),
        (_HEADER, ["0,0,,", "10,9.3,105.4,", "30,12.4,117.8,229.4"], "alpha_V", "must equal the beta_V grid"),
        (_HEADER, ["0,0,,", "10,9.3,105.4,", "20,12.4,117.8,229.4", "30,1,2,3"], "alpha_V", "must equal"),
        (_HEADER, ["0,0,,", "10,9.3,105.4,7.0", "20,12.4,117.8,229.4"],
         "row alpha_V=10 (line 4), column 'beta_V=20'", "above the diagonal"),
        (_HEADER, ["0,0,,", "10,9.3,,", "20,12.4,117.8,229.4"],
         "row alpha_V=10 (line 4), column 'beta_V=10'", "missing value"),
        (_HEADER, ["0,0,,", "10,9.3,105.4,", "20,12.4,abc,229.4"],
         "row alpha_V=20 (line 5), column 'beta_V=10'", "expected a number"),
        (_HEADER, ["0,0,,", "ten,9.3,105.4,", "20,12.4,117.8,229.4"], "column 'alpha_V'", "expected a number"),
        (_HEADER, ["0,0,,", "10,9.3,105.4", "20,12.4,117.8,229.4"], "row 2 (line 4)", "expected 4 cells"),
    ],
)
def test_forc_malformed_raises_naming_file_row_and_column(tmp_path, header, rows, key, expected):
    _assert_refused(load_forc, _forc_file(tmp_path, header, rows), key, expected)


def test_forc_empty_file(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("# only a comment\n\n")
    with pytest.raises(DataFileError, match="empty.csv.*header"):
        load_forc(path)
