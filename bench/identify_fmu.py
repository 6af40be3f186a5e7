"""Wall time of ``piezobench identify-fmu`` on the default plant FMU (target: under 60 s).

Exports the default plant (Table 1 beam, Table 2 data) into the cache folder, then runs the two
identification experiments of :mod:`piezobench.testbench.experiments` through it as a black box on the
0:60:10 V grid, and prints the wall time, the simulated time and the identification errors.

    python bench/identify_fmu.py
"""

from __future__ import annotations

import time

import numpy as np

from piezobench.defaults import cache_dir
from piezobench.fmus.export import export_fmu
from piezobench.models.plant import build_plant
from piezobench.models.tables import load_forc
from piezobench.testbench.cosim import FmuPlant
from piezobench.testbench.experiments import identify_fmu


def main() -> None:
    spec = build_plant()
    path = export_fmu(spec, cache_dir() / "bench" / "BimorphPlant.fmu")
    t0 = time.perf_counter()
    with FmuPlant(path) as plant:
        report, _, forc = identify_fmu(plant, np.arange(0.0, 61.0, 10.0))
    wall_s = time.perf_counter() - t0
    f_err = np.max(np.abs(np.array(report["natural_frequencies_hz"]) / spec.modal.frequencies_hz - 1))
    z_err = np.max(np.abs(np.array(report["damping"]) / spec.modal.damping - 1))
    forc_err_um = np.nanmax(np.abs(forc.displacement_um - load_forc().displacement_um))
    print(f"identify-fmu on the default FMU: {wall_s:.2f} s wall (target < 60 s), "
          f"{report['simulated_s']:.2f} s simulated")
    print(f"  modes {np.round(report['natural_frequencies_hz'], 2).tolist()} Hz: max error {100 * f_err:.4f} %")
    print(f"  damping max error {100 * z_err:.3f} %, FORC max error {forc_err_um:.2e} um, "
          f"FRF fit error {report['fit_error_pct']:.3f} %")


if __name__ == "__main__":
    main()
