"""Tests of testbench.designcache: the design cache key covers what the design reads, and nothing else."""

import os
import subprocess
import sys
from dataclasses import replace

import pytest

from piezobench.testbench import designcache
from piezobench.testbench.config import PlantConfig
from piezobench.testbench.designcache import compiled_design, design_key
from piezobench.testbench.truth import truth_analysis


def test_a_truth_only_key_does_not_change_the_design_key():
    base = PlantConfig()
    key = design_key(base, 20000.0)
    for truth_only in (dict(creep_pct_per_decade=1.5), dict(preisach_density="smooth"), dict(hysteresis=False),
                       dict(modes=3)):
        assert design_key(replace(base, **truth_only), 20000.0) == key, truth_only
    # what the design model reads does
    assert design_key(replace(base, design=replace(base.design, modes=1)), 20000.0) != key
    assert design_key(replace(base, gain_reading="fe"), 20000.0) != key
    assert design_key(base, 10000.0) != key
    # a design model identified through the truth's FMU reads every key of the truth
    identified = replace(base, design=replace(base.design, model_from="identified"))
    assert design_key(replace(identified, creep_pct_per_decade=1.5), 20000.0) != design_key(identified, 20000.0)


def test_the_design_key_hashes_the_design_code_and_not_the_report_or_the_runner():
    files = {path.name for name in designcache._design_modules() for path in designcache._module_files(name)}
    assert {"design.py", "hinf.py", "pidlead.py", "weights.py", "hinf_cancel.py", "pi_double_lead.py",
            "plant.py", "forc_table2.csv"} <= files
    assert not files & {"report.py", "runner.py", "output.py", "cli.py", "sweep.py", "scoring.py", "metrics.py"}


#: Modules a design loads that cannot change its numbers: package markers, errors, file helpers, and the
#: registry's package (whose kinds are hashed one by one) with its feed-forward kinds (nothing to design).
NOT_DESIGN_CODE = {"piezobench", "piezobench.atomic", "piezobench.errors", "piezobench.files", "piezobench.testbench",
                   "piezobench.testbench.kinds", "piezobench.testbench.kinds.open_loop",
                   "piezobench.testbench.kinds.cancel_only"}


def test_every_module_a_design_loads_is_hashed(tmp_path):
    # in a fresh process: the piezobench modules loaded by designing the default plant, uncached
    code = ("import sys; from piezobench.testbench import designcache, kinds; "
            "from piezobench.testbench.config import PlantConfig; "
            "designcache.compiled_design(PlantConfig(), 20000.0, cache=False); "
            "print(' '.join(m for m in sys.modules if m.startswith('piezobench')))")
    env = {**os.environ, "PIEZOBENCH_CACHE": str(tmp_path)}
    loaded = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    hashed = set(designcache._design_modules())
    unhashed = {m for m in loaded.split() if not any(m == h or m.startswith(h + ".") for h in hashed)}
    assert unhashed <= NOT_DESIGN_CODE, sorted(unhashed - NOT_DESIGN_CODE)


def test_a_truth_only_change_reuses_the_cached_design_and_judges_it_on_the_new_truth(monkeypatch):
    base = PlantConfig()
    design = compiled_design(base)  # designed (or read) once

    def no_design(*args, **kwargs):
        raise AssertionError("redesigned for a truth-only change")

    monkeypatch.setattr("piezobench.testbench.design.design_controllers", no_design)
    creep = replace(base, creep_pct_per_decade=1.5)
    assert compiled_design(creep).key == design.key
    nominal, creeping = truth_analysis(base, design), truth_analysis(creep, design)
    assert creeping.key != nominal.key
    assert creeping.spec.creep.active and not nominal.spec.creep.active
    assert creeping.report["hinf"]["truth"]["phase_margin_deg"] == pytest.approx(
        nominal.report["hinf"]["truth"]["phase_margin_deg"])  # creep is not in the linear model


def test_the_canceller_option_does_not_change_the_design_key():
    """The canceller a kind runs behind is no part of its design (``config_field(design=False)``)."""
    from piezobench.testbench.kinds.cancel_only import CancelOptions
    from piezobench.testbench.kinds.hinf_cancel import HinfOptions
    base = PlantConfig()
    key = design_key(base, 20000.0, (("hinf_cancel", HinfOptions()), ("cancel_only", CancelOptions())))
    swapped = (("hinf_cancel", HinfOptions(canceller="prandtl_ishlinskii")), ("cancel_only", CancelOptions("none")))
    assert design_key(base, 20000.0, swapped) == key
    assert design_key(base, 20000.0, (("hinf_cancel", HinfOptions(order=6)),)) != key
