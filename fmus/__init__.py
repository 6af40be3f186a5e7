"""The plant as an FMI 2.0 Co-Simulation FMU (C sources in fmus/src, exporter in fmus.export)."""

from piezobench.fmus.export import FmuBuildError, export_fmu

__all__ = ["export_fmu", "FmuBuildError"]
