"""The controllers of the paper as discrete co-simulation blocks (20 kHz by default).

Every controller maps (reference r_um, measured tip y_meas_um) to a voltage command V_cmd_V
for the amplifier, through ``reset()`` and ``step(r_um, y_meas_um) -> V_cmd_V``:

* ``hinf_cancel``    H-infinity feedback K(z) on e = r - y_meas gives V_hat (the wanted
                     effective voltage), then the hysteresis canceller (Eq 28) solves
                     V = V_hat - 0.5 h_p alphaP_hat(V) exactly on its own Preisach memory.
* ``pi_double_lead`` PI + double-lead feedback on e, designed on the nominal plant without
                     the hysteresis term; its output goes straight to the amplifier.
* ``open_loop``      V = r / g0 (the design model's static gain), no feedback.
* ``cancel_only``    V_hat = r / g0 through the canceller: cancellation feed-forward.

The canceller only knows the *design* model's Everett table (identified from other data
than the plant's), never the plant's: see ``testbench.design``.
"""

from __future__ import annotations

from piezobench.models.preisach import EverettTable, PreisachOperator
from piezobench.testbench.blocks import DiscreteStateSpace

__all__ = ["HysteresisCanceller", "FeedbackController", "FeedforwardController", "CONTROLLER_IDS"]

CONTROLLER_IDS = ("hinf_cancel", "pi_double_lead", "open_loop", "cancel_only")


class HysteresisCanceller:
    """Microscopic hysteresis cancellation, Eq 28: V = V_hat - 0.5 h_p alphaP_hat(V).

    With the design model's operator ``P_hat: V -> V_eff`` this is ``P_hat(V) = V_hat``,
    an implicit equation in V that ``PreisachOperator.inverse`` solves exactly on the
    canceller's current memory; the memory is then advanced with the V found (no one-step
    delay).

    A target beyond the model's reach (e.g. below the remanence after the beam was driven)
    cannot be met inside the identified 0-60 V range: the memory stays at the range's end,
    and the command returned is that end plus the missing effective voltage, so it lies
    outside the amplifier's range and the saturation is visible to the amplifier and in the
    scores (``saturation_time_s``).

    The canceller's memory follows the voltage it commands (clamped to 0-60 V), as in the
    paper's scheme, which has no measurement of the amplifier's output: with a slew limit
    on the amplifier the two can differ while the amplifier is slewing.

    Parameters
    ----------
    everett : EverettTable
        The design model's Everett table (volts of V_eff).
    deadband_V, memory_capacity : optional
        As ``PreisachOperator``.
    """

    def __init__(self, everett: EverettTable, deadband_V: float = 1e-3, memory_capacity: int = 64):
        self.model = PreisachOperator(everett, deadband_V, memory_capacity)
        self._lo, self._hi = everett.input_min_V, everett.input_max_V

    def reset(self) -> None:
        self.model.reset()

    def step(self, V_hat: float) -> float:
        V = self.model.track(V_hat)
        if V == self._lo or V == self._hi:
            missing = V_hat - self.model.output
            if (missing < 0 and V == self._lo) or (missing > 0 and V == self._hi):
                return V + missing
        return V


class FeedbackController:
    """Discrete linear feedback on the tracking error, optionally behind the canceller.

    Parameters
    ----------
    K : DiscreteStateSpace
        Controller from e = r - y_meas (um) to volts (V_hat with a canceller, else V).
    canceller : HysteresisCanceller or None
    """

    def __init__(self, K: DiscreteStateSpace, canceller: HysteresisCanceller | None = None):
        self.K = K
        self.canceller = canceller

    def reset(self) -> None:
        self.K.reset()
        if self.canceller is not None:
            self.canceller.reset()

    def step(self, r_um: float, y_meas_um: float) -> float:
        v = self.K.step(r_um - y_meas_um)
        return self.canceller.step(v) if self.canceller is not None else v


class FeedforwardController:
    """Static inverse of the design model's linear gain, optionally through the canceller.

    Parameters
    ----------
    gain_um_per_V : float
        The design model's static gain g0 (um per volt of V_eff).
    canceller : HysteresisCanceller or None
        None: ``open_loop`` (V = r / g0); given: ``cancel_only`` (V_hat = r / g0).
    """

    def __init__(self, gain_um_per_V: float, canceller: HysteresisCanceller | None = None):
        if not gain_um_per_V > 0:
            raise ValueError(f"gain_um_per_V must be > 0, got {gain_um_per_V}")
        self._inv_gain = 1.0 / gain_um_per_V
        self.canceller = canceller

    def reset(self) -> None:
        if self.canceller is not None:
            self.canceller.reset()

    def step(self, r_um: float, y_meas_um: float) -> float:
        v = r_um * self._inv_gain
        return self.canceller.step(v) if self.canceller is not None else v
