"""The plant FMU's modelDescription.xml says what V_eff and polarization_term are, with creep on and off,
and the FMU's outputs are what it says."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from piezobench.fmus.export import export_fmu
from piezobench.models.plant import build_plant

CREEP_PCT_PER_DECADE = 1.5
STEP_S = 5e-5
V_STEP = 30.0


@pytest.fixture(scope="module")
def creep_fmu(tmp_path_factory):
    return export_fmu(build_plant(creep_pct_per_decade=CREEP_PCT_PER_DECADE),
                      tmp_path_factory.mktemp("creep") / "BimorphPlant.fmu")


def _descriptions(path) -> dict[str, str]:
    return {v.name: v.description for v in read_model_description(str(path)).modelVariables}


def _held_step(path, creep_pct: float, hysteresis: bool) -> dict:
    """V = 30 V held from t = 0 for 0.1 s: V_eff, polarization_term and V_applied after each step."""
    inputs = np.array([(0.0, V_STEP)], dtype=[("time", float), ("V", float)])
    return simulate_fmu(str(path), start_values={"creep_pct_per_decade": creep_pct, "hysteresis": hysteresis},
                        input=inputs, output=["V_eff", "polarization_term", "V_applied"], step_size=STEP_S,
                        output_interval=STEP_S, stop_time=0.1)


def test_the_descriptions_say_what_the_outputs_are_with_creep_on_and_off(creep_fmu):
    described = _descriptions(creep_fmu)
    v_eff, term = described["V_eff"], described["polarization_term"]
    assert "creep off" in v_eff and "0.5 h_p alphaP(V) (Eq 23)" in v_eff
    assert "creep on" in v_eff and "includes the creep" in v_eff
    assert term.startswith("V_eff - V_applied") and "creep off the hysteretic part" in term
    assert "creep on that part plus the creep's part" in term
    assert "through the creep when it is on" in described["hysteresis"]


@pytest.mark.parametrize("hysteresis", [False, True])
def test_with_creep_on_v_eff_and_polarization_term_include_the_creep(creep_fmu, hysteresis):
    relaxed = _held_step(creep_fmu, 0.0, hysteresis)  # creep off: the Preisach output, held
    creeping = _held_step(creep_fmu, CREEP_PCT_PER_DECADE, hysteresis)
    u = relaxed["V_eff"][-1]
    assert np.all(relaxed["V_eff"][1:] == u)  # creep off: constant over a held input
    if not hysteresis:
        assert u == V_STEP and np.all(relaxed["polarization_term"] == 0.0)
    for r in (relaxed, creeping):
        assert np.array_equal(r["polarization_term"], r["V_eff"] - r["V_applied"])  # V_eff - V_applied, exactly
    # creep on: V_eff starts below u and creeps up by the log law, gamma V_eff(0.1 s) per decade of time
    # (docs/physics_notes.md#creep; the log-spaced relaxations follow it to ~0.1 % between 10 ms and 0.1 s)
    v = creeping["V_eff"]
    at = {t: v[int(round(t / STEP_S)) - 1] for t in (0.01, 0.1)}
    assert v[1] < at[0.01] < at[0.1] < u
    assert at[0.1] - at[0.01] == pytest.approx(CREEP_PCT_PER_DECADE / 100 * at[0.1], rel=0.02)
    # so polarization_term carries the creep too, even with the hysteresis off: at 0.1 s the creep still
    # holds back ~4 % of u (about gamma x the 3 decades up to the slowest relaxation, 100 s), over 1 V here
    assert creeping["polarization_term"][-1] < relaxed["polarization_term"][-1] - 0.5
