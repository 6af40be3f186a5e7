"""Scenario files as a careless or hostile user writes them: exit 0 or exit 2 naming the key, nothing else.

A hypothesis strategy builds scenario documents from the schema itself (the keys of every config
section, ``testbench.config.toml_keys``) with values of wrong types, extreme magnitudes and odd names, and
checks the parser's contract: a valid :class:`Scenario` within the documented limits, or a one-line
:class:`ScenarioError` that names a key. The CLI regressions check that a bad name is refused before
anything is written, inside or outside ``--out``.
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from piezobench.errors import PiezobenchError, ScenarioError
from piezobench.testbench.cli import main
from piezobench.testbench.config import (
    MAX_RUN_SAMPLES, AmplifierConfig, Command, ControllerSpec, DesignConfig, LoopConfig, OutputConfig, PlantConfig,
    ScoringConfig, SensorConfig, toml_keys,
)
from piezobench.testbench.scenario import load_scenario

ODD_NAMES = ["", ".", "..", "../../x", "a/b", "a b", "a\nb", "x" * 300, "x" * 10_000, "-lead", "ok_name.v2", "é"]
EXTREMES = [0, -1, 1, 2, 7, 1e308, -1e308, 5e-324, 1e-9, 1e9, 2**70, 0.5, 60.0, 100.0, 1000.0, 20000.0]


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
    if isinstance(value, str):
        return json.dumps(value)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"


def _toml(document: dict) -> str:
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in document.items() if not isinstance(v, dict)]
    for key, table in document.items():
        if isinstance(table, dict):
            lines.append(f"[{key}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


scalars = st.one_of(st.sampled_from(EXTREMES), st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(-2**63, 2**63 - 1), st.booleans(), st.sampled_from(ODD_NAMES),
                    st.sampled_from(["step", "sine", "triangle", "staircase", "csv", "tf", "ss_discrete",
                                     "holdout20", "paper", "measured", "fe", "hinf_cancel", "x.csv"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
    st.sampled_from(["a", "modes", "type"]), inner, max_size=2), max_leaves=8)


def _section(keys):
    return st.dictionaries(st.sampled_from(keys + ("unknown_key", "amplitude")), values, max_size=4)


documents = st.fixed_dictionaries(
    {"command": st.fixed_dictionaries({"type": st.sampled_from(["step", "sine", "triangle", "staircase", "csv"])},
                                      optional={k: values for k in toml_keys(Command) if k != "type"})},
    optional={
        "name": st.one_of(st.sampled_from(ODD_NAMES), values), "description": values, "controllers": values,
        "loop_rate_hz": values, "duration_s": values,
        "sensor": _section(toml_keys(SensorConfig)), "amplifier": _section(toml_keys(AmplifierConfig)),
        "scoring": _section(toml_keys(ScoringConfig)), "loop": _section(toml_keys(LoopConfig)),
        "output": _section(toml_keys(OutputConfig)),
        "plant": _section(toml_keys(PlantConfig) + toml_keys(DesignConfig)),
    })


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(document=documents)
def test_any_document_parses_or_names_a_key(tmp_path, document):
    path = tmp_path / "case.toml"
    path.write_text(_toml(document))
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(f"{path}: ")
        assert exc.key and ": found " in message and ", expected " in message
        return
    assert 2 <= sc.n_samples <= MAX_RUN_SAMPLES
    assert sc.command.min_um >= 0.0 and math.isfinite(sc.command.max_um)


@settings(max_examples=60, deadline=None)
@given(controller=st.dictionaries(st.sampled_from(toml_keys(ControllerSpec) + ("extra",)), values, max_size=5))
def test_any_custom_controller_parses_or_names_a_key(tmp_path_factory, controller):
    path = tmp_path_factory.mktemp("c") / "case.toml"
    path.write_text('[command]\ntype = "step"\namplitude_um = 10\n'
                    + "[[controller]]\n" + "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in controller.items()))
    try:
        load_scenario(path)
    except ScenarioError as exc:
        assert exc.key.startswith(("controller", "controllers")) and ": found " in str(exc)


def test_deeply_nested_toml_is_invalid_toml_not_a_crash(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(ScenarioError, match=r"\(toml\): found invalid TOML"):
        load_scenario(path)


@pytest.mark.parametrize("text, key", [
    ("duration_s = 1e308\n", "duration_s"),
    ("duration_s = 1e9\n", "duration_s"),
    ("[sensor]\nnoise_rms_um = 1e308\n", "sensor.noise_rms_um"),
    ("[sensor]\nresolution_um = 1e308\n", "sensor.resolution_um"),
    ("[scoring]\nsteady_periods = 1000000000\n", "scoring.steady_periods"),
    ("[plant.design]\norder = 100\n", "plant.design.order"),
    ("[amplifier]\nmin_V = -1\n", "amplifier.min_V"),
    ("[amplifier]\nmax_V = 1e308\n", "amplifier.max_V"),
    ("[plant]\ndamping = 0\n", "plant.damping"),
    ("[plant]\ndamping = 1e308\n", "plant.damping"),
    ("[plant.design]\neps_e = 1e308\n", "plant.design.eps_e"),
    ("loop_rate_hz = 50\n", "loop_rate_hz"),
    ("duration_s = 1e-6\n", "duration_s"),
    ("[plant]\nfrequencies_hz = [150, 900, 2600, 12000]\n", "plant.frequencies_hz"),
    ('name = ""\n', "name"),
    ('name = "../../x"\n', "name"),
    ('name = "a b"\n', "name"),
    (f'name = "{"x" * 300}"\n', "name"),
])
def test_issue_examples_are_refused_naming_the_key(tmp_path, text, key):
    path = tmp_path / "case.toml"
    path.write_text(text + '[command]\ntype = "step"\namplitude_um = 10\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.key == key


def test_vanishing_step_is_refused(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text('[command]\ntype = "step"\namplitude_um = 5e-324\n')
    with pytest.raises(ScenarioError, match="command.amplitude_um: .*at least 0.001 um"):
        load_scenario(path)


def test_csv_command_with_a_byte_order_mark_is_read(tmp_path):
    (tmp_path / "cmd.csv").write_bytes("\ufefftime_s,position_um\n0,0\n0.01,10\n".encode("utf-8"))
    path = tmp_path / "csv.toml"
    path.write_text('[command]\ntype = "csv"\nfile = "cmd.csv"\n')
    sc = load_scenario(path)
    assert sc.command.samples_position_um == (0.0, 10.0)


@pytest.mark.parametrize("name", ["../../escaped", "a/b", "..", "x" * 300])
def test_cli_refuses_a_bad_name_before_writing_anything(tmp_path, capsys, name):
    scenario = tmp_path / "in" / "s.toml"
    scenario.parent.mkdir()
    scenario.write_text(f'name = {json.dumps(name)}\n[command]\ntype = "step"\namplitude_um = 10\n')
    out = tmp_path / "work" / "out"
    assert main(["run", str(scenario), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "name: found" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "work").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_two_scenarios_of_one_name_are_refused(tmp_path):
    for stem in ("a", "b"):
        (tmp_path / f"{stem}.toml").write_text('name = "same"\n[command]\ntype = "step"\namplitude_um = 10\n')
    from piezobench.testbench.scenario import load_scenarios
    with pytest.raises(ScenarioError, match=r"b\.toml: name: .*the name of .*a\.toml too"):
        load_scenarios(tmp_path)


@pytest.mark.parametrize("special", ["/dev/zero", "fifo"])
def test_only_regular_files_are_read(tmp_path, special):
    import os
    path = special
    if special == "fifo":
        path = tmp_path / "pipe.toml"
        os.mkfifo(path)
    with pytest.raises(PiezobenchError, match="not a regular file"):
        load_scenario(path)
