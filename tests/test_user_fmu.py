"""A plant FMU the user brings: interface checks, identification as on a bench, designs on the identified model."""

import json
import shutil

import numpy as np
import pytest

from piezobench.fmus.export import export_fmu
from piezobench.models.plant import build_plant
from piezobench.models.tables import load_forc
from piezobench.testbench.cli import main
from piezobench.testbench.cosim import FmuPlant
from piezobench.testbench.experiments import identify_fmu
from piezobench.testbench.scenario import load_scenario

from user_fmu_build import build_boucwen_fmu

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def boucwen_fmu(tmp_path_factory):
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    return build_boucwen_fmu(tmp_path_factory.mktemp("boucwen"))


@pytest.mark.parametrize("calibration", [{}, {"frequencies_hz": [103.1, 647.3, 1812.0, 3551.0],
                                              "static_gain_um_per_V": 15.0}], ids=["default", "paper_beam"])
def test_own_fmu_as_a_black_box(tmp_path, calibration):
    spec = build_plant(**calibration)
    with FmuPlant(export_fmu(spec, tmp_path / "plant.fmu")) as plant:
        report, _, forc = identify_fmu(plant, np.arange(0.0, 61.0, 10.0))
    # the tolerances: 1 % on frequencies, 20 % on damping, 1 um on the FORC table (measured:
    # ~5e-5 relative, ~0.2 %, ~5e-5 um: the fit models the sampled loop exactly, the dwell waits for settling)
    np.testing.assert_allclose(report["natural_frequencies_hz"], spec.modal.frequencies_hz, rtol=0.01)
    np.testing.assert_allclose(report["damping"], spec.modal.damping, rtol=0.2)
    assert np.nanmax(np.abs(forc.displacement_um - load_forc().displacement_um)) < 1.0
    # quasi-statically the plant is Table 2 whatever its linear calibration: the secant 855.76 um / 60 V
    assert report["static_gain_um_per_V"] == pytest.approx(855.76 / 60.0, rel=1e-4)
    assert report["forc_unsettled_points"] == 0


def test_identify_fmu_cli_json(boucwen_fmu, capsys):
    assert main(["identify-fmu", str(boucwen_fmu), "--input", "drive", "--output", "position_um",
                 "--output-unit", "um", "--grid-V", "0:50:10", "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    # the fixture's mode: 220 Hz, zeta 0.02 (model.c); its Bouc-Wen loop makes the small-signal response
    # slightly amplitude dependent, hence 1 % / 20 % as for the project's FMU
    assert out["natural_frequencies_hz"] == pytest.approx([220.0], rel=0.01)
    assert out["damping"] == pytest.approx([0.02], rel=0.2)
    assert out["forc"]["grid_V"] == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
    assert out["forc"]["displacement_um"][0][1] is None  # above the diagonal
    assert out["simulated_s"] > 0
    # that amplitude dependence is what no linear fit follows: 5.5 % (0.6 % at a tenth of the amplitude), above
    # the warning level and below the limit, so the result comes with a warning on stderr, and says so
    assert out["fit_error_warning_pct"] < out["fit_error_pct"] < out["fit_error_limit_pct"]
    assert out["fit_verdict"] == "warning"
    assert captured.err.count("\n") == 1 and "WARNING: fit error 5.5" in captured.err


@pytest.mark.parametrize("text, key", [
    ('input = "V"', "plant.input"),
    ('output_unit = "m"', "plant.output_unit"),
    ('parameters = { nope = 1.0 }', "plant.parameters.nope"),
    ('parameters = { zeta = true }', "plant.parameters.zeta"),
    ('modes = 2', "plant.modes"),
])
def test_user_fmu_interface_is_checked_before_running(boucwen_fmu, tmp_path, text, key):
    shutil.copy(boucwen_fmu, tmp_path / "actuator.fmu")
    base = {"input": 'input = "drive"', "output": 'output = "position_um"', "output_unit": 'output_unit = "um"'}
    lines = [text] + [v for k, v in base.items() if not text.startswith(k + " ")]
    (tmp_path / "s.toml").write_text('[command]\ntype = "step"\namplitude_um = 10\n[plant]\nfmu = "actuator.fmu"\n'
                                     + "\n".join(lines) + "\n")
    from piezobench.errors import ScenarioError
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "s.toml")
    assert info.value.key == key


def test_hinf_cancel_designed_from_the_foreign_fmus_identification_settles(boucwen_fmu, tmp_path):
    from piezobench.testbench.runner import run_suite
    shutil.copy(boucwen_fmu, tmp_path / "actuator.fmu")
    scenario = tmp_path / "bw_step.toml"
    scenario.write_text('controllers = ["hinf_cancel"]\n[command]\ntype = "step"\namplitude_um = 50\n'
                        '[plant]\nfmu = "actuator.fmu"\ninput = "drive"\noutput = "position_um"\noutput_unit = "um"\n'
                        'parameters = { zeta = 0.02 }\n[plant.design]\nfrom = "identified"\nmodes = 1\n')
    sc = load_scenario(scenario)
    assert (sc.amplifier.min_V, sc.amplifier.max_V) == (0.0, 50.0)  # the input's declared min and max
    summary = run_suite([scenario], out_dir=tmp_path / "out", progress=False)
    row = summary.iloc[0]
    assert row["plant_source"] == "fmu" and row["design_model"] == "identified"
    assert len(row["plant_fmu_sha256"]) == 64
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert "hinf" in json.dumps(manifest)
    # stable on the identified model and settles the 50 um step within the run (2 % band)
    assert np.isfinite(row["settling_time_s"]) and row["settling_time_s"] < 0.1
    # report.md says which margins are the FMU's own and which the identified model's
    report = (tmp_path / "out" / "report.md").read_text()
    assert "| the FMU itself (its measured response) |" in report
    assert "| identified model (not the FMU) |" in report and "| truth (all its modes) |" not in report


@pytest.mark.parametrize("grid", ["0:60:10", "-10,0,10"])
def test_identify_fmu_grid_outside_the_declared_input_range_is_refused(boucwen_fmu, capsys, grid):
    """The fixture declares its input ``drive`` in [0, 50] V: a grid beyond it is refused naming that range."""
    code = main(["identify-fmu", str(boucwen_fmu), "--input", "drive", "--output", "position_um",
                 "--output-unit", "um", f"--grid-V={grid}"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "--grid-V: found" in err and "voltages in [0, 50] V, the range the FMU declares for its input 'drive'" in err


@pytest.fixture(scope="module")
def second_beam_fmu(tmp_path_factory):
    """The project's FMU of a second beam whose last mode (8736 Hz) lies between 8 kHz and Nyquist (10 kHz)."""
    spec = build_plant(frequencies_hz=[254.0, 1592.0, 4457.0, 8736.0], static_gain_um_per_V=9.39)
    return spec, export_fmu(spec, tmp_path_factory.mktemp("second") / "second.fmu")


def test_identify_fmu_fits_a_mode_near_nyquist(second_beam_fmu, capsys):
    spec, fmu = second_beam_fmu
    assert main(["identify-fmu", str(fmu), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # the tolerances for the project's FMU (1 % frequencies, 20 % damping); measured here 0.003 % and
    # 0.1 %: the 0.7 % fit error is the hysteresis (the bias 30 V is a node of Table 2's grid, where the
    # small-signal slope changes), not a missed mode
    np.testing.assert_allclose(out["natural_frequencies_hz"], spec.modal.frequencies_hz, rtol=0.01)
    np.testing.assert_allclose(out["damping"], spec.modal.damping, rtol=0.2)
    # the fitted static gain is the measured one at 2 Hz ((2 / 254)^2 of dynamics): within the fit error
    assert out["small_signal_gain_um_per_V"] == pytest.approx(out["lowest_line_gain_um_per_V"], rel=0.01)
    assert out["fit_verdict"] == "ok" and out["fit_error_pct"] < out["fit_error_warning_pct"]
    assert out["frf"]["top_line_hz"] == 9998.0 and out["fit_error_limit_pct"] == 10.0


def test_identify_fmu_refuses_a_fit_above_the_limit_in_one_line(boucwen_fmu, capsys):
    code = main(["identify-fmu", str(boucwen_fmu), "--input", "drive", "--output", "position_um",
                 "--output-unit", "um", "--grid-V", "0:50:10", "--max-fit-error-pct", "0.01"])
    captured = capsys.readouterr()
    assert code == 2 and captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith("error: piezobench identify-fmu: fit error ")
    assert "is above the limit 0.01 % (--max-fit-error-pct" in captured.err and "(modes 220.3 Hz fitted, lines up to 9998 Hz)" in captured.err


def test_design_on_a_foreign_fmu_says_which_margins_are_measured_on_it(second_beam_fmu, tmp_path, capsys):
    _, fmu = second_beam_fmu
    shutil.copy(fmu, tmp_path / "second.fmu")
    (tmp_path / "s.toml").write_text('controllers = ["pi_double_lead"]\n[command]\ntype = "step"\namplitude_um = 50\n'
                                     '[plant]\nfmu = "second.fmu"\ninput = "V"\noutput = "tip_displacement"\noutput_unit = "m"\n[plant.design]\nfrom = "identified"\n')
    assert main(["design", "--scenario", str(tmp_path / "s.toml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["truth_model"] == "identified" and out["truth_margins_on"] == "fmu_frequency_response"
    pi = out["pi_double_lead"]
    assert pi["truth"]["measured_on"] == "fmu_frequency_response" and pi["closed_loop_stable_on"] == "identified"
    assert "measured_on" not in pi["identified"]
    # the PI loop has no canceller: the FMU's small-signal gain at 30 V (11.0 um/V) is below the identified
    # model's secant (14.3 um/V), 2.3 dB, so its gain margin measured on the FMU is ~2 dB above the model's
    # (measured: 13.6 against 11.3 dB); a margin copied from the model would be equal
    assert pi["truth"]["gain_margin_db"] - pi["identified"]["gain_margin_db"] > 1.0


def test_a_design_on_a_refused_identification_names_the_key(boucwen_fmu, tmp_path, capsys):
    shutil.copy(boucwen_fmu, tmp_path / "actuator.fmu")
    (tmp_path / "s.toml").write_text('[command]\ntype = "step"\namplitude_um = 50\n[plant]\nfmu = "actuator.fmu"\n'
                                     'input = "drive"\noutput = "position_um"\noutput_unit = "um"\n'
                                     '[plant.design]\nfrom = "identified"\nmodes = 1\nmax_fit_error_pct = 1\n')
    assert main(["design", "--scenario", str(tmp_path / "s.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1  # the fixture's 5.5 % fit (above) is above the 1 % asked for
    assert "s.toml: plant.design.max_fit_error_pct: found 1 %, below the identification's fit error 5.5" in err
