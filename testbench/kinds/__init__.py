"""The controller registry: every controller kind the testbench runs is one module of this package.

A kind's module defines a :class:`ControllerKind` named ``KIND``; :func:`register` adds it (every module of
this package is found and registered when the package is imported, in the order of ``KIND.position``, so a
new kind is its module alone). A kind declares

* its ``id`` (what ``controllers = [...]`` lists), a one-line ``summary`` and its ``position`` (listing
  order, the order of the default set);
* its ``options``: a frozen dataclass of config fields (:func:`piezobench.testbench.config.config_field`:
  TOML kind, unit, documented range, default from :mod:`piezobench.defaults`), read from the scenario's
  ``[controller_options.<id>]`` table by the scenario schema, which names the file and the key on errors;
  ``moved_options`` are the keys it used to read from ``[plant.design]`` (still accepted, with a
  deprecation message);
* its ``design``: ``design(model, options, fs_hz)`` on the :class:`~piezobench.testbench.design.DesignModel`,
  returning a design object (python-control allowed), and ``controller(design)``: its discrete controller
  from the tracking error (um) to V_hat or V (V), which the design stage turns into plain matrices
  ``(A, B, C, D)`` (``CompiledDesign.feedback``); the numbers are cached
  on disk with the others (:mod:`piezobench.testbench.designcache`), keyed by the options, the rate and the
  bytes of ``design_modules``. A kind without ``design`` is a feed-forward ``r / g0``;
* how it is built as a block: behind the hysteresis canceller when ``cancels``
  (:func:`block`: feedback on its matrices, else the static inverse of the design model's gain);
* whether it exports as a controller FMU (``exportable``; :func:`piezobench.testbench.interop.controller_plan`
  hands its matrices and, when it cancels, the design model's Everett table to :mod:`piezobench.fmus`);
* whether it runs by default (``default``), and its report entry: ``report(design)`` (a JSON-friendly
  dict) under ``report_name`` in the design report, with its loop margins on the design model and the
  truth (:mod:`piezobench.testbench.design`); ``curves(design, G0)`` the robustness curves of report.md;
  ``mismatch(options)`` extra ``mismatch_*`` columns of the summary; ``margin_hint(options, delay)`` the
  options to change when its loop keeps less than the minimum margins on the truth (the run is refused).

Nothing else in the testbench lists controller ids: the configuration, the CLI, the report and the
exporters read this registry. This module imports no design code.
"""

from __future__ import annotations

import importlib
import pkgutil

from piezobench.testbench.kinds.base import (ControllerKind, block, canceller_of, complete_options, default_ids,
                                             designed_options, get, ids, kinds, register, scenario_canceller,
                                             unregister)

__all__ = ["ControllerKind", "block", "builtin_modules", "canceller_of", "complete_options", "default_ids",
           "designed_options", "get", "ids", "kinds", "register", "scenario_canceller", "unregister"]


def builtin_modules() -> list:
    """The kind modules of this package (every module but ``base``), ordered by their kind's ``position``."""
    modules = [importlib.import_module(f"{__name__}.{info.name}") for info in pkgutil.iter_modules(__path__)
               if info.name != "base"]
    return sorted(modules, key=lambda module: (module.KIND.position, module.KIND.id))


for _module in builtin_modules():
    register(_module.KIND)
