"""The user's own beam and FORC data: the shipped example actuator, other grids, unimorphs, bad files."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from piezobench.models.bimorph import BimorphFE, bimorph_layers, section_properties
from piezobench.models.identify import detect_quantum_um, everett_from_forc, forc_response, identify
from piezobench.models.tables import ForcData, load_bimorph, load_forc
from piezobench.testbench.cli import main
from piezobench.errors import ScenarioError
from piezobench.testbench.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "scenarios" / "extra" / "data" / "user_actuator"
SCENARIO = ROOT / "scenarios" / "extra" / "user_actuator_step.toml"
BETA_L = np.array([1.87510407, 4.69409113, 7.85475744, 10.99554073])


def _analytic_hz(spec):
    """Composite clamped-free Euler-Bernoulli beam: EI and rhoA of the laminate by hand (symmetric bimorph)."""
    b, h, hp = spec.width_m, spec.core_thickness_m / 2, spec.piezo_thickness_m
    EI = spec.core_youngs_modulus_Pa * b * (2 * h) ** 3 / 12 + 2 * spec.piezo_youngs_modulus_Pa * b * ((h + hp) ** 3 - h ** 3) / 3
    rhoA = b * (spec.core_density_kg_per_m3 * 2 * h + 2 * spec.piezo_density_kg_per_m3 * hp)
    return BETA_L ** 2 / (2 * np.pi * spec.length_m ** 2) * np.sqrt(EI / rhoA)


def test_example_actuator_modes_match_the_analytic_composite_cantilever():
    spec = load_bimorph(DATA / "beam.toml")
    fe = BimorphFE(spec, 16)
    # 16 Hermite elements converge like h^4 from above: within 2e-4 for modes 1-4 on any uniform beam
    # (docs/model_notes.md#fe-checks measured 1.5e-4 for mode 4)
    np.testing.assert_allclose(fe.natural_frequencies_hz(4), _analytic_hz(spec), rtol=2e-4)
    assert fe.natural_frequencies_hz(1)[0] == pytest.approx(188.1, abs=0.05)  # the value beam.toml quotes


def test_example_forc_table_is_the_documented_preisach_model_and_is_reproduced_exactly():
    spec_ = importlib.util.spec_from_file_location("synthesise_forc", DATA / "synthesise_forc.py")
    model = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(model)
    forc = load_forc(DATA / "forc.csv")
    np.testing.assert_array_equal(forc.alpha_V, np.arange(0, 41, 5.0))
    # the file is the model rounded to its 0.25 um quantum, which the identification detects
    np.testing.assert_allclose(forc.displacement_um, model.table_um(), atol=1e-9)
    ident = identify(forc, 4.2e-6, "measured")
    assert ident.report["quantum_um"] == pytest.approx(0.25, rel=1e-9)
    assert ident.report["max_grid_error_um"] < 1e-9  # every grid point reproduced (round-off only)
    assert ident.report["holdout_grid_V"] == [0.0, 10.0, 20.0, 30.0, 40.0]  # every other grid line
    assert ident.report["branches_monotone"]


def test_table2_quantum_is_detected_not_assumed():
    ident = identify(load_forc(), 3.69e-6, "fe")
    assert ident.report["quantum_um"] == pytest.approx(3.10058, abs=2e-4)  # five printed digits
    assert detect_quantum_um(np.array([0.0, 1.234, 2.718, 3.14159, 10.0])) is None


@pytest.mark.parametrize("grid", [np.array([-30.0, -10.0, 0.0, 5.0, 30.0]), np.array([0.0, 2.0, 7.0, 20.0])])
def test_any_grid_bipolar_or_non_uniform_is_reproduced_exactly(grid):
    # a synthetic table on the grid: a linear part, a loop and a (bipolar: negative) starting output
    n = grid.size
    y = np.full((n, n), np.nan)
    for i in range(n):
        for j in range(i + 1):
            y[i, j] = 5.0 * grid[j] + 0.02 * (grid[i] - grid[0]) * (grid[i] - grid[j])
    forc = ForcData(grid, grid.copy(), y)
    table = everett_from_forc(forc, 5e-6)
    for i in range(n):
        for j in range(i + 1):
            assert forc_response(table, grid[i], grid[j]) * 5.0 == pytest.approx(y[i, j], abs=1e-9)


def test_unimorph_static_gain_matches_the_neutral_axis_moment():
    spec = load_bimorph(DATA / "beam.toml")
    import dataclasses
    uni = dataclasses.replace(spec, piezo_layers=1)
    _, layers = bimorph_layers(uni)
    sec = section_properties(layers)
    # about the neutral axis z_n = ES / EA: EI_n = EI - ES^2 / EA, moment M_n = M + N z_n (N: axial force per volt)
    z_n = sec.ES / sec.EA
    tip = (sec.M_per_V + sec.N_per_V * z_n) * spec.length_m ** 2 / (2 * (sec.EI - sec.ES ** 2 / sec.EA))
    # the FE space holds the exact constant-curvature solution: round-off only
    assert BimorphFE(uni).static_tip_per_volt() == pytest.approx(tip, rel=1e-9)


def test_partial_patch_is_stiffer_at_the_tip_than_nothing_and_softer_than_full(tmp_path):
    text = (DATA / "beam.toml").read_text().replace("x2_m = 30e-3", "x2_m = 15e-3")
    (tmp_path / "half.toml").write_text(text)
    half, full = BimorphFE(load_bimorph(tmp_path / "half.toml")), BimorphFE(load_bimorph(DATA / "beam.toml"))
    # a half-length patch gives M L/2 curvature over the root half: tip = M (L/2)(L - L/4) / EI, i.e. 3/4 of full
    ratio = half.static_tip_per_volt() / full.static_tip_per_volt()
    assert ratio == pytest.approx(0.75, rel=1e-9)


def test_scenario_follows_its_files():
    sc = load_scenario(SCENARIO)
    assert (sc.amplifier.min_V, sc.amplifier.max_V) == (0.0, 40.0)  # the FORC grid's range
    prov = sc.plant.provenance()
    assert prov["plant_source"] == "files" and prov["plant_forc_file"].endswith("forc.csv")


def test_reach_check_uses_the_users_table(tmp_path):
    text = SCENARIO.read_text().replace("amplitude_um = 100.0", "amplitude_um = 400.0")
    text = text.replace('"data/', f'"{DATA.parent.as_posix()}/')
    (tmp_path / "far.toml").write_text(text)
    with pytest.raises(Exception, match=r"at most 351.5 um"):  # the table's f(40, 40)
        load_scenario(tmp_path / "far.toml")


@pytest.mark.parametrize("edit, where", [
    (("beam.toml", "thickness_m = 0.10e-3", "thickness_mm = 0.1"), "[core] thickness_mm"),
    (("beam.toml", "layers = 2", "layers = 3"), "[piezo] layers"),
    (("forc.csv", "20,27.50", "20,abc"), "row alpha_V=20 (line 9), column 'beta_V=0'"),
])
def test_bad_files_exit_2_naming_the_file_and_key(tmp_path, capsys, edit, where):
    name, old, new = edit
    for f in ("beam.toml", "forc.csv"):
        (tmp_path / f).write_text((DATA / f).read_text())
    (tmp_path / name).write_text((DATA / name).read_text().replace(old, new))
    scenario = tmp_path / "s.toml"
    scenario.write_text('[command]\ntype = "step"\namplitude_um = 10\n[plant]\nbimorph_file = "beam.toml"\n'
                        'forc_file = "forc.csv"\n')
    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert name in err and where in err
    assert not (tmp_path / "out").exists()  # nothing ran


def test_cli_plant_and_identify_report_the_scenarios_plant(capsys):
    assert main(["plant", "--scenario", str(SCENARIO), "--json"]) == 0
    plant = json.loads(capsys.readouterr().out)
    assert plant["natural_frequencies_hz"][0] == pytest.approx(188.1, abs=0.05)
    assert main(["identify", "--scenario", str(SCENARIO), "--json"]) == 0
    ident = json.loads(capsys.readouterr().out)
    assert ident["grid_V"][1] == 5.0 and ident["quantum_um"] == pytest.approx(0.25)


@pytest.mark.slow
def test_three_controllers_run_on_the_example_and_hinf_cancel_settles(tmp_path):
    from piezobench.testbench.runner import run_suite
    summary = run_suite([SCENARIO], out_dir=tmp_path, progress=False).set_index("controller")
    assert set(summary.index) == {"hinf_cancel", "pi_double_lead", "open_loop"}
    # the paper's criterion for its beam, 0.05 s for 100 um, on this beam too
    assert summary.loc["hinf_cancel", "settling_time_s"] < 0.05
    assert summary.loc["hinf_cancel", "plant_source"] == "files"
    assert summary.loc["hinf_cancel", "plant_bimorph_file"].endswith("beam.toml")


def test_a_bipolar_actuator_takes_commands_below_zero_down_to_its_reach(tmp_path):
    # FORC data on -30..30 V (ascending branch y = 10 um/V x V): the plant reaches -300 um at -30 V, so a
    # command may go below the rest position 0 um, down to that reach, and no further
    grid = [-30.0, -15.0, 0.0, 15.0, 30.0]
    rows = ["alpha_V," + ",".join(f"beta_V={b:g}" for b in grid)]
    for a in grid:
        rows.append(f"{a:g}," + ",".join(f"{10 * b + 0.5 * (a - b):g}" if b <= a else "" for b in grid))
    (tmp_path / "forc.csv").write_text("\n".join(rows) + "\n")
    base = '[plant]\nforc_file = "forc.csv"\n[command]\ntype = "step"\namplitude_um = 50\n'
    (tmp_path / "low.toml").write_text(base + "offset_um = -250\n")
    sc = load_scenario(tmp_path / "low.toml")
    assert (sc.amplifier.min_V, sc.amplifier.max_V) == (-30.0, 30.0) and sc.command.min_um == -250.0
    (tmp_path / "too_low.toml").write_text(base + "offset_um = -350\n")
    with pytest.raises(ScenarioError, match=r"command\.offset_um: found a command down to -350 um, expected a "
                                            r"command >= -300 um"):
        load_scenario(tmp_path / "too_low.toml")
