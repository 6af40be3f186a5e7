"""Shared session fixtures: the default design and its plant FMU, each built once per session.

``design_controllers`` is ``lru_cache``d in-process, so tests in other files calling it with
``PlantConfig()`` get the same object; building it takes ~10 s the first time (H-infinity
synthesis). The FMU goes through ``testbench.runner.plant_fmu``, the runner's own route:
it is cached on disk by content hash (``piezobench.defaults.cache_dir()/<plant key>/``),
so it is compiled only when the plant's content changes.
"""

from __future__ import annotations

import pytest

from piezobench.testbench.config import PlantConfig
from piezobench.testbench.design import design_controllers
from piezobench.testbench.runner import plant_fmu


@pytest.fixture(scope="session")
def default_design():
    """The DesignSet of ``PlantConfig()`` at 20 kHz (truth: 4 modes; design model: 2 modes, holdout20)."""
    # called exactly as ``design_controllers(PlantConfig())`` (lru_cache keys on the call's
    # form, so this shares the cache entry with any other caller spelling it the same way)
    return design_controllers(PlantConfig())


@pytest.fixture(scope="session")
def plant_fmu_path(default_design):
    """BimorphPlant.fmu of the default truth plant."""
    return plant_fmu(default_design)
