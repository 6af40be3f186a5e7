"""Measure what one rounding quantum of one controller coefficient does to the scores (``ONE_QUANTUM``).

    python tests/acceptance/measure_one_quantum.py [--trials 9] [--seed 7] [SCENARIO ...]

Each trial moves one random nonzero coefficient of one random feedback controller of the scenarios'
design by one quantum of the canonical rounding (``defaults.CANONICAL_BITS`` significant bits), reruns
the scenarios and compares every score with the unperturbed run; the largest absolute change per score
over the trials is printed last. This is how :data:`reference_summary.ONE_QUANTUM` was measured (the
paper suite; ``steady_slew_V_per_s``, defined for periodic commands only, on ``paper/sine_10hz`` and
``paper/sine_1hz``). Not a test: it reruns the scenarios ``trials + 1`` times.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from piezobench import defaults as D
from piezobench.testbench import runner
from piezobench.testbench.scoring import SCORE_KEYS


def scores(names, perturb=None):
    """The scenarios' scores (index: scenario, controller), the design perturbed first if asked."""
    runs = runner.plan(runner.load(names))
    runner.design(runs)
    if perturb is not None:
        perturb(runs[0].design)
    runner.build(runs)
    runner.execute(runs, 1)
    table = runner.score(runs).set_index(["scenario", "controller"])
    return table[[k for k in SCORE_KEYS if k in table.columns]].astype(float)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=["paper"])
    parser.add_argument("--trials", type=int, default=9)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    base = scores(args.scenarios)
    worst = (base * 0.0).max()

    def perturb(design):
        name = str(rng.choice(sorted(design.feedback)))
        matrices = [np.array(m, float) for m in design.feedback[name]]
        entries = [(i, idx) for i, m in enumerate(matrices) for idx in zip(*np.nonzero(m))]
        i, idx = entries[rng.integers(len(entries))]
        x = matrices[i][idx]
        matrices[i][idx] = x + rng.choice([-1.0, 1.0]) * 2.0 ** (math.floor(math.log2(abs(x))) - D.CANONICAL_BITS + 1)
        design.feedback[name] = tuple(matrices)
        print(f"{name}: matrix {'ABCD'[i]}{tuple(int(j) for j in idx)} {x!r} -> {matrices[i][idx]!r}", flush=True)

    for _ in range(args.trials):
        worst = np.fmax(worst, (scores(args.scenarios, perturb) - base).abs().max())
    print(worst.to_string())


if __name__ == "__main__":
    main()
