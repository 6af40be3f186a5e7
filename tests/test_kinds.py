"""Tests of testbench.kinds: the controller registry, and a new controller added in one module only.

The toy ``proportional`` kind below (V = k e, no canceller) is the whole of a new controller: its id, its
options with unit and range, its design, its report entry. Registering it is enough for a scenario to list
it, set its options in ``[controller_options.proportional]``, run it and export it; no other file changes.
"""

from dataclasses import dataclass

import numpy as np
import pytest

from piezobench.errors import ScenarioError
from piezobench.models.exact import round_significant
from piezobench.testbench import kinds
from piezobench.testbench.config import config_field
from piezobench.testbench.scenario import load_scenario


@dataclass(frozen=True)
class ProportionalOptions:
    """Options of the toy kind: its gain, V/um."""

    gain_V_per_um: float = config_field(0.02, "number", "V/um", 0.0, 1.0, open_low=True)


def _design(model, options: ProportionalOptions, fs_hz: float):
    import control as ct
    return ct.ss([[0.0]], [[0.0]], [[0.0]], [[options.gain_V_per_um]], 1.0 / fs_hz)


PROPORTIONAL = kinds.ControllerKind(
    id="proportional", summary="V = k (r - y_meas)", options=ProportionalOptions, design=_design,
    controller=lambda K: K, design_modules=(__name__,))

SCENARIO = """
controllers = ["proportional", "open_loop"]
duration_s = 0.05

[command]
type = "step"
amplitude_um = 10.0

[controller_options.proportional]
gain_V_per_um = 0.05
"""


@pytest.fixture
def proportional():
    kinds.register(PROPORTIONAL)
    yield PROPORTIONAL
    kinds.unregister(PROPORTIONAL.id)


def test_the_shipped_kinds_are_registered_in_order():
    assert kinds.ids() == ("hinf_cancel", "hinf_robust", "pi_double_lead", "open_loop", "cancel_only")
    assert kinds.default_ids() == ("hinf_cancel", "pi_double_lead", "open_loop")
    assert [k.id for k in kinds.kinds() if k.cancels] == ["hinf_cancel", "hinf_robust", "cancel_only"]
    assert [name for name, _ in kinds.complete_options(())] == ["hinf_cancel", "hinf_robust", "pi_double_lead",
                                                                 "cancel_only"]
    with pytest.raises(ValueError, match="registered already"):
        kinds.register(kinds.get("open_loop"))
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        kinds.block("nope", None)


def test_a_kind_registered_in_one_module_runs_through_a_scenario_end_to_end(proportional, tmp_path):
    from piezobench.testbench import runner
    from piezobench.testbench.interop import controller_plan
    path = tmp_path / "p.toml"
    path.write_text(SCENARIO)
    sc = load_scenario(path)
    assert sc.options("proportional") == ProportionalOptions(0.05)
    results = runner.run([sc])
    row = results.summary.set_index("controller").loc["proportional"]
    # a proportional loop on a plant of ~14 um/V: steady-state error 1 / (1 + k g0) of the step
    design = results.runs[0].design
    assert design.feedback["proportional"][3][0, 0] == round_significant(0.05)  # its canonical form (28 bits)
    expected = 10.0 / (1.0 + 0.05 * design.g0_um_per_V)
    assert abs(results.series("p", "proportional")["y_um"].iloc[-200:].mean() - (10.0 - expected)) < 0.05 * 10.0
    assert np.isfinite(row["rms_voltage_V"])
    plan = controller_plan(sc, "proportional", design)
    assert plan.feedback and plan.canceller is None and plan.D == round_significant(0.05)  # what the loop runs


def test_a_kinds_options_are_checked_like_any_key(proportional, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO.replace("0.05\n", "2.0\n"))
    with pytest.raises(ScenarioError, match=r"bad.toml: controller_options.proportional.gain_V_per_um: found 2 V/um, "
                                            r"expected a value in \(0, 1\] V/um"):
        load_scenario(path)


def test_a_scenario_built_in_code_gets_the_default_set_and_options():
    from dataclasses import replace

    from piezobench.testbench.scenario import scenario_from_mapping, validate
    sc = scenario_from_mapping({"command": {"type": "step", "amplitude_um": 10.0}}, name="inline")
    bare = validate(replace(sc, controllers=(), controller_options=()))
    assert bare.controllers == kinds.default_ids() and bare.controller_options == sc.controller_options
    assert bare.options("hinf_cancel").order == 7


def test_a_kind_outside_the_default_set_is_designed_only_for_the_scenarios_that_run_it():
    # hinf_robust's synthesis costs seconds per plant configuration: a design set makes the default kinds
    # and the listed ones, so a scenario that does not run it does not pay for it
    everything = kinds.complete_options(())
    assert "hinf_robust" in dict(everything)
    assert "hinf_robust" not in dict(kinds.designed_options(everything, ("hinf_cancel", "open_loop")))
    assert "hinf_robust" in dict(kinds.designed_options(everything, ("hinf_robust",)))
    assert [name for name, _ in kinds.complete_options((), ids=())] == [
        k.id for k in kinds.kinds() if k.options is not None and k.default]
