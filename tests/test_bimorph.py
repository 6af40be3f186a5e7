"""Tests of the bimorph FE model against closed-form Euler-Bernoulli results."""

import dataclasses

import numpy as np
import pytest

from piezobench.models.bimorph import BimorphFE, mesh_nodes, piezo_constants
from piezobench.models.tables import load_bimorph

BETA_L = np.array([1.87510407, 4.69409113, 7.85475744, 10.99554073])  # clamped-free eigenvalues


@pytest.fixture(scope="module")
def spec():
    return load_bimorph()


def laminate(spec, c_piezo=None):
    """EI (N m^2), rhoA (kg/m) and piezo moment per volt (N m/V) of the patched section, by hand."""
    c_piezo = spec.piezo_youngs_modulus_Pa if c_piezo is None else c_piezo
    b, h, hp = spec.width_m, spec.core_thickness_m / 2, spec.piezo_thickness_m
    EI = spec.core_youngs_modulus_Pa * b * (2 * h) ** 3 / 12 + 2 * c_piezo * b * ((h + hp) ** 3 - h**3) / 3
    rhoA = b * (spec.core_density_kg_per_m3 * 2 * h + 2 * spec.piezo_density_kg_per_m3 * hp)
    moment = 2 * abs(spec.h31_N_per_C / spec.beta33_V_m_per_C) * b * (h + hp / 2)  # two layers, lever z_c
    return EI, rhoA, moment


def analytic_frequencies_hz(spec):
    EI, rhoA, _ = laminate(spec)
    return BETA_L**2 / (2 * np.pi * spec.length_m**2) * np.sqrt(EI / rhoA)


def test_hand_values_match_paper_notes(spec):
    EI, rhoA, moment = laminate(spec)
    # docs/model_notes.md#fe-checks quotes 4-5 significant digits: tolerances are half a unit of the last digit
    assert EI == pytest.approx(0.06134, rel=1e-4) and rhoA == pytest.approx(0.13637, rel=1e-4)
    assert moment == pytest.approx(1.81e-4, rel=3e-3)
    np.testing.assert_allclose(analytic_frequencies_hz(spec), [150.1, 940.8, 2634, 5162], rtol=5e-4)


def test_first_four_modes_match_analytic_at_16_elements(spec):
    # The Hermite-cubic error grows like (beta_n h)^4: measured 1.3e-7, 5e-6, 4e-5, 1.5e-4 for modes 1-4
    # at 16 elements, so 2e-4 (docs/model_notes.md#fe-checks) holds with margin for mode 4 only ~25 %.
    f = BimorphFE(spec, 16).natural_frequencies_hz(4)
    np.testing.assert_allclose(f, analytic_frequencies_hz(spec), rtol=2e-4)


def test_frequencies_converge_from_above(spec):
    # consistent-mass conforming FE: Rayleigh-Ritz upper bounds that fall monotonically with refinement.
    # The dense eigen-solver resolves relative frequencies to about 1e-8 (round-off of a matrix with
    # condition ~1e12, square-rooted), so an error's sign is asserted only where it is above that: up
    # to 16 elements (mode 1 at 16: +1.3e-7); at 32 elements mode 1 is within the noise (|error| ~1e-9).
    noise = 1e-8
    exact = analytic_frequencies_hz(spec)
    errors = np.array([BimorphFE(spec, n).natural_frequencies_hz(4) / exact - 1 for n in (4, 8, 16, 32)])
    assert np.all(errors[:3] > noise)
    assert np.all(errors[3] > -noise)
    assert np.all(np.diff(errors, axis=0) < noise)
    # rate about h^4 for a smooth mode: halving h divides the mode-1 error by ~16
    assert 10 < errors[1, 0] / errors[2, 0] < 20


def test_static_tip_per_volt_full_patch(spec):
    # constant moment over the beam: w(L) = M L^2 / (2 EI); the FE space contains the exact quadratic,
    # so only round-off remains (1e-9)
    EI, _, moment = laminate(spec)
    fe = BimorphFE(spec, 16)
    assert fe.static_tip_per_volt() == pytest.approx(moment * spec.length_m**2 / (2 * EI), rel=1e-9)
    assert fe.static_tip_per_volt() == pytest.approx(3.69e-6, rel=2e-3)  # docs/model_notes.md#fe-checks, 3 digits: 3.69 um/V


@pytest.mark.parametrize("x1, x2, n", [(10e-3, 30e-3, 16), (0.0, 25e-3, 9), (20e-3, 50e-3, 7)])
def test_static_tip_per_volt_partial_patch(spec, x1, x2, n):
    # curvature M/EI_lam on [x1, x2] and zero elsewhere (the bare core's EI then does not matter):
    # w(L) = int kappa (L - x) dx = (M / EI_lam) ((L - x1)^2 - (L - x2)^2) / 2. Nodes sit on x1 and x2 and the
    # exact solution is piecewise quadratic/linear, inside the Hermite space: exact up to round-off (1e-9).
    EI, _, moment = laminate(spec)
    L = spec.length_m
    fe = BimorphFE(dataclasses.replace(spec, x1_m=x1, x2_m=x2), n)
    assert np.any(np.isclose(fe.nodes_m, x1, rtol=0, atol=1e-15))
    assert np.any(np.isclose(fe.nodes_m, x2, rtol=0, atol=1e-15))
    expected = moment / EI * ((L - x1) ** 2 - (L - x2) ** 2) / 2
    assert fe.static_tip_per_volt() == pytest.approx(expected, rel=1e-9)


def test_tip_point_load(spec):
    # P L^3 / (3 EI): the cubic is in the Hermite space, exact up to round-off (1e-9)
    EI, _, _ = laminate(spec)
    fe = BimorphFE(spec, 16)
    load = np.zeros(fe.K.shape[0])
    load[fe.tip_dof] = 1.0
    assert np.linalg.solve(fe.K, load)[fe.tip_dof] == pytest.approx(spec.length_m**3 / (3 * EI), rel=1e-9)


def test_positive_voltage_bends_tip_up(spec):
    fe = BimorphFE(spec, 16)
    assert fe.static_tip_per_volt() > 0
    # constant moment: the load is a single moment M at the tip rotation DOF, nothing elsewhere (Eq 21c)
    _, _, moment = laminate(spec)
    expected = np.zeros_like(fe.load_per_volt)
    expected[fe.tip_dof + 1] = moment
    # interior nodes receive +M and -M from neighbouring elements: they cancel to round-off (1e-12 of M)
    np.testing.assert_allclose(fe.load_per_volt, expected, rtol=1e-12, atol=1e-12 * moment)


def test_open_circuit_reading(spec):
    # 5.8e10 read as c^D: c^E = 5.8e10 - h31^2/beta33 = 5.09e10. The hand EI ratio fixes both numbers
    # (f1 ~ sqrt(EI), gain ~ 1/EI) to FE accuracy (1e-6 at 16 elements for mode 1).
    piezo = piezo_constants(spec, "open_circuit")
    assert spec.piezo_youngs_modulus_Pa - piezo.c_E_Pa == pytest.approx(7.09e9, rel=1e-3)
    ratio = laminate(spec, piezo.c_E_Pa)[0] / laminate(spec)[0]
    short, open_ = BimorphFE(spec, 16), BimorphFE(spec, 16, ep_reading="open_circuit")
    f_ratio = open_.natural_frequencies_hz(1)[0] / short.natural_frequencies_hz(1)[0]
    gain_ratio = open_.static_tip_per_volt() / short.static_tip_per_volt()
    assert f_ratio == pytest.approx(np.sqrt(ratio), rel=1e-6)
    assert gain_ratio == pytest.approx(1 / ratio, rel=1e-9)
    assert 0.04 < 1 - f_ratio < 0.06  # "5 % lower f1"
    assert 0.10 < gain_ratio - 1 < 0.14  # "12 % higher gain"


def test_piezo_constants_short_circuit(spec):
    piezo = piezo_constants(spec)
    assert piezo.c_E_Pa == spec.piezo_youngs_modulus_Pa
    assert piezo.e31_C_per_m2 == pytest.approx(-15.08, rel=1e-3)
    assert piezo.e31_C_per_m2 / piezo.c_E_Pa == pytest.approx(-260e-12, rel=1e-2)  # d31, datasheet-like
    with pytest.raises(ValueError, match="ep_reading"):
        piezo_constants(spec, "clamped")


def test_matrices_symmetric_and_K_positive_definite(spec):
    fe = BimorphFE(dataclasses.replace(spec, x1_m=10e-3, x2_m=30e-3), 12)
    assert fe.M.shape == fe.K.shape == (36, 36) and fe.load_per_volt.shape == (36,)
    np.testing.assert_array_equal(fe.M, fe.M.T)
    np.testing.assert_array_equal(fe.K, fe.K.T)
    np.linalg.cholesky(fe.K)  # raises unless positive definite (clamped: no rigid-body modes)
    np.linalg.cholesky(fe.M)
    assert fe.tip_dof == 3 * 12 - 2


def test_axial_dofs_decoupled_for_symmetric_bimorph(spec):
    # ES = 0 and translational-only mass: no u-w coupling in M, K or the load (parallel drive: N_V = 0)
    fe = BimorphFE(spec, 16)
    assert fe.patched.ES == 0.0 and fe.patched.N_per_V == 0.0
    ax, be = np.ix_(fe.axial_dofs, fe.bending_dofs)
    assert np.all(fe.K[ax, be] == 0) and np.all(fe.M[ax, be] == 0)
    assert np.all(fe.load_per_volt[fe.axial_dofs] == 0)
    # the lowest modes are bending modes: no axial motion
    _, phi = fe.eigen(4)
    assert np.abs(phi[fe.axial_dofs]).max() < 1e-12 * np.abs(phi).max()


def test_eigen_mass_normalised_and_sorted(spec):
    fe = BimorphFE(spec, 8)
    omega, phi = fe.eigen()
    assert omega.shape == (24,) and phi.shape == (24, 24)
    assert np.all(np.diff(omega) > 0)
    # LAPACK's generalised eigh normalises to round-off; the eigenvalues span 1e7 (axial modes), hence an
    # absolute bound scaled by the largest one
    np.testing.assert_allclose(phi.T @ fe.M @ phi, np.eye(24), atol=1e-9)
    np.testing.assert_allclose(phi.T @ fe.K @ phi, np.diag(omega**2), rtol=1e-9, atol=1e-9 * omega[-1] ** 2)
    np.testing.assert_allclose(fe.natural_frequencies_hz(3), omega[:3] / (2 * np.pi))
    assert np.all(phi[fe.tip_dof, :4] > 0)
    with pytest.raises(ValueError):
        fe.eigen(0)


def test_mesh_nodes_on_patch_ends():
    nodes = mesh_nodes(50e-3, 16, 10e-3, 30e-3)
    assert nodes.size == 17 and nodes[0] == 0 and nodes[-1] == 50e-3 and np.all(np.diff(nodes) > 0)
    assert 10e-3 in nodes and 30e-3 in nodes
    np.testing.assert_allclose(mesh_nodes(50e-3, 16, 0.0, 50e-3), np.linspace(0, 50e-3, 17))
    with pytest.raises(ValueError, match="at least 3 elements"):
        mesh_nodes(50e-3, 2, 10e-3, 30e-3)
    with pytest.raises(ValueError, match="patch"):
        mesh_nodes(50e-3, 16, 30e-3, 10e-3)
