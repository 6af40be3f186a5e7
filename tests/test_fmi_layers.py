"""The two generic layers (fmus/src/fmi2_layer.c, fmi3_layer.c) share one body per function both standards have.

fmu_common.h holds the bodies (instantiation, initialization, terminate, reset, debug logging, the FMU-state
functions, the doStep checks, the get/set checks); each takes its API function's name for the log messages. So
the same misuse of the FMI 2.0 and the FMI 3.0 plant FMU gives the same message but for that name (and the
standard's spelling of the state argument, ``FMUstate`` / ``FMUState``). The shared code allocates through the
instance's allocator pair: in FMI 2.0 the importer's callbacks, counted here call by call. The two
``modelDescription.xml`` writers share :func:`piezobench.fmus.export.units_to_variables`.
"""

from __future__ import annotations

import ctypes
import shutil
import xml.etree.ElementTree as ET

import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2FMUstate)
from fmpy.fmi3 import FMU3Slave, fmi3FMUState

from piezobench.fmus import export as fx
from piezobench.fmus.export import export_fmu
from piezobench.fmus.fmi3 import model_description_xml3
from piezobench.models.plant import build_plant

ERROR = 3


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    spec = build_plant()
    folder = tmp_path_factory.mktemp("layers")
    return {v: export_fmu(spec, folder / f"P{v}.fmu", fmi_version=v) for v in (2, 3)}


class Plant:
    """The plant FMU of FMI ``version`` through fmpy, its log as a list of (status, message); FMI 2.0 memory comes
    from counting callbacks (``allocations`` and ``frees``: the calls; ``live``: addresses allocated, not freed)."""

    def __init__(self, path, version, name="p"):
        self.version, self.messages = version, []
        self.allocations = self.frees = 0
        self.live = set()
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.dir = extract(str(path))
        cls = FMU2Slave if version == 2 else FMU3Slave
        self.fmu = cls(guid=md.guid, unzipDirectory=self.dir, modelIdentifier=md.coSimulation.modelIdentifier,
                       instanceName=name)
        if version == 2:
            self.callbacks = fmi2CallbackFunctions()
            self.callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, n, s, c, m: self._log(s, m))
            self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(self._allocate)
            self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(self._free)
            self.fmu.instantiate(callbacks=self.callbacks)
        else:
            self.fmu.instantiate(logMessage=lambda env, s, c, m: self._log(s, m))
        self.c = self.fmu.component

    def _log(self, status, message):
        self.messages.append((status, message.decode()))

    def _allocate(self, n, size):
        p = calloc(n, size)
        self.allocations += 1
        self.live.add(p)
        return p

    def _free(self, p):
        if p:
            self.frees += 1
            self.live.discard(p)
        free(p)

    def call(self, name, *args):
        """The message of the raw API function ``fmi<version><name>(component, *args)``; it must answer fmiError."""
        before = len(self.messages)
        with pytest.raises(FMICallException) as e:
            getattr(self.fmu, f"fmi{self.version}{name}")(self.c, *args)
        assert e.value.status == ERROR
        new = self.messages[before:]
        assert len(new) == 1 and new[0][0] == ERROR, new
        return new[0][1]

    def initialize(self):
        if self.version == 2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def as_fmi2(message: str) -> str:
    """An FMI 3.0 message in the FMI 2.0 layer's words: its function names and the state argument's spelling."""
    for fmi3, fmi2 in (("DeserializeFMUState", "DeSerializeFMUstate"), ("FMUState", "FMUstate"), ("fmi3", "fmi2")):
        message = message.replace(fmi3, fmi2)
    return message


def state_buffer(version, data):
    """``data`` as the fmi<version>Byte array of a serialized FMU state."""
    return ctypes.cast(ctypes.create_string_buffer(data, len(data)),
                       ctypes.POINTER(ctypes.c_char if version == 2 else ctypes.c_uint8))


def step_outputs(version):
    """fmi3DoStep's four output arguments after the FMI 2.0 ones (none)."""
    if version == 2:
        return []
    return [ctypes.byref(ctypes.c_bool()) for _ in range(3)] + [ctypes.byref(ctypes.c_double())]


def misuse(p):
    """The messages of one misuse of each shared body, in order (both layers: the same calls)."""
    v = p.version
    spell = "FMUstate" if v == 2 else "FMUState"
    deserialize = "DeSerializeFMUstate" if v == 2 else "DeserializeFMUState"
    state_type = fmi2FMUstate if v == 2 else fmi3FMUState
    log = [p.call("SetDebugLogging", True, 1, None),
           p.call("SetDebugLogging", True, 1, (ctypes.c_char_p * 1)(b"logNothing")),
           p.call("ExitInitializationMode"), p.call("Terminate"),
           p.call("DoStep", 0.0, 1e-5, False, *step_outputs(v))]
    p.initialize()
    log += [p.call("DoStep", t, h, False, *step_outputs(v)) for t, h in ((0.0, 0.0), (0.0, -1.0), (1.0, 1e-5))]
    state = state_type()
    getattr(p.fmu, f"fmi{v}Get{spell}")(p.c, ctypes.byref(state))
    bogus = state_type(ctypes.addressof(ctypes.create_string_buffer(64)))
    size = ctypes.c_size_t()
    log += [p.call(f"Get{spell}", None), p.call(f"Set{spell}", None), p.call(f"Set{spell}", bogus),
            p.call(f"Free{spell}", None), p.call(f"Free{spell}", ctypes.byref(bogus)),
            p.call(f"Serialized{spell}Size", state, None),
            p.call(f"Serialized{spell}Size", bogus, ctypes.byref(size))]
    getattr(p.fmu, f"fmi{v}Serialized{spell}Size")(p.c, state, ctypes.byref(size))
    buffer = state_buffer(v, bytes(size.value))
    getattr(p.fmu, f"fmi{v}Serialize{spell}")(p.c, state, buffer, size.value)
    blob = ctypes.string_at(buffer, size.value)
    log += [p.call(f"Serialize{spell}", state, None, size.value),
            p.call(f"Serialize{spell}", state, state_buffer(v, blob), 8)]
    flipped = blob[:100] + bytes([blob[100] ^ 1]) + blob[101:]  # a payload byte: the checksum no longer matches
    for corrupt in (blob[:-1], bytes(len(blob)), flipped):
        log.append(p.call(deserialize, state_buffer(v, corrupt), len(corrupt), ctypes.byref(state_type())))
    log.append(p.call(deserialize, None, len(blob), None))
    getattr(p.fmu, f"fmi{v}Free{spell}")(p.c, ctypes.byref(state))
    p.fmu.terminate()
    log += [p.call("Terminate"), p.call(f"Set{spell}", None), p.call("DoStep", 0.0, 1e-5, False, *step_outputs(v))]
    p.fmu.reset()
    log.append(p.call("ExitInitializationMode"))
    return log


def test_the_same_misuse_gives_the_same_message_in_both_layers(plants):
    """Each shared body's messages, from both layers: equal once the FMI 3.0 names are spelled as in FMI 2.0."""
    logs = {}
    for version, path in plants.items():
        p = Plant(path, version)
        try:
            logs[version] = misuse(p)
        finally:
            p.close()
    assert len(logs[3]) == len(logs[2]) == 25
    assert [as_fmi2(m) for m in logs[3]] == logs[2]
    assert all(m.startswith("fmi3") for m in logs[3])  # each names its own standard's function
    assert "fmi2DeSerializeFMUstate: serialized state is corrupt (checksum mismatch)." in logs[2]


def test_fmi2_memory_comes_from_the_importers_callbacks_and_all_of_it_goes_back(plants):
    """The shared instantiation and FMU-state code allocates through the instance's allocator pair: in FMI 2.0
    the importer's allocateMemory/freeMemory, one call per object (the instance, its name, each FMU state)."""
    p = Plant(plants[2], 2)
    assert (p.allocations, p.frees) == (2, 0)  # the instance and its name
    p.initialize()
    state = p.fmu.getFMUstate()
    assert (p.allocations, p.frees) == (3, 0)
    p.fmu.fmi2GetFMUstate(p.c, ctypes.byref(state))  # into the same object: no allocation
    assert p.allocations == 3
    copy = p.fmu.deSerializeFMUstate(p.fmu.serializeFMUstate(state))  # into a new state object
    assert (p.allocations, p.frees) == (4, 0)
    p.fmu.freeFMUstate(copy)
    p.fmu.freeFMUstate(state)
    assert (p.allocations, p.frees) == (4, 2)
    p.fmu.freeInstance()
    shutil.rmtree(p.dir, ignore_errors=True)
    assert (p.allocations, p.frees) == (4, 4) and not p.live  # everything went back to the importer


@pytest.mark.parametrize("units", [True, False])
def test_both_model_descriptions_share_the_units_to_variables_lines(units):
    """The FMI 2.0 and 3.0 writers put :func:`units_to_variables` unchanged between their own parts."""
    variables = fx.plant_variables(4)
    starts = {"V": "0.0"}
    shared = fx.units_to_variables(units, 0.25, 5e-5)
    assert shared[-2:] == ['  <DefaultExperiment startTime="0.0" stopTime="0.25" stepSize="5e-05"/>',
                           '  <ModelVariables>']
    assert any("<UnitDefinitions>" in line for line in shared) == units
    for text in (fx.model_description_xml("BimorphPlant", "{g}", "d", variables, starts=starts, units=units,
                                          stop_time=0.25, step_size=5e-5),
                 model_description_xml3("BimorphPlant", "{g}", "d", variables, starts=starts, units=units,
                                        stop_time=0.25, step_size=5e-5)):
        lines = text.split("\n")
        at = lines.index(shared[0])
        assert lines[at:at + len(shared)] == shared
        root = ET.fromstring(text.encode())
        assert [c.get("name") for c in root.find("LogCategories")] == \
            ["logEvents", "logStatusWarning", "logStatusError"]  # the order of LOG_CATEGORY_NAMES in fmu_common.h
        assert (root.find("UnitDefinitions") is not None) == units
