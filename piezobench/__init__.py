"""piezobench: co-simulation testbench for precision positioning of a piezoelectric bimorph.

The distribution installs one namespace. Its subpackages are the repository's top-level folders:

``piezobench.models``
    Physics and identification: FE beam, Preisach operator, modal model (no FMI, no scenarios).
``piezobench.fmus``
    The plant as an FMI 2.0 Co-Simulation FMU (C sources and exporter).
``piezobench.testbench``
    Co-simulation master, controllers, designs, scenarios, scoring, reports and the CLI.
``piezobench.scenarios``
    The shipped scenario suites (package data).

``from piezobench import run`` runs scenarios from a notebook or script and returns a
:class:`~piezobench.testbench.runner.Results` (summary DataFrame, time series, figures); files are written
only when asked (``out_dir=`` or ``Results.write``). Project-wide pieces live here: :mod:`piezobench.errors` (the error hierarchy),
:mod:`piezobench.defaults` (every default in one place) and :mod:`piezobench.atomic` (atomic writes).
"""

#: The release (pyproject.toml reads it from here: one place, and no package metadata to parse at import).
__version__ = "0.1.0"


def __getattr__(name: str):
    # the one-call API, imported on first use so that `import piezobench` stays light
    if name in ("run", "Results"):
        from piezobench.testbench import runner
        return getattr(runner, name)
    raise AttributeError(f"module 'piezobench' has no attribute {name!r}")


__all__ = ["Results", "__version__", "run"]
