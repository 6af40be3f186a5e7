"""Tests of the modal plant (Eqs 24-27)."""

import control
import numpy as np
import pytest

from piezobench.models.bimorph import BimorphFE
from piezobench.models.modal import ModalPlant, dc_gain_error, default_damping, modal_plant
from piezobench.models.tables import load_bimorph


@pytest.fixture(scope="module")
def fe():
    return BimorphFE(load_bimorph(), 16)


def cantilever_mode1_shares():
    """Share of the static tip deflection carried by mode 1 of a uniform cantilever, from the exact mode.

    Returns (tip moment, tip force): phi(L) phi'(L) / (beta^4 L^3) / (1/2) and phi(L)^2 / (beta L)^4 / (1/3)
    for the mode normalised to int phi^2 dx = L.
    """
    bl = 1.87510407
    sigma = (np.sinh(bl) - np.sin(bl)) / (np.cosh(bl) + np.cos(bl))
    phi_L = np.cosh(bl) - np.cos(bl) - sigma * (np.sinh(bl) - np.sin(bl))  # = 2
    dphi_L = bl * (np.sinh(bl) + np.sin(bl) - sigma * (np.cosh(bl) - np.cos(bl)))  # L phi'(L)
    return 2 * phi_L * dphi_L / bl**4, 3 * phi_L**2 / bl**4


def test_all_bending_modes_recover_static_gain(fe):
    # spectral expansion of K^-1: sum over all modes of phi phi^T / w^2; the axial modes carry no tip
    # motion, so the bending modes alone give the static gain (1e-6; measured ~1e-10, round-off of eigh)
    plant = modal_plant(fe, n_modes=None)
    assert plant.n_modes == 2 * 16  # (w, w_x) per free node; the 16 axial modes are skipped
    assert plant.static_gain_m_per_V == pytest.approx(fe.static_tip_per_volt(), rel=1e-6)


def test_modal_frequencies_are_fe_eigenvalues(fe):
    plant = modal_plant(fe, 4)
    # modal_plant solves the full pencil, natural_frequencies_hz(4) a subset (another LAPACK driver); with
    # w^2 spanning 2e7 (f up to 654 kHz) they agree to eps * 2e7 ~ 1e-9 in w^2 (measured 5e-10 in f)
    np.testing.assert_allclose(plant.frequencies_hz, fe.natural_frequencies_hz(4), rtol=1e-8)
    np.testing.assert_array_equal(plant.damping, default_damping(4))
    assert plant.damping[0] == 0.015 and np.all(plant.damping[1:] == 0.01)
    assert np.all(plant.mode_gains_m_per_V > 0)  # tip moment: phi(L) phi'(L) > 0 for every cantilever mode


def test_state_space_dc_gain_and_structure(fe):
    plant = modal_plant(fe, 4)
    sys_m, sys_um = plant.state_space(), plant.state_space("um")
    assert sys_m.nstates == 8 and sys_m.ninputs == 1 and sys_m.noutputs == 1
    assert control.dcgain(sys_m) == pytest.approx(plant.static_gain_m_per_V, rel=1e-12)
    assert control.dcgain(sys_um) == pytest.approx(1e6 * plant.static_gain_m_per_V, rel=1e-12)
    # the scaled realization has the same transfer function as Eq 27's (A, B, C)
    eq27 = control.ss(plant.A, plant.B, plant.C, 0)
    w = 2 * np.pi * np.logspace(0, 4, 50)
    np.testing.assert_allclose(sys_m(1j * w), eq27(1j * w), rtol=1e-9)
    assert np.abs(sys_um.A).max() < 10 * np.max(plant.omega)  # entries of order w, not w^2
    poles = np.sort_complex(control.poles(sys_m))
    wn = np.sort(np.abs(poles))
    np.testing.assert_allclose(wn[::2], 2 * np.pi * plant.frequencies_hz, rtol=1e-9)
    with pytest.raises(ValueError, match="unit"):
        plant.state_space("mm")


def test_one_mode_truncation_dc_error(fe):
    # The piezo load is a pure tip moment (constant moment over a full patch). Mode 1 then carries
    # 2 phi(L) L phi'(L) / (beta1 L)^4 = 89.1 % of the static tip deflection (the ~97 % often quoted is the
    # tip-FORCE share, 3 phi(L)^2 / (beta1 L)^4). FE and exact mode agree to FE accuracy (mode 1 ~1e-6).
    moment_share, force_share = cantilever_mode1_shares()
    assert force_share == pytest.approx(0.9707, abs=1e-4)
    error_1 = dc_gain_error(fe, 1)
    assert error_1 == pytest.approx(1 - moment_share, rel=1e-4)
    assert 0.10 < error_1 < 0.12
    errors = [dc_gain_error(fe, n) for n in (1, 2, 4, 8)]
    assert all(e > 0 for e in errors)  # every mode adds a positive share: the truncated plant is too soft
    assert np.all(np.diff(errors) < 0)
    assert errors[2] < 0.01  # 4 modes: 0.8 %


def test_one_mode_tip_force_share_from_fe_modes(fe):
    # the same mass-normalised FE modes with a tip force reproduce the textbook 97 % share (FE: ~1e-6)
    omega, phi = fe.eigen(1)
    load = np.zeros_like(fe.load_per_volt)
    load[fe.tip_dof] = 1.0
    share = phi[fe.tip_dof, 0] ** 2 / omega[0] ** 2 / np.linalg.solve(fe.K, load)[fe.tip_dof]
    assert share == pytest.approx(cantilever_mode1_shares()[1], rel=1e-4)


def test_truncated_and_with_gain(fe):
    plant = modal_plant(fe, 4)
    two = plant.truncated(2)
    np.testing.assert_array_equal(two.frequencies_hz, plant.frequencies_hz[:2])
    np.testing.assert_array_equal(two.mode_gains_m_per_V, plant.mode_gains_m_per_V[:2])
    scaled = plant.with_gain(14.3e-6)
    assert scaled.static_gain_m_per_V == pytest.approx(14.3e-6, rel=1e-12)
    np.testing.assert_allclose(scaled.mode_gains_m_per_V / plant.mode_gains_m_per_V,
                               14.3e-6 / plant.static_gain_m_per_V, rtol=1e-12)
    for n in (0, 5):
        with pytest.raises(ValueError, match="n must be"):
            plant.truncated(n)
    for bad in (0.0, -1e-6, np.nan):
        with pytest.raises(ValueError, match="static_gain_m_per_V"):
            plant.with_gain(bad)


def test_calibrated_hits_frequencies_and_gain(fe):
    plant = modal_plant(fe, 2)
    measured = np.array([103.1, 647.3])  # the modes the paper's controller notches (docs/model_notes.md#paper-beam)
    cal = plant.calibrated(frequencies_hz=measured, damping=[0.02, 0.012], static_gain_m_per_V=15e-6)
    np.testing.assert_array_equal(cal.frequencies_hz, measured)
    np.testing.assert_array_equal(cal.damping, [0.02, 0.012])
    assert cal.static_gain_m_per_V == pytest.approx(15e-6, rel=1e-12)
    assert control.dcgain(cal.state_space("um")) == pytest.approx(15.0, rel=1e-12)
    # frequencies alone keep b_i = g_i w_i^2 (the modal force and tip shape)
    shifted = plant.calibrated(frequencies_hz=measured)
    np.testing.assert_allclose(shifted.mode_gains_m_per_V * measured**2,
                               plant.mode_gains_m_per_V * plant.frequencies_hz**2, rtol=1e-12)
    # and the global gain factor keeps the ratio of the b_i
    b_cal = cal.mode_gains_m_per_V * measured**2
    b_fe = plant.mode_gains_m_per_V * plant.frequencies_hz**2
    assert b_cal[1] / b_cal[0] == pytest.approx(b_fe[1] / b_fe[0], rel=1e-12)
    # nothing requested: unchanged
    same = plant.calibrated()
    np.testing.assert_array_equal(same.mode_gains_m_per_V, plant.mode_gains_m_per_V)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"frequencies_hz": [100.0]}, "frequencies_hz"),
        ({"frequencies_hz": [100.0, -600.0]}, "frequencies_hz"),
        ({"frequencies_hz": [100.0, np.inf]}, "frequencies_hz"),
        ({"damping": [0.01, 0.01, 0.01]}, "damping"),
        ({"damping": [0.01, -0.01]}, "damping"),
        ({"static_gain_m_per_V": 0.0}, "static_gain_m_per_V"),
        ({"static_gain_m_per_V": -1e-6}, "static_gain_m_per_V"),
    ],
)
def test_calibrated_bad_arguments(fe, kwargs, name):
    with pytest.raises(ValueError, match=name):
        modal_plant(fe, 2).calibrated(**kwargs)


@pytest.mark.parametrize(
    "fields, name",
    [
        (([150.0, 940.0], [0.01], [1e-6, 1e-7]), "damping"),
        (([150.0, 0.0], [0.01, 0.01], [1e-6, 1e-7]), "frequencies_hz"),
        (([150.0, 940.0], [0.01, 0.01], [1e-6]), "mode_gains_m_per_V"),
        (([], [], []), "frequencies_hz"),
    ],
)
def test_modal_plant_validates_fields(fields, name):
    with pytest.raises(ValueError, match=name):
        ModalPlant(*fields)


def test_modal_plant_bad_n_modes(fe):
    with pytest.raises(ValueError, match="n_modes"):
        modal_plant(fe, 0)
    with pytest.raises(ValueError, match="n_modes"):
        modal_plant(fe, 33)
    with pytest.raises(ValueError, match="damping"):
        modal_plant(fe, 2, damping=[0.01])


def test_plant_arrays_are_read_only(fe):
    plant = modal_plant(fe, 2)
    with pytest.raises(ValueError):
        plant.frequencies_hz[0] = 1.0
