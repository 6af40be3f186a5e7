"""The truth plant's FMU: the user's, or the truth exported once per truth plant into the cache folder.

The runner's build stage (:func:`piezobench.testbench.runner.build`) and the identification experiments of a
design model identified through the FMU (:func:`piezobench.testbench.design.identify_truth`) both use it.
"""

from __future__ import annotations

from pathlib import Path

from piezobench import defaults as D
from piezobench.models.plant import PlantSpec
from piezobench.testbench.config import PlantConfig

__all__ = ["truth_fmu", "truth_plant_options"]


def truth_plant_options(cfg: PlantConfig) -> dict:
    """``FmuPlant``'s keyword arguments for the truth's FMU: the project's, with its ``hysteresis``; or the
    user's (``[plant] fmu``), with its variable names, output unit and parameters and no ``hysteresis``."""
    if cfg.fmu is None:
        return {"hysteresis": cfg.hysteresis}
    return {"hysteresis": None, "input_name": cfg.input, "output_name": cfg.output, "output_unit": cfg.output_unit,
            "parameters": dict(cfg.parameters), "require_effective_input": False}


def truth_fmu(cfg: PlantConfig, truth: PlantSpec | None) -> Path:
    """The truth plant's FMU file: the user's (``[plant] fmu``), or the truth exported once per truth plant
    into the cache folder (``<cache>/<truth key>/BimorphPlant.fmu``)."""
    if cfg.fmu is not None:
        return Path(cfg.fmu)
    from piezobench.fmus.export import export_fmu
    return export_fmu(truth, D.cache_dir() / cfg.truth_key() / "BimorphPlant.fmu")
