"""Tests of testbench.kinds.hinf_robust: the H-infinity loop that stays stable when the beam's modes move.

Judged on the truth (the 4-mode FE beam), never on the design model it was designed on: nominally with 0 and
1 sample of computation delay, at the corners of the robustness sweep's set (``sweeps/robust_step.toml``), and
end to end by a reduced sweep.
"""

import math

import numpy as np
import pytest

from piezobench.models.plant import build_plant
from piezobench.testbench.loopanalysis import loop_margins
from piezobench.testbench.sweep import sample_plant

FS_HZ = 20000.0


@pytest.fixture(scope="module")
def robust(default_design):
    """The robust design's discrete controller and the truth plant."""
    return default_design.designs["hinf_robust"].K_d, build_plant()


def _truth_G(modal):
    return modal.state_space(unit="um")


@pytest.mark.parametrize("delay", [0, 1])
def test_the_loop_is_stable_on_the_truth_with_the_documented_margins(robust, delay):
    K_d, truth = robust
    m = loop_margins(_truth_G(truth.modal), K_d, FS_HZ, delay)
    assert m["closed_loop_stable"] and m["max_pole_magnitude"] < 1.0
    # the minimum every design of the testbench states on the truth with its delay (docs/design_notes.md,
    # "PI + double-lead re-tune"): 6 dB and 15 deg; measured 13.4-13.8 dB and 55-58 deg, so the bound is
    # not a snapshot but the documented floor
    assert m["gain_margin_db"] >= 6.0 and m["gain_margin_db_poles"] >= 6.0
    assert m["phase_margin_deg"] >= 15.0


CORNERS = [(f1, f2, zeta, gain) for f1 in (-10.0, 10.0) for f2 in (-10.0, 0.0, 10.0) for zeta in (0.005, 0.03)
           for gain in (-10.0, 10.0)]


@pytest.mark.parametrize("delay", [0, 1])
def test_the_loop_stays_stable_at_the_corners_of_the_sweep(robust, delay):
    """Mode 1 at -10 % and +10 % (the paper's loop is unstable at -10 % for any damping below 1.5 %), mode 2
    at -10 %, 0, +10 %, every mode's damping at 0.5 % and 3 %, the gain at -10 % and +10 %."""
    K_d, truth = robust
    worst = 0.0
    for f1, f2, zeta, gain in CORNERS:
        values = {"frequency_pct_1": f1, "frequency_pct_2": f2, "frequency_pct_3": 0.0, "frequency_pct_4": 0.0,
                  "damping": zeta, "static_gain_pct": gain}
        modal, _ = sample_plant(truth, values)
        worst = max(worst, loop_margins(_truth_G(modal), K_d, FS_HZ, delay)["max_pole_magnitude"])
    assert worst < 1.0


def test_the_paper_loop_is_unstable_where_the_robust_one_is_not(default_design, robust):
    """The known answer the design answers (issue 19): mode 1 at -10 %, damping 0.5 %."""
    _, truth = robust
    modal, _ = sample_plant(truth, {"frequency_pct_1": -10.0, "frequency_pct_2": 0.0, "frequency_pct_3": 0.0,
                                    "frequency_pct_4": 0.0, "damping": 0.005})
    paper = loop_margins(_truth_G(modal), default_design.designs["hinf_cancel"].K_d, FS_HZ, 1)
    assert not paper["closed_loop_stable"]


def test_the_design_model_first_mode_is_moved_below_the_range(default_design):
    """The shaped problem: mode 1 13 % low (the harmless side of a +-10 % shift), mode 2 where it was."""
    from piezobench.testbench.kinds.hinf_robust import RobustHinfOptions, shaped_design_model
    modal = default_design.model.modal
    G = shaped_design_model(modal, RobustHinfOptions().mode1_low_pct)
    poles_hz = np.sort(np.abs(G.poles()))[::2] / (2 * math.pi)
    np.testing.assert_allclose(poles_hz, [0.87 * modal.frequencies_hz[0], modal.frequencies_hz[1]], rtol=1e-9)
    # the static gain is kept (calibrated to it): 1e-9 relative, far above float round-off of the sum
    assert float(np.real(G.dcgain())) == pytest.approx(modal.static_gain_m_per_V * 1e6, rel=1e-9)


@pytest.mark.slow
def test_a_reduced_sweep_meets_the_yield_and_the_nominal_settling(tmp_path):
    """40 samples of ``sweeps/robust_step.toml`` (one sample of delay) and its base scenario.

    The bound: with a true yield of 99 % (issue 19's target), 38 or more of 40 runs pass with probability
    P(X >= 38) = 0.99^40 + 40 0.01 0.99^39 + 780 0.01^2 0.99^38 = 0.992 (binomial), so demanding >= 38 fails a
    design that meets the target less than 1 % of the time, while a loop of the paper's 59.5 % passes it with
    probability ~1e-7.
    """
    import piezobench
    from piezobench.testbench.sweep import run_sweep
    from piezobench.testbench.sweepreport import yields
    table = run_sweep("robust_step", out_dir=tmp_path / "sweep", samples=40, workers=1, progress=False)
    row = yields(table, ["hinf_robust"]).iloc[0]
    assert row["runs"] == 40
    assert row["passed"] >= 38
    summary = piezobench.run("robust_step_100um").summary  # the shipped scenario, by name
    nominal = summary[summary["controller"] == "hinf_robust"].iloc[0]
    assert nominal["stable"] and nominal["settling_time_s"] <= 0.035  # issue 19's nominal target
