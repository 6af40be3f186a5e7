"""The realistic physics in the FMU: creep_pct_per_decade and preisach_density as parameters
(start values from the export, settable before initialisation), agreement with the Python
reference plant with each feature on, the creep states in the FMU state, and the log-law creep
measured on the FMU's tip time series."""

import math

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from piezobench.fmus.export import export_fmu
from piezobench.models.plant import build_plant
from piezobench.models.preisach import PreisachOperator
from piezobench.models.reference import ReferencePlant

FEATURES = [("paper", 1.5), ("smooth", 0.0), ("smooth", 1.5)]


@pytest.fixture(scope="module")
def default_fmu(tmp_path_factory):
    """The default plant's FMU (paper density, no creep) and its model description."""
    path = export_fmu(build_plant(), tmp_path_factory.mktemp("fmu") / "BimorphPlant.fmu")
    return path, read_model_description(str(path)), extract(str(path), str(tmp_path_factory.mktemp("unz")))


def _instance(md, unzipped, params=None):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="BimorphPlant", instanceName="p")
    fmu.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu.setupExperiment(startTime=0.0)
    for name, value in (params or {}).items():  # fixed parameters: before initialisation
        (fmu.setInteger if isinstance(value, int) else fmu.setReal)([vr[name]], [value])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, vr


def _run(fmu, vr, volts, hs, t=0.0):
    out = []
    for v, h in zip(volts, hs):
        fmu.setReal([vr["V"]], [float(v)])
        fmu.doStep(t, h)
        t += h
        out.append(fmu.getReal([vr["tip_displacement"], vr["V_eff"]]))
    return np.array(out)


def _input(n, h):
    t = np.arange(n) * h
    v = 30 + 25 * np.sin(2 * np.pi * 7 * t) * np.exp(-t) + 3 * np.sin(2 * np.pi * 130 * t)
    v[n // 2:n // 2 + n // 10] = 30 + 1.5 * np.sin(2 * np.pi * 3 * t[:n // 10])   # small minor loops
    return v


def test_parameters_in_the_model_description(default_fmu):
    path, md, _ = default_fmu
    by_name = {v.name: v for v in md.modelVariables}
    creep, density = by_name["creep_pct_per_decade"], by_name["preisach_density"]
    assert (creep.type, creep.causality, creep.variability, float(creep.start)) == ("Real", "parameter", "fixed", 0.0)
    assert (density.type, density.causality, density.variability, int(density.start)) == \
        ("Integer", "parameter", "fixed", 0)
    assert "0 = paper" in density.description and "1 = smooth" in density.description
    assert validate_fmu(str(path)) == []


def test_start_values_come_from_the_export(tmp_path):
    path = export_fmu(build_plant(preisach_density="smooth", creep_pct_per_decade=1.5), tmp_path / "p.fmu")
    md = read_model_description(str(path))
    by_name = {v.name: v for v in md.modelVariables}
    assert float(by_name["creep_pct_per_decade"].start) == 1.5 and int(by_name["preisach_density"].start) == 1
    assert validate_fmu(str(path)) == []
    fmu, vr = _instance(md, extract(str(path), str(tmp_path / "u")))
    try:
        assert fmu.getReal([vr["creep_pct_per_decade"]]) == [1.5]
        assert fmu.getInteger([vr["preisach_density"]]) == [1]
    finally:
        fmu.freeInstance()


@pytest.mark.parametrize("density, creep", FEATURES)
def test_matches_reference_with_each_feature(default_fmu, density, creep):
    # parameters set by the importer on the default FMU (start values paper / 0) must give the plant
    # built with those options: to 1e-9 of range, as tests/test_fmu.py asks of the default plant
    _, md, unzipped = default_fmu
    h, n = 5e-5, 10000
    volts = _input(n, h)
    hs = np.full(n, h)
    hs[-200:] = 10 ** np.random.default_rng(3).uniform(-6, -1, 200)     # variable steps, up to 0.1 s
    fmu, vr = _instance(md, unzipped, {"creep_pct_per_decade": creep, "preisach_density": int(density == "smooth")})
    try:
        got = _run(fmu, vr, volts, hs)
    finally:
        fmu.freeInstance()
    ref_plant = ReferencePlant(build_plant(preisach_density=density, creep_pct_per_decade=creep))
    ref = np.array([ref_plant.do_step(v, hh) for v, hh in zip(volts, hs)])
    for col in (0, 1):
        span = np.ptp(ref[:, col])
        assert span > 0
        assert np.max(np.abs(got[:, col] - ref[:, col])) <= 1e-9 * span


def test_parameters_are_refused_out_of_range_and_after_initialisation(default_fmu):
    _, md, unzipped = default_fmu
    fmu, vr = _instance(md, unzipped)
    try:
        with pytest.raises(Exception):
            fmu.setReal([vr["creep_pct_per_decade"]], [1.0])       # fixed: not after initialisation
    finally:
        fmu.freeInstance()
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="BimorphPlant", instanceName="q")
    fmu.instantiate()
    try:
        with pytest.raises(Exception):
            fmu.setReal([vr["creep_pct_per_decade"]], [-1.0])
        with pytest.raises(Exception):
            fmu.setInteger([vr["preisach_density"]], [2])
    finally:
        fmu.freeInstance()


def test_state_save_restore_and_serialize_carry_the_creep_states(default_fmu):
    _, md, unzipped = default_fmu
    params = {"creep_pct_per_decade": 1.5, "preisach_density": 1}
    a, vr = _instance(md, unzipped, params)
    b, _ = _instance(md, unzipped)                                 # default parameters: the state brings them
    volts = _input(2000, 5e-5)
    hs = np.full(2000, 5e-5)
    try:
        _run(a, vr, volts[:800], hs[:800])
        state = a.getFMUstate()
        blob = a.serializeFMUstate(state)
        a.freeFMUstate(state)
        first = _run(a, vr, volts[800:], hs[800:], 800 * 5e-5)
        state = b.deSerializeFMUstate(blob)
        b.setFMUstate(state)
        b.freeFMUstate(state)
        assert b.getReal([vr["creep_pct_per_decade"]]) == [1.5] and b.getInteger([vr["preisach_density"]]) == [1]
        np.testing.assert_array_equal(_run(b, vr, volts[800:], hs[800:], 800 * 5e-5), first)
    finally:
        a.freeInstance()
        b.freeInstance()


def test_open_loop_100um_step_creeps_at_the_log_law(default_fmu):
    # The test: creep 1.5 %/decade, an open-loop 100 um step, measured on the tip in the
    # FMU's time series between 0.1 s and 10 s after the step: 1.5 %/decade within 10 %.
    # The step is a raised-cosine ramp of 20 ms (a bare step rings the 150 Hz mode, 1.5 % damped,
    # at a quarter of its size still at 0.1 s) and the tip is averaged over +-10 ms (3 periods of
    # mode 1): what is left of the ringing is ~0.1 um against a 3 um drift. Time is counted from the
    # middle of the ramp. The model itself gives 1.48 %/decade over this span (the slowest relaxation,
    # 100 s, already lags at 10 s).
    _, md, unzipped = default_fmu
    fmu, vr = _instance(md, unzipped, {"creep_pct_per_decade": 1.5})
    spec = build_plant()
    V = PreisachOperator(spec.everett).inverse(100e-6 / spec.static_gain_m_per_V)  # 100 um relaxed
    h, ramp = 2e-4, 0.02
    n = int(round(10.04 / h))
    tip = np.empty(n)
    try:
        for k in range(n):
            x = min(k * h / ramp, 1.0)
            fmu.setReal([vr["V"]], [V * 0.5 * (1 - math.cos(math.pi * x))])
            fmu.doStep(k * h, h)
            tip[k] = fmu.getReal([vr["tip_displacement"]])[0]
    finally:
        fmu.freeInstance()
    t = np.arange(1, n + 1) * h - ramp / 2

    def mean_at(tq):
        return tip[np.abs(t - tq) <= 0.01].mean()

    low, high = mean_at(0.1), mean_at(10.0)
    assert 90e-6 < high < 110e-6
    drift_pct_per_decade = (high / low - 1) / 2 * 100
    print(f"drift {drift_pct_per_decade:.4f} %/decade (tip {low * 1e6:.3f} -> {high * 1e6:.3f} um)")
    assert drift_pct_per_decade == pytest.approx(1.5, rel=0.10)
