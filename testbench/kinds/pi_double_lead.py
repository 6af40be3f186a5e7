"""``pi_double_lead``: PI + double-lead feedback on e = r - y_meas, straight to the amplifier (section 7).

Designed by :func:`piezobench.testbench.pidlead.pi_double_lead_design` on the design model's linear part,
without the hysteresis term, its crossover 1.1 x the design model's first mode. No options.
"""

from __future__ import annotations

from piezobench.testbench.kinds.base import ControllerKind

__all__ = ["KIND"]


def design(model, options, fs_hz: float):
    """The PI + double-lead design (:class:`~piezobench.testbench.pidlead.PIDoubleLeadDesign`)."""
    from piezobench.testbench.pidlead import pi_double_lead_design  # the design stack, only when designing
    return pi_double_lead_design(model.G0, fs=fs_hz)


KIND = ControllerKind(
    id="pi_double_lead", position=20, summary="PI + double-lead feedback on e = r - y_meas, no canceller",
    default=True, design=design, controller=lambda pid: pid.K_d,
    design_modules=("piezobench.testbench.kinds.pi_double_lead", "piezobench.testbench.pidlead",
                    "piezobench.testbench.loopanalysis", "piezobench.testbench.discretise"),
    report_name="pi_double_lead", report=lambda pid: pid.to_dict())
