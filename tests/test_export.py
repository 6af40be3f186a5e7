"""fmus.export: one variable definition behind modelDescription.xml, the generated header and the C
code; archive permissions; where the .fmu goes and what it refuses to replace."""

from __future__ import annotations

import os
import re
import stat
import warnings
import zipfile

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from piezobench.fmus import export
from piezobench.fmus.export import (PASSTHROUGH_VARIABLES, VARIABLES, FmuBuildError, export_fmu, plant_variables,
                                    export_passthrough_fmu, vr_macro)
from piezobench.models.plant import build_plant
from piezobench.models.preisach import InputClampWarning
from piezobench.models.reference import ReferencePlant

SRC = export.SRC_DIR


@pytest.fixture(scope="module")
def spec():
    return build_plant()


@pytest.fixture(scope="module")
def fmu_path(spec, tmp_path_factory):
    return export_fmu(spec, tmp_path_factory.mktemp("fmu"))


def _header_defines(text: str) -> dict[str, int]:
    return {m[1]: int(m[2]) for m in re.finditer(r"^#define (VR_\w+) (\d+)u\b", text, re.M)}


def _header_table(text: str) -> list[tuple[str, str, str]]:
    """(macro, VT_ type, name) of each MODEL_VARIABLES row."""
    return re.findall(r'\{(VR_\w+), (VT_\w+), VC_\w+, VV_\w+, "([^"]+)"\}', text)


@pytest.mark.parametrize("builder", ["plant", "passthrough"])
def test_model_description_and_generated_header_agree(spec, tmp_path, builder):
    path = export_fmu(spec, tmp_path) if builder == "plant" else export_passthrough_fmu(tmp_path)
    variables = plant_variables(spec.modal.n_modes) if builder == "plant" else PASSTHROUGH_VARIABLES
    md = read_model_description(str(path))
    with zipfile.ZipFile(path) as zf:
        header = zf.read("sources/variables.h").decode()
    assert "GENERATED" in header
    assert [(v.name, v.valueReference, v.type, v.causality, v.variability) for v in md.modelVariables] == \
        [(v.name, v.vr, v.type, v.causality, v.variability) for v in variables]
    assert _header_defines(header) == {vr_macro(v.name): v.vr for v in variables}
    assert _header_table(header) == [(vr_macro(v.name), f"VT_{v.type.upper()}", v.name) for v in variables]


def test_no_value_reference_is_written_by_hand_in_the_c_sources():
    literal = re.compile(r"VR_\w+\s*=\s*\d|#define\s+VR_|case\s+\d+\s*:|\bvr\w*\s*[!=]=\s*\d|"
                         r"\{\s*\d+\s*,\s*VT_")
    for name in ("model.c", "config.h", "fmi2_layer.c", "fmu_layer.h", "passthrough/model.c",
                 "passthrough/config.h"):
        text = (SRC / name).read_text()
        assert not literal.search(text), (name, literal.search(text))
    used = set(re.findall(r"\bVR_[A-Z0-9_]+\b", (SRC / "model.c").read_text()))
    assert used <= {vr_macro(v.name) for v in plant_variables(1)}


def test_the_standard_fmi_headers_are_fmpys_not_vendored(fmu_path):
    """fmus/src holds no copy of the FMI 2.0 headers: the FMU's sources/ get fmpy's, byte for byte."""
    assert not list(SRC.glob("fmi2*.h"))
    with zipfile.ZipFile(fmu_path) as zf:
        for name in export._FMI_HEADERS:
            assert zf.read(f"sources/{name}") == (export.fmi2_headers_dir() / name).read_bytes()


def test_the_c_driver_value_references_are_the_first_input_and_output():
    # fmus/src/driver/fmu_driver.c steps any of the two FMUs with input vr 0 and output vr 1
    for variables in (VARIABLES, PASSTHROUGH_VARIABLES):
        assert [(v.vr, v.causality) for v in variables[:2]] == [(0, "input"), (1, "output")]


def test_every_variable_reads_back_by_its_value_reference(spec, fmu_path, tmp_path):
    """Through the compiled FMU, each VR of VARIABLES (with its type) gives that variable's value."""
    md = read_model_description(str(fmu_path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu_path), str(tmp_path)),
                    modelIdentifier="BimorphPlant", instanceName="vr")
    fmu.instantiate()
    ref = ReferencePlant(spec)
    ev = spec.everett
    vr_of = {var.name: var.vr for var in VARIABLES}
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        t = 0.0
        for v, entries in ((45.0, 1), (25.0, 2), (70.0, 1)):
            fmu.setReal([vr_of['V']], [v])
            fmu.doStep(t, 1e-3)
            t += 1e-3
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", InputClampWarning)
                tip, v_eff = ref.do_step(v, 1e-3)
            applied = min(max(v, ev.input_min_V), ev.input_max_V)
            expected = {"V": v, "tip_displacement": tip, "V_eff": v_eff, "polarization_term": v_eff - applied,
                        "V_applied": applied, "input_min": ev.input_min_V, "input_max": ev.input_max_V,
                        "deadband": spec.deadband_V, "hysteresis": True, "input_clamped": v != applied,
                        "n_modes": spec.modal.n_modes, "memory_capacity": spec.memory_capacity,
                        "memory_entries": entries, "creep_pct_per_decade": spec.creep_pct_per_decade,
                        "preisach_density": 0}
            assert set(expected) == {var.name for var in VARIABLES}
            get = {"Real": fmu.getReal, "Integer": fmu.getInteger, "Boolean": fmu.getBoolean}
            for var in VARIABLES:
                (value,) = get[var.type]([var.vr])
                if var.type == "Boolean":
                    assert value == int(expected[var.name]), var.name  # fmi2True is 1
                else:
                    assert value == pytest.approx(expected[var.name], rel=1e-12, abs=1e-15), var.name
    finally:
        fmu.freeInstance()


def test_a_variable_list_with_a_duplicate_value_reference_is_refused(spec, tmp_path, monkeypatch):
    monkeypatch.setattr(export, "VARIABLES", VARIABLES + [VARIABLES[-1]._replace(name="other")])
    with pytest.raises(FmuBuildError, match="duplicate value reference"):
        export_fmu(spec, tmp_path)


def test_fmu_and_members_have_the_usual_permissions(spec, tmp_path):
    old = os.umask(0o022)
    try:
        path = export_fmu(spec, tmp_path / "p.fmu")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    with zipfile.ZipFile(path) as zf:
        modes = {i.filename: stat.S_IMODE(i.external_attr >> 16) for i in zf.infolist()}
    binary = "binaries/linux64/BimorphPlant.so"
    assert modes.pop(binary) == 0o755 and set(modes.values()) == {0o644}
    assert "modelDescription.xml" in modes and "sources/variables.h" in modes


def test_a_directory_target_gets_the_default_name(spec, tmp_path):
    assert export_fmu(spec, f"{tmp_path}/new/") == tmp_path / "new" / "BimorphPlant.fmu"
    assert export_fmu(spec, tmp_path / "new") == tmp_path / "new" / "BimorphPlant.fmu"  # existing directory
    assert export_passthrough_fmu(f"{tmp_path}/pt/") == tmp_path / "pt" / "PassThrough.fmu"
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == ["BimorphPlant.fmu"]


def test_targets_that_are_not_regular_files_are_refused(spec, tmp_path):
    fifo = tmp_path / "fifo.fmu"
    os.mkfifo(fifo)
    (tmp_path / "file").write_text("")
    for target, match in (("/dev/null", "character device"), (fifo, "FIFO"),
                          (tmp_path / "file" / "x.fmu", "cannot write the FMU")):
        with pytest.raises(FmuBuildError, match=match):
            export_fmu(spec, target)
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode) and stat.S_ISFIFO(os.lstat(fifo).st_mode)


@pytest.mark.parametrize("value", ["BimorphPlant", "a & b < c > d", 'say "hi"', "it's \"both\"", "tab\there\nnew\rline",
                                   "", "&amp; already", "ünïcode µm"])
def test_quote_attribute_is_quoteattr(value):
    from xml.sax.saxutils import quoteattr
    from piezobench.fmus.export import quote_attribute
    assert quote_attribute(value) == quoteattr(value)
