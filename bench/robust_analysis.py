"""Cost of the robustness analysis (``piezobench design --robust``) on the paper's step scenario, one run.

For each designed feedback loop (the paper's H-infinity, PI + double-lead) on the default ``[uncertainty]``
set (the shipped sweep's ranges: every mode +-10 % in frequency, damping 0.005-0.03, gain +-10 %; delay 0 and
1 sample), times separately the mu bound (:func:`piezobench.testbench.robust.mu_bound`: the LFT, its frequency
response and SLICOT ab13md at every grid point), the worst-case search on the exact sampled loop
(``_worst_case``: closed-loop pole computations) and the worst-case sensitivity peak / delay margin search, and
prints the margins found with them. One BLAS thread unless the environment says otherwise (a small LAPACK
call is slower on several threads of a loaded machine; the numbers do not depend on it).

    python bench/robust_analysis.py
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from piezobench import defaults as D  # noqa: E402
from piezobench.testbench import robust  # noqa: E402
from piezobench.testbench.runner import design_of, truth_of  # noqa: E402
from piezobench.testbench.scenario import load_scenario  # noqa: E402


def main() -> None:
    sc = load_scenario("scenarios/paper/step_100um.toml")
    design = design_of(sc)
    truth = truth_of(sc, design)
    uset = robust.uncertainty_of(sc)(truth.spec.modal)
    print(f"set: {len(uset.parameters)} parameters, delays {uset.delay_samples[0]}..{uset.delay_samples[1]} samples,"
          f" BLAS threads {os.environ['OPENBLAS_NUM_THREADS']}")
    for name in ("hinf_cancel", "pi_double_lead"):
        K = design.feedback[name]
        loop = robust._ExactLoop(uset, K, design.fs_hz)
        for delay in range(uset.delay_samples[0], uset.delay_samples[1] + 1):
            rng = np.random.default_rng([D.ROBUST_SEED, delay])
            t0 = time.perf_counter()
            mu = robust.mu_bound(uset, K, design.fs_hz, delay)
            t_mu = time.perf_counter() - t0
            before = loop.evaluations
            t0 = time.perf_counter()
            found = robust._worst_case(loop, delay, rng)
            t_search = time.perf_counter() - t0
            evaluations = loop.evaluations - before
            t0 = time.perf_counter()
            perf = robust._worst_performance(loop, delay, rng, found)
            t_perf = time.perf_counter() - t0
            print(f"{name} delay {delay}: mu bound {t_mu:.1f} s ({mu['frequencies']} frequencies, "
                  f"{t_mu / mu['frequencies'] * 1e3:.0f} ms each) -> k >= {mu['k_lower']:.3g}; worst-case search "
                  f"{t_search:.1f} s ({evaluations} loops, {t_search / max(evaluations, 1) * 1e3:.1f} ms each) -> "
                  f"k <= {found['k']:.3g}; sensitivity/delay-margin search {t_perf:.1f} s -> "
                  f"{perf['sensitivity_peak_db']['value']:.3g} dB, {perf['delay_margin_samples']['value']:.3g} samples;"
                  f" search / mu = {t_search / t_mu:.2f}")


if __name__ == "__main__":
    main()
