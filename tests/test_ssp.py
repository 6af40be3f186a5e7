"""The SSP export (fmus.ssp): its two variants (``reference_input``), what OMSimulator's importer needs,
and the runs of the archive in fmpy.ssp and in ecos (a third-party master from PyPI, ecospy).

Schema: fmpy's SSP reader validates SystemStructure.ssd against the SSP 1.0 XSD it ships
(``read_ssd(..., validate=True)``, lxml; it raises on a violation).

Delays: fmpy.ssp and ecos are Jacobi masters (both FMUs step on the outputs of the previous communication
point), so the plant applies each command one loop period after the controller computed it: their runs are
the testbench's loop with ``computation_delay_samples = 1`` (and the controller FMU's own delay 0). The
archive has no sensor, so the Python loop they are compared with has an ideal one (no noise, no
quantisation; the paper's sensor has no bandwidth limit). fmpy.ssp moves a system input through a
connection after the step: the controller sees the reference one sample late, and 0 in the first step.

Tolerance: both sides step the same plant FMU with the same h; what differs is the controller's arithmetic
(C in the controller FMU, numpy in the Python block: the same operations, possibly in another order or
fused), a few ulps of the ~10 V command per sample. The loop is stable and does not amplify such
rounding: over the run it stays orders of magnitude below 1e-9 um (measured: ~2e-13 um over 0.1 s), so
1e-9 um separates rounding from any real difference (one sample of delay more or less is ~2 um here).
"""

from __future__ import annotations

import dataclasses
import re
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.ssp import ssd as ssd_reader

from piezobench import defaults as D
from piezobench.fmus.ssp import (LOOP_ANNOTATION_TYPE, OMS_ANNOTATION_TYPE, OMS_NAMESPACE, REFERENCE_INPUTS,
                                 REFERENCE_PARAMETER_SET, SSD_NAMESPACE, connections, write_ssp)
from piezobench.testbench import runner
from piezobench.testbench.blocks import Amplifier, Sensor
from piezobench.testbench.cli import main
from piezobench.testbench.cosim import FmuPlant, run_loop
from piezobench.testbench.interop import export_ssp

STEP = runner.PAPER_SUITE / "step_100um.toml"
CONTROLLER = "pi_double_lead"
TOL_UM = 1e-9
NS = {"ssd": SSD_NAMESPACE, "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues", "oms": OMS_NAMESPACE,
      "pb": "urn:piezobench:loop:1"}


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    """The paper's step with pi_double_lead, ideal sensor and one sample of computation delay (the
    Jacobi masters' loop), its design, its truth plant FMU and both variants of loop.ssp."""
    sc = runner.load([STEP])[0]
    run = runner.Run(sc, CONTROLLER)
    runner.design([run])
    folder = tmp_path_factory.mktemp("ssp")
    paths = {w: export_ssp(sc, CONTROLLER, folder / f"{w}.ssp", design=run.design, reference_input=w)
             for w in REFERENCE_INPUTS}
    jacobi = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, noise_rms_um=0.0, resolution_um=0.0),
                                 loop=dataclasses.replace(sc.loop, computation_delay_samples=1))
    return jacobi, run.design, runner.plant_fmu(sc.plant, runner.truth_of(sc, run.design)), paths


def python_loop(sc, design, plant_fmu, r_um) -> np.ndarray:
    """y_um(t_k) of the testbench's loop (``run_loop``, the scenario's delay) on the plant FMU, reference r_um."""
    dt = sc.loop_period_s
    with FmuPlant(plant_fmu) as plant:
        series = run_loop(plant, runner.build_controller(sc, CONTROLLER, design),
                          Sensor(dt, len(r_um), **dataclasses.asdict(sc.sensor)),
                          Amplifier(dt, **dataclasses.asdict(sc.amplifier)), r_um, dt, sc.loop.computation_delay_samples)
    return series["y_um"].to_numpy()


def ssd_text(path) -> str:
    with zipfile.ZipFile(path) as zf:
        return zf.read("SystemStructure.ssd").decode()


@pytest.mark.parametrize("where", REFERENCE_INPUTS)
def test_fmpy_reads_and_validates_the_ssd(loop, where):
    sc, _, _, paths = loop
    ssd = ssd_reader.read_ssd(str(paths[where]), validate=True)  # raises on a schema violation
    assert ssd.version == "1.0" and ssd.name == sc.name
    system = ssd.system
    assert {e.name: e.source for e in system.elements} == {
        "controller": "resources/BimorphController.fmu", "plant": "resources/BimorphPlant.fmu"}
    found = {(c.startElement or "", c.startConnector, c.endElement or "", c.endConnector) for c in system.connections}
    assert found == {c[1:] for c in connections(where)}
    controller = next(e for e in system.elements if e.name == "controller")
    if where == "system":
        assert {(c.name, c.kind) for c in system.connectors} == {("reference", "input"), ("tip_displacement", "output")}
        assert [c.name for c in controller.connectors] == ["reference", "y_measured", "V"]
        assert controller.parameterBindings == []
    else:  # no system connector, no connection to the system: what ecos accepts
        assert system.connectors == [] and all(c.startElement and c.endElement for c in system.connections)
        assert [c.name for c in controller.connectors] == ["y_measured", "V"]
        (binding,) = controller.parameterBindings
        (values,) = binding.parameterValues
        assert values.name == REFERENCE_PARAMETER_SET
        assert [(p.name, float(p.value), p.unit) for p in values.parameters] == [("reference", 0.0, "m")]  # r(0) of the step


@pytest.mark.parametrize("where", REFERENCE_INPUTS)
def test_the_ssd_is_what_omsimulator_imports(loop, where):
    """OMSimulator cannot run here; this checks the structure its importer reads (OpenModelica/OMSimulator,
    Model::importFromSnapshot, Model::getSystemType, SystemWC::importFromSSD_SimulationInformation)."""
    sc, _, _, paths = loop
    text = ssd_text(paths[where])
    root = ElementTree.fromstring(text)
    # the root holds only what the importer accepts ("wrong xml schema detected" otherwise): no annotation
    assert [child.tag.split("}")[1] for child in root] == ["System", "Units", "DefaultExperiment"]
    # pugixml matches prefixed names literally: ssd:, ssc:, ssv:, oms: as OMSimulator writes them
    prefixes = set(re.findall(r"<(\w+):", text))
    assert prefixes <= {"ssd", "ssc", "ssv", "oms", "pb"} and {"ssd", "ssc", "oms"} <= prefixes
    assert f'xmlns:oms="{OMS_NAMESPACE}"' in text
    # the system's first annotation (the only one read) is OpenModelica's fixed-step master at the loop period
    first, second = root.find("ssd:System/ssd:Annotations", NS)
    assert first.get("type") == OMS_ANNOTATION_TYPE and second.get("type") == LOOP_ANNOTATION_TYPE
    master = first.find("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == sc.loop_period_s
    assert float(master.get("relativeTolerance")) > 0 and float(master.get("absoluteTolerance")) > 0
    assert len(first) == 1 and len(second) == 1  # SSP 1.0: one element inside an ssc:Annotation


def test_resources_are_the_two_fmus_and_the_annotation_documents_the_loop(loop, tmp_path):
    sc, design, truth_fmu, paths = loop
    with zipfile.ZipFile(paths["controller"]) as zf:
        assert set(zf.namelist()) == {"SystemStructure.ssd", "resources/BimorphController.fmu",
                                      "resources/BimorphPlant.fmu"}
        zf.extractall(tmp_path)
    ssd = ElementTree.fromstring(ssd_text(paths["controller"]))
    plant = read_model_description(str(tmp_path / "resources" / "BimorphPlant.fmu"))
    assert plant.guid == read_model_description(str(truth_fmu)).guid  # the scenario's truth plant
    ctrl = read_model_description(str(tmp_path / "resources" / "BimorphController.fmu"))
    assert float(ctrl.defaultExperiment.stepSize) == sc.loop_period_s and CONTROLLER in ctrl.description
    annotation = ssd.find(f"ssd:System/ssd:Annotations/ssc:Annotation[@type='{LOOP_ANNOTATION_TYPE}']", NS)
    loop_el, amp = annotation.find("pb:Loop", NS), annotation.find("pb:Loop/pb:Amplifier", NS)
    assert float(loop_el.get("stepSize_s")) == sc.loop_period_s and loop_el.get("referenceInput") == "controller"
    assert loop_el.get("controller") == CONTROLLER and loop_el.get("computationDelaySamples") == "0"
    assert (float(amp.get("min_V")), float(amp.get("max_V")), amp.get("slew_V_per_s")) == (0.0, 60.0, "none")
    assert float(ssd.find("ssd:DefaultExperiment", NS).get("stopTime")) == sc.duration_s


def test_fmpy_ssp_runs_the_system_variant_one_sample_late(loop):
    """fmpy.ssp: the Jacobi loop, and the system input one sample late (0 in the first step); fed one sample
    ahead, the reference arrives on time (the first step's is still 0: r(0) = 0 for this step at 5 ms)."""
    from fmpy.ssp.simulation import simulate_ssp

    sc, design, truth_fmu, paths = loop
    n, dt = sc.n_samples, sc.loop_period_s
    r_um = sc.command.reference(np.arange(n + 1) * dt)
    assert r_um[0] == 0.0 and r_um[-1] == 100.0

    def ssp_run(shift):  # y(t_1) ... y(t_n): row k of fmpy's result is after the step from t_k
        result = simulate_ssp(str(paths["system"]), stop_time=(n - 0.5) * dt, step_size=dt,
                              input={"reference": lambda t: r_um[min(round(t / dt) + shift, n)] * 1e-6})
        assert len(result) == n
        return result["plant.tip_displacement"] * 1e6

    late = np.concatenate([[0.0], r_um[:-1]])  # what the controller sees: r_{k-1}, 0 at k = 0
    assert np.max(np.abs(ssp_run(0) - python_loop(sc, design, truth_fmu, late)[1:])) <= TOL_UM
    y_py = python_loop(sc, design, truth_fmu, r_um)
    assert np.max(np.abs(ssp_run(1) - y_py[1:])) <= TOL_UM
    assert y_py[-1] > 90.0  # the loop did move the beam


def _ecos():
    """ecospy's simulation class; a test fails (never skips) when ecos cannot start."""
    try:
        from ecospy import EcosLib, EcosSimulation
    except (ImportError, OSError) as e:  # OSError: libecosc.so without its libtbb (Debian: libtbb12)
        pytest.fail(f"ecos cannot start ({type(e).__name__}: {e}); install the test extras and Debian's libtbb12")
    EcosLib.set_log_level("warn")
    return EcosSimulation


def ecos_run(path, dt, n, r_um=None) -> np.ndarray:
    """y_um(t_0) ... y_um(t_{n-1}) of ecos' fixed-step master on the controller variant; the reference is
    controller.reference, its initial value from the archive's parameter set, then r_um[k] before step k."""
    with _ecos()(step_size=dt, ssp_path=str(path)) as sim:
        assert sim.init(parameter_set=REFERENCE_PARAMETER_SET)
        y = [sim.get_real("plant::tip_displacement")]
        for k in range(n - 1):
            if r_um is not None:
                sim.set_real("controller::reference", r_um[k] * 1e-6)
            sim.step(1)
            y.append(sim.get_real("plant::tip_displacement"))
        assert sim.get_time() == pytest.approx((n - 1) * dt, rel=1e-12)  # h added each step: ulps of drift
        sim.terminate()
    return np.array(y) * 1e6


def test_ecos_runs_the_controller_variant_as_the_python_loop_with_one_sample_of_delay(loop):
    sc, design, truth_fmu, paths = loop
    n, dt = sc.n_samples, sc.loop_period_s
    r_um = sc.command.reference(np.arange(n) * dt)
    y_ecos, y_py = ecos_run(paths["controller"], dt, n, r_um), python_loop(sc, design, truth_fmu, r_um)
    assert np.max(np.abs(y_ecos - y_py)) <= TOL_UM
    no_delay = python_loop(dataclasses.replace(sc, loop=dataclasses.replace(sc.loop, computation_delay_samples=0)),
                           design, truth_fmu, r_um)
    assert np.max(np.abs(y_ecos - no_delay)) > 1e3 * TOL_UM  # ecos is Jacobi: not the Gauss-Seidel loop
    assert y_py[-1] > 90.0


def test_ecos_applies_the_reference_s_initial_value(loop, tmp_path):
    """The controller variant's parameter binding: controller.reference starts at r(0), here 40 um, and
    with nothing else setting it the loop is the Python loop on a constant 40 um."""
    sc, design, truth_fmu, paths = loop
    with zipfile.ZipFile(paths["controller"]) as zf:
        zf.extractall(tmp_path)
    path = write_ssp(tmp_path / "constant.ssp", tmp_path / "resources" / "BimorphPlant.fmu",
                     tmp_path / "resources" / "BimorphController.fmu", name="constant", description="40 um",
                     step_size_s=sc.loop_period_s, stop_time_s=sc.duration_s, amplifier=sc.amplifier, delay_samples=0,
                     controller=CONTROLLER, reference_input="controller", reference_start_m=40e-6)
    n = 600
    y_ecos = ecos_run(path, sc.loop_period_s, n)
    y_py = python_loop(sc, design, truth_fmu, np.full(n, 40.0))
    assert np.max(np.abs(y_ecos - y_py)) <= TOL_UM and y_py[-1] > 20.0


def test_ecos_refuses_connections_to_the_system(loop):
    """Why the controller variant exists (and is the default): ecos 0.7.2 looks every connection's elements
    up among the components, and the system ("") is none."""
    sc, _, _, paths = loop
    with pytest.raises(Exception, match="No element named: $"):
        _ecos()(step_size=sc.loop_period_s, ssp_path=str(paths["system"]))


def test_cli_export_ssp(capsys, tmp_path):
    target = tmp_path / "sub" / "loop.ssp"
    assert main(["export-ssp", str(STEP), "--controller", "hinf_cancel", "--parents", "-o", str(target)]) == 0
    assert capsys.readouterr().out.strip() == str(target)
    assert ssd_reader.read_ssd(str(target), validate=True).system.connectors == []  # default: controller
    assert D.SSP_REFERENCE_INPUT == "controller"
    system = tmp_path / "system.ssp"
    assert main(["export-ssp", str(STEP), "--reference-input", "system", "-o", str(system)]) == 0
    capsys.readouterr()
    assert len(ssd_reader.read_ssd(str(system), validate=True).system.connectors) == 2


@pytest.mark.parametrize("argv, words", [
    (["export-ssp", str(STEP), "--controller", "no_such", "-o", "x.ssp"], "unknown controller 'no_such'"),
    (["export-ssp", "/no/such.toml", "-o", "x.ssp"], "/no/such.toml"),
    (["export-ssp", str(STEP), "-o", "/dev/null"], "cannot write the SSP archive"),
])
def test_cli_export_ssp_bad_input(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err


def test_cli_export_ssp_bad_reference_input(capsys, tmp_path):
    assert main(["export-ssp", str(STEP), "--reference-input", "plant", "-o", str(tmp_path / "x.ssp")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--reference-input" in err and "invalid choice: 'plant'" in err
    assert "controller" in err and "system" in err and not (tmp_path / "x.ssp").exists()


def test_write_ssp_refuses_an_unknown_reference_input(loop, tmp_path):
    from piezobench.errors import FmuBuildError

    sc, _, truth_fmu, _ = loop
    with pytest.raises(FmuBuildError, match="reference input: found 'both', expected one of controller, system"):
        write_ssp(tmp_path / "x.ssp", truth_fmu, truth_fmu, name="x", description="x", step_size_s=sc.loop_period_s,
                  stop_time_s=sc.duration_s, amplifier=sc.amplifier, delay_samples=0, controller=CONTROLLER,
                  reference_input="both", reference_start_m=0.0)
    assert not (tmp_path / "x.ssp").exists()
