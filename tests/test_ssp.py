"""The SSP export (fmus.ssp): fmpy's SSP reader validates the archive against the SSP 1.0 schema and
reads its structure, and fmpy's SSP master runs the loop with the documented semantics."""

from __future__ import annotations

import dataclasses
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import read_model_description

from piezobench.fmus.ssp import CONNECTIONS, LOOP_ANNOTATION_TYPE
from piezobench.testbench.interop import export_ssp
from piezobench.testbench import runner
from piezobench.testbench.blocks import Amplifier, Sensor
from piezobench.testbench.cli import main
from piezobench.testbench.cosim import FmuPlant, run_loop

ssd_reader = pytest.importorskip("fmpy.ssp.ssd", reason="fmpy's SSP reader (needs lxml)")

STEP = runner.PAPER_SUITE / "step_100um.toml"


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    """The paper's step with pi_double_lead as loop.ssp, and the scenario's design."""
    sc = runner.load([STEP])[0]
    run = runner.Run(sc, "pi_double_lead")
    runner.design([run])
    path = export_ssp(sc, "pi_double_lead", tmp_path_factory.mktemp("ssp") / "loop.ssp", design=run.design)
    return sc, run.design, path


def test_fmpy_reads_and_validates_the_ssd(loop):
    sc, _, path = loop
    ssd = ssd_reader.read_ssd(str(path), validate=True)  # raises on a schema violation
    assert ssd.version == "1.0" and ssd.name == sc.name
    system = ssd.system
    assert {e.name: e.source for e in system.elements} == {
        "controller": "resources/BimorphController.fmu", "plant": "resources/BimorphPlant.fmu"}
    assert {(c.name, c.kind) for c in system.connectors} == {("reference", "input"), ("tip_displacement", "output")}
    found = {(c.startElement or "", c.startConnector, c.endElement or "", c.endConnector) for c in system.connections}
    assert found == {c[1:] for c in CONNECTIONS}
    assert {c[0] for c in CONNECTIONS} >= {"reference", "measurement", "voltage"}


def test_resources_are_the_two_fmus_and_the_annotation_documents_the_loop(loop, tmp_path):
    sc, design, path = loop
    with zipfile.ZipFile(path) as zf:
        assert set(zf.namelist()) == {"SystemStructure.ssd", "resources/BimorphController.fmu",
                                      "resources/BimorphPlant.fmu"}
        ssd = ElementTree.fromstring(zf.read("SystemStructure.ssd"))
        zf.extractall(tmp_path)
    plant = read_model_description(str(tmp_path / "resources" / "BimorphPlant.fmu"))
    truth_fmu = runner.plant_fmu(sc.plant, runner.truth_of(sc, design))
    assert plant.guid == read_model_description(str(truth_fmu)).guid  # the scenario's truth plant
    ctrl = read_model_description(str(tmp_path / "resources" / "BimorphController.fmu"))
    assert float(ctrl.defaultExperiment.stepSize) == sc.loop_period_s and "pi_double_lead" in ctrl.description
    ns = {"ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon", "pb": "urn:piezobench:loop:1"}
    annotation = ssd.find(f".//ssc:Annotation[@type='{LOOP_ANNOTATION_TYPE}']", ns)
    loop_el, amp = annotation.find("pb:Loop", ns), annotation.find("pb:Loop/pb:Amplifier", ns)
    assert float(loop_el.get("stepSize_s")) == sc.loop_period_s
    assert loop_el.get("controller") == "pi_double_lead" and loop_el.get("computationDelaySamples") == "0"
    assert (float(amp.get("min_V")), float(amp.get("max_V")), amp.get("slew_V_per_s")) == (0.0, 60.0, "none")
    de = ssd.find("{http://ssp-standard.org/SSP1/SystemStructureDescription}DefaultExperiment")
    assert float(de.get("stopTime")) == sc.duration_s


def test_fmpy_ssp_master_runs_the_loop_as_documented(loop):
    """fmpy.ssp steps both FMUs on the previous outputs (Jacobi) and moves the system input through a
    connection: the testbench's loop with the reference and the command each one sample later."""
    from fmpy.ssp.simulation import simulate_ssp

    sc, design, path = loop
    n, dt = 600, sc.loop_period_s
    sc = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, noise_rms_um=0.0, resolution_um=0.0))
    r_um = sc.command.reference(np.arange(n + 1) * dt)
    result = simulate_ssp(str(path), stop_time=(n - 0.5) * dt, step_size=dt,
                          input={"reference": lambda t: r_um[round(t / dt)] * 1e-6})

    class Late:  # the controller sees r_{k-1}, and its command is applied one sample later
        def __init__(self, block):
            self.block = block

        def reset(self):
            self.block.reset()
            self.r_prev = self.pending = 0.0

        def step(self, r, y):
            out, self.pending, self.r_prev = self.pending, self.block.step(self.r_prev, y), r
            return out

    truth_fmu = runner.plant_fmu(sc.plant, runner.truth_of(sc, design))
    with FmuPlant(truth_fmu) as plant:
        ref = run_loop(plant, Late(runner.build_controller(sc, "pi_double_lead", design)),
                       Sensor(dt, n + 1, **dataclasses.asdict(sc.sensor)), Amplifier(dt, **dataclasses.asdict(sc.amplifier)),
                       r_um, dt)
    y_ssp = result["plant.tip_displacement"] * 1e6  # row k: after the step from t_k
    assert len(y_ssp) == n
    assert np.max(np.abs(y_ssp - ref["y_um"].to_numpy()[1:n + 1])) <= 1e-6
    assert y_ssp[-1] > 20.0


def test_cli_export_ssp(capsys, tmp_path):
    target = tmp_path / "sub" / "loop.ssp"
    assert main(["export-ssp", str(STEP), "--controller", "hinf_cancel", "--parents", "-o", str(target)]) == 0
    assert capsys.readouterr().out.strip() == str(target)
    ssd_reader.read_ssd(str(target), validate=True)


@pytest.mark.parametrize("argv, words", [
    (["export-ssp", str(STEP), "--controller", "no_such", "-o", "x.ssp"], "unknown controller 'no_such'"),
    (["export-ssp", "/no/such.toml", "-o", "x.ssp"], "/no/such.toml"),
    (["export-ssp", str(STEP), "-o", "/dev/null"], "cannot write the SSP archive"),
])
def test_cli_export_ssp_bad_input(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err
