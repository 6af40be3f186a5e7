"""Shared session fixtures: the default design and its plant FMU, each built once per session.

``design_controllers`` is ``lru_cache``d in-process, so tests in other files calling it with
``PlantConfig()`` get the same object; building it takes ~10 s the first time (H-infinity
synthesis). The FMU goes through ``testbench.truth.truth_fmu``, the runner's own route:
it is cached on disk by content hash (``piezobench.defaults.cache_dir()/<plant key>/``),
so it is compiled only when the plant's content changes.
"""

from __future__ import annotations

import pytest

from piezobench.testbench.config import PlantConfig
from piezobench.testbench.design import design_controllers
from piezobench.testbench.truth import build_truth, truth_fmu


@pytest.fixture(scope="session")
def default_design():
    """The DesignSet of ``PlantConfig()`` at 20 kHz (truth: 4 modes; design model: 2 modes, holdout20)."""
    # called exactly as ``design_controllers(PlantConfig())`` (lru_cache keys on the call's
    # form, so this shares the cache entry with any other caller spelling it the same way)
    return design_controllers(PlantConfig())


@pytest.fixture(scope="session")
def plant_fmu_path(default_design):
    """BimorphPlant.fmu of the default truth plant."""
    return truth_fmu(default_design.plant, build_truth(default_design.plant))


@pytest.fixture(scope="session")
def two_mode_beam():
    """``beam(total_um_per_V)``: a two-mode beam (150.1 / 940.8 Hz, damping 1.5 % / 1 %) whose mode 2 carries
    3 % of the static gain, as a python-control state space from V_eff (V) to the tip (um)."""
    from piezobench.models.modal import ModalPlant

    def beam(total_um_per_V: float):
        gains = (0.97e-6 * total_um_per_V, 0.03e-6 * total_um_per_V)
        return ModalPlant((150.1, 940.8), (0.015, 0.01), gains).state_space(unit="um")
    return beam


@pytest.fixture(scope="session")
def measured(two_mode_beam):
    """The two-mode beam at Table 2's measured gain, 855.76 um / 60 V = 14.26 um/V."""
    return two_mode_beam(14.26)
