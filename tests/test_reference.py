"""Tests of models.reference: exact zero-order-hold stepping of the modal plant."""

import math

import numpy as np
import pytest

from piezobench.models.plant import build_plant
from piezobench.models.reference import ReferencePlant


@pytest.fixture(scope="module")
def spec():
    return build_plant(n_modes=2)


def analytic_step(spec, V_eff, t):
    """Sum of each mode's analytic step response, y_i = g_i V (1 - e^{-zeta w t}(cos wd t + zeta w / wd sin wd t))."""
    m = spec.modal
    y = 0.0
    for f, zeta, g in zip(m.frequencies_hz, m.damping, m.mode_gains_m_per_V):
        w = 2 * math.pi * f
        wd = w * math.sqrt(1 - zeta ** 2)
        y += g * V_eff * (1 - math.exp(-zeta * w * t) * (math.cos(wd * t) + zeta * w / wd * math.sin(wd * t)))
    return y


@pytest.mark.parametrize("h", [1e-6, 5e-5, 1.3e-3])
def test_step_response_is_exact_for_any_step_size(spec, h):
    plant = ReferencePlant(spec, hysteresis=False)
    n = int(round(0.02 / h))
    for k in range(1, n + 1):
        tip, _ = plant.do_step(10.0, h)
    # exact ZOH: no discretisation error, only rounding of the matrix exponential (~1e-12 relative)
    assert tip == pytest.approx(analytic_step(spec, 10.0, n * h), rel=1e-9)


def test_two_half_steps_equal_one_step(spec):
    a, b = ReferencePlant(spec), ReferencePlant(spec)
    a.do_step(30.0, 1e-3)
    b.do_step(30.0, 5e-4)
    b.do_step(30.0, 5e-4)
    assert a.tip_m == pytest.approx(b.tip_m, rel=1e-12)


def test_static_response_reproduces_table2(spec):
    # hold each voltage for 1 s (>> 1 / (zeta w1) = 70 ms): the tip settles on g V_eff
    plant = ReferencePlant(spec)
    plant.do_step(60.0, 1.0)
    tip, V_eff = plant.do_step(60.0, 1.0)
    assert tip * 1e6 == pytest.approx(855.76, abs=1e-3)
    plant.do_step(20.0, 1.0)
    tip, _ = plant.do_step(20.0, 1.0)
    assert tip * 1e6 == pytest.approx(331.76, abs=1e-3)


def test_hysteresis_off_is_the_linear_plant(spec):
    plant = ReferencePlant(spec, hysteresis=False)
    plant.do_step(30.0, 1.0)
    tip, V_eff = plant.do_step(30.0, 1.0)
    assert V_eff == 30.0
    assert tip == pytest.approx(30.0 * spec.static_gain_m_per_V, rel=1e-9)


@pytest.mark.parametrize("V, h", [(math.nan, 1e-4), (1.0, 0.0), (1.0, -1e-4), (1.0, math.inf)])
def test_bad_input_raises(spec, V, h):
    with pytest.raises(ValueError):
        ReferencePlant(spec).do_step(V, h)


def test_reset(spec):
    plant = ReferencePlant(spec)
    first = [plant.do_step(v, 5e-5)[0] for v in np.linspace(0, 40, 50)]
    plant.reset()
    assert [plant.do_step(v, 5e-5)[0] for v in np.linspace(0, 40, 50)] == first
