"""Figure: open-loop voltage-displacement loop area against frequency, with and without the realistic
physics (docs/img/loop_area_vs_frequency.png; not a test).

The truth plant (4 modes, Python reference) is driven open loop by V = 4.5 - 3.5 cos(2 pi f t) V
(1-8 V, about the paper suite's 100 um command) at 0.1, 1, 10 and 100 Hz, after a 500 s dwell at
4.5 V (the creep relaxations settle) and a rise to 8 V (the Preisach memory is on the loop). The
area of the third period is the trapezoid integral of the tip over V, sample by sample (each tip
at the end of the step its V was held over). 20000 samples per period: the hold and the sampled
response trace an O(1 / samples) loop of their own, ~1 V um at 1000 samples, ~0.05 V um here.

    python3 bench/loop_area_vs_frequency.py [OUT.png]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezobench.models.plant import build_plant  # noqa: E402
from piezobench.models.reference import ReferencePlant  # noqa: E402

FREQUENCIES_HZ = (0.1, 1.0, 10.0, 100.0)
CASES = (("paper", 0.0), ("paper", 1.5), ("smooth", 0.0), ("smooth", 1.5))
SAMPLES = 20000


def loop_area_V_um(spec, f_hz: float) -> float:
    """Open-loop loop area of the third period, V um (module docstring)."""
    plant = ReferencePlant(spec)
    plant.do_step(4.5, 500.0)
    h = 1.0 / (f_hz * SAMPLES)
    for v in np.linspace(4.5, 8.0, 50):
        plant.do_step(v, h)
    t = np.arange(3 * SAMPLES + 1) * h
    volts = 4.5 + 3.5 * np.cos(2 * np.pi * f_hz * t)
    y_um = np.array([plant.do_step(v, h)[0] for v in volts]) * 1e6
    last = slice(2 * SAMPLES, 3 * SAMPLES + 1)
    v, y = volts[last], y_um[last]
    return abs(float(np.trapezoid(y, v)))


def main(out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for density, creep in CASES:
        spec = build_plant(preisach_density=density, creep_pct_per_decade=creep)
        areas = [loop_area_V_um(spec, f) for f in FREQUENCIES_HZ]
        label = f"{density} density, creep {creep:g} %/decade"
        print(label + ": " + ", ".join(f"{f:g} Hz {a:.3g} V um" for f, a in zip(FREQUENCIES_HZ, areas)))
        ax.loglog(FREQUENCIES_HZ, areas, "o-", label=label)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("open-loop loop area (V um)")
    ax.set_title("1-8 V open-loop sine on the truth plant")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "img" / "loop_area_vs_frequency.png")
