"""The plant FMU (fmus/export.py + fmus/src) against the Python reference plant.

The FMU is loaded through fmpy's low-level FMU2Slave (instantiate, setupExperiment,
enter/exitInitializationMode, setReal, doStep, getReal), exactly as a co-simulation
master drives it.

Tolerances. The C code ports the Preisach algorithm of ``models.preisach`` operation for
operation, so V_eff agrees to rounding (~1e-14 V). The modal stepping uses the closed form
of each 2x2 block while the reference uses ``scipy.linalg.expm`` of the full system: the
two discretisations differ by a few ulp of Phi and Gamma, and over 20 000 stable steps the
difference stays at ~1e-14 of the output range. The required bound, 1e-9 of the output
range, leaves five orders of magnitude for platform differences (libm sin/cos/exp) while
still catching any modelling slip (a wrong sign, a missing factor or an off-by-one step is
>= 1e-3 of the range). Table 2: 0.05 um, the issue's bound; the identification reproduces
the table's points and the truncated modal model is statically corrected to the same gain.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fmu_instance import LoggedInstance
from piezobench.fmus.export import FmuBuildError, VARIABLES, export_fmu, fmi2_headers_dir
from piezobench.models.modal import ModalPlant
from piezobench.models.plant import build_plant
from piezobench.models.preisach import InputClampWarning
from piezobench.models.reference import ReferencePlant
from piezobench.models.tables import load_forc

VR = {name: vr for name, vr, *_ in VARIABLES}
V, TIP, VEFF, POL, VAPP = VR["V"], VR["tip_displacement"], VR["V_eff"], VR["polarization_term"], VR["V_applied"]
HYST, CLAMPED = VR["hysteresis"], VR["input_clamped"]
SRC = Path(__file__).resolve().parents[1] / "fmus" / "src"


# ------------------------------------------------------------------------------------------
# fixtures and helpers
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def spec():
    return build_plant()


@pytest.fixture(scope="module")
def fmu_path(spec, tmp_path_factory):
    return export_fmu(spec, tmp_path_factory.mktemp("fmu") / "BimorphPlant.fmu")


@pytest.fixture(scope="module")
def unzipped(fmu_path, tmp_path_factory):
    return extract(str(fmu_path), str(tmp_path_factory.mktemp("unzipped")))


@pytest.fixture(scope="module")
def md(fmu_path):
    return read_model_description(str(fmu_path))


class Slave(LoggedInstance):
    """One FMU instance with a logger that records (status, category, message)."""

    def __init__(self, md, unzipped, name="plant", logging_on=False, hysteresis=None, start=True):
        super().__init__(md, unzipped, name, logging_on)
        if start:
            self.start(hysteresis)

    def start(self, hysteresis=None):
        self.fmu.setupExperiment(startTime=0.0)
        if hysteresis is not None:
            self.fmu.setBoolean([HYST], [bool(hysteresis)])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def step(self, v, h):
        self.fmu.setReal([V], [float(v)])
        self.fmu.doStep(self.t, h)
        self.t += h
        return self.fmu.getReal([TIP, VEFF])

    def run(self, volts, hs):
        return np.array([self.step(v, h) for v, h in zip(volts, hs)])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.free()

    def free(self):
        self.fmu.freeInstance()


def run_reference(spec, volts, hs, hysteresis=True):
    ref = ReferencePlant(spec, hysteresis=hysteresis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputClampWarning)
        return np.array([ref.do_step(v, h) for v, h in zip(volts, hs)])


def rich_input(n, h, seed=0):
    """Steps, sines, ramps and noise, inside and beyond the 0..60 V range."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * h
    v = 30 + 20 * np.sin(2 * np.pi * 7 * t) + 8 * np.sin(2 * np.pi * 450 * t)
    q = n // 10
    v[q:2 * q] = np.repeat(rng.uniform(-5, 65, 10), q // 10 + 1)[:q]          # steps
    v[3 * q:4 * q] = np.linspace(-8, 70, q)                                      # ramp through both limits
    v[5 * q:6 * q] = 30 + 2 * rng.standard_normal(q)                              # noise (minor loops)
    v[6 * q:7 * q] = 30 + 29 * np.sin(2 * np.pi * 40 * t[:q]) * np.exp(-40 * t[:q])  # decaying loops
    v[8 * q:9 * q] = 30 + 1e-4 * rng.standard_normal(q)                            # below the dead-band
    return v


# ------------------------------------------------------------------------------------------
# export, model description
# ------------------------------------------------------------------------------------------

def test_fmpy_validate_is_clean(fmu_path):
    assert validate_fmu(str(fmu_path)) == []
    out = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu_path)], capture_output=True, text=True)
    assert out.returncode == 0 and "No problems found" in out.stdout, out.stdout + out.stderr


def test_model_description(md, fmu_path, spec):
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    cs = md.coSimulation
    assert cs.modelIdentifier == "BimorphPlant"
    assert cs.canHandleVariableCommunicationStepSize and cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert not cs.canNotUseMemoryManagementFunctions
    assert re.fullmatch(r"\{[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}\}", md.guid)
    de = md.defaultExperiment
    assert (float(de.startTime), float(de.stepSize), float(de.stopTime)) == (0.0, 5e-5, 1.0)
    units = {u.name: u for u in md.unitDefinitions}
    assert units["m"].displayUnits[0].name == "um" and units["m"].displayUnits[0].factor == 1e6
    assert (units["V"].baseUnit.kg, units["V"].baseUnit.m, units["V"].baseUnit.s, units["V"].baseUnit.A) == (1, 2, -3, -1)
    by_name = {v.name: v for v in md.modelVariables}
    assert (by_name["V"].causality, by_name["V"].unit, by_name["V"].start) == ("input", "V", "0.0")
    assert (by_name["tip_displacement"].causality, by_name["tip_displacement"].unit,
            by_name["tip_displacement"].displayUnit) == ("output", "m", "um")
    assert by_name["V_eff"].unit == "V" and "Eq 23" in by_name["V_eff"].description
    assert (by_name["hysteresis"].type, by_name["hysteresis"].variability, by_name["hysteresis"].start) == \
        ("Boolean", "fixed", "true")
    assert {u.variable.name for u in md.outputs} == {v.name for v in md.modelVariables if v.causality == "output"}
    for name, vr, vtype, causality, *_ in VARIABLES:
        assert (by_name[name].valueReference, by_name[name].type, by_name[name].causality) == (vr, vtype, causality)
    with zipfile.ZipFile(fmu_path) as zf:
        names = set(zf.namelist())
        header = zf.read("sources/plant_data.h").decode()
    assert {"sources/fmi2_layer.c", "sources/model.c", "sources/config.h", "sources/fmu_layer.h",
            "sources/fmi2Functions.h", "binaries/linux64/BimorphPlant.so"} <= names
    assert "GENERATED" in header and md.guid in header
    assert f"#define PLANT_N_MODES {spec.modal.n_modes}" in header


def test_info_parameters_read_back(md, unzipped, spec):
    with Slave(md, unzipped) as s:
        ev = spec.everett
        assert s.fmu.getReal([VR["input_min"], VR["input_max"], VR["deadband"]]) == \
            [ev.input_min_V, ev.input_max_V, spec.deadband_V]
        assert s.fmu.getInteger([VR["n_modes"], VR["memory_capacity"], VR["memory_entries"]]) == \
            [spec.modal.n_modes, spec.memory_capacity, 1]
        assert s.fmu.getBoolean([HYST]) == [True]


def test_export_cache_guid_and_atomic_write(spec, fmu_path, md, tmp_path):
    mtime = fmu_path.stat().st_mtime_ns
    t0 = time.perf_counter()
    again = export_fmu(spec, fmu_path)
    assert again == fmu_path and fmu_path.stat().st_mtime_ns == mtime  # cache hit: not rewritten
    assert time.perf_counter() - t0 < 0.5
    other = export_fmu(dataclasses.replace(spec, deadband_V=2e-3), tmp_path)
    assert other == tmp_path / "BimorphPlant.fmu"
    assert read_model_description(str(other)).guid != md.guid
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]  # no temporary left behind


def test_guid_hashes_the_model_description_and_the_compiler_flags(spec, fmu_path, md, tmp_path, monkeypatch):
    import piezobench.fmus.export as export

    def guid_of(path):
        return read_model_description(str(path)).guid

    def rebuilt(**patch):
        """Export to a copy of the cached FMU with module attributes patched: (guid, rewritten?)."""
        target = tmp_path / f"{len(list(tmp_path.iterdir()))}.fmu"
        shutil.copyfile(fmu_path, target)
        mtime = target.stat().st_mtime_ns
        with monkeypatch.context() as m:
            for name, value in patch.items():
                m.setattr(export, name, value)
            export_fmu(spec, target)
        with zipfile.ZipFile(target) as zf:
            assert guid_of(target) in zf.read("sources/plant_data.h").decode()  # XML and binary agree
        return guid_of(target), target.stat().st_mtime_ns != mtime

    assert rebuilt() == (md.guid, False)  # nothing changed: cache hit
    no_hyst = export_fmu(spec, tmp_path / "nohyst.fmu", hysteresis_default=False)
    assert guid_of(no_hyst) != md.guid
    # only the XML: the default experiment, a unit, a description
    guid, rewritten = rebuilt(DEFAULT_STEP_SIZE_S=1e-4)
    assert guid != md.guid and rewritten
    variables = [v if v[0] != "V_eff" else v[:8] + ("another description",) for v in VARIABLES]
    guid2, rewritten = rebuilt(VARIABLES=variables)
    assert guid2 not in (md.guid, guid) and rewritten
    # only the compiler flags
    guid3, rewritten = rebuilt(CFLAGS=export.CFLAGS + ["-DPIEZOBENCH_UNUSED_FLAG"])
    assert guid3 not in (md.guid, guid, guid2) and rewritten


def test_export_rejects_bad_plant(spec, tmp_path):
    m = spec.modal
    bad_zeta = ModalPlant.__new__(ModalPlant)  # bypass ModalPlant's own check: the exporter checks too
    for field, value in (("frequencies_hz", m.frequencies_hz), ("damping", -m.damping),
                         ("mode_gains_m_per_V", m.mode_gains_m_per_V)):
        object.__setattr__(bad_zeta, field, value)
    with pytest.raises(FmuBuildError, match="damping"):
        export_fmu(dataclasses.replace(spec, modal=bad_zeta), tmp_path)
    with pytest.raises(FmuBuildError, match="memory_capacity"):
        export_fmu(dataclasses.replace(spec, memory_capacity=2), tmp_path)
    with pytest.raises(FmuBuildError, match="deadband"):
        export_fmu(dataclasses.replace(spec, deadband_V=float("nan")), tmp_path)


def test_export_without_compiler_is_a_clear_error(spec, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler")
    monkeypatch.setenv("PATH", str(tmp_path))  # neither cc nor gcc
    with pytest.raises(FmuBuildError, match="no C compiler"):
        export_fmu(spec, tmp_path / "x.fmu")


# ------------------------------------------------------------------------------------------
# stepping against the reference
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("hysteresis", [True, False])
def test_matches_reference_20kHz_rich_input(md, unzipped, spec, hysteresis):
    h, n = 5e-5, 20000  # 1 s at 20 kHz
    volts = rich_input(n, h)
    hs = np.full(n, h)
    with Slave(md, unzipped, hysteresis=hysteresis) as s:
        got = s.run(volts, hs)
    ref = run_reference(spec, volts, hs, hysteresis)
    tip_range, veff_range = np.ptp(ref[:, 0]), np.ptp(ref[:, 1])
    assert tip_range > 1e-4 and veff_range > 50  # the input really exercises the plant
    err_tip = np.max(np.abs(got[:, 0] - ref[:, 0]))
    err_veff = np.max(np.abs(got[:, 1] - ref[:, 1]))
    print(f"hysteresis={hysteresis}: max |tip error| = {err_tip:.3e} m = {err_tip / tip_range:.2e} of range; "
          f"max |V_eff error| = {err_veff:.3e} V")
    assert err_tip <= 1e-9 * tip_range
    assert err_veff <= 1e-9 * veff_range
    if not hysteresis:
        np.testing.assert_array_equal(got[:, 1], np.clip(volts, 0, 60))


def test_matches_reference_variable_step(md, unzipped, spec):
    rng = np.random.default_rng(1)
    n = 4000
    hs = 10 ** rng.uniform(-6, -2.5, n)  # 1 us .. 3 ms, a new h almost every step
    hs[1000:1500] = 5e-5                 # and a stretch with a constant h (cache reused)
    volts = rich_input(n, 5e-5, seed=2)
    with Slave(md, unzipped) as s:
        got = s.run(volts, hs)
    ref = run_reference(spec, volts, hs)
    err = np.max(np.abs(got[:, 0] - ref[:, 0]))
    print(f"variable h: max |tip error| = {err:.3e} m = {err / np.ptp(ref[:, 0]):.2e} of range")
    assert err <= 1e-9 * np.ptp(ref[:, 0])
    assert np.max(np.abs(got[:, 1] - ref[:, 1])) <= 1e-9 * np.ptp(ref[:, 1])


def test_overdamped_and_critical_modes(spec, tmp_path):
    """zeta >= 1 is supported by the closed form (series near zeta = 1, exponentials above)."""
    m = spec.modal
    zeta = np.array([1.0, 2.5, 1.0 + 1e-9, 0.0])[: m.n_modes]
    plant = dataclasses.replace(spec, modal=ModalPlant(m.frequencies_hz, zeta, m.mode_gains_m_per_V))
    path = export_fmu(plant, tmp_path)
    pmd = read_model_description(str(path))
    rng = np.random.default_rng(3)
    n = 1500
    hs = 10 ** rng.uniform(-6, -1, n)
    volts = rich_input(n, 1e-4, seed=4)
    with Slave(pmd, extract(str(path), str(tmp_path / "x"))) as s:
        got = s.run(volts, hs)
    ref = run_reference(plant, volts, hs)
    assert np.max(np.abs(got[:, 0] - ref[:, 0])) <= 1e-9 * np.ptp(ref[:, 0])


def test_table2_quasi_static(md, unzipped):
    """Rise 0 -> alpha, then descend to beta, each held for 1 s (> 100 time constants of mode 1)."""
    forc = load_forc()
    worst = 0.0
    with Slave(md, unzipped) as s:
        for i, alpha in enumerate(forc.alpha_V):
            for j, beta in enumerate(forc.beta_V):
                if beta > alpha:
                    continue
                s.fmu.reset()
                s.start()
                s.step(alpha, 1.0)
                tip, _ = s.step(beta, 1.0)
                worst = max(worst, abs(tip * 1e6 - forc.displacement_um[i, j]))
    print(f"Table 2: max |FMU - table| = {worst:.4f} um")
    assert worst <= 0.05


def test_table2_slow_sweep_at_20kHz(md, unzipped):
    """The same through a 20 kHz staircase (0.5 V per 2 ms): rate independence of the FMU."""
    forc = load_forc()
    with Slave(md, unzipped) as s:
        alpha, i = 60.0, list(forc.alpha_V).index(60.0)
        up = np.arange(0.0, alpha + 0.25, 0.5)
        for v in up:
            for _ in range(40):
                tip, _ = s.step(v, 5e-5)
        tip, _ = s.step(alpha, 1.0)  # settle
        assert abs(tip * 1e6 - forc.displacement_um[i, i]) <= 0.05
        for v in np.arange(alpha, -0.25, -0.5):
            for _ in range(40):
                s.step(v, 5e-5)
            if v % 10 == 0:
                tip, _ = s.step(v, 1.0)
                j = list(forc.beta_V).index(v)
                assert abs(tip * 1e6 - forc.displacement_um[i, j]) <= 0.05, (v, tip * 1e6)


# ------------------------------------------------------------------------------------------
# FMU state, reset, instances, logging
# ------------------------------------------------------------------------------------------

def test_get_set_fmu_state_replays_identically(md, unzipped):
    volts = rich_input(3000, 5e-5, seed=5)
    with Slave(md, unzipped) as s:
        s.run(volts[:1000], np.full(1000, 5e-5))
        t_saved = s.t
        state = s.fmu.getFMUstate()
        first = s.run(volts[1000:], np.full(2000, 5e-5))
        s.fmu.setFMUstate(state)
        s.t = t_saved
        second = s.run(volts[1000:], np.full(2000, 5e-5))
        np.testing.assert_array_equal(first, second)
        state = s.fmu.getFMUstate()  # re-use of an existing state object
        s.fmu.freeFMUstate(state)


def test_serialize_round_trip_and_transfer(md, unzipped):
    a, b = Slave(md, unzipped, name="a"), Slave(md, unzipped, name="b")
    volts = rich_input(2000, 5e-5, seed=6)
    hs = np.full(2000, 5e-5)
    try:
        a.run(volts[:800], hs[:800])
        state = a.fmu.getFMUstate()
        blob = a.fmu.serializeFMUstate(state)
        a.fmu.freeFMUstate(state)
        t_saved = a.t
        first = a.run(volts[800:], hs[800:])
        # back into the same instance
        state = a.fmu.deSerializeFMUstate(blob)
        a.fmu.setFMUstate(state)
        a.fmu.freeFMUstate(state)
        a.t = t_saved
        np.testing.assert_array_equal(a.run(volts[800:], hs[800:]), first)
        # into another instance
        state = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(state)
        b.fmu.freeFMUstate(state)
        b.t = t_saved
        np.testing.assert_array_equal(b.run(volts[800:], hs[800:]), first)
        assert b.fmu.getBoolean([HYST]) == [True]
    finally:
        a.free()
        b.free()


def test_state_carries_the_hysteresis_flag(md, unzipped):
    a = Slave(md, unzipped, hysteresis=False)
    b = Slave(md, unzipped, hysteresis=True)
    try:
        a.step(40.0, 1e-3)
        state = a.fmu.getFMUstate()
        blob = a.fmu.serializeFMUstate(state)
        a.fmu.freeFMUstate(state)
        state = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(state)
        b.fmu.freeFMUstate(state)
        assert b.fmu.getBoolean([HYST]) == [False]
        b.t = a.t
        assert b.step(20.0, 1e-3)[1] == 20.0  # V_eff = clamp(V): no Preisach
    finally:
        a.free()
        b.free()


def test_reset_returns_to_the_initial_state(md, unzipped):
    volts, hs = rich_input(500, 5e-5, seed=7), np.full(500, 5e-5)
    with Slave(md, unzipped) as s:
        first = s.run(volts, hs)
        s.fmu.reset()
        s.start()
        assert s.fmu.getReal([TIP, VEFF]) == [0.0, 0.0]
        assert s.fmu.getInteger([VR["memory_entries"]]) == [1]
        np.testing.assert_array_equal(s.run(volts, hs), first)


def test_two_instances_do_not_interfere(md, unzipped, spec):
    n, h = 3000, 5e-5
    va, vb = rich_input(n, h, seed=8), 60 - rich_input(n, h, seed=9)
    a, b = Slave(md, unzipped, name="a"), Slave(md, unzipped, name="b", hysteresis=False)
    try:
        ga, gb = [], []
        for k in range(n):  # interleaved, step by step
            ga.append(a.step(va[k], h))
            gb.append(b.step(vb[k], h))
    finally:
        a.free()
        b.free()
    ra, rb = run_reference(spec, va, np.full(n, h)), run_reference(spec, vb, np.full(n, h), hysteresis=False)
    assert np.max(np.abs(np.array(ga) - ra)[:, 0]) <= 1e-9 * np.ptp(ra[:, 0])
    assert np.max(np.abs(np.array(gb) - rb)[:, 0]) <= 1e-9 * np.ptp(rb[:, 0])


def test_outputs_polarization_and_applied_voltage(md, unzipped):
    with Slave(md, unzipped) as s:
        s.step(45.0, 1e-3)
        s.step(25.0, 1e-3)
        v_eff, pol, v_app = s.fmu.getReal([VEFF, POL, VAPP])
        assert v_app == 25.0 and pol == pytest.approx(v_eff - 25.0, abs=1e-12) and abs(pol) > 1e-3
        assert s.fmu.getInteger([VR["memory_entries"]]) == [2]  # base + the maximum at 45 V
        s.step(80.0, 1e-3)
        assert s.fmu.getReal([VAPP]) == [60.0] and s.fmu.getReal([V]) == [80.0]


def test_clamp_returns_ok_flags_the_step_and_logs_once(md, unzipped):
    with Slave(md, unzipped, logging_on=True) as s:
        statuses, flags = [], []
        for v in (70.0, 75.0, -3.0, 30.0, 90.0):
            s.fmu.setReal([V], [v])
            statuses.append(s.fmu.fmi2DoStep(s.fmu.component, s.t, 1e-4, 1))  # the raw status
            s.t += 1e-4
            assert s.fmu.getReal([VAPP]) == [min(max(v, 0.0), 60.0)]  # the result is there
            flags.append(s.fmu.getBoolean([CLAMPED])[0])
        assert statuses == [0] * 5  # fmi2OK: importers abort on fmi2Warning from fmi2DoStep
        assert flags == [True, True, True, False, True]
        warnings_ = [m for m in s.messages if m[1] == "logStatusWarning"]
        assert len(warnings_) == 1 and warnings_[0][0] == 1 and "clamped" in warnings_[0][2]


def test_clamp_is_logged_with_full_precision(md, unzipped):
    with Slave(md, unzipped, logging_on=True) as s:
        s.step(np.nextafter(60.0, np.inf), 1e-4)  # one ulp above the range
        (message,) = [m[2] for m in s.messages if m[1] == "logStatusWarning"]
        assert "V = 60.000000000000007 V is outside [0, 60] V" in message, message
        assert s.fmu.getBoolean([CLAMPED]) == [True] and s.fmu.getReal([VAPP]) == [60.0]


def test_clamp_is_logged_once_per_instance_even_with_logging_off(md, unzipped):
    with Slave(md, unzipped, logging_on=False) as s:
        s.step(70.0, 1e-4)
        assert s.messages == []
        s.fmu.setDebugLogging(True, [])  # logging on later: the instance has already clamped
        s.step(75.0, 1e-4)
        assert [m for m in s.messages if m[1] == "logStatusWarning"] == []
        s.fmu.reset()  # a reset instance logs again
        s.start()
        assert s.fmu.getBoolean([CLAMPED]) == [False]
        s.step(-1.0, 1e-4)
        assert len([m for m in s.messages if m[1] == "logStatusWarning"]) == 1


def test_deadband_applies_from_the_first_reversal_on(md, unzipped, spec):
    ref = ReferencePlant(spec)
    with Slave(md, unzipped) as s:
        entries = []
        for v in (30.0, 30.0, 29.999999999999996, 30.0, 30.0 - 2 * spec.deadband_V):
            assert s.step(v, 1e-4) == pytest.approx(ref.do_step(v, 1e-4), rel=1e-12, abs=1e-12)
            entries.append(s.fmu.getInteger([VR["memory_entries"]])[0])
        assert entries == [1, 1, 1, 1, 2]  # a reversal by more than the dead-band is remembered


def test_logging_off_keeps_quiet_but_errors_still_reported(md, unzipped):
    with Slave(md, unzipped, logging_on=False) as s:
        s.step(70.0, 1e-4)
        assert s.messages == []
        with pytest.raises(FMICallException) as e:
            s.fmu.setReal([V], [float("nan")])
        assert e.value.status == 3 and s.messages and s.messages[-1][0] == 3


# ------------------------------------------------------------------------------------------
# memory: valgrind
# ------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_no_definite_leaks(md, unzipped, tmp_path):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    driver = tmp_path / "fmu_driver"
    subprocess.run([cc, "-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-I", str(fmi2_headers_dir()),
                    str(SRC / "driver" / "fmu_driver.c"), "-o", str(driver), "-ldl"], check=True)
    lib = Path(unzipped) / "binaries" / "linux64" / "BimorphPlant.so"
    proc = subprocess.run(["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite",
                           "--error-exitcode=99", str(driver), str(lib), md.guid, "leak", "3"],
                          capture_output=True, text=True, timeout=300)
    report = proc.stderr
    assert proc.returncode == 0, report[-3000:]
    assert "ok rounds=3" in proc.stdout
    assert "ERROR SUMMARY: 0 errors" in report
    assert "definitely lost" not in report or re.search(r"definitely lost: 0 bytes", report)


# ------------------------------------------------------------------------------------------
# the user's paths: fmpy.simulate_fmu, hysteresis_default, rebuilding from sources/
# ------------------------------------------------------------------------------------------

def test_simulate_fmu_with_an_input_signal(fmu_path, spec):
    from fmpy import simulate_fmu
    t = np.linspace(0.0, 0.2, 4001)
    signal = np.array(list(zip(t, 30 + 30 * np.sin(2 * np.pi * 10 * t))), dtype=[("time", float), ("V", float)])
    res = simulate_fmu(str(fmu_path), stop_time=0.2, output_interval=5e-5, input=signal,
                       output=["tip_displacement", "V_eff"])
    assert res["time"][-1] == pytest.approx(0.2) and len(res) == len(t)
    # fmpy sets V(t_k) before fmi2DoStep(t_k, h): the reference driven by the same held samples
    ref = run_reference(spec, signal["V"][:-1], np.diff(t))
    tip_err = np.max(np.abs(res["tip_displacement"][1:] - ref[:, 0]))
    assert tip_err <= 1e-9 * np.ptp(ref[:, 0])
    assert np.max(np.abs(res["V_eff"][1:] - ref[:, 1])) <= 1e-9 * np.ptp(ref[:, 1])


def test_hysteresis_default_false(spec, tmp_path):
    path = export_fmu(spec, tmp_path, hysteresis_default=False)
    pmd = read_model_description(str(path))
    assert {v.name: v for v in pmd.modelVariables}["hysteresis"].start == "false"
    with Slave(pmd, extract(str(path), str(tmp_path / "x"))) as s:
        assert s.fmu.getBoolean([HYST]) == [False]
        assert s.step(33.0, 1e-3)[1] == 33.0


def test_sources_in_the_fmu_rebuild_the_binary(fmu_path, md, tmp_path):
    """The documented rebuild: cc -shared -fPIC -O2 -std=c99 -Wall -Wextra -Werror sources/*.c -lm."""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    with zipfile.ZipFile(fmu_path) as zf:
        zf.extractall(tmp_path)
    lib = tmp_path / "binaries" / "linux64" / "BimorphPlant.so"
    lib.unlink()
    src = tmp_path / "sources"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(src),
                    "-o", str(lib), str(src / "fmi2_layer.c"), str(src / "model.c"), "-lm"], check=True)
    with Slave(md, str(tmp_path)) as s:
        assert s.step(40.0, 1e-2)[0] > 0
    exported = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True).stdout
    names = [line.split()[-1] for line in exported.splitlines() if line.strip()]
    assert names and all(n.startswith("fmi2") for n in names), names  # only the FMI API is exported
