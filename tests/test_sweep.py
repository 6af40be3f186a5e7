"""Robustness sweeps: the sweep file, the samples, the bounded loop, and sweeps on a real Dask LocalCluster."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from piezobench.testbench.truth import build_truth
from piezobench.errors import ScenarioError
from piezobench.testbench.cli import main
from piezobench.testbench.cosim import run_loop
from piezobench.testbench.sweepfile import NORMAL_TRUNCATION_STD, load_sweep, samples_of

ROOT = Path(__file__).resolve().parents[1]
STEP = ROOT / "scenarios" / "paper" / "step_100um.toml"

#: A 10-sample sweep over every kind of parameter: the plant (FMU parameters), the canceller's table,
#: the loop's delay and the sensor.
SMALL = f"""
scenario = "{STEP}"
controllers = ["hinf_cancel", "pi_double_lead"]
samples = 10
seed = 7
[vary.frequency_pct]
low = -10.0
high = 10.0
[vary.damping]
low = 0.005
high = 0.03
[vary.static_gain_pct]
distribution = "normal"
mean = 0.0
std = 3.0
[vary.everett_perturbation_um]
value = 3.1
[vary.computation_delay_samples]
values = [0, 1]
[vary.sensor_noise_rms_um]
distribution = "log_uniform"
low = 0.01
high = 0.1
[criteria]
max_settling_time_s = 0.05
max_overshoot_pct = 10.0
"""


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------------------
# The sweep file
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, key, expected", [
    ("[vary.frequncy_pct]\nlow = 1\nhigh = 2", "vary.frequncy_pct", "'frequency_pct' (closest valid key)"),
    ("[vary.damping]\nlow = 0.005\nhigh = 15", "vary.damping.high", "a value in (0, 10]"),
    ('method = "grid"\nsamples = 4', "samples", "a grid's size"),
    ("[criteria]\nmax_settling_time = 0.05", "criteria.max_settling_time", "'max_settling_time_s'"),
    ("[vary.computation_delay_samples]\nlow = 0.5\nhigh = 2", "vary.computation_delay_samples.low", "an integer"),
    ("[vary.damping]\nlow = 0.01", "vary.damping.high", "a value for 'high'"),
    ("[vary.static_gain_pct]\nmean = 0\nstd = 40", "vary.static_gain_pct.std", "a value in [-90, 900] %"),
    ("[vary.amplifier_max_V]\nlow = 50\nhigh = 70", "vary.amplifier_max_V", "voltages in [0, 60] V"),
    ('controllers = ["hinf"]', "controllers[0]", "a controller of the base scenario"),
    ("samples = true", "samples", "an integer"),
    ('[vary.frequency_scale_pct]\nlow = -5\nhigh = 5\nmodes = "all"', "vary.frequency_scale_pct.modes",
     "no 'modes' key"),
    ("[vary.frequency_scale_pct]\nlow = -60\nhigh = 5", "vary.frequency_scale_pct.low", "a value in [-50, 50] %"),
    ("[criteria]\nmin_delay_margin_samples = -1", "criteria.min_delay_margin_samples", "a value in [0,"),
    ("robustness = 1", "robustness", "a boolean"),
])
def test_bad_sweep_file_is_rejected_naming_the_key(tmp_path, text, key, expected):
    path = _write(tmp_path, f'scenario = "{STEP}"\n' + text)
    with pytest.raises(ScenarioError) as info:
        load_sweep(path)
    assert info.value.key == key
    assert expected in info.value.expected
    assert str(info.value).startswith(f"{path}: {key}: found ")


def test_bad_sweep_file_exits_2_with_file_and_key(tmp_path, capsys):
    path = _write(tmp_path, f'scenario = "{STEP}"\n[vary.damping]\nlow = -0.1\nhigh = 0.02\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"{path}: vary.damping.low: found -0.1" in err
    assert not (tmp_path / "out").exists()  # refused before anything ran or was created


def test_base_scenario_errors_are_reported_against_the_scenario_key(tmp_path):
    bad = _write(tmp_path, '[command]\ntype = "step"\namplitude_um = 2000\n', "bad.toml")
    with pytest.raises(ScenarioError) as info:
        load_sweep(_write(tmp_path, f'scenario = "{bad.name}"\n'))
    assert info.value.key == "scenario" and "command.amplitude_um" in info.value.found


def test_samples_depend_on_the_seed_and_index_only(tmp_path):
    sweep = load_sweep(_write(tmp_path, SMALL))
    whole = samples_of(sweep)
    assert [s.index for s in whole] == list(range(10))
    assert samples_of(sweep, 3, start=4) == whole[4:7]  # any subset is drawn as in the whole sweep
    assert load_sweep(_write(tmp_path, SMALL), samples=20).samples == 20
    assert samples_of(load_sweep(_write(tmp_path, SMALL), samples=20))[:10] == whole  # a longer sweep extends
    values = pd.DataFrame([s.values for s in whole])
    assert tuple(values.columns) == sweep.columns
    assert values[[f"frequency_pct_{i}" for i in range(1, 5)]].abs().max().max() <= 10.0
    assert set(values["computation_delay_samples"]) <= {0, 1}
    assert values["sensor_noise_rms_um"].between(0.01, 0.1).all()
    assert values["static_gain_pct"].abs().max() <= NORMAL_TRUNCATION_STD * 3.0
    assert len({s.sensor_seed for s in whole}) == 10  # every sample its own noise


def test_grid_enumerates_the_product_last_parameter_fastest(tmp_path):
    sweep = load_sweep(_write(tmp_path, f"""scenario = "{STEP}"\nmethod = "grid"
[vary.frequency_pct]\nmodes = "all"\nlow = -10\nhigh = 10\npoints = 3
[vary.computation_delay_samples]\nlow = 0\nhigh = 1\n"""))
    assert sweep.samples == 6 and sweep.columns == ("frequency_pct", "computation_delay_samples")
    points = [tuple(s.values.values()) for s in samples_of(sweep)]
    assert points == [(-10.0, 0), (-10.0, 1), (0.0, 0), (0.0, 1), (10.0, 0), (10.0, 1)]
    assert load_sweep(sweep.source, samples=4).samples == 4  # --samples: the grid's first points


def test_wilson_interval_closed_forms():
    from piezobench.testbench.sweepreport import wilson_interval
    z2 = 1.959963984540054 ** 2
    assert wilson_interval(0, 10) == (0.0, pytest.approx(z2 / (10 + z2)))  # no success: upper = z^2/(n+z^2)
    assert wilson_interval(10, 10) == (pytest.approx(10 / (10 + z2)), pytest.approx(1.0))
    low, high = wilson_interval(50, 100)
    # p = 0.5, n = 100: half-width z sqrt(1/400 + z^2/4e4) / (1 + z^2/100) = 0.0962
    assert (low + high) / 2 == pytest.approx(0.5) and high - low == pytest.approx(2 * 0.0962, abs=1e-4)


# --------------------------------------------------------------------------------------------------
# The bounded loop
# --------------------------------------------------------------------------------------------------


class _Diverging:
    """A plant whose tip doubles every 100 steps from 1 um (and V_eff = V)."""

    def reset(self):
        self.k = 0

    def do_step(self, V, h):
        self.k += 1
        return 1e-6 * 2.0 ** (self.k / 100.0), V


class _Passthrough:
    n_samples = 10**6

    def reset(self):
        pass

    def step(self, x, *args):
        return x if not args else 0.0


def test_run_loop_stops_an_unbounded_response_within_one_block():
    from piezobench import defaults as D
    n = 5000
    df = run_loop(_Diverging(), _Passthrough(), _Passthrough(), _Passthrough(), np.zeros(n), 1e-4,
                  max_abs_y_um=1000.0)
    crossing = math.ceil(100 * math.log2(1000.0))  # the step whose output first exceeds 1000 um: 997
    assert df.attrs["unbounded_at_s"] is not None
    assert crossing <= len(df) < crossing + D.BOUND_CHECK_SAMPLES
    assert df.attrs["unbounded_at_s"] == pytest.approx(len(df) * 1e-4)
    bounded = run_loop(_Diverging(), _Passthrough(), _Passthrough(), _Passthrough(), np.zeros(n), 1e-4)
    assert len(bounded) == n and bounded.attrs["unbounded_at_s"] is None



def test_the_bounded_check_blocks_are_the_run_s_wherever_a_segment_starts():
    # the check runs on blocks of BOUND_CHECK_SAMPLES counted from sample 0, and at the end of a segment:
    # a loop advanced in uneven segments stops where the loop run in one piece does, unless a segment
    # ends inside the block where the response leaves its bounds (then at that segment's end)
    from piezobench import defaults as D
    from piezobench.testbench.cosim import Loop, loop_frame
    n = 5000
    whole = run_loop(_Diverging(), _Passthrough(), _Passthrough(), _Passthrough(), np.zeros(n), 1e-4,
                     max_abs_y_um=1000.0)
    stop = len(whole)  # 1024: the end of the block holding the crossing at sample 997
    for segments, expected in (((100, 77, 613, 4210), stop), ((1000, 4000), 1000)):
        loop = Loop(_Diverging(), _Passthrough(), _Passthrough(), _Passthrough(), 1e-4, max_abs_y_um=1000.0)
        chunks = []
        for m in segments:
            loop.advance(np.zeros(m), m, chunks.append)
        assert loop.samples == len(loop_frame(chunks, loop)) == expected  # nothing runs once the bound is left
        assert loop.unbounded_at_s == pytest.approx(expected * 1e-4)
    assert stop - D.BOUND_CHECK_SAMPLES < 1000 < stop


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The 10-sample sweep on 2 workers: (sweep file, output folder, table)."""
    from piezobench.testbench.sweep import run_sweep
    folder = tmp_path_factory.mktemp("sweep")
    path = _write(folder, SMALL)
    table = run_sweep(path, out_dir=folder / "two", workers=2, progress=False)
    return path, folder, table


@pytest.mark.slow
def test_table_is_identical_with_one_and_two_workers(small):
    from piezobench.testbench.sweep import run_sweep
    path, folder, two = small
    one = run_sweep(path, out_dir=folder / "one", workers=1, progress=False, chunk_samples=3)
    pd.testing.assert_frame_equal(one, two)
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "one" / "sweep.parquet"), two)
    assert len(two) == 20 and list(two["controller"][:2]) == ["hinf_cancel", "pi_double_lead"]


@pytest.mark.slow
def test_table_is_identical_on_both_engines(small):
    # the sweep goes native by itself (every controller can); --engine python gives the same table, bit for bit
    from piezobench.testbench.sweep import run_sweep
    path, folder, native = small
    python = run_sweep(path, out_dir=folder / "python", workers=1, progress=False, engine="python")
    pd.testing.assert_frame_equal(python, native, check_exact=True)


@pytest.mark.slow
def test_table_rows_and_report(small):
    from piezobench.testbench.sweepreport import wilson_interval
    path, folder, table = small
    assert list(table["sample"]) == [i for i in range(10) for _ in range(2)]
    csv = pd.read_csv(folder / "two" / "sweep.csv")
    assert list(csv.columns) == list(table.columns) and len(csv) == 20
    hinf = table[table.controller == "hinf_cancel"]
    pi = table[table.controller == "pi_double_lead"]
    # stable means bounded and every pole of the sampled loop inside the unit circle
    assert (table["stable"] == (table["max_pole_magnitude"] < 1.0) & table["unbounded_at_s"].isna()).all()
    # the paper: canceller + H-infinity settles within 50 ms, as long as mode 1 keeps some damping (its
    # design model has 1.5 %); at 0.5 % (sample 4, also 7 % low in frequency) a loop pole leaves the unit circle
    light = hinf["damping_1"] < 0.006
    assert light.sum() == 1 and not hinf[light]["stable"].any() and hinf[light]["max_pole_magnitude"].max() > 1.0
    assert hinf[~light]["passed"].all() and hinf[~light]["settling_time_s"].max() < 0.05
    # the PI + double lead (rise time ~65 ms) never settles within 50 ms
    assert pi["stable"].all() and not pi["passed"].any() and pi["rise_time_s"].min() > 0.05
    # the plant really varied per sample: the H-infinity settling times are not all the same
    assert hinf[~light]["settling_time_s"].nunique() == 9
    report = (folder / "two" / "report.md").read_text()
    low, high = wilson_interval(9, 10)
    assert f"| hinf_cancel | 10 | 9 | 90.0 % | {100 * low:.1f}-{100 * high:.1f} % | 1 |" in report
    assert "| pi_double_lead | 10 | 0 | 0.0 % | 0.0-27.8 % | 0 |" in report  # Wilson: z^2/(10+z^2) = 27.8 %
    for png in ("ecdf_settling_time_s.png", "influence.png"):
        assert (folder / "two" / png).stat().st_size > 1000


@pytest.mark.slow
def test_resume_after_a_kill_runs_only_the_missing_samples(small, tmp_path):
    path, _, full = small
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    command = [sys.executable, "-m", "piezobench.testbench.cli", "sweep", str(path), "--out", str(out),
               "--workers", "2", "--quiet"]
    proc = subprocess.Popen(command, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list((out / "parts").glob("*.parquet")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its cluster, mid-run
    proc.wait()
    committed = sorted((out / "parts").glob("*.parquet"))
    assert committed, "no chunk was committed before the kill"
    before = pd.concat([pd.read_parquet(p) for p in committed])
    done = before["sample"].nunique()
    assert done < 10, "the sweep finished before it could be killed"
    from piezobench.testbench.sweep import run_sweep
    resumed = run_sweep(path, out_dir=out, workers=2, progress=False)
    assert resumed.attrs["timing"]["runs"] == (10 - done) * 2  # only the missing samples ran
    pd.testing.assert_frame_equal(resumed, full)


@pytest.mark.slow
def test_unstable_sample_is_stopped_and_scored_unstable(tmp_path):
    from piezobench.testbench.sweep import run_sweep
    base = _write(tmp_path, "duration_s = 0.5\n" + STEP.read_text(), "long_step.toml")
    # PI + double lead with 4 samples of delay: a loop pole at |z| = 1.0025 (e-folds in 20 ms)
    path = _write(tmp_path, f"""scenario = "{base.name}"\ncontrollers = ["pi_double_lead"]\nmethod = "grid"
[vary.computation_delay_samples]\nvalues = [0, 4]\n[bounds]\nmax_abs_y_um = 200.0\n""")
    table = run_sweep(path, out_dir=tmp_path / "out", workers=1, progress=False)
    nominal, delayed = table.iloc[0], table.iloc[1]
    assert nominal["stable"] and math.isnan(nominal["unbounded_at_s"]) and nominal["steps"] == 10000
    assert nominal["max_pole_magnitude"] < 1.0
    assert not delayed["stable"] and not delayed["passed"] and delayed["max_pole_magnitude"] > 1.0
    assert delayed["unbounded_at_s"] < 0.5 and delayed["steps"] < 10000  # stopped early, not run to the end
    assert "| pi_double_lead | 2 | 1 | 50.0 % |" in (tmp_path / "out" / "report.md").read_text()


# --------------------------------------------------------------------------------------------------
# The plant parameters of the FMU
# --------------------------------------------------------------------------------------------------


def test_fmu_parameters_match_the_reference_plant_calibrated_alike(default_design, plant_fmu_path):
    """frequency_<i>, damping_<i>, gain_scale set before initialisation give the Python reference's plant."""
    from dataclasses import replace

    from piezobench.models.reference import ReferencePlant
    from piezobench.testbench.cosim import FmuPlant
    from piezobench.testbench.sweep import sample_plant
    values = {"frequency_pct_1": 8.0, "frequency_pct_2": -9.0, "frequency_pct_3": 5.0, "frequency_pct_4": -2.0,
              "damping_1": 0.005, "damping_2": 0.03, "damping_3": 0.02, "damping_4": 0.01, "static_gain_pct": 7.5}
    truth = build_truth(default_design.plant)
    modal, parameters = sample_plant(truth, values)
    assert modal.frequencies_hz[0] == pytest.approx(1.08 * truth.modal.frequencies_hz[0])
    assert modal.static_gain_m_per_V == pytest.approx(1.075 * truth.modal.static_gain_m_per_V)
    reference = ReferencePlant(replace(truth, modal=modal))
    V = 30.0 + 25.0 * np.sin(2 * np.pi * 40.0 * np.arange(400) / 20000.0)  # a hysteretic 40 Hz drive
    with FmuPlant(plant_fmu_path, parameters=parameters) as plant:
        for attempt in range(2):  # the parameters survive a reset (they are applied before each initialisation)
            plant.reset()
            reference.reset()
            got = np.array([plant.do_step(v, 5e-5) for v in V])
            want = np.array([reference.do_step(v, 5e-5) for v in V])
            assert np.abs(got[:, 0] - want[:, 0]).max() <= 1e-9 * np.abs(want[:, 0]).max()
            assert np.allclose(got[:, 1], want[:, 1], rtol=1e-12, atol=1e-12)
        # the nominal plant again: empty parameters restore the start values
        plant.parameters = {}
        plant.reset()
        nominal = ReferencePlant(build_truth(default_design.plant))
        nominal.reset()
        got = np.array([plant.do_step(v, 5e-5)[0] for v in V[:100]])
        want = np.array([nominal.do_step(v, 5e-5)[0] for v in V[:100]])
        assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max()


def test_fmu_plant_parameters_are_fixed_and_checked(plant_fmu_path, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(plant_fmu_path)) == []
    md = read_model_description(str(plant_fmu_path))
    by_name = {v.name: v for v in md.modelVariables}
    assert (by_name["frequency_1"].valueReference, by_name["damping_4"].valueReference,
            by_name["gain_scale"].valueReference) == (100, 203, 300)
    assert by_name["gain_scale"].start == "1.0" and by_name["frequency_1"].causality == "parameter"
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(plant_fmu_path), str(tmp_path)),
                    modelIdentifier="BimorphPlant", instanceName="params")
    fmu.instantiate()
    try:
        with pytest.raises(Exception):
            fmu.setReal([200], [-0.01])  # a negative damping is refused
        with pytest.raises(Exception):
            fmu.setReal([300], [0.0])  # as is a zero gain scale
        fmu.setReal([100], [160.0])
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        assert fmu.getReal([100, 300]) == [160.0, 1.0]
        with pytest.raises(Exception):
            fmu.setReal([100], [170.0])  # fixed: not after initialisation
    finally:
        fmu.freeInstance()


def test_sampled_truth_zoh_gives_the_designs_loop_poles_at_the_nominal(default_design):
    """modal_zoh (the per-sample truth the verification window and max_pole_magnitude use) = the design's."""
    from dataclasses import replace

    from piezobench.testbench.runner import design_of, truth_of
    from piezobench.testbench.scenario import load_scenario
    from piezobench.testbench.sweep import modal_zoh
    sc = load_scenario(STEP)
    design = design_of(sc)
    truth = truth_of(sc, design)
    sampled = replace(truth, zoh=modal_zoh(truth.spec.modal, 1 / 20000.0))
    for name, feedback in design.feedback.items():
        for delay in (0, 1):
            want = np.sort_complex(truth.closed_loop_poles(feedback, delay))
            got = np.sort_complex(sampled.closed_loop_poles(feedback, delay))
            assert np.abs(got - want).max() < 1e-12, name


def test_shipped_sweeps_load():
    sweeps = sorted((ROOT / "scenarios" / "sweeps").glob("*.toml"))
    assert [p.name for p in sweeps] == ["robust_step.toml", "robustness_step.toml"]
    robust, paper = (load_sweep(p) for p in sweeps)
    assert paper.controllers == ("hinf_cancel", "pi_double_lead") and paper.samples == 200
    assert paper.scenario.name == "step_100um" and not paper.redesign
    # the robust loop's sweep: the same ranges, with one sample of computation delay
    assert robust.controllers == ("hinf_robust", "hinf_cancel") and robust.samples == 200
    assert robust.scenario.name == "robust_step_100um" and robust.scenario.loop.computation_delay_samples == 1
    assert {v for v in robust.vary if v.name != "computation_delay_samples"} == set(paper.vary)


@pytest.mark.slow
def test_an_existing_cluster_started_with_the_dask_commands_gives_the_same_table(small, tmp_path):
    # `dask scheduler` and `dask worker` on this machine's loopback, as the README shows for a cluster
    import shutil
    import socket
    from piezobench.testbench.sweep import run_sweep
    path, folder, two = small
    dask = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--nworkers", "2", "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        table = run_sweep(path, out_dir=tmp_path / "cluster", scheduler=address, progress=False)
    finally:
        for process in (worker, scheduler):
            process.terminate()
            process.wait(timeout=30)
    pd.testing.assert_frame_equal(table, two)


@pytest.mark.slow
def test_redesign_designs_each_sample_on_its_own_model(tmp_path):
    # redesign = true: each sample's controllers are designed on that sample's design model (its modes moved
    # with the truth's), so a frequency shift the nominal notch would miss is followed by the redesigned one
    from piezobench.testbench.sweep import run_sweep
    text = SMALL.replace("samples = 10", "samples = 2").replace("seed = 7", "seed = 7\nredesign = true")
    table = run_sweep(_write(tmp_path, text), out_dir=tmp_path / "out", workers=1, progress=False)
    nominal = run_sweep(_write(tmp_path, text.replace("redesign = true", ""), "nominal.toml"),
                        out_dir=tmp_path / "nominal", workers=1, progress=False)
    assert list(table["sample"]) == [0, 0, 1, 1]
    sampled = [c for c in table.columns if c.startswith(("frequency_pct_", "damping_"))]
    assert sampled and (table[sampled].to_numpy() == nominal[sampled].to_numpy()).all()  # the same samples
    assert not np.allclose(table["settling_time_s"], nominal["settling_time_s"], equal_nan=True)


def test_creep_is_swept_through_the_fmu_parameter(tmp_path):
    # creep_pct_per_decade varies the truth's creep: the FMU parameter, set per run, not a recompile
    from piezobench.testbench.sweep import run_sweep
    path = _write(tmp_path, f"""scenario = "{STEP}"\ncontrollers = ["open_loop"]\nmethod = "grid"
[vary.creep_pct_per_decade]\nvalues = [0.0, 5.0]\n""")
    table = run_sweep(path, out_dir=tmp_path / "out", workers=1, progress=False)
    assert list(table["creep_pct_per_decade"]) == [0.0, 5.0]
    # the open loop ends short of the 100 um step (not settled, "off by X %" at the end of its 1 s record).
    # Table 2 is the relaxed loop, so with creep the tip at 1 s is the relaxed one times the log law's
    # (1 + gamma log10(1 s / 0.1 s)) / (1 + gamma log10(100 s / 0.1 s)), gamma = 0.05: the relaxation spectrum
    # (1 ms-100 s) is relaxed by 100 s. Within 1 point of the step (rounding of the note, the ringing's tail).
    import re
    off = [float(re.search(r"off by ([0-9.]+) %", note).group(1)) for note in table["settling_note"]]
    expected = 100.0 - (100.0 - off[0]) * (1 + 0.05) / (1 + 3 * 0.05)
    assert off[1] == pytest.approx(expected, abs=1.0)


# --------------------------------------------------------------------------------------------------
# the output folder: its own files are untrusted
# --------------------------------------------------------------------------------------------------

_MANIFEST = {"identity": "i", "design": "d", "fmu_sha256": "f", "controllers": ["open_loop"], "columns": []}


def test_a_symlinked_parts_folder_is_refused_and_nothing_outside_is_touched(tmp_path):
    from piezobench.testbench.output import LOCK_NAME, OutputError
    from piezobench.testbench.sweep import _open_out
    out, outside = tmp_path / "out", tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    (outside / ".x.tmp").write_text("decoy")
    (outside / "0000000-0000003.parquet").write_text("decoy")
    (out / "parts").symlink_to(outside)
    with pytest.raises(OutputError, match=rf"^{out / 'parts'}: a symbolic link; ") as info:
        _open_out(out, _MANIFEST)
    assert "\n" not in str(info.value)
    assert sorted(os.listdir(outside)) == [".x.tmp", "0000000-0000003.parquet"]
    assert all((outside / name).read_text() == "decoy" for name in os.listdir(outside))
    assert not (out / LOCK_NAME).exists() and not (out / "sweep.json").exists()


@pytest.mark.parametrize("text", ["[1, 2]", "[" * 100_000 + "]" * 100_000, '"text"', "{"])
def test_a_sweep_json_that_is_not_an_object_is_another_sweeps_or_replaced(tmp_path, text):
    import json

    from piezobench.testbench.output import OutputError
    from piezobench.testbench.sweep import _open_out
    out = tmp_path / "out"
    (out / "parts").mkdir(parents=True)
    (out / "sweep.json").write_text(text)
    with _open_out(out, _MANIFEST):  # no parts: nothing to protect, the file is replaced
        pass
    assert json.loads((out / "sweep.json").read_text()) == _MANIFEST
    (out / "sweep.json").write_text(text)
    (out / "parts" / "0000000-0000003.parquet").write_bytes(b"")
    with pytest.raises(OutputError, match=r"holds the results of another sweep \(identity differs in .*sweep.json") \
            as info:
        _open_out(out, _MANIFEST)
    assert "\n" not in str(info.value)


def test_a_corrupt_part_is_ignored_with_one_warning_line_and_its_samples_run_again(tmp_path, capsys):
    from piezobench.testbench.sweep import RUN_COLUMNS, _read_parts
    sweep = load_sweep(_write(tmp_path, SMALL))
    parts = tmp_path / "out" / "parts"
    parts.mkdir(parents=True)
    good = pd.DataFrame({"sample": [0], "controller": ["hinf_cancel"], **{c: [0.0] for c in sweep.columns},
                         **{c: [0.0] for c in RUN_COLUMNS}})
    good.to_parquet(parts / "0000000-0000000.parquet", index=False)
    (parts / "0000001-0000001.parquet").write_bytes(b"PAR1 not really")
    pd.DataFrame({"x": [1]}).to_parquet(parts / "0000002-0000002.parquet", index=False)  # another table
    (parts / "0000003-0000003.parquet").mkdir()  # not a file
    found = _read_parts(tmp_path / "out", sweep)
    assert list(found["sample"]) == [0]
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3 and all("warning" in line and "ignored" in line for line in lines)
    assert [name in line for name, line in zip(("0000001", "0000002", "0000003"), lines)] == [True] * 3


@pytest.mark.parametrize("name", ["sweep.csv", "sweep.json", "sweep.parquet", "report.md"])
def test_a_symlinked_sweep_file_is_refused_in_one_line_before_anything_runs(tmp_path, capsys, name):
    """A link in --out where the sweep writes one of its files is not ours: exit 2 in one line naming it, the
    link's target untouched (neither read as the sweep's manifest nor replaced)."""
    out, outside = tmp_path / "out", tmp_path / "outside.txt"
    out.mkdir()
    outside.write_text("not yours")
    (out / name).symlink_to(outside)
    code = main(["sweep", str(_write(tmp_path, SMALL)), "--out", str(out), "--samples", "1", "--workers", "1",
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert f"{out / name}: a symbolic link, not a file of piezobench's" in err
    assert outside.read_text() == "not yours" and (out / name).is_symlink()
    assert not list((out / "parts").iterdir())  # nothing ran


@pytest.mark.parametrize("address", ["garbage", "tcp://host", "tcp://host:port", "tcp://:8786", "http://h:1",
                                     "tcp://h:0", "tcp://h:99999", "tcp://h: 1"])
def test_a_scheduler_address_that_is_not_host_and_port_is_refused_before_anything_runs(tmp_path, capsys, address):
    code = main(["sweep", str(_write(tmp_path, SMALL)), "--out", str(tmp_path / "out"), "--scheduler", address])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"--scheduler: found {address!r}, expected an address tcp://HOST:PORT" in err
    assert not (tmp_path / "out").exists()


def test_an_unreachable_scheduler_is_given_up_after_the_timeout_in_one_line(tmp_path, capsys, monkeypatch):
    """Nothing listens on port 1: the connection is retried until defaults.DASK_CONNECT_TIMEOUT_S (here 1 s)."""
    from piezobench import defaults as D
    monkeypatch.setattr(D, "DASK_CONNECT_TIMEOUT_S", 1.0)
    t0 = time.perf_counter()
    code = main(["sweep", str(_write(tmp_path, SMALL)), "--out", str(tmp_path / "out"), "--samples", "1",
                 "--scheduler", "tcp://127.0.0.1:1", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "--scheduler: cannot connect to tcp://127.0.0.1:1 within 1 s" in err
    assert time.perf_counter() - t0 < 60.0  # the design is cached; the wait is the 1 s timeout, not 20 s


def test_a_local_cluster_starts_at_most_one_worker_per_task():
    from piezobench.testbench import daskcluster
    with daskcluster.client(64, None, tasks=1) as client:
        assert len(client.scheduler_info()["workers"]) == 1


@pytest.mark.slow
def test_a_clean_sweep_prints_nothing_after_its_yields(tmp_path):
    """The client, then the local cluster, are closed in order: no Dask ERROR or traceback at the end."""
    r = subprocess.run([sys.executable, "-m", "piezobench.testbench.cli", "sweep", str(_write(tmp_path, SMALL)),
                        "--samples", "2", "--workers", "1", "--out", str(tmp_path / "out"), "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert [line.split()[0] for line in r.stdout.splitlines()] == ["hinf_cancel", "pi_double_lead"]
    assert "Traceback" not in r.stderr and "ERROR" not in r.stderr, r.stderr


def test_frequency_scale_moves_every_mode_together(tmp_path):
    """``frequency_scale_pct`` multiplies every mode's frequency by one factor, on top of ``frequency_pct``; the
    static gain is kept (so the sweep's plant and the robustness analysis' are the same)."""
    from piezobench.models.modal import ModalPlant
    from piezobench.testbench.sweep import sample_plant

    class Truth:
        modal = ModalPlant([100.0, 700.0], [0.01, 0.01], [1e-6, 1e-7])

    sweep = load_sweep(_write(tmp_path, f'scenario = "{STEP}"\n[vary.frequency_scale_pct]\nlow = -5\nhigh = 5\n'))
    assert sweep.columns == ("frequency_scale_pct",)
    modal, parameters = sample_plant(Truth, {"frequency_scale_pct": -4.0, "frequency_pct_1": 2.0,
                                             "frequency_pct_2": 0.0})
    # exact products of the factors (one rounding each)
    assert modal.frequencies_hz == pytest.approx([100.0 * 1.02 * 0.96, 700.0 * 0.96], rel=1e-15)
    assert modal.static_gain_m_per_V == pytest.approx(Truth.modal.static_gain_m_per_V, rel=1e-12)
    assert parameters["frequency_2"] == pytest.approx(672.0, rel=1e-15)


def test_loop_criteria_judge_the_sample_columns():
    from piezobench.testbench.criteria import Criteria, failed_criteria
    criteria = Criteria(max_sensitivity_peak_db=6.0, min_delay_margin_samples=1.0)
    row = {"stable": True, "max_pole_magnitude": 0.9, "sensitivity_peak_db": 7.5, "delay_margin_samples": 0.4}
    assert failed_criteria(row, criteria) == ["sensitivity_peak_db 7.5 > 6", "delay_margin_samples 0.4 < 1"]
    assert failed_criteria({**row, "sensitivity_peak_db": 5.0, "delay_margin_samples": 2.0}, criteria) == []
    nan = float("nan")  # a feed-forward controller has no loop: both fail
    assert len(failed_criteria({**row, "sensitivity_peak_db": nan, "delay_margin_samples": nan}, criteria)) == 2


@pytest.mark.slow
def test_loop_criteria_columns_on_the_sample_truth(tmp_path):
    """With a loop criterion each run's row gets its loop's sensitivity peak and delay margin on the sample's
    truth; they agree with loop_margins' grid peak of |S| on the same plant (a 20000-point grid against a refined
    4000-point one: 0.05 dB covers the grid's miss of a peak) and decide ``passed``."""
    import control as ct
    from piezobench.testbench.loopanalysis import loop_margins
    from piezobench.testbench.runner import design_of, truth_of
    from piezobench.testbench.scenario import load_scenario
    from piezobench.testbench.sweep import run_sweep, sample_plant
    path = _write(tmp_path, f'scenario = "{STEP}"\ncontrollers = ["pi_double_lead"]\nsamples = 3\n'
                  "[vary.frequency_scale_pct]\nlow = -10.0\nhigh = 10.0\n"
                  "[criteria]\nmax_sensitivity_peak_db = 100.0\nmin_delay_margin_samples = 2.0\n")
    table = run_sweep(path, out_dir=tmp_path / "out", workers=1, progress=False)
    sc = load_scenario(STEP)
    design = design_of(sc)
    truth = truth_of(sc, design)
    K_d = ct.ss(*design.feedback["pi_double_lead"], sc.loop_period_s)
    for _, row in table.iterrows():
        modal, _ = sample_plant(truth.spec, {"frequency_scale_pct": row["frequency_scale_pct"]})
        margins = loop_margins(modal.state_space(unit="um"), K_d, sc.loop_rate_hz, 0)
        assert row["sensitivity_peak_db"] == pytest.approx(20 * math.log10(margins["sensitivity_peak"]), abs=0.05)
        assert 0.0 < row["delay_margin_samples"] < math.inf
    # stable (the default criterion) and the two loop criteria are the only ones: they decide passed
    expected = table["stable"] & (table["delay_margin_samples"] >= 2.0) & (table["sensitivity_peak_db"] <= 100.0)
    assert (table["passed"] == expected).all()
