"""The blocks the controllers of the paper are made of, as discrete co-simulation blocks (20 kHz by default).

The controller kinds themselves (which block, on which numbers) are the modules of
:mod:`piezobench.testbench.kinds`. Every controller maps (reference r_um, measured tip y_meas_um) to a voltage command V_cmd_V
for the amplifier, through ``reset()`` and ``step(r_um, y_meas_um) -> V_cmd_V``:

* ``hinf_cancel``    H-infinity feedback K(z) on e = r - y_meas gives V_hat (the wanted
                     effective voltage), then the hysteresis canceller (Eq 28) solves
                     V = V_hat - 0.5 h_p alphaP_hat(V) exactly on its own Preisach memory.
* ``pi_double_lead`` PI + double-lead feedback on e, designed on the nominal plant without
                     the hysteresis term; its output goes straight to the amplifier.
* ``open_loop``      V = r / g0 (the design model's static gain), no feedback.
* ``cancel_only``    V_hat = r / g0 through the canceller: cancellation feed-forward.

The canceller only knows the *design* model's Everett table (identified from other data
than the plant's), never the plant's: see ``testbench.design``. It knows the amplifier it
drives (range and slew limit) and keeps its Preisach memory on the voltage the amplifier
actually applies.

A controller behind the canceller exposes ``V_hat_V``, the voltage its linear part
commanded at the last step (V_hat, before the canceller); ``testbench.cosim.run_loop``
records it.
"""

from __future__ import annotations

from piezobench import defaults as D
from piezobench.models.preisach import EverettTable, PreisachOperator
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace

__all__ = ["HysteresisCanceller", "FeedbackController", "FeedforwardController"]


class HysteresisCanceller:
    """Microscopic hysteresis cancellation, Eq 28: V = V_hat - 0.5 h_p alphaP_hat(V).

    With the design model's operator ``P_hat: V -> V_eff`` this is ``P_hat(V) = V_hat``,
    an implicit equation in V that ``PreisachOperator.inverse`` solves exactly on the
    canceller's current memory. The memory is then advanced (no one-step delay) with the
    voltage the amplifier applies for the command returned: the canceller models the
    amplifier it drives (clip to ``[min_V, max_V]``, slew limit), so while the amplifier
    slews or clips, the memory follows the amplifier's output, not the command, and the
    canceller's model of the beam stays right after the transient.

    A target beyond the model's reach (e.g. below the remanence after the beam was driven)
    cannot be met inside the identified 0-60 V range: the memory stays at the range's end,
    and the command returned is that end plus the missing effective voltage, so it lies
    outside the amplifier's range and the saturation is visible to the amplifier and in the
    scores (``saturation_time_s``).

    Parameters
    ----------
    everett : EverettTable
        The design model's Everett table (volts of V_eff).
    deadband_V, memory_capacity : optional
        As ``PreisachOperator``.
    amplifier : Amplifier, optional
        The amplifier the commands go to; the canceller steps its own model of it (a new
        ``Amplifier`` with the same parameters and its own state, reset with the canceller),
        so the loop's amplifier may be passed. None (default): an ideal amplifier, whose
        output is the command, clamped to the identified range as the plant clamps it.
        An amplifier without slew limit whose range covers the identified range applies
        exactly that and is treated as ideal.
    """

    def __init__(self, everett: EverettTable, deadband_V: float = D.PREISACH_DEADBAND_V,
                 memory_capacity: int = D.PREISACH_MEMORY_CAPACITY,
                 amplifier: Amplifier | None = None):
        self.model = PreisachOperator(everett, deadband_V, memory_capacity)
        self._lo, self._hi = everett.input_min_V, everett.input_max_V
        ideal = amplifier is None or (not amplifier.slew_V_per_s and amplifier.min_V <= self._lo
                                      and amplifier.max_V >= self._hi)
        self.amplifier = None if ideal else Amplifier(amplifier.dt_s, amplifier.min_V, amplifier.max_V,
                                                      amplifier.slew_V_per_s)
        if self.amplifier is not None:
            self.step = self._step_through_amplifier  # replaces the ideal amplifier's step

    def reset(self) -> None:
        self.model.reset()
        if self.amplifier is not None:
            self.amplifier.reset()

    def step(self, V_hat: float) -> float:
        """The command for the wanted effective voltage ``V_hat`` (V); advances the memory."""
        V = self.model.track(V_hat)
        if V == self._lo or V == self._hi:
            missing = V_hat - self.model.output
            if (missing < 0 and V == self._lo) or (missing > 0 and V == self._hi):
                return V + missing
        return V

    def _step_through_amplifier(self, V_hat: float) -> float:
        """``step`` with the memory on the modelled amplifier's output."""
        model, amp, lo, hi = self.model, self.amplifier, self._lo, self._hi
        before = model.get_state()
        command = HysteresisCanceller.step(self, V_hat)  # the ideal amplifier's command, memory on its V
        applied = amp.step(command)
        applied = lo if applied < lo else (hi if applied > hi else applied)  # as the plant clamps it
        if applied != model.input:  # the amplifier slews or clips: the memory goes there from where it was
            model.set_state(before)
            model.step(applied)
        return command


class FeedbackController:
    """Discrete linear feedback on the tracking error, optionally behind the canceller.

    Parameters
    ----------
    K : DiscreteStateSpace
        Controller from e = r - y_meas (um) to volts (V_hat with a canceller, else V).
    canceller : HysteresisCanceller or None

    Attributes
    ----------
    V_hat_V : float
        With a canceller only: K's output at the last step (0 after ``reset``), V.
    """

    def __init__(self, K: DiscreteStateSpace, canceller: HysteresisCanceller | None = None):
        self.K = K
        self.canceller = canceller
        if canceller is not None:
            self.V_hat_V = 0.0

    def reset(self) -> None:
        self.K.reset()
        if self.canceller is not None:
            self.canceller.reset()
            self.V_hat_V = 0.0

    def step(self, r_um: float, y_meas_um: float) -> float:
        v = self.K.step(r_um - y_meas_um)
        if self.canceller is None:
            return v
        self.V_hat_V = v
        return self.canceller.step(v)


class FeedforwardController:
    """Static inverse of the design model's linear gain, optionally through the canceller.

    Parameters
    ----------
    gain_um_per_V : float
        The design model's static gain g0 (um per volt of V_eff).
    canceller : HysteresisCanceller or None
        None: ``open_loop`` (V = r / g0); given: ``cancel_only`` (V_hat = r / g0).

    Attributes
    ----------
    V_hat_V : float
        With a canceller only: the last V_hat = r / g0 (0 after ``reset``), V.
    """

    def __init__(self, gain_um_per_V: float, canceller: HysteresisCanceller | None = None):
        if not gain_um_per_V > 0:
            raise ValueError(f"gain_um_per_V must be > 0, got {gain_um_per_V}")
        self._inv_gain = 1.0 / gain_um_per_V
        self.canceller = canceller
        if canceller is not None:
            self.V_hat_V = 0.0

    def reset(self) -> None:
        if self.canceller is not None:
            self.canceller.reset()
            self.V_hat_V = 0.0

    def step(self, r_um: float, y_meas_um: float) -> float:
        v = r_um * self._inv_gain
        if self.canceller is None:
            return v
        self.V_hat_V = v
        return self.canceller.step(v)
