"""Misuse of the plant FMU: every wrong call returns fmi2Error (or NULL from
fmi2Instantiate) with a message through the logger, never a crash or a silent wrong
value, and leaves the instance usable.

fmpy's wrappers raise ``FMICallException`` (``.status`` = 3 for fmi2Error) for any status
above fmi2Warning; the raw ctypes functions (``fmu.dll.fmi2...``, argument types set by
fmpy) are used where a NULL pointer or a raw status is needed.
"""

from __future__ import annotations

import ctypes
import math
import struct

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import fmi2CoSimulation, fmi2FMUstate, fmi2ModelExchange, fmi2Real, fmi2ValueReference

from fmu_instance import ERROR, LoggedInstance, rejected
from piezobench.fmus.export import VARIABLES, export_fmu
from piezobench.models.plant import build_plant

VR = {name: vr for name, vr, *_ in VARIABLES}
V, TIP, HYST = VR["V"], VR["tip_displacement"], VR["hysteresis"]
HEADER = struct.Struct("<IIQQQ")  # SerialHeader: magic, version, totalSize, guidHash, checksum
CHECKSUM_OFFSET = 24


def fnv1a_64(data: bytes) -> int:
    h = 1469598103934665603
    for b in data:
        h = ((h ^ b) * 1099511628211) % 2**64
    return h


def sealed(blob: bytes) -> bytes:
    """``blob`` with its checksum recomputed (FNV-1a 64 over every byte but the checksum's own 8)."""
    b = bytearray(blob)
    struct.pack_into("<Q", b, CHECKSUM_OFFSET, fnv1a_64(b[:CHECKSUM_OFFSET] + b[HEADER.size:]))
    return bytes(b)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    path = export_fmu(build_plant(), tmp_path_factory.mktemp("fmu"))
    return read_model_description(str(path)), extract(str(path), str(tmp_path_factory.mktemp("unzipped")))


class Instance(LoggedInstance):
    def __init__(self, fmu, init=True, logging_on=False):
        md, unzipped = fmu
        super().__init__(md, unzipped, "misuse", logging_on)
        self.md = md
        self.cb = self.callbacks
        self.c = self.fmu.component
        if init:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()

    def step(self, v=10.0, h=1e-4):
        self.fmu.setReal([V], [v])
        self.fmu.doStep(self.t, h)
        self.t += h
        return self.fmu.getReal([TIP])[0]

    def rejects(self, call, *args, match=None):
        """call(*args) must fail with fmi2Error and log an error message."""
        return rejected(self.messages, call, *args, match=match)

    def raw_status(self, name, *args):
        before = len(self.messages)
        status = getattr(self.fmu.dll, name)(self.c, *args)
        return status, self.messages[before:]

    def close(self):
        self.fmu.freeInstance()


@pytest.fixture
def inst(fmu):
    i = Instance(fmu)
    yield i
    i.close()


# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_rejected_and_not_stored(inst, bad):
    inst.step(12.0)
    inst.rejects(inst.fmu.setReal, [V], [bad], match="finite")
    assert inst.fmu.getReal([V]) == [12.0]
    inst.step(13.0)  # still usable


@pytest.mark.parametrize("h", [0.0, -1e-4, math.nan, math.inf])
def test_bad_step_size(inst, h):
    before = inst.fmu.getReal([TIP])
    inst.rejects(inst.fmu.doStep, inst.t, h, match="communicationStepSize")
    assert inst.fmu.getReal([TIP]) == before
    inst.step()


def test_wrong_communication_point(inst):
    inst.step()
    inst.rejects(inst.fmu.doStep, inst.t + 1.0, 1e-4, match="currentCommunicationPoint")
    inst.rejects(inst.fmu.doStep, math.nan, 1e-4)
    inst.step()


def test_do_step_before_exit_initialization(fmu):
    i = Instance(fmu, init=False)
    try:
        i.rejects(i.fmu.doStep, 0.0, 1e-4, match="not allowed in state Instantiated")
        i.fmu.setupExperiment(startTime=0.0)
        i.fmu.enterInitializationMode()
        i.rejects(i.fmu.doStep, 0.0, 1e-4, match="InitializationMode")
        i.fmu.exitInitializationMode()
        i.step()
    finally:
        i.close()


def test_calls_in_the_wrong_state(fmu):
    i = Instance(fmu, init=False)
    try:
        i.rejects(i.fmu.getReal, [TIP])  # no getters before initialization mode (FMI 2.0)
        i.rejects(i.fmu.exitInitializationMode)
        i.fmu.setupExperiment(startTime=0.0)
        i.fmu.enterInitializationMode()
        i.rejects(i.fmu.setupExperiment, None, 0.0)
        i.rejects(i.fmu.enterInitializationMode)
        i.fmu.exitInitializationMode()
        i.step()
        i.fmu.terminate()
        i.rejects(i.fmu.doStep, i.t, 1e-4)
        i.rejects(i.fmu.setReal, [V], [1.0])
        i.rejects(i.fmu.terminate)
        i.fmu.reset()  # reset is always allowed and brings it back
        i.fmu.setupExperiment(startTime=0.0)
        i.fmu.enterInitializationMode()
        i.fmu.exitInitializationMode()
        i.t = 0.0
        i.step()
    finally:
        i.close()


def test_set_output_or_calculated_parameter(inst):
    inst.rejects(inst.fmu.setReal, [TIP], [1.0], match="cannot be set")
    inst.rejects(inst.fmu.setReal, [VR["V_eff"]], [1.0], match="cannot be set")
    inst.rejects(inst.fmu.setReal, [VR["input_max"]], [100.0], match="cannot be set")
    inst.rejects(inst.fmu.setInteger, [VR["n_modes"]], [2], match="cannot be set")
    assert inst.fmu.getReal([VR["input_max"]]) == [60.0]


def test_fixed_parameter_after_initialization(inst):
    inst.rejects(inst.fmu.setBoolean, [HYST], [False], match="fixed parameters only before")
    assert inst.fmu.getBoolean([HYST]) == [True]


def test_unknown_value_reference_and_wrong_type(inst):
    inst.rejects(inst.fmu.getReal, [999], match="unknown value reference 999")
    inst.rejects(inst.fmu.setReal, [999], [1.0], match="unknown value reference")
    inst.rejects(inst.fmu.getReal, [HYST], match="of type Boolean")
    inst.rejects(inst.fmu.getInteger, [TIP], match="of type Real")
    inst.rejects(inst.fmu.getBoolean, [V], match="of type Real")
    inst.rejects(inst.fmu.getString, [0], match="of type Real")
    inst.rejects(inst.fmu.setString, [0], ["x"], match="of type Real")


def test_null_pointers(inst):
    value = (fmi2Real * 1)()
    vr = (fmi2ValueReference * 1)(V)
    status, msgs = inst.raw_status("fmi2GetReal", None, 1, value)
    assert status == ERROR and msgs
    status, msgs = inst.raw_status("fmi2SetReal", vr, 1, None)
    assert status == ERROR and msgs
    status, msgs = inst.raw_status("fmi2GetFMUstate", None)
    assert status == ERROR and msgs
    status, msgs = inst.raw_status("fmi2FreeFMUstate", None)
    assert status == ERROR and msgs
    status, msgs = inst.raw_status("fmi2SetFMUstate", None)
    assert status == ERROR and msgs
    state = inst.fmu.getFMUstate()
    status, msgs = inst.raw_status("fmi2SerializedFMUstateSize", state, None)
    assert status == ERROR and msgs
    status, msgs = inst.raw_status("fmi2SerializeFMUstate", state, None, 10**6)
    assert status == ERROR and msgs
    status, msgs = inst.raw_status("fmi2DeSerializeFMUstate", None, 100, ctypes.byref(fmi2FMUstate()))
    assert status == ERROR and msgs
    inst.fmu.freeFMUstate(state)
    # a NULL component: an error, no crash (nobody to log to)
    assert inst.fmu.dll.fmi2DoStep(None, 0.0, 1e-4, 0) == ERROR
    assert inst.fmu.dll.fmi2GetReal(None, vr, 1, value) == ERROR
    inst.fmu.dll.fmi2FreeInstance(None)
    # nvr = 0 with NULL arrays is legal
    assert inst.raw_status("fmi2GetReal", None, 0, None)[0] == 0
    inst.step()


def test_foreign_pointer_as_fmu_state(inst):
    junk = ctypes.create_string_buffer(4096)
    inst.rejects(inst.fmu.setFMUstate, ctypes.cast(junk, fmi2FMUstate), match="not an FMU state")


def _serialized(inst):
    inst.step(30.0)
    inst.step(20.0)
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    inst.fmu.freeFMUstate(state)
    return blob


def test_bad_serialized_states(inst):
    blob = _serialized(inst)
    header = HEADER
    magic, version, size, guid_hash, checksum = header.unpack_from(blob)
    assert size == len(blob) and sealed(blob) == blob  # the checksum is the documented FNV-1a 64

    def patched(offset, fmt, value):
        """The blob with one field changed and the checksum recomputed: each check on its own."""
        b = bytearray(blob)
        struct.pack_into(fmt, b, offset, value)
        return sealed(bytes(b))

    cases = {
        "bad magic": patched(0, "<I", magic ^ 1),
        "version": patched(4, "<I", version + 1),
        "declares": patched(8, "<Q", size + 8),
        "GUID hash": patched(16, "<Q", guid_hash ^ 1),
        "checksum mismatch": blob[:CHECKSUM_OFFSET] + struct.pack("<Q", checksum ^ 1) + blob[HEADER.size:],
        "non-finite time": patched(header.size, "<d", math.nan),
        "state machine": patched(header.size + 16, "<i", 12345),
    }
    for match, bad in cases.items():
        inst.rejects(inst.fmu.deSerializeFMUstate, bad, match=match)
    inst.rejects(inst.fmu.deSerializeFMUstate, blob[:-1], match="bytes, expected")
    inst.rejects(inst.fmu.deSerializeFMUstate, blob + b"\0", match="bytes, expected")
    # corrupt model data: the Preisach stack depth (offset of ModelData.n) and a NaN in x
    n_modes = inst.fmu.getInteger([VR["n_modes"]])[0]
    data = header.size + 24          # StatePayload: time, startTime, fmuState, reserved
    n_offset = data + 8 + 8 * 4 + 8 * 2 * n_modes  # hysteresis+input_clamped, V..V_applied, x[]
    assert struct.unpack_from("<i", blob, n_offset)[0] == 1  # sanity: one maximum on the stack
    inst.rejects(inst.fmu.deSerializeFMUstate, patched(n_offset, "<i", 10**6), match="stack depth")
    inst.rejects(inst.fmu.deSerializeFMUstate, patched(n_offset, "<i", 2), match="direction")
    inst.rejects(inst.fmu.deSerializeFMUstate, patched(data + 40, "<d", math.inf), match="modal state")
    inst.rejects(inst.fmu.deSerializeFMUstate, patched(data + 4, "<i", 7), match="input_clamped flag")
    # the good one still loads
    state = inst.fmu.deSerializeFMUstate(blob)
    inst.fmu.setFMUstate(state)
    inst.fmu.freeFMUstate(state)


def test_every_single_byte_corruption_of_a_serialized_state_is_refused(inst):
    blob = _serialized(inst)
    deserialize = inst.fmu.dll.fmi2DeSerializeFMUstate
    refused = checked = 0
    for offset in range(len(blob)):
        for flip in (0x01, 0x80, 0xFF):
            b = bytearray(blob)
            b[offset] ^= flip
            buf = (ctypes.c_char * len(b)).from_buffer(b)
            state = fmi2FMUstate()
            before = len(inst.messages)
            status = deserialize(inst.c, buf, len(b), ctypes.byref(state))
            checked += 1
            if status == ERROR and not state and any(m[0] == ERROR for m in inst.messages[before:]):
                refused += 1
            elif state:
                inst.fmu.freeFMUstate(state)
    assert checked == 3 * len(blob) and refused == checked
    assert any("checksum mismatch" in m[2] for m in inst.messages)
    del inst.messages[:]
    state = inst.fmu.deSerializeFMUstate(blob)  # the intact blob still loads
    inst.fmu.freeFMUstate(state)


def test_instantiate_wrong_guid_or_type_returns_null(fmu):
    md, unzipped = fmu
    i = Instance(fmu)  # reuse its library handle and logger
    try:
        for guid, kind, match in ((b"{00000000-0000-0000-0000-000000000000}", fmi2CoSimulation, "wrong GUID"),
                                  (md.guid.encode(), fmi2ModelExchange, "Co-Simulation only"),
                                  (None, fmi2CoSimulation, "wrong GUID")):
            before = len(i.messages)
            c = i.fmu.dll.fmi2Instantiate(b"x", kind, guid, b"file:///tmp", ctypes.byref(i.cb), 0, 0)
            assert not c
            assert any(match in m[2] and m[0] == ERROR for m in i.messages[before:]), i.messages[before:]
        before = len(i.messages)
        assert not i.fmu.dll.fmi2Instantiate(None, fmi2CoSimulation, md.guid.encode(), None,
                                             ctypes.byref(i.cb), 0, 0)
        assert i.messages[before:]
        assert not i.fmu.dll.fmi2Instantiate(b"x", fmi2CoSimulation, md.guid.encode(), None, None, 0, 0)
    finally:
        i.close()


def test_unknown_log_category(inst):
    cats = (ctypes.c_char_p * 1)(b"logNoSuchThing")
    status, msgs = inst.raw_status("fmi2SetDebugLogging", 1, 1, cats)
    assert status == ERROR and any("unknown log category" in m[2] for m in msgs)
    cats = (ctypes.c_char_p * 1)(b"logEvents")
    assert inst.raw_status("fmi2SetDebugLogging", 1, 1, cats)[0] == 0


def test_unsupported_functions(inst):
    vr = (fmi2ValueReference * 1)(V)
    order = (ctypes.c_int * 1)(1)
    value = (fmi2Real * 1)(0.0)
    for name, args in (("fmi2SetRealInputDerivatives", (vr, 1, order, value)),
                       ("fmi2GetRealOutputDerivatives", (vr, 1, order, value)),
                       ("fmi2GetDirectionalDerivative", (vr, 1, vr, 1, value, value))):
        status, msgs = inst.raw_status(name, *args)
        assert status == ERROR and msgs and "not supported" in msgs[0][2]
    status, msgs = inst.raw_status("fmi2CancelStep")
    assert status == ERROR and msgs


# ------------------------------------------------------------------------------------------
# a failed step leaves the instance unchanged; fmi2SetFMUstate keeps the state machine
# ------------------------------------------------------------------------------------------

STATE_MACHINE_OFFSET = HEADER.size + 16  # SerialHeader, then StatePayload.fmuState


def _blob(inst):
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    inst.fmu.freeFMUstate(state)
    return blob


def _without_state_machine(blob):
    """The blob without StatePayload.fmuState and the checksum (which covers it)."""
    return blob[:CHECKSUM_OFFSET] + blob[HEADER.size:STATE_MACHINE_OFFSET] + blob[STATE_MACHINE_OFFSET + 4:]


def test_non_finite_step_is_an_error_that_changes_nothing(inst):
    """A step so long that e^{A h} is not finite (cos(w_d h) of an infinite argument)
    is the one input that reaches the non-finite-result check."""
    inst.step(45.0)
    inst.step(20.0)
    inst.fmu.setReal([V], [35.0])  # a reversal: the Preisach step would push a new extremum
    before = _blob(inst)
    t = inst.t
    inst.rejects(inst.fmu.doStep, t, 1e306, match="non-finite modal state")
    after = _blob(inst)
    assert _without_state_machine(after) == _without_state_machine(before)  # byte for byte
    assert inst.fmu.getRealStatus(2) == t  # fmi2LastSuccessfulTime
    assert inst.fmu.getInteger([VR["memory_entries"]]) == [2]
    # StepFailed: restoring a state is allowed but does not leave StepFailed
    state = inst.fmu.deSerializeFMUstate(before)
    inst.fmu.setFMUstate(state)
    inst.fmu.freeFMUstate(state)
    inst.rejects(inst.fmu.doStep, t, 1e-4, match="not allowed in state StepFailed")
    inst.fmu.reset()


def test_set_fmu_state_does_not_resurrect_a_terminated_instance(inst):
    inst.step(30.0)
    state = inst.fmu.getFMUstate()
    inst.fmu.terminate()
    inst.rejects(inst.fmu.setFMUstate, state, match="not allowed in state Terminated")
    inst.rejects(inst.fmu.doStep, inst.t, 1e-4, match="not allowed in state Terminated")
    inst.fmu.freeFMUstate(state)
    inst.fmu.reset()


def test_set_fmu_state_keeps_the_current_state_machine_state(fmu):
    early = Instance(fmu, init=False)    # Instantiated
    running = Instance(fmu)               # StepComplete
    try:
        running.step(40.0)
        t = running.t
        from_running = running.fmu.getFMUstate()
        from_early = early.fmu.getFMUstate()
        # a StepComplete state into an Instantiated instance: data and time, still Instantiated
        early.fmu.setFMUstate(from_running)
        early.rejects(early.fmu.doStep, t, 1e-4, match="not allowed in state Instantiated")
        early.fmu.setupExperiment(startTime=0.0)
        early.fmu.enterInitializationMode()
        early.fmu.setFMUstate(from_running)  # allowed in InitializationMode too
        early.fmu.exitInitializationMode()
        # an Instantiated state into a StepComplete instance: back to t = 0, still StepComplete
        running.fmu.setFMUstate(from_early)
        assert running.fmu.getRealStatus(2) == 0.0
        running.t = 0.0
        running.step(10.0)
        running.fmu.freeFMUstate(from_running)
        running.fmu.freeFMUstate(from_early)
    finally:
        early.close()
        running.close()
