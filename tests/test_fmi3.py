"""FMI 3.0 Co-Simulation FMUs (fmus.fmi3, fmus/src/fmi3_layer.c) from the same model sources as FMI 2.0.

Checked with fmpy: ``validate_fmu`` is clean; an FMU3Slave run of the plant and of the two-FMU loop
(controller + plant) equals the FMI 2.0 FMUs' run to 0 ulp (both layers call the same model code,
compiled with the same flags, in the same order: there is no rounding that could differ); the
serialized state has the same payload and checksum; the misuse of the FMI 2.0 tests (wrong state,
NaN input, non-positive step, corrupted serialized state, ...) answers fmi3Error with a log message.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import re
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.model_description import read_build_description
from fmpy.fmi3 import FMU3Model, FMU3ScheduledExecution, FMU3Slave
from fmpy.validation import validate_fmu

from fmu_instance import ERROR, LoggedInstance, rejected
from piezobench.fmus.controller_export import export_controller_fmu
from piezobench.fmus import export as fx
from piezobench.fmus.export import export_fmu, fmi2_headers_dir
from piezobench.fmus.fmi3 import fmi_layer, time_vr
from piezobench.errors import FmuBuildError
from piezobench.models.plant import build_plant
from piezobench.testbench import runner
from piezobench.testbench.cli import main
from piezobench.testbench.interop import controller_plan

HEADER = struct.Struct("<IIQQQ")  # SerialHeader: magic, version, totalSize, guidHash, checksum
CHECKSUM_OFFSET = 24
OUTPUTS = ["tip_displacement", "V_eff", "polarization_term", "V_applied"]


def fnv1a_64(data: bytes) -> int:
    h = 1469598103934665603
    for b in data:
        h = ((h ^ b) * 1099511628211) % 2**64
    return h


class Slave3:
    """An fmpy FMU3Slave of ``path`` whose logger records (status, category, message); initialised at t = 0."""

    def __init__(self, path, name="x", init=True, logging_on=False, unzipped=None):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = unzipped or extract(str(path))
        self.messages = []
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log)
        if init:
            self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()

    def _log(self, env, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def set(self, names, values):
        self.fmu.setFloat64([self.vr[n] for n in names], list(values))

    def get(self, names):
        return self.fmu.getFloat64([self.vr[n] for n in names])

    def step(self, t, h):
        self.fmu.doStep(t, h)

    def rejects(self, call, *args, match=None):
        """call(*args) fails with fmi3Error and logs an error message (containing ``match``)."""
        return rejected(self.messages, call, *args, match=match)

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


class Slave2(LoggedInstance):
    """The FMI 2.0 FMU through fmpy, with the interface of :class:`Slave3`."""

    def __init__(self, path, name="x"):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(str(path))
        super().__init__(self.md, self.dir, name)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], list(values))

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def step(self, t, h):
        self.fmu.doStep(t, h)

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    spec = build_plant()
    folder = tmp_path_factory.mktemp("plants")
    return export_fmu(spec, folder / "P2.fmu", fmi_version=2), export_fmu(spec, folder / "P3.fmu", fmi_version=3)


@pytest.fixture(scope="module")
def step_run():
    """The paper's 100 um step with an ideal sensor: its scenario and design through the runner's stages."""
    sc = runner.load([runner.PAPER_SUITE / "step_100um.toml"])[0]
    sc = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, noise_rms_um=0.0, resolution_um=0.0))
    runs = runner.plan([sc])
    runner.design(runs)
    return sc, runs[0].design


@pytest.fixture()
def plant3(plants):
    s = Slave3(plants[1])
    yield s
    s.close()


# ------------------------------------------------------------------------------------------
# the model description
# ------------------------------------------------------------------------------------------

def test_fmpy_validate_is_clean(plants, step_run, tmp_path):
    sc, design = step_run
    controller = export_controller_fmu(controller_plan(sc, "hinf_cancel", design), tmp_path / "K.fmu", fmi_version=3)
    for path in (plants[1], controller):
        assert validate_fmu(str(path)) == []


def test_model_description_3(plants):
    md2, md3 = (read_model_description(str(p)) for p in plants)
    assert (md3.fmiVersion, md2.fmiVersion) == ("3.0", "2.0")
    assert md3.guid != md2.guid  # the instantiation token is the content hash of the FMI 3.0 build
    cs = md3.coSimulation
    assert cs.modelIdentifier == "BimorphPlant" and cs.canHandleVariableCommunicationStepSize
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and not cs.hasEventMode  # fmpy spells them so
    var2 = {v.name: v for v in md2.modelVariables}
    var3 = {v.name: v for v in md3.modelVariables}
    time, = [v for v in md3.modelVariables if v.causality == "independent"]
    highest = max(v.valueReference for v in md2.modelVariables)
    assert (time.name, time.type, time.unit, time.valueReference) == ("time", "Float64", "s", highest + 1)
    assert set(var3) - {"time"} == set(var2)
    typed = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    for name, v in var2.items():
        w = var3[name]
        assert (w.type, w.valueReference, w.causality, w.variability, w.unit, w.displayUnit, w.start) == \
            (typed[v.type], v.valueReference, v.causality, v.variability, v.unit, v.displayUnit, v.start), name
    assert var3["tip_displacement"].unit == "m" and var3["tip_displacement"].displayUnit == "um"
    assert sorted(u.variable.valueReference for u in md3.outputs) == \
        sorted(v.valueReference for v in md2.modelVariables if v.causality == "output")
    assert all(not u.dependencies for u in md3.outputs)


def test_every_fmi3_function_is_exported(plants):
    """fmpy looks up all of them, even for Co-Simulation: the library has every function of fmi3Functions.h."""
    names = re.findall(r"FMI3_Export\s+fmi3\w+TYPE\s+(fmi3\w+);", (fmi2_headers_dir() / "fmi3Functions.h").read_text())
    assert len(names) > 70
    s = Slave3(plants[1])
    try:
        missing = [n for n in names if not hasattr(s.fmu.dll, n)]
        assert missing == []
    finally:
        s.close()


FMI3_HEADERS = {"fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"}


def rebuild_from_sources(path, folder):
    """Unzip the FMU into ``folder`` and replace its binary by one compiled from ``sources/`` as its
    ``buildDescription.xml`` says, with gcc (or cc) and the standard FMI 3.0 headers from fmpy's
    ``c-code/``; the unzipped folder."""
    unzipped = Path(extract(str(path), str(folder)))
    shipped = {p.name for p in (unzipped / "sources").iterdir()}
    assert "buildDescription.xml" in shipped and not shipped & FMI3_HEADERS  # FMI 3.0, section 2.5
    config, = read_build_description(str(unzipped))  # validated against fmpy's fmi3BuildDescription.xsd
    files, = config.sourceFileSets
    assert config.modelIdentifier == read_model_description(str(path)).coSimulation.modelIdentifier
    assert (files.language, files.sourceFiles) == ("C99", ["fmi3_layer.c", "model.c"])
    assert files.includeDirectories == [] and files.preprocessorDefinitions == []  # none needed
    binary = unzipped / "binaries" / "x86_64-linux" / f"{config.modelIdentifier}.so"
    binary.unlink()
    cc = shutil.which("gcc") or shutil.which("cc")
    subprocess.run([cc, *fx.CFLAGS, "-I", str(fmi2_headers_dir()), "-o", str(binary),
                    *[str(unzipped / "sources" / name) for name in files.sourceFiles], "-lm"], check=True)
    return str(unzipped)


def test_sources_build_from_the_build_description(plants, step_run, tmp_path):
    """sources/ holds no FMI 3.0 header; compiled per buildDescription.xml against the standard ones, the
    binary exports fmi3DoStep and runs as the shipped one (the same flags: to 0 ulp)."""
    rng = np.random.default_rng(5)
    volts = np.clip(np.cumsum(rng.normal(0.0, 2.0, 500)) + 30.0, -10.0, 70.0)
    hs = np.full(500, 5e-5)
    shipped, rebuilt = Slave3(plants[1]), Slave3(plants[1], unzipped=rebuild_from_sources(plants[1], tmp_path / "P"))
    try:
        assert hasattr(rebuilt.fmu.dll, "fmi3DoStep")
        assert plant_run(rebuilt, volts, hs) == plant_run(shipped, volts, hs)
    finally:
        shipped.close()
        rebuilt.close()

    sc, design = step_run
    controller = export_controller_fmu(controller_plan(sc, "hinf_cancel", design), tmp_path / "K.fmu", fmi_version=3)
    runs = []
    for s in (Slave3(controller), Slave3(controller, unzipped=rebuild_from_sources(controller, tmp_path / "K"))):
        try:
            V = []
            for k in range(400):
                r = 1e-4 if (k // 100) % 2 else 2e-5
                s.set(["reference", "y_measured"], [r, r * (1.0 - 0.98 ** (k % 100 + 1))])
                s.step(k * sc.loop_period_s, sc.loop_period_s)
                V += s.get(["V"])
            runs.append(V)
        finally:
            s.close()
    assert runs[1] == runs[0] and np.ptp(runs[0]) > 1.0


def test_unknown_fmi_version_is_refused(tmp_path):
    with pytest.raises(FmuBuildError, match="FMI version 4"):
        fmi_layer(4)


# ------------------------------------------------------------------------------------------
# the same numbers as FMI 2.0
# ------------------------------------------------------------------------------------------

def plant_run(slave, volts, hs, t0=0.0):
    """Every output of the plant after each step from ``t0`` (Float64/Real, the clamp flag, the memory entries)."""
    rows, t = [], t0
    booleans = slave.fmu.getBoolean if isinstance(slave, Slave3) else slave.fmu.getBoolean
    integers = slave.fmu.getInt32 if isinstance(slave, Slave3) else slave.fmu.getInteger
    for v, h in zip(volts, hs):
        slave.set(["V"], [v])
        slave.step(t, h)
        t += h
        rows.append((*slave.get(OUTPUTS), *booleans([slave.vr["input_clamped"]]),
                     *integers([slave.vr["memory_entries"]])))
    return rows


def test_plant_run_equals_the_fmi2_run_to_0_ulp(plants):
    rng = np.random.default_rng(3)
    n = 3000
    volts = np.clip(np.cumsum(rng.normal(0.0, 2.0, n)) + 30.0, -10.0, 70.0)  # reversals, and clamps at both ends
    hs = np.where(rng.random(n) < 0.1, rng.uniform(1e-5, 2e-4, n), 5e-5)   # the loop step and variable ones
    s2, s3 = Slave2(plants[0]), Slave3(plants[1])
    try:
        rows2, rows3 = plant_run(s2, volts, hs), plant_run(s3, volts, hs)
        assert rows3 == rows2  # exactly: the same C code on the same inputs
        assert max(r[0] for r in rows3) > 1e-5 and any(r[4] for r in rows3)  # it moved, and clamped
        assert s3.vr["time"] == time_vr(fx.plant_variables(4))
        t = 0.0
        for h in hs:
            t += h
        assert s3.fmu.getFloat64([s3.vr["time"]]) == [t]  # the independent variable reads the FMU's time
    finally:
        s2.close()
        s3.close()


def loop(controller, plant, r_um, dt, amplifier):
    """The two-FMU loop of tests/test_controller_fmu.py (controller first, then the plant with its V)."""
    y_m, t, out = 0.0, 0.0, []
    for r in r_um:
        controller.set(["reference", "y_measured"], [r * 1e-6, y_m])
        controller.step(t, dt)
        V, = controller.get(["V"])
        plant.set(["V"], [min(max(V, amplifier.min_V), amplifier.max_V)])
        plant.step(t, dt)
        y_m, = plant.get(["tip_displacement"])
        out.append((V, y_m))
        t += dt
    return out


@pytest.mark.parametrize("name", ["hinf_cancel", "pi_double_lead"])
def test_controller_loop_equals_the_fmi2_loop_to_0_ulp(plants, step_run, name, tmp_path):
    sc, design = step_run
    plan = controller_plan(sc, name, design)
    k2 = export_controller_fmu(plan, tmp_path / "K2.fmu", fmi_version=2)
    k3 = export_controller_fmu(plan, tmp_path / "K3.fmu", fmi_version=3)
    n, dt = sc.n_samples, sc.loop_period_s
    r_um = sc.command.reference(np.arange(n) * dt)
    results = []
    for cls, (k, p) in ((Slave2, (k2, plants[0])), (Slave3, (k3, plants[1]))):
        controller, plant = cls(k, "K"), cls(p, "P")
        try:
            results.append(loop(controller, plant, r_um, dt, sc.amplifier))
        finally:
            controller.close()
            plant.close()
    assert results[1] == results[0]
    assert results[1][-1][1] > 50e-6  # the loop did move the beam


def test_serialized_state_is_the_fmi2_form_with_the_same_checksum(plants):
    volts, hs = [10.0, 40.0, 20.0, 55.0] * 50, [5e-5] * 200
    s2, s3 = Slave2(plants[0]), Slave3(plants[1])
    try:
        plant_run(s2, volts, hs)
        plant_run(s3, volts, hs)
        blob2 = s2.fmu.serializeFMUstate(s2.fmu.getFMUstate())
        state3 = s3.fmu.getFMUState()
        blob3 = s3.fmu.serializeFMUState(state3)
        assert len(blob3) == len(blob2)
        assert blob3[HEADER.size:] == blob2[HEADER.size:]  # the same payload: time, state machine, model data
        magic, version, size, guid_hash, checksum = HEADER.unpack_from(blob3)
        assert (magic, version, size) == HEADER.unpack_from(blob2)[:3] and size == len(blob3)
        assert guid_hash == fnv1a_64(read_model_description(str(plants[1])).guid.encode())  # tied to this build
        assert checksum == fnv1a_64(blob3[:CHECKSUM_OFFSET] + blob3[HEADER.size:])
        # replay: the state restored from its serialized form gives the same steps
        t0 = 200 * 5e-5
        after = plant_run(s3, volts[:40], hs[:40], t0)
        s3.fmu.setFMUState(s3.fmu.deserializeFMUState(blob3))
        assert plant_run(s3, volts[:40], hs[:40], t0) == after
        s3.fmu.freeFMUState(state3)
    finally:
        s2.close()
        s3.close()


def test_controller_under_omsimulator_s_step_pattern(step_run, tmp_path):
    """Part 2's sample clock in the FMI 3.0 build too: 0.1 s in steps of h, the last one shortened."""
    sc, design = step_run
    k3 = export_controller_fmu(controller_plan(sc, "hinf_cancel", design), tmp_path, fmi_version=3)
    dt = sc.loop_period_s
    regular, pattern = Slave3(k3), Slave3(k3)
    try:
        steps, t = [], 0.0
        while t < 0.1:
            steps.append((t, min(dt, 0.1 - t)))
            t += steps[-1][1]
        assert len(steps) == round(0.1 / dt) + 1 and steps[-1][1] < 1e-12
        V_regular, V_pattern = [], []
        for k in range(len(steps) - 1):
            regular.set(["reference", "y_measured"], [1e-4, 1e-4 * (1.0 - 0.99 ** k)])
            regular.step(k * dt, dt)
            V_regular.append(regular.get(["V"])[0])
        for t, h in steps:
            k = round(t / dt)
            pattern.set(["reference", "y_measured"], [1e-4, 1e-4 * (1.0 - 0.99 ** k)])
            pattern.step(t, h)
            V_pattern.append(pattern.get(["V"])[0])
        assert V_pattern == V_regular + [V_regular[-1]] and pattern.messages == []
    finally:
        regular.close()
        pattern.close()


# ------------------------------------------------------------------------------------------
# misuse: fmi3Error with a log message, never a crash (the FMI 2.0 tests, tests/test_fmu_misuse.py)
# ------------------------------------------------------------------------------------------

def test_wrong_state(plants):
    s = Slave3(plants[1], init=False)
    try:
        s.rejects(s.fmu.doStep, 0.0, 5e-5, match="not allowed in state Instantiated")
        s.rejects(s.fmu.exitInitializationMode, match="not allowed in state Instantiated")
        s.fmu.enterInitializationMode(startTime=0.0)
        s.rejects(s.fmu.enterInitializationMode, match="not allowed in state InitializationMode")
        s.fmu.exitInitializationMode()
        s.rejects(s.fmu.setFloat64, [s.vr["tip_displacement"]], [1.0], match="cannot be set")
        s.rejects(s.fmu.setBoolean, [s.vr["hysteresis"]], [False], match="fixed parameters only before "
                                                                        "fmi3ExitInitializationMode")
        s.rejects(s.fmu.setFloat64, [s.vr["time"]], [1.0], match="independent variable")
        s.rejects(s.fmu.doStep, 1.0, 5e-5, match="currentCommunicationPoint")
        s.rejects(s.fmu.enterEventMode, match="hasEventMode = false")
        s.rejects(s.fmu.enterStepMode, match="not supported")
        s.fmu.doStep(0.0, 5e-5)
        s.fmu.terminate()
        s.rejects(s.fmu.doStep, 5e-5, 5e-5, match="not allowed in state Terminated")
        s.rejects(s.fmu.setFMUState, s.fmu.getFMUState(), match="not allowed in state Terminated")
        s.fmu.reset()  # as new
        s.fmu.enterInitializationMode(startTime=0.0)
        s.fmu.exitInitializationMode()
        s.fmu.doStep(0.0, 5e-5)
    finally:
        s.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_rejected_and_not_stored(plant3, bad):
    plant3.set(["V"], [12.5])
    plant3.rejects(plant3.fmu.setFloat64, [plant3.vr["V"]], [bad], match="fmi3SetFloat64: V must be finite")
    assert plant3.get(["V"]) == [12.5]
    plant3.fmu.doStep(0.0, 5e-5)  # still usable


@pytest.mark.parametrize("h", [0.0, -5e-5, math.nan, math.inf])
def test_non_positive_or_non_finite_step(plant3, h):
    plant3.rejects(plant3.fmu.doStep, 0.0, h, match="communicationStepSize must be finite and > 0")
    plant3.fmu.doStep(0.0, 5e-5)


def test_wrong_types_and_value_references(plant3):
    plant3.rejects(plant3.fmu.getInt32, [plant3.vr["V"]], match="(V) is of type Float64")
    plant3.rejects(plant3.fmu.getFloat64, [99999], match="unknown value reference 99999")
    plant3.rejects(plant3.fmu.getInt8, [plant3.vr["V"]], match="has no Int8 variables")
    plant3.rejects(plant3.fmu.getUInt64, [plant3.vr["n_modes"]], match="(n_modes) is of type Int32")
    assert plant3.fmu.getInt8([]) == []  # no value references: nothing to answer wrong


def test_corrupted_serialized_state(plant3):
    plant_run(plant3, [10.0, 50.0, 30.0] * 20, [5e-5] * 60)
    blob = plant3.fmu.serializeFMUState(plant3.fmu.getFMUState())
    errors = 0
    for i in range(len(blob)):  # every single-byte change: the checks before the checksum, or the checksum
        bad = bytearray(blob)
        bad[i] ^= 0x5A
        errors += len(plant3.rejects(plant3.fmu.deserializeFMUState, bytes(bad)))
    assert errors == len(blob)
    plant3.rejects(plant3.fmu.deserializeFMUState, blob[:-1], match="expected")
    plant3.fmu.setFMUState(plant3.fmu.deserializeFMUState(blob))  # the intact one still loads


def test_instantiation_refused_with_a_message(plants):
    md = read_model_description(str(plants[1]))
    unzipped = extract(str(plants[1]))
    messages = []
    try:
        fmu = FMU3Slave(guid="{wrong}", unzipDirectory=unzipped, modelIdentifier="BimorphPlant", instanceName="w")
        with pytest.raises(Exception, match="Failed to instantiate"):
            fmu.instantiate(logMessage=lambda env, status, cat, msg: messages.append((status, msg.decode())))
        assert messages and messages[-1][0] == ERROR and "wrong instantiationToken" in messages[-1][1]
        fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="BimorphPlant", instanceName="e")
        with pytest.raises(Exception, match="Failed to instantiate"):
            fmu.instantiate(eventModeUsed=True,
                            logMessage=lambda env, status, cat, msg: messages.append((status, msg.decode())))
        assert "no event mode" in messages[-1][1]
        for cls, words in ((FMU3Model, "fmi3InstantiateModelExchange"), (FMU3ScheduledExecution,
                                                                          "fmi3InstantiateScheduledExecution")):
            fmu = cls(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="BimorphPlant", instanceName="m")
            with pytest.raises(Exception, match="Failed to instantiate"):
                fmu.instantiate(logMessage=lambda env, status, cat, msg: messages.append((status, msg.decode())))
            assert messages[-1] == (ERROR, f"{words}: BimorphPlant supports Co-Simulation only.")
    finally:
        shutil.rmtree(unzipped, ignore_errors=True)


@pytest.mark.parametrize("name, argtypes, args", [
    ("fmi3EnterContinuousTimeMode", [], []),
    ("fmi3SetTime", [ctypes.c_double], [0.0]),
    ("fmi3GetNumberOfContinuousStates", [ctypes.POINTER(ctypes.c_size_t)], [ctypes.pointer(ctypes.c_size_t())]),
    ("fmi3GetNumberOfEventIndicators", [ctypes.POINTER(ctypes.c_size_t)], [ctypes.pointer(ctypes.c_size_t())]),
    ("fmi3EnterConfigurationMode", [], []),
    ("fmi3EvaluateDiscreteStates", [], []),
    ("fmi3ActivateModelPartition", [ctypes.c_uint32, ctypes.c_double], [0, 0.0]),
])
def test_functions_it_does_not_provide_answer_fmi3_error(plant3, name, argtypes, args):
    f = getattr(plant3.fmu.dll, name)
    f.argtypes, f.restype = [ctypes.c_void_p, *argtypes], ctypes.c_int
    before = len(plant3.messages)
    assert f(plant3.fmu.component, *args) == ERROR
    assert plant3.messages[before:] and plant3.messages[-1][0] == ERROR and name in plant3.messages[-1][2]
    plant3.fmu.doStep(0.0, 5e-5)  # the instance is unharmed


# ------------------------------------------------------------------------------------------
# the command line
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["export-fmu"], ["export-controller", "pi_double_lead"]])
def test_cli_fmi_3(capsys, tmp_path, argv):
    out = tmp_path / "X.fmu"
    assert main([*argv, "--fmi", "3", "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert validate_fmu(str(out)) == []
    assert read_model_description(str(out)).fmiVersion == "3.0"


def test_cli_fmi_default_is_2_and_bad_version_is_one_line(capsys, tmp_path):
    assert main(["export-fmu", "-o", str(tmp_path / "P.fmu")]) == 0
    assert read_model_description(str(tmp_path / "P.fmu")).fmiVersion == "2.0"
    capsys.readouterr()
    assert main(["export-fmu", "--fmi", "4", "-o", str(tmp_path / "Q.fmu")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--fmi: found 4, expected a value in [2, 3]" in err
