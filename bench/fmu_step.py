"""Benchmark: cost of one co-simulation step of the plant FMU (not a test).

Builds the plant FMU and a trivial pass-through FMU (the same FMI layer with a model
that copies u to y), then times N x (fmi2SetReal, fmi2DoStep, fmi2GetReal) of each

* through fmpy's FMU2Slave methods (``fmu.fmi2SetReal(fmu.component, vr, 1, val)``,
  preallocated ctypes arrays: fmpy's status check and optional call logging),
* through fmpy's prototyped dll functions (``fmu.dll.fmi2SetReal``: no fmpy bookkeeping,
  but argtypes are set, so ctypes converts every argument through ``from_param`` per call),
* through unprototyped ``ctypes.CFUNCTYPE(c_int)`` handles on the same functions with
  arguments already of the C types, the way ``testbench.cosim.FmuPlant`` calls them (the
  path the test bench pays, about half the call cost of the prototyped functions),
* from C (fmus/src/driver/fmu_driver.c, dlopen + direct calls), if a compiler is present.

The difference plant - pass-through is the plant's own per-step cost (Preisach step +
4 modes); the pass-through time is the layer + importer overhead. The C driver also times the
realistic plant (smooth Preisach density and creep 1.5 %/decade as the FMU's start values: 11
relaxations and their coupling into the 4 modes on every step). The ratio that matters
for the test bench is the one on the FmuPlant-style path.

    python3 bench/fmu_step.py [N]
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

from piezobench.fmus.export import export_fmu, export_passthrough_fmu, fmi2_headers_dir  # noqa: E402
from piezobench.models.plant import build_plant  # noqa: E402


def _load(path: Path, workdir: Path):
    md = read_model_description(str(path))
    unzipped = extract(str(path), str(workdir / md.coSimulation.modelIdentifier))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return md, unzipped, fmu


PATHS = (("methods", "fmpy FMU2Slave methods"),
         ("prototyped", "fmpy's prototyped dll functions (fmu.dll.fmi2...)"),
         ("unprototyped", "unprototyped CFUNCTYPE handles, C-typed arguments (as testbench.cosim.FmuPlant)"))


def _time_steps(fmu, n: int, path: str, h: float = 5e-5) -> float:
    """Seconds for n steps; the input cycles through 0..60 V (the plant's hysteresis works)."""
    vr_in = (fmi2ValueReference * 1)(0)
    vr_out = (fmi2ValueReference * 1)(1)
    val = (fmi2Real * 1)()
    out = (fmi2Real * 1)()
    volts = [30.0 + 25.0 * ((k * 7919) % 1000) / 1000.0 - 12.5 for k in range(1000)]
    tc = fmu.getRealStatus(2)  # fmi2LastSuccessfulTime: continue where the last run stopped
    if path == "unprototyped":
        status_function = ctypes.CFUNCTYPE(ctypes.c_int)
        set_real, do_step, get_real = (status_function((name, fmu.dll))
                                       for name in ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal"))
        c, one = ctypes.c_void_p(fmu.component), ctypes.c_size_t(1)
        t_arg, h_arg = ctypes.c_double(), ctypes.c_double(h)
        start = time.perf_counter()
        for k in range(n):
            val[0] = volts[k % 1000]
            t_arg.value = tc
            set_real(c, vr_in, one, val)
            do_step(c, t_arg, h_arg, 1)
            get_real(c, vr_out, one, out)
            tc += h
        elapsed = time.perf_counter() - start
    else:
        c = fmu.component
        if path == "prototyped":
            set_real, do_step, get_real = fmu.dll.fmi2SetReal, fmu.dll.fmi2DoStep, fmu.dll.fmi2GetReal
        else:
            set_real, do_step, get_real = fmu.fmi2SetReal, fmu.fmi2DoStep, fmu.fmi2GetReal
        start = time.perf_counter()
        for k in range(n):
            val[0] = volts[k % 1000]
            set_real(c, vr_in, 1, val)
            do_step(c, tc, h, 1)
            get_real(c, vr_out, 1, out)
            tc += h
        elapsed = time.perf_counter() - start
    if abs(fmu.getRealStatus(2) - tc) > 1e-6:  # the dll calls' statuses are not checked: check here
        raise RuntimeError("an FMU call failed during the benchmark")
    return elapsed


def _c_driver(libs: dict[str, tuple[Path, str]], n: int, workdir: Path) -> dict[str, float] | None:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    src = ROOT / "fmus" / "src"
    exe = workdir / "fmu_driver"
    subprocess.run([cc, "-std=c99", "-O2", "-I", str(fmi2_headers_dir()), str(src / "driver" / "fmu_driver.c"),
                    "-o", str(exe), "-ldl"], check=True)
    out = {}
    for name, (lib, guid) in libs.items():
        line = subprocess.run([str(exe), str(lib), guid, "bench", str(n)], check=True,
                              capture_output=True, text=True).stdout.split()
        out[name] = float(line[1])
    return out


def main(n: int = 200_000) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plant_path = export_fmu(build_plant(), tmp / "BimorphPlant.fmu")
        pass_path = export_passthrough_fmu(tmp / "PassThrough.fmu")
        real_path = export_fmu(build_plant(preisach_density="smooth", creep_pct_per_decade=1.5),
                               tmp / "realistic" / "BimorphPlant.fmu")
        rmd = read_model_description(str(real_path))
        rdir = extract(str(real_path), str(tmp / "realistic" / "unzipped"))
        pmd, pdir, plant = _load(plant_path, tmp)
        qmd, qdir, passthrough = _load(pass_path, tmp)
        print(f"{n} steps of (fmi2SetReal, fmi2DoStep h=50 us, fmi2GetReal), best of 3\n")
        for path, label in PATHS:
            tp = min(_time_steps(plant, n, path) for _ in range(3))
            tq = min(_time_steps(passthrough, n, path) for _ in range(3))
            print(f"{label}:")
            print(f"  plant        {n / tp:12,.0f} steps/s  ({tp / n * 1e6:7.3f} us/step)")
            print(f"  pass-through {n / tq:12,.0f} steps/s  ({tq / n * 1e6:7.3f} us/step)")
            print(f"  time ratio plant/pass-through {tp / tq:.3f}; plant's own cost "
                  f"{(tp - tq) / n * 1e6:.3f} us/step (difference)\n")
        plant.freeInstance()
        passthrough.freeInstance()
        nc = 20 * n
        c = _c_driver({"plant": (Path(pdir) / "binaries/linux64/BimorphPlant.so", pmd.guid),
                       "realistic": (Path(rdir) / "binaries/linux64/BimorphPlant.so", rmd.guid),
                       "pass-through": (Path(qdir) / "binaries/linux64/PassThrough.so", qmd.guid)},
                      nc, tmp)
        if c:
            print(f"C driver (dlopen, direct calls), {nc} steps:")
            for name, sec in c.items():
                print(f"  {name:12s} {nc / sec:14,.0f} steps/s  ({sec / nc * 1e9:7.1f} ns/step)")
            for name in ("plant", "realistic"):
                print(f"  {name}'s own cost {(c[name] - c['pass-through']) / nc * 1e9:.1f} ns/step (difference)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200_000)
