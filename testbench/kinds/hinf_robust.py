"""``hinf_robust``: H-infinity feedback robust to mode shifts, behind the hysteresis canceller (issue 19, part 2).

The same mixed-sensitivity synthesis as ``hinf_cancel`` (:func:`piezobench.testbench.hinf.hinf_design`,
Eqs 33-36, W_e's ``wn = 40 Hz x f1 / f1_ref``, W_a from the identification error), on a *shaped* design
problem, so that the loop stays stable when the beam's modes move (docs/design_notes.md, "A controller robust
to mode shifts"):

* **Mode 1 on the harmless side.** An H-infinity controller puts its zeros on the design model's lightly
  damped poles. If the beam's first mode then lies *below* those zeros, the loop's phase falls by up to
  180 deg where its gain peaks and the loop goes unstable (the paper's design: all 50 unstable samples of the
  robustness sweep); if it lies *above* them the phase rises instead, which is harmless. The design model's
  first mode is therefore moved ``mode1_low_pct`` below its nominal frequency (13 % by default: below the
  lowest first mode of a +-10 % uncertainty, with margin), its damping and the static gain kept.
* **Mode 2 and above gain-stabilised.** Mode 2 lies where the loop's phase is near -180 deg, so a notch on
  it is harmful on either side of a shift (a +-5 to 7 % shift destabilised every notch tried). Instead the
  effort weight W_u (Eq 34) is raised by a second-order shelf from ``effort_corner_ratio x f1`` (300 Hz on
  the Table 1 beam) up to ``ROBUST_EFFORT_SHELF_RATIO`` times that corner, so the controller's gain there is
  small enough for the loop gain to stay below 1 on mode 2's resonance peak at any damping of the range.

The full-order controller is reduced to ``piezobench.defaults.ROBUST_HINF_ORDER`` states (balanced
truncation; kept whole when its minimal realisation is smaller) and Tustin-sampled as ``hinf_cancel``'s.

Options: ``[controller_options.hinf_robust]`` ``mode1_low_pct``, ``effort_corner_ratio``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezobench import defaults as D
from piezobench.testbench.config import config_field
from piezobench.testbench.kinds.base import ControllerKind
from piezobench.testbench.kinds.hinf_cancel import curves

__all__ = ["KIND", "RobustHinfOptions", "shaped_design_model", "effort_weight"]


@dataclass(frozen=True)
class RobustHinfOptions:
    """Options of ``hinf_robust`` (``[controller_options.hinf_robust]``).

    Attributes
    ----------
    mode1_low_pct : float
        How far below its nominal frequency the design model's first mode is placed, %: more than the
        largest downward shift of the beam's first mode the loop is to tolerate.
    effort_corner_ratio : float
        Corner of the effort weight's shelf over the design model's (nominal) first mode, dimensionless.
    """

    mode1_low_pct: float = config_field(D.ROBUST_MODE1_LOW_PCT, "number", "%", 0.0, 50.0)
    effort_corner_ratio: float = config_field(D.ROBUST_EFFORT_CORNER_RATIO, "number", "", 1.0, 20.0)


def shaped_design_model(modal, mode1_low_pct: float):
    """The design problem's plant: the design model with its first mode ``mode1_low_pct`` % lower.

    Parameters
    ----------
    modal : piezobench.models.modal.ModalPlant
        The design model's modes.
    mode1_low_pct : float
        Downward shift of the first mode, %.

    Returns
    -------
    control.StateSpace
        V_eff (V) to the tip (um); same damping and static gain as ``modal``.
    """
    f_hz = np.array(modal.frequencies_hz, dtype=float)
    f_hz[0] *= 1.0 - mode1_low_pct / 100.0
    return modal.calibrated(f_hz, modal.damping, modal.static_gain_m_per_V).state_space(unit="um")


def effort_weight(corner_hz: float):
    """W_u of Eq 34 times the shelf ``((s / w_c + 1) / (s / (r w_c) + 1))^2``, w_c = 2 pi ``corner_hz``.

    r = ``ROBUST_EFFORT_SHELF_RATIO``: the weight rises by r^2 from the corner on (1/V, biproper, stable).
    """
    import control as ct
    from piezobench.testbench.weights import weight_u
    wc = 2 * np.pi * corner_hz
    shelf = ct.tf([1.0 / wc, 1.0], [1.0 / (D.ROBUST_EFFORT_SHELF_RATIO * wc), 1.0])
    return weight_u() * shelf * shelf


def design(model, options: RobustHinfOptions, fs_hz: float):
    """The H-infinity design (:class:`~piezobench.testbench.hinf.HinfDesign`) on the shaped design problem."""
    from piezobench.errors import SynthesisError
    from piezobench.testbench.hinf import hinf_design  # the design stack, only when designing
    modal = model.spec.modal
    corner_hz = options.effort_corner_ratio * float(modal.frequencies_hz[0])
    wn = 2 * np.pi * D.HINF_WN_HZ * model.first_mode_scale
    problem = dict(G0=shaped_design_model(modal, options.mode1_low_pct), weights={"Wu": effort_weight(corner_hz)},
                   fs=fs_hz, delta_bound=model.delta_bound, wn=wn)
    try:
        return hinf_design(order=D.ROBUST_HINF_ORDER, **problem)
    except SynthesisError as exc:
        if exc.key != "order":
            raise
    # the full controller's minimal realisation is already below ROBUST_HINF_ORDER (e.g. over-damped modes):
    # nothing to reduce, and no option of this kind to name
    return hinf_design(order=None, **problem)


KIND = ControllerKind(
    id="hinf_robust", position=15,
    summary="H-infinity feedback robust to mode shifts (mode 1 designed low, mode 2 gain-stabilised), behind the "
            "hysteresis canceller",
    cancels=True, options=RobustHinfOptions, design=design, controller=lambda hinf: hinf.K_d,
    design_modules=("piezobench.testbench.kinds.hinf_robust", "piezobench.testbench.kinds.hinf_cancel",
                    "piezobench.testbench.hinf", "piezobench.testbench.weights", "piezobench.testbench.loopanalysis",
                    "piezobench.testbench.discretise"),
    report_name="hinf_robust", report=lambda hinf: hinf.to_dict(), curves=curves)
