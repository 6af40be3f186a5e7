"""Build the foreign test FMU of tests/fixtures/boucwen with the system C compiler (not with fmus/export.py).

Its own config.h, model.c, variables.h and modelDescription.xml, compiled against the FMI 2.0 headers (fmpy's,
as the exporters) and the generic layer fmi2_layer.c of fmus/src, zipped by hand.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

from fmpy import platform

from piezobench.fmus.export import fmi2_headers_dir

FIXTURE = Path(__file__).parent / "fixtures" / "boucwen"
FMI_SRC = Path(__file__).resolve().parents[1] / "fmus" / "src"
IDENTIFIER = "BoucWenActuator"


def build_boucwen_fmu(folder: Path) -> Path:
    """Compile and zip the Bouc-Wen FMU into ``folder``; returns the .fmu path."""
    folder.mkdir(parents=True, exist_ok=True)
    work = folder / "src"
    work.mkdir(exist_ok=True)
    for name in ("fmi2_layer.c", "fmu_layer.h", "fmu_common.h"):
        shutil.copy(FMI_SRC / name, work / name)
    for name in ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        shutil.copy(fmi2_headers_dir() / name, work / name)
    for name in ("config.h", "model.c", "variables.h"):
        shutil.copy(FIXTURE / name, work / name)
    library = folder / f"{IDENTIFIER}.so"
    cc = os.environ.get("CC") or shutil.which("cc") or "gcc"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c99", "-o", str(library),
                    str(work / "fmi2_layer.c"), str(work / "model.c"), "-lm"], check=True, cwd=work)
    fmu = folder / f"{IDENTIFIER}.fmu"
    with zipfile.ZipFile(fmu, "w") as archive:
        archive.write(FIXTURE / "modelDescription.xml", "modelDescription.xml")
        archive.write(library, f"binaries/{platform}/{IDENTIFIER}.so")
    return fmu
