"""Synthesise forc.csv, the example actuator's FORC table, from a documented Preisach model.

The table is SYNTHETIC (no bench measured it): the tip displacement of the operator

    y(t) = g (V(t) + P(t)),   P = integral of mu(a, b) over the relays that are on,
    mu(a, b) = c exp(-(a - b) / w)  for 0 <= a <= 40 V and -10 V <= b <= a (volts per volt^2),

with g = 4.2 um/V (about the FE gain of beam.toml), c = 0.12 / V, w = 10 V. Relays start off; a relay
(a, b) turns on when V rises through a and off when V falls through b, so the relays with b < 0 V,
once on, stay on in 0-40 V: they carry the remanence. The FORC experiment rises from 0 V to alpha
and descends to beta:

    f(alpha, beta) = g (beta + int_0^alpha da int_{-10}^{min(a, beta)} mu(a, b) db),

integrated in closed form over b and numerically (scipy.integrate.quad) over a, on the 5 V grid
0, 5, ..., 40 V and rounded to 0.25 um (the "instrument's" quantum, which the identification detects).
Run ``python scenarios/extra/data/user_actuator/synthesise_forc.py`` to rewrite forc.csv; tests/test_user_plant.py checks the file
against this model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.integrate import quad

GAIN_UM_PER_V = 4.2
DENSITY_PER_V = 0.12
WIDTH_V = 10.0
LOWEST_B_V = -10.0
GRID_V = np.arange(0.0, 40.0 + 1e-9, 5.0)
QUANTUM_UM = 0.25


def forc_um(alpha_V: float, beta_V: float) -> float:
    """f(alpha, beta) of the model, um (unrounded)."""
    def row(a: float) -> float:  # int_{-10}^{min(a, beta)} c exp(-(a - b) / w) db
        top = min(a, beta_V)
        return DENSITY_PER_V * WIDTH_V * (math.exp(-(a - top) / WIDTH_V) - math.exp(-(a - LOWEST_B_V) / WIDTH_V))
    polarization_V = quad(row, 0.0, alpha_V, points=[beta_V] if 0 < beta_V < alpha_V else None)[0]
    return GAIN_UM_PER_V * (beta_V + polarization_V)


def table_um() -> np.ndarray:
    """The rounded table, rows alpha, columns beta, NaN above the diagonal."""
    n = GRID_V.size
    out = np.full((n, n), np.nan)
    for i, a in enumerate(GRID_V):
        for j, b in enumerate(GRID_V[: i + 1]):
            out[i, j] = round(forc_um(a, b) / QUANTUM_UM) * QUANTUM_UM
    return out


def main() -> None:
    values = table_um()
    lines = [
        "# SYNTHETIC first-order-reversal data of the example actuator (beam.toml), from the Preisach model",
        "# documented in synthesise_forc.py (mu = 0.12 exp(-(a - b) / 10 V), g = 4.2 um/V), rounded to 0.25 um.",
        "# Tip displacement in um after rising from 0 V to alpha_V and descending to beta_V (Table 2's format).",
        "alpha_V," + ",".join(f"beta_V={b:g}" for b in GRID_V),
    ]
    for i, a in enumerate(GRID_V):
        cells = ["" if np.isnan(v) else f"{v:.2f}" for v in values[i]]
        lines.append(f"{a:g}," + ",".join(cells))
    (Path(__file__).parent / "forc.csv").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
