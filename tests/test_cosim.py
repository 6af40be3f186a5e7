"""The co-simulation master (testbench/cosim.py): run_loop and FmuPlant, end to end.

Tolerances.
* FMU against ``models.reference.ReferencePlant`` in the same closed loop: per step the two
  agree to ~1e-14 of the output range (tests/test_fmu.py: closed-form 2x2 blocks vs expm,
  the same Preisach algorithm in C and Python). The closed loops are stable, so such
  differences are not amplified; 1e-9 of the range (0.86 nm of the 855.76 um Table-2 range,
  6e-8 V of the 60 V input range) leaves five orders of magnitude. The sensor's 0.1 um
  quantiser could turn a 1e-11 um difference into a 0.1 um one only if a reading fell
  within 1e-11 um of a rounding boundary: probability ~1e-10 per sample, ~1e-6 per run.
* Loop-level performance bands are derived where they are stated (settling band: 2 % of
  the step, the paper's criterion; open-loop envelopes: the modal step response).
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from piezobench.testbench.truth import build_truth
from piezobench.models.preisach import PreisachOperator
from piezobench.models.reference import ReferencePlant
from piezobench.testbench.blocks import Amplifier, Sensor
from piezobench.testbench.cosim import LOOP_COLUMNS, FmuError, FmuPlant, Loop, loop_frame, run_loop

DT = 5e-5          # 20 kHz loop
T_STEP = 0.005     # the step starts at 5 ms, as in scenarios/paper/step_100um.toml
STEP_UM = 100.0


def _step_reference(duration_s, amplitude_um=STEP_UM):
    n = int(round(duration_s / DT))
    return np.where(np.arange(n) * DT >= T_STEP - DT / 2, amplitude_um, 0.0)


def _rich_reference(n=4000):
    """A 100 um step, then a 20 Hz sine over most of the range: reversals and minor loops."""
    t = np.arange(n) * DT
    r = np.where(t >= T_STEP, STEP_UM, 0.0)
    late = t >= 0.05
    r[late] = 300.0 + 200.0 * np.sin(2 * np.pi * 20.0 * (t[late] - 0.05))
    return r


def _blocks(n, **sensor):
    """Fresh sensor (the default 0.05 um RMS noise, 0.1 um resolution, seed 1) and amplifier (0-60 V)."""
    return Sensor(DT, n, **sensor), Amplifier(DT)


def _range_um(design):
    # the truth's output range: static gain times the 60 V input range (855.76 um, Table 2)
    ev = build_truth(design.plant).everett
    return build_truth(design.plant).static_gain_m_per_V * 1e6 * (ev.input_max_V - ev.input_min_V)


@pytest.fixture
def fmu(plant_fmu_path, default_design):
    with FmuPlant(plant_fmu_path, hysteresis=default_design.plant.hysteresis) as plant:
        yield plant


def _run(plant, design, name, r, **sensor):
    sensor_block, amp = _blocks(len(r), **sensor)
    return run_loop(plant, design.controller(name), sensor_block, amp, r, DT)


# ------------------------------------------------------------------------------------------
# the loop's output
# ------------------------------------------------------------------------------------------

def test_dataframe_columns_units_and_alignment(fmu, default_design):
    r = _rich_reference(1200)
    df = _run(fmu, default_design, "hinf_cancel", r)
    assert tuple(df.columns) == LOOP_COLUMNS == ("t_s", "r_um", "y_um", "y_meas_um", "V_hat_V", "V_cmd_V", "V_V",
                                                 "V_eff_V")
    assert len(df) == len(r)
    assert df.attrs["wall_s"] > 0
    np.testing.assert_array_equal(df.t_s.to_numpy(), np.arange(len(r)) * DT)
    np.testing.assert_array_equal(df.r_um.to_numpy(), r)
    assert np.all(np.isfinite(df.to_numpy()))
    # replay the recorded V open loop on the same FMU: y_um[k] is y(t_k) in um, read before
    # V_V[k] is held over [t_k, t_k+1]; V_eff_V[k] is the effective voltage over that step
    fmu.reset()
    tip, veff = zip(*(fmu.do_step(v, DT) for v in df.V_V))
    assert df.y_um.iloc[0] == 0.0
    np.testing.assert_array_equal(df.y_um.to_numpy()[1:], np.array(tip[:-1]) * 1e6)
    np.testing.assert_array_equal(df.V_eff_V.to_numpy(), np.array(veff))
    # y_meas_um is the sensor's reading of y_um (um): within the quantiser's half-step plus 6 sigma of noise
    assert np.abs(df.y_meas_um - df.y_um).max() < 0.05 + 6 * 0.05
    # the amplifier output is the clamped command (no slew limit by default)
    np.testing.assert_array_equal(df.V_V.to_numpy(), np.clip(df.V_cmd_V.to_numpy(), 0.0, 60.0))


def test_v_hat_is_the_command_without_a_canceller(fmu, default_design):
    for name in ("pi_double_lead", "open_loop"):
        df = _run(fmu, default_design, name, _step_reference(0.02))
        np.testing.assert_array_equal(df.V_hat_V.to_numpy(), df.V_cmd_V.to_numpy())
    # cancel_only: V_hat = r / g0 (the feed-forward's linear part), the command differs from it
    df = _run(fmu, default_design, "cancel_only", _step_reference(0.02))
    np.testing.assert_array_equal(df.V_hat_V.to_numpy(), df.r_um.to_numpy() * (1.0 / default_design.g0_um_per_V))
    assert np.abs(df.V_cmd_V - df.V_hat_V).max() > 0.1


@pytest.mark.parametrize("delay", [0, 2])
def test_chunked_loop_equals_the_one_shot_loop_exactly(fmu, default_design, monkeypatch, delay):
    # tiny chunks (7 samples) and tiny noise blocks (5 draws): the delay line, every block's state and
    # the sensor's noise sequence carry over chunk boundaries, so the run is the same to the last bit;
    # a sink sees the chunks in order, and a callable reference gives what the array does
    import piezobench.testbench.blocks as blocks
    r = _rich_reference(1200)
    one_shot = run_loop(fmu, default_design.controller("hinf_cancel"), *_blocks(len(r)), r, DT,
                        computation_delay_samples=delay, chunk_samples=len(r))
    monkeypatch.setattr(blocks, "NOISE_BLOCK_SAMPLES", 5)
    chunked = run_loop(fmu, default_design.controller("hinf_cancel"), *_blocks(len(r)), r, DT,
                       computation_delay_samples=delay, chunk_samples=7)
    pd.testing.assert_frame_equal(chunked, one_shot, check_exact=True)
    seen = []
    wall = run_loop(fmu, default_design.controller("hinf_cancel"), *_blocks(len(r)),
                    lambda t: np.interp(t, np.arange(len(r)) * DT, r), DT, computation_delay_samples=delay,
                    n_samples=len(r), sink=seen.append, chunk_samples=7)
    assert wall > 0 and [len(c["t_s"]) for c in seen] == [7] * (len(r) // 7) + [len(r) % 7]
    streamed = pd.DataFrame({c: np.concatenate([chunk[c] for chunk in seen]) for c in LOOP_COLUMNS})
    pd.testing.assert_frame_equal(streamed, one_shot, check_exact=True, check_like=False)


@pytest.mark.parametrize("delay", [0, 2])
def test_a_loop_advanced_in_segments_is_the_loop_in_one_piece(fmu, default_design, delay):
    # how the runner extends a step's record: the blocks, the delay line and the plant carry over from one
    # advance to the next, so segments of 333, 1 and 866 samples give the one-piece run to the last bit
    r = _rich_reference(1200)
    one_piece = run_loop(fmu, default_design.controller("hinf_cancel"), *_blocks(len(r)), r, DT,
                         computation_delay_samples=delay)
    loop = Loop(fmu, default_design.controller("hinf_cancel"), *_blocks(len(r)), DT, delay)
    chunks = []
    for n in (333, 1, 866):
        loop.advance(lambda t: np.interp(t, np.arange(len(r)) * DT, r), n, chunks.append)
    assert loop.samples == len(r)
    pd.testing.assert_frame_equal(loop_frame(chunks, loop), one_piece, check_exact=True)
    with pytest.raises(ValueError, match="noise sequence has 1200 samples"):
        loop.advance(r, 1, chunks.append)  # the sensor's sequence is used up


@pytest.mark.parametrize("delay", [1, 3])
def test_computation_delay_shifts_the_applied_command(default_design, delay):
    # open loop: the command does not depend on the measurement, so a delay of d samples must give
    # exactly the undelayed run's applied voltage shifted by d samples, 0 V (the amplifier's initial
    # output) before that, and the plant's response shifted by the same d samples
    r = _rich_reference(2000)
    plant = ReferencePlant(build_truth(default_design.plant))
    base = run_loop(plant, default_design.controller("open_loop"), *_blocks(len(r)), r, DT)
    late = run_loop(plant, default_design.controller("open_loop"), *_blocks(len(r)), r, DT,
                    computation_delay_samples=delay)
    np.testing.assert_array_equal(late.V_cmd_V, base.V_cmd_V)      # computed at the same samples
    np.testing.assert_array_equal(late.V_V.to_numpy()[delay:], base.V_V.to_numpy()[:-delay])
    np.testing.assert_array_equal(late.V_V.to_numpy()[:delay], 0.0)
    np.testing.assert_array_equal(late.y_um.to_numpy()[delay:], base.y_um.to_numpy()[:-delay])
    # closed loop: what the amplifier applies at k is its clip of the command computed at k - d
    fb = run_loop(plant, default_design.controller("hinf_cancel"), *_blocks(len(r)), r, DT,
                  computation_delay_samples=delay)
    np.testing.assert_array_equal(fb.V_V.to_numpy()[delay:], np.clip(fb.V_cmd_V.to_numpy()[:-delay], 0.0, 60.0))
    with pytest.raises(ValueError, match="computation_delay_samples"):
        run_loop(plant, default_design.controller("open_loop"), *_blocks(len(r)), r, DT, computation_delay_samples=-1)
    with pytest.raises(TypeError):
        run_loop(plant, default_design.controller("open_loop"), *_blocks(len(r)), r, DT, computation_delay_samples=1.5)


def test_ideal_sensor_reads_the_tip_exactly(fmu, default_design):
    r = _step_reference(0.02)
    df = _run(fmu, default_design, "pi_double_lead", r, noise_rms_um=0.0, resolution_um=0.0)
    np.testing.assert_array_equal(df.y_meas_um.to_numpy(), df.y_um.to_numpy())


@pytest.mark.parametrize("name, hysteresis", [("hinf_cancel", True), ("pi_double_lead", True),
                                              ("pi_double_lead", False)])
def test_fmu_loop_equals_reference_plant_loop(plant_fmu_path, default_design, name, hysteresis):
    r = _rich_reference(4000)
    with FmuPlant(plant_fmu_path, hysteresis=hysteresis) as fmu:
        df_fmu = _run(fmu, default_design, name, r)
    ref = ReferencePlant(build_truth(default_design.plant), hysteresis=hysteresis)
    df_ref = _run(ref, default_design, name, r)   # fresh controller, sensor (same seed), amplifier
    y_tol = 1e-9 * _range_um(default_design)
    v_tol = 1e-9 * 60.0
    np.testing.assert_array_equal(df_fmu.t_s, df_ref.t_s)
    np.testing.assert_array_equal(df_fmu.r_um, df_ref.r_um)
    for col in ("y_um", "y_meas_um"):
        np.testing.assert_allclose(df_fmu[col], df_ref[col], rtol=0, atol=y_tol, err_msg=col)
    for col in ("V_hat_V", "V_cmd_V", "V_V", "V_eff_V"):
        np.testing.assert_allclose(df_fmu[col], df_ref[col], rtol=0, atol=v_tol, err_msg=col)
    # the comparison is not trivial: the run crosses a large part of the range (pi_double_lead
    # lags the 20 Hz sine and reaches ~400 um of its 500 um peak), with the hysteresis term
    # on (V_eff differs from V by volts) or off (V_eff is V)
    assert df_fmu.y_um.max() > 300
    if hysteresis:
        assert (df_fmu.V_eff_V - df_fmu.V_V).abs().max() > 1.0
    else:
        np.testing.assert_array_equal(df_fmu.V_eff_V, df_fmu.V_V)


def test_reset_reproduces_a_run_exactly(fmu, plant_fmu_path, default_design):
    r = _rich_reference(2000)
    controller = default_design.controller("hinf_cancel")
    sensor, amp = _blocks(len(r))
    first = run_loop(fmu, controller, sensor, amp, r, DT)
    # disturb the FMU's state (modal state and Preisach memory), then run again with the SAME
    # blocks: run_loop resets the plant (fmi2Reset) and every block, so the run is repeated
    for v in (40.0, 5.0, 33.0):
        fmu.do_step(v, DT)
    again = run_loop(fmu, controller, sensor, amp, r, DT)
    pd.testing.assert_frame_equal(first, again, check_exact=True)
    # an explicit reset after an FMI error status also returns to the initial state
    with pytest.raises(FmuError):
        fmu.do_step(float("nan"), DT)
    fmu.reset()
    pd.testing.assert_frame_equal(first, _run(fmu, default_design, "hinf_cancel", r), check_exact=True)
    # and a second instance of the same FMU gives the same run
    with FmuPlant(plant_fmu_path, instance_name="other") as other:
        pd.testing.assert_frame_equal(first, _run(other, default_design, "hinf_cancel", r), check_exact=True)


# ------------------------------------------------------------------------------------------
# 100 um step through the full loop (FMU + sensor + controller + amplifier)
# ------------------------------------------------------------------------------------------

def test_hinf_cancel_follows_a_100um_step(fmu, default_design):
    df = _run(fmu, default_design, "hinf_cancel", _step_reference(0.1))
    t, y, v = df.t_s.to_numpy(), df.y_um.to_numpy(), df.V_V.to_numpy()
    assert np.all(np.isfinite(y))
    # the paper's claim (Figs 14-15): within 2 % of the step 0.05 s after it starts
    after = t >= T_STEP + 0.05
    assert np.abs(y[after] - STEP_UM).max() <= 0.02 * STEP_UM
    # bounded: before the step the loop only sees sensor noise (0.05 um RMS), which the
    # loop passes on as motion far below 10 x that RMS; the overshoot stays within a few
    # percent (a design with ~70 deg phase margin)
    assert np.abs(y[t < T_STEP]).max() < 0.5
    assert y.max() <= 1.05 * STEP_UM and y.min() >= -0.02 * STEP_UM
    # the drive stays far below 60 V; it is clipped only at 0 V, and only where the canceller's
    # target fell below what its model can reach (the remanence after the first rise): briefly,
    # during the rise, while the controller's notches ring
    # (at rest before the step, sensor noise makes the loop ask for -0.1..-1 mV: clipped too,
    # harmlessly; saturation counts only commands beyond the range by > 10 mV)
    vc = df.V_cmd_V.to_numpy()
    clipped = vc != v
    np.testing.assert_array_equal(v[clipped], 0.0)
    assert np.all(vc[clipped] < 0.0) and v.max() < 60.0
    assert np.all(vc[t < T_STEP] > -0.002)
    deep = vc < -0.01
    assert np.all((t[deep] > T_STEP) & (t[deep] < T_STEP + 0.005))


def test_hinf_cancel_canceller_is_exact_inside_the_loop(fmu, default_design):
    # V_hat = K(r - y_meas), rebuilt from the recorded signals with a fresh K; the recorded
    # V through the design model's Preisach operator must give V_hat back
    df = _run(fmu, default_design, "hinf_cancel", _rich_reference(3000))
    K = default_design.controller("hinf_cancel").K
    v_hat = np.array([K.step(e) for e in (df.r_um - df.y_meas_um)])
    # the loop records V_hat as K computed it (the same operations: exact)
    np.testing.assert_array_equal(df.V_hat_V.to_numpy(), v_hat)
    model = default_design.model
    op = PreisachOperator(model.everett, model.deadband_V, model.memory_capacity)
    p_hat = np.array([op.step(v) for v in df.V_V])  # the clipped drive: what the canceller's memory saw
    inside = (df.V_cmd_V > model.everett.input_min_V).to_numpy() & (df.V_cmd_V < model.everett.input_max_V).to_numpy()
    assert inside.mean() > 0.9
    assert np.abs(p_hat - v_hat)[inside].max() <= 1e-9
    # ... while the truth's V_eff differs from V_hat: the design model is not the plant
    assert np.abs(df.V_eff_V - p_hat).max() > 0.1


@pytest.mark.parametrize("name", ["hinf_cancel", "pi_double_lead"])
def test_feedback_loops_reach_the_step(fmu, default_design, name):
    # pi_double_lead: the PI's integrator removes the static error; its 2 % settling time on
    # the linear design model is 0.16 s, and on the truth the hysteresis lowers the
    # small-signal gain dV_eff/dV (0.74 on the first ascending branch below 10 V), which slows the
    # integrator's tail: 0.4 s allows for that. hinf_cancel has no exact integrator (a pole at
    # z = 0.99999) but a DC loop gain ~1e3: a static error ~0.1 um, inside the band.
    duration = 0.5
    df = _run(fmu, default_design, name, _step_reference(duration))
    t, y = df.t_s.to_numpy(), df.y_um.to_numpy()
    assert np.all(np.isfinite(y)) and np.abs(y).max() <= 1.1 * STEP_UM
    final = t >= 0.4
    assert np.abs(y[final] - STEP_UM).max() <= 0.02 * STEP_UM
    v = df.V_V.to_numpy()
    assert v.min() >= 0.0 and v.max() <= 60.0


def _modal_envelope_um(design, v_eff, elapsed_s):
    """Bound of |y(t) - y_ss| for a V_eff step held since t = 0: each mode's step response
    g_i V_eff (1 - e^{-z w t}(cos w_d t + z / sqrt(1 - z^2) sin w_d t)) deviates from g_i V_eff
    by at most |g_i V_eff| e^{-z w t} / sqrt(1 - z^2)."""
    m = build_truth(design.plant).modal
    g, w, z = np.abs(np.asarray(m.mode_gains_m_per_V)), np.asarray(m.omega), np.asarray(m.damping)
    terms = (g * 1e6 * abs(v_eff))[:, None] * np.exp(-np.outer(z * w, elapsed_s)) / np.sqrt(1 - z ** 2)[:, None]
    return terms.sum(axis=0)


@pytest.mark.parametrize("name", ["open_loop", "cancel_only"])
def test_feedforward_step_settles_to_the_quasi_static_plant_response(fmu, default_design, name):
    design = default_design
    df = _run(fmu, design, name, _step_reference(0.1))
    t, y = df.t_s.to_numpy(), df.y_um.to_numpy()
    after = t >= T_STEP - DT / 2
    # the feed-forward holds one voltage from the step on
    V = df.V_V.to_numpy()[after]
    assert np.all(V == V[0]) and np.all(df.V_V.to_numpy()[~after] == 0.0)
    # quasi-static response of the truth: g * P_truth(V), from the truth's own Preisach operator
    truth = build_truth(design.plant)
    p_truth = PreisachOperator(truth.everett, truth.deadband_V, truth.memory_capacity).step(V[0])
    assert np.all(np.abs(df.V_eff_V.to_numpy()[after] - p_truth) <= 1e-12)
    y_ss = build_truth(design.plant).static_gain_m_per_V * 1e6 * p_truth
    # stable and converging: inside the modal envelope around y_ss at every sample after the
    # step (plus the FMU's 1e-9-of-range exactness); at rest before it
    elapsed = t[after] - t[after][0]
    env = _modal_envelope_um(design, p_truth, elapsed) + 1e-9 * _range_um(design)
    assert np.all(np.abs(y[after] - y_ss) <= env)
    assert np.all(y[~after] == 0.0)
    assert env[-1] < 0.3 * y_ss  # the envelope has decayed (mode 1: e^{-z w t} ~ 0.26 at 0.095 s)
    # the static error is the design model's mismatch, derived from the two models:
    g0 = design.g0_um_per_V
    if name == "open_loop":
        # V = r / g0 and the truth's gain is g0: the whole polarisation term is error,
        # g0 (P_truth(V) - V); here ~ -26 um (the ascending branch lags V at low voltage)
        assert V[0] == pytest.approx(STEP_UM / g0, rel=1e-15)
        assert y_ss - STEP_UM == pytest.approx(g0 * (p_truth - V[0]), rel=1e-9)
        assert abs(y_ss - STEP_UM) > 10.0
    else:
        # P_hat(V) = r / g0 exactly, so the error is g0 (P_truth(V) - P_hat(V)): the
        # identification's error, bounded by its hold-out error (% of the 855.76 um range),
        # and much smaller than the open loop's
        p_hat = PreisachOperator(design.model.everett).step(V[0])
        assert p_hat == pytest.approx(STEP_UM / g0, abs=1e-9)
        bound = design.mismatch["identification_holdout_max_error_pct"] / 100 * _range_um(design)
        assert abs(y_ss - STEP_UM) <= bound
        open_loop_error = abs(g0 * (PreisachOperator(truth.everett).step(STEP_UM / g0) - STEP_UM / g0))
        assert abs(y_ss - STEP_UM) < 0.5 * open_loop_error


# ------------------------------------------------------------------------------------------
# FmuPlant errors
# ------------------------------------------------------------------------------------------

def test_bad_fmu_path(tmp_path):
    missing = tmp_path / "no_such.fmu"
    # a missing file is reported as such, naming the path
    with pytest.raises(FmuError, match="no_such.fmu"):
        FmuPlant(missing)
    not_an_fmu = tmp_path / "text.fmu"
    not_an_fmu.write_text("not a zip archive")
    with pytest.raises(FmuError, match="text.fmu"):
        FmuPlant(not_an_fmu)


@pytest.mark.parametrize("variable", ["V", "tip_displacement", "V_eff", "hysteresis"])
def test_missing_variable_is_an_fmu_error(plant_fmu_path, tmp_path, variable):
    # the same FMU with one variable renamed in modelDescription.xml
    bad = tmp_path / "renamed.fmu"
    with zipfile.ZipFile(plant_fmu_path) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                old = f'<ScalarVariable name="{variable}"'.encode()
                assert data.count(old) == 1
                data = data.replace(old, f'<ScalarVariable name="{variable}_renamed"'.encode())
            dst.writestr(item, data)
    with pytest.raises(FmuError, match=repr(variable)):
        FmuPlant(bad)


def test_error_status_is_an_fmu_error(fmu):
    fmu.do_step(10.0, DT)
    for V, h in ((float("nan"), DT), (10.0, 0.0), (10.0, -DT), (float("inf"), DT)):
        with pytest.raises(FmuError, match="fmi2Error"):
            fmu.do_step(V, h)


def test_close_is_idempotent_and_removes_the_extracted_files(plant_fmu_path):
    plant = FmuPlant(plant_fmu_path)
    unzipdir = plant._unzipdir
    plant.do_step(1.0, DT)
    plant.close()
    plant.close()
    assert not os.path.exists(unzipdir)


def test_sensor_shorter_than_the_reference_is_refused_before_running(default_design):
    plant = ReferencePlant(build_truth(default_design.plant))
    with pytest.raises(ValueError, match="noise sequence"):
        run_loop(plant, default_design.controller("open_loop"), Sensor(5e-5, 10), Amplifier(5e-5),
                 np.zeros(11), 5e-5)


def test_clamped_input_still_returns_the_steps_result(plant_fmu_path):
    # the FMU answers fmi2Warning for an input beyond 60 V; the step happened at 60 V and
    # FmuPlant must return its outputs, not the previous step's
    with FmuPlant(plant_fmu_path) as high, FmuPlant(plant_fmu_path) as top:
        assert high.do_step(70.0, 5e-5) == top.do_step(60.0, 5e-5)
        assert high.do_step(70.0, 5e-5) == top.do_step(60.0, 5e-5) != (0.0, 0.0)


def test_extracted_fmu_folders_of_dead_processes_are_removed(plant_fmu_path, tmp_path, monkeypatch):
    # a run killed with SIGKILL cannot remove its extracted FMU: the next FmuPlant does
    monkeypatch.setenv("PIEZOBENCH_CACHE", str(tmp_path))
    stale = tmp_path / "extracted" / "4194305-abc"  # above Linux's largest pid: that process is gone
    stale.mkdir(parents=True)
    (stale / "binaries").mkdir()
    with FmuPlant(plant_fmu_path) as plant:
        assert not stale.exists()
        ours = Path(plant._unzipdir)
        assert ours.parent == tmp_path / "extracted" and ours.name.startswith(f"{os.getpid()}-")
    assert not ours.exists()  # closed: removed
