"""The paper's own controller (Eq 37 K(s)) on the beam it was designed for: simulation vs linear prediction.

scenarios/extra/paper_controller.toml runs K(s) behind the canceller on the beam its notches imply
(103.1 / 647.3 Hz, 15 um/V, damping 4.5 % / 2.5 %). The project's linear prediction is the sampled loop of
the truth's linear model and the Tustin-discretised K, without hysteresis: the canceller exact.
"""

from pathlib import Path

import control as ct
import numpy as np
import pytest

from piezobench.testbench.truth import build_truth
from piezobench.testbench.design import design_controllers
from piezobench.testbench.discretise import tustin_ss
from piezobench.testbench.runner import run_suite
from piezobench.testbench.scenario import load_scenario
from piezobench.testbench.scoring import overshoot_pct, settling

pytestmark = pytest.mark.slow

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "extra" / "paper_controller.toml"


def test_paper_controller_is_slower_than_its_linear_prediction_by_the_cancellation_error(tmp_path):
    sc = load_scenario(SCENARIO)
    summary = run_suite([SCENARIO], out_dir=tmp_path, progress=False).set_index("controller")
    design = design_controllers(sc.plant, sc.loop_rate_hz)
    spec, dt = sc.controller_spec("paper_K"), sc.loop_period_s
    G = ct.sample_system(build_truth(design.plant).modal.state_space(unit="um"), dt, "zoh")
    T = ct.feedback(G * tustin_ss(spec.num, spec.den, dt), 1)
    assert np.max(np.abs(T.poles())) < 1.0  # the paper's K stabilises the beam it was designed for
    t = np.arange(int(0.4 / dt)) * dt
    y = np.squeeze(ct.forced_response(T, t, 100.0 * np.ones_like(t)).outputs)
    linear = settling(t, y, 0.0, 100.0, 100.0)
    # the linear loop meets the paper's "within 0.05 s" (38.65 ms, 5.4 % overshoot; K has no integrator, so
    # it ends 0.26 % short of the command: 1 / (1 + 15 um/V x 25.5 V/um))
    assert linear.verified and linear.time_s < 0.05 and overshoot_pct(t, y, 0.0, 100.0, 100.0) < 10.0
    simulated = summary.loc["paper_K"]
    # with the hysteresis the canceller's 20 V table is off on the first rise (8 % of the effective voltage),
    # which the loop must then correct: slower and more overshoot than predicted, but within 2x
    assert linear.time_s < simulated["settling_time_s"] < 2.0 * linear.time_s
    assert simulated["overshoot_pct"] > overshoot_pct(t, y, 0.0, 100.0, 100.0)
