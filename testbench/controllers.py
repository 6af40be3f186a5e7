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

``canceller = "prandtl_ishlinskii"`` (an option of the cancelling kinds) puts
:class:`PrandtlIshlinskiiCanceller` in the Preisach canceller's place: the inverse of a modified
Prandtl-Ishlinskii operator fitted to the same FORC points as the design model's Everett table
(:mod:`piezobench.models.prandtl_ishlinskii`); ``"none"`` runs the kind without a canceller.

The canceller only knows the *design* model's Everett table (identified from other data
than the plant's), never the plant's: see ``testbench.design``. It knows the amplifier it
drives (range and slew limit) and keeps its Preisach memory on the voltage the amplifier
actually applies.

A controller behind the canceller exposes ``V_hat_V``, the voltage its linear part
commanded at the last step (V_hat, before the canceller); ``testbench.cosim.run_loop``
records it.
"""

from __future__ import annotations

import numpy as np

from piezobench import defaults as D
from piezobench.models.prandtl_ishlinskii import PrandtlIshlinskii, fit_everett, inverse_superposition
from piezobench.models.preisach import EverettTable, PreisachOperator
from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace

__all__ = ["CANCELLERS", "HysteresisCanceller", "FeedbackController", "FeedforwardController",
           "PrandtlIshlinskiiCanceller", "make_canceller"]

#: The hysteresis cancellers a cancelling kind can run behind (its option ``canceller``).
CANCELLERS = ("preisach", "prandtl_ishlinskii", "none")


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
        self.amplifier = None if ideal else amplifier.copy()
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


class PrandtlIshlinskiiCanceller:
    """Hysteresis cancellation by the analytic inverse of a (modified) Prandtl-Ishlinskii operator.

    The operator ``P: V -> V_eff`` stands in for the design model's Preisach operator; the command for a wanted
    effective voltage ``V_hat`` is ``V = P^-1(S^-1(V_hat))`` (:mod:`piezobench.models.prandtl_ishlinskii`): the
    output function's inverse, then the inverse plays started from the state matching the operator's own
    (:func:`~piezobench.models.prandtl_ishlinskii.inverse_play_states`), so the canceller keeps one memory,
    the operator's plays, advanced on the voltage the amplifier applies (clipped to the identified range,
    slewing as the amplifier modelled; as :class:`HysteresisCanceller`). A command beyond the range is the
    range's end plus the missing effective voltage, so the saturation shows. One step works on Python floats
    (a few plays: faster than arrays), the same formulas as the module's array functions.

    Parameters
    ----------
    operator : PrandtlIshlinskii
        The fitted operator (V -> V of V_eff).
    input_min_V, input_max_V : float
        The identified input range, V.
    amplifier : Amplifier, optional
        As :class:`HysteresisCanceller`.
    """

    def __init__(self, operator: PrandtlIshlinskii, input_min_V: float, input_max_V: float,
                 amplifier: Amplifier | None = None):
        self.operator = operator
        r_inv, w_inv = inverse_superposition(operator.thresholds_V, operator.weights)
        d_inv, g_inv = inverse_superposition(operator.dead_zones, operator.dead_zone_weights)
        self._r, self._w = tuple(operator.thresholds_V.tolist()), tuple(operator.weights.tolist())
        self._W = tuple(np.cumsum(operator.weights).tolist())
        self._r_inv, self._w_inv = tuple(r_inv.tolist()), tuple(w_inv.tolist())
        self._S = tuple(zip(operator.dead_zones.tolist(), operator.dead_zone_weights.tolist()))
        self._S_inv = tuple(zip(d_inv.tolist(), g_inv.tolist()))
        self._lo, self._hi = float(input_min_V), float(input_max_V)
        ideal = amplifier is None or (not amplifier.slew_V_per_s and amplifier.min_V <= self._lo
                                      and amplifier.max_V >= self._hi)
        self.amplifier = None if ideal else amplifier.copy()
        self.reset()

    def reset(self) -> None:
        self._z = self.operator.initial_states().tolist()
        if self.amplifier is not None:
            self.amplifier.reset()

    @staticmethod
    def _dead_zone(x: float, pieces: tuple) -> float:
        (_, g0), rest = pieces[0], pieces[1:]
        return g0 * x + sum(g * (x - d) for d, g in rest if x > d)

    def _output(self, z: list) -> float:
        return self._dead_zone(sum(w * zi for w, zi in zip(self._w, z)), self._S)

    def _advanced(self, v: float) -> list:
        return [max(v - r, min(v + r, zi)) for r, zi in zip(self._r, self._z)]

    @property
    def output(self) -> float:
        """The operator's output (V_eff, V) at the current memory."""
        return self._output(self._z)

    def step(self, V_hat: float) -> float:
        """The command for the wanted effective voltage ``V_hat`` (V); advances the memory."""
        x = self._dead_zone(float(V_hat), self._S_inv)
        wz = [w * zi for w, zi in zip(self._w, self._z)]
        above, V = sum(wz), 0.0
        for W, zi, wzi, r, w in zip(self._W, self._z, wz, self._r_inv, self._w_inv):
            above -= wzi  # sum_{j > i} w_j z_j
            V += w * max(x - r, min(x + r, W * zi + above))  # the inverse's play i from its matching state
        command = V
        if not self._lo <= V <= self._hi:
            end = self._lo if V < self._lo else self._hi
            command = end + V_hat - self._output(self._advanced(end))
        applied = command if self.amplifier is None else self.amplifier.step(command)
        self._z = self._advanced(min(max(applied, self._lo), self._hi))  # as the plant clamps it
        return command


_PI_FITS: dict = {}


def make_canceller(kind: str, model, amplifier: Amplifier | None = None):
    """A fresh canceller of ``kind`` (:data:`CANCELLERS`) on a design model (a ``PlantSpec``: its Everett
    table, dead-band and memory capacity), modelling ``amplifier``; None for "none".

    The Prandtl-Ishlinskii operator is fitted to the table's FORC points once per table
    (:func:`~piezobench.models.prandtl_ishlinskii.fit_everett`) and kept for the process.
    """
    everett = model.everett
    if kind == "preisach":
        return HysteresisCanceller(everett, model.deadband_V, model.memory_capacity, amplifier=amplifier)
    if kind == "prandtl_ishlinskii":
        key = (everett.nodes_V.tobytes(), everett.values_V.tobytes(), everett.input_min_V, everett.input_max_V)
        if key not in _PI_FITS:
            _PI_FITS[key] = fit_everett(everett).operator
        return PrandtlIshlinskiiCanceller(_PI_FITS[key], everett.input_min_V, everett.input_max_V, amplifier)
    if kind == "none":
        return None
    raise ValueError(f"canceller must be one of {', '.join(CANCELLERS)}, got {kind!r}")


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
