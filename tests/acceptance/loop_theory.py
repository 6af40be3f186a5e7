"""What linear loop theory predicts for the loop areas of the sine scenarios (used by the acceptance tests)."""

import math

import control as ct
import numpy as np

from piezobench.testbench.truth import build_truth
from piezobench.testbench.design import design_controllers


def linear_ellipses_um2(sc):
    """Loop areas the linear loops predict for a sine scenario: (design, closed-loop, open-loop plant) ellipses.

    A linear loop with gain |T| and phase lag phi at the command frequency traces an ellipse of area
    pi a^2 |T| sin(phi) (a = the sine's half range, um). The closed loop is H-infinity + cancellation on the
    truth's linear model (the canceller exact); the plant's own is its sampled G(z) / G(1) (ZOH), which
    carries the hold's half-sample lag (0.09 deg at 10 Hz), as large as the beam's own lag there (0.1 deg).
    """
    design = design_controllers(sc.plant, sc.loop_rate_hz)
    fs, f, a = sc.loop_rate_hz, sc.command.frequency_hz, sc.command.amplitude_um / 2
    z = np.exp(2j * math.pi * f / fs)
    G = ct.sample_system(build_truth(design.plant).modal.state_space(unit="um"), 1 / fs, "zoh")
    L = G(z) * ct.ss(design.designs["hinf_cancel"].K_d)(z)
    T = L / (1 + L)
    Gz = G(z) / (build_truth(design.plant).modal.static_gain_m_per_V * 1e6)
    ellipse = (lambda H: math.pi * a * a * abs(H) * math.sin(-np.angle(H)))
    return design, ellipse(T), ellipse(Gz)
