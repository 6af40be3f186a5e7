"""``pi_double_lead``: PI + double-lead feedback on e = r - y_meas, straight to the amplifier (section 7).

Designed on the design model's linear part, without the hysteresis term, by the rule of
:func:`piezobench.testbench.pidlead.pi_double_lead_rule`: the crossover starts at 1.1 x the design model's
first mode and is lowered until the loop on the design model, with the budgeted computation delay, keeps
the minimum margins (``piezobench.defaults.MIN_GAIN_MARGIN_DB``, ``MIN_PHASE_MARGIN_DEG``).

Options: ``[controller_options.pi_double_lead]`` ``crossover_per_first_mode`` (where the rule starts),
``phase_margin_deg``, ``pi_ratio``, ``delay_samples``.
"""

from __future__ import annotations

from dataclasses import dataclass

from piezobench import defaults as D
from piezobench.testbench.config import config_field
from piezobench.testbench.kinds.base import ControllerKind

__all__ = ["KIND", "PIDoubleLeadOptions"]


@dataclass(frozen=True)
class PIDoubleLeadOptions:
    """Options of ``pi_double_lead`` (``[controller_options.pi_double_lead]``).

    Attributes
    ----------
    crossover_per_first_mode : float
        The highest design crossover the rule tries, in units of the design model's first mode (on the
        mass line above it: > 1).
    phase_margin_deg : float
        Phase margin at the design crossover, deg, with the delays budgeted.
    pi_ratio : float
        Crossover / PI-zero ratio.
    delay_samples : int
        Computation delay budgeted in the leads' phase and in the rule's margin check, samples.
    """

    crossover_per_first_mode: float = config_field(D.PIDL_CROSSOVER_PER_FIRST_MODE, "number", "",
                                                   D.PIDL_MIN_CROSSOVER_PER_FIRST_MODE, 3.0)
    phase_margin_deg: float = config_field(D.PIDL_PHASE_MARGIN_DEG, "number", "deg", 0.0, 89.0, open_low=True)
    pi_ratio: float = config_field(D.PIDL_PI_RATIO, "number", "", 1.0, 100.0)
    delay_samples: int = config_field(D.PIDL_DELAY_SAMPLES, "integer", "", 0, 100)


def design(model, options: PIDoubleLeadOptions, fs_hz: float):
    """The PI + double-lead design (:class:`~piezobench.testbench.pidlead.PIDoubleLeadDesign`) by the rule."""
    from piezobench.testbench.pidlead import pi_double_lead_rule  # the design stack, only when designing
    return pi_double_lead_rule(model.G0, fs=fs_hz, crossover_per_first_mode=options.crossover_per_first_mode,
                               phase_margin_deg=options.phase_margin_deg, pi_ratio=options.pi_ratio,
                               delay_samples=options.delay_samples)


def margin_hint(options: PIDoubleLeadOptions, delay_samples: int) -> str:
    """What to change when the loop keeps less than the minimum margins on the truth with ``delay_samples``."""
    if delay_samples > options.delay_samples:
        return (f"controller_options.pi_double_lead.delay_samples = {delay_samples}, the run's delay "
                f"({options.delay_samples} budgeted)")
    return ("a lower controller_options.pi_double_lead.crossover_per_first_mode, or more plant.design.modes "
            "(a mode the design model leaves out)")


KIND = ControllerKind(
    id="pi_double_lead", position=20, summary="PI + double-lead feedback on e = r - y_meas, no canceller",
    default=True, options=PIDoubleLeadOptions, design=design, controller=lambda pid: pid.K_d,
    design_modules=("piezobench.testbench.kinds.pi_double_lead", "piezobench.testbench.pidlead",
                    "piezobench.testbench.loopanalysis", "piezobench.testbench.discretise"),
    report_name="pi_double_lead", report=lambda pid: pid.to_dict(), margin_hint=margin_hint)
