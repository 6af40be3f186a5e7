"""PI + double-lead controller: the paper's conventional baseline (section 7).

Designed, as in the paper, on the nominal linear plant G0 (um/V) without
hysteresis or its cancellation.  Units: ``u = K e`` with ``e = r - y`` in um
and ``u`` in V, so K is in V/um; ``L = G0 K`` in negative feedback.

Loop shaping (all at the chosen crossover ``wc``)::

    K(s) = k_c * (s + w_i)/s * [ (1 + s/w_z) / (1 + s/w_p) ]^2,
    w_i = wc / pi_ratio,  w_z = wc / sqrt(a),  w_p = wc * sqrt(a),
    a = (1 + sin phi) / (1 - sin phi),
    phi = (PM - 180 - arg G0(j wc) - arg PI(j wc) + wc T/2) / 2,
    k_c = 1 / |G0(j wc) PI(j wc) Lead(j wc)^2|.

The two identical leads have their maximum phase at wc, so |L(j wc)| = 1 and
the phase margin at wc is PM.  The term wc T/2 (T = 1/fs) budgets the half
sample of delay of the ZOH that drives the plant, so the *discrete* loop
G0_zoh K_d (K_d: Tustin prewarped at wc, exact there) has PM at wc; pass
``include_hold_delay=False`` to design the continuous loop exactly.

Where to put the crossover (why the default is 1.3 x the first mode).
Below the first mode the piezo plant is a static gain (phase ~0): a PI alone
already has ~170 deg of phase margin there and no lead is "needed".  But the
first mode is lightly damped (zeta ~ 1.5 %): |G0| peaks at g_1/(2 zeta_1),
~30 dB above DC, so with a crossover of a few tens of Hz the loop gain is
>> 1 at the resonance (gain stabilisation would need wc < ~2 zeta_1 w_1,
i.e. ~4 Hz and a ~0.15 s settling time), and |L| falls through 1 again
*above* the mode, on the mass line where arg G0 ~ -180 deg.  That second
crossover is the one that decides stability, and it is exactly the classical
PI + double-lead situation (plant phase -180 deg, leads supply the phase
margin) - the paper's "double-lead to render necessary stability".  So the
design crossover is placed on the mass line, default 1.3 f_1 (195 Hz for the
150 Hz beam, below the anti-resonance at ~640 Hz), and requests where the
plant phase is not near -180 deg are rejected with an explanation.

Why 1.3 f_1, not higher: the leads raise the gain above crossover,
and the modes the design model leaves out (modes 3-4 of the FE beam, 2634 and
5162 Hz) then see loop gains above 1 with whatever phase they have. Measured
on the 4-mode FE plant with a controller designed on its 2-mode truncation:
crossovers of 180-200 Hz (PM 40-60 deg) stay stable, 250 Hz and above do not
(``tests/test_pidlead.py`` checks the default against the 4-mode plant).

Why the PI zero at wc/2 (``pi_ratio`` 2, not the textbook 10): on the mass line
just above mode 1 the low-frequency loop gain is only ~0.2, so the loop's
low-frequency crossover, where the tracking is decided, is set by the
integral action: ~0.2 x the PI zero. A decade-low zero gives a 4 Hz crossover
and a 0.16 s settling time; wc/2 gives ~47 ms (the paper: "similar
performance" to H-infinity) for 27 deg more lead phase at wc.

The second mode (940 Hz) then sits above crossover with |L| > 1 at its peak:
it is phase-stabilised by the remaining lead phase, so the loop has extra
gain crossovers on that resonance lobe.  The dense-grid margins report all of
them: ``phase_margin_at_crossover_deg`` is the margin at the design
crossover, ``phase_margin_deg`` the smallest over all crossovers (the lobe,
~21 deg by default, reported with its frequency as
``phase_margin_min_at_hz``) and ``gain_margin_db`` the classical gain margin (its
phase crossover lies beyond mode 2).  The leads raise the high-frequency gain
by a^2 over the low-frequency level, which is what gives the large impulsive
control effort on steps that the paper reports.

Like the paper's conventional baseline it has no anti-windup: while the
amplifier clips a negative command at 0 V the integrator keeps integrating.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import control as ct

from .hinf import Margins, _as_ss, _eval1, is_stable, margins_dense, settling_time

__all__ = ["PIDoubleLeadDesign", "pi_double_lead_design", "first_mode_hz"]


def first_mode_hz(G0) -> float:
    """Lowest natural frequency of an underdamped (zeta < 0.5) pole of G0, Hz."""
    p = ct.ss(G0).poles()
    wn = np.abs(p)
    zeta = -p.real / np.maximum(wn, 1e-300)
    sel = (np.abs(p.imag) > 0) & (zeta < 0.5)
    if not np.any(sel):
        raise ValueError("G0 has no lightly damped mode; give crossover_hz")
    return float(np.min(wn[sel]) / (2 * math.pi))


@dataclass(frozen=True)
class PIDoubleLeadDesign:
    """Result of :func:`pi_double_lead_design` (K in V/um, u = K (r - y)).

    ``crossover_hz``, ``phase_margin_deg``, ``gain_margin_db`` are from the
    implemented discrete loop ``G0_zoh(z) K_d(z)`` on a dense grid:
    ``crossover_hz`` is the gain crossover nearest the design crossover,
    ``phase_margin_at_crossover_deg`` the phase margin there, and
    ``phase_margin_deg`` the smallest phase margin over *all* gain crossovers
    (the resonance lobes of phase-stabilised modes included).
    ``margins_continuous`` is the continuous-time loop.
    """
    K: ct.TransferFunction
    K_d: ct.TransferFunction
    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float
    closed_loop_stable: bool
    closed_loop_stable_continuous: bool
    closed_loop_stable_discrete: bool
    design_crossover_hz: float
    design_phase_margin_deg: float
    phase_margin_at_crossover_deg: float
    lead_phase_deg: float
    lead_ratio: float
    pi_zero_hz: float
    gain_V_per_um: float
    settling_time_2pct_s: float
    fs: float
    margins_continuous: Margins = field(repr=False)
    margins_discrete: Margins = field(repr=False)
    G0: ct.StateSpace = field(repr=False)

    def loop(self, discrete: bool = False) -> ct.StateSpace:
        """Loop transfer G0 K (continuous) or G0_zoh K_d (discrete)."""
        if discrete:
            return ct.ss(ct.sample_system(self.G0, 1.0 / self.fs, "zoh") * ct.ss(self.K_d))
        return ct.ss(self.G0 * ct.ss(self.K))

    def _min_pm_crossover_hz(self) -> float:
        """The gain crossover of the discrete loop where ``phase_margin_deg`` (the smallest) is."""
        Ld = self.loop(discrete=True)
        pm = {f: 180.0 - abs(math.degrees(np.angle(_eval1(Ld, 2 * math.pi * f))))
              for f in self.margins_discrete.gain_crossovers_hz}
        return float(min(pm, key=pm.get)) if pm else float("nan")

    def to_dict(self) -> dict:
        """JSON-friendly summary.

        ``crossover_hz`` is the design crossover of the discrete loop and
        ``phase_margin_at_crossover_deg`` its margin there; ``phase_margin_deg`` is the
        smallest margin over all gain crossovers, at ``phase_margin_min_at_hz``.
        """
        return {
            "crossover_hz": float(self.crossover_hz),
            "phase_margin_deg": float(self.phase_margin_deg),
            "gain_margin_db": float(self.gain_margin_db),
            "closed_loop_stable": bool(self.closed_loop_stable),
            "closed_loop_stable_continuous": bool(self.closed_loop_stable_continuous),
            "closed_loop_stable_discrete": bool(self.closed_loop_stable_discrete),
            "design_crossover_hz": float(self.design_crossover_hz),
            "design_phase_margin_deg": float(self.design_phase_margin_deg),
            "phase_margin_at_crossover_deg": float(self.phase_margin_at_crossover_deg),
            "phase_margin_min_at_hz": self._min_pm_crossover_hz(),
            "crossover_hz_continuous": float(self.margins_continuous.crossover_hz),
            "phase_margin_deg_continuous": float(self.margins_continuous.phase_margin_deg),
            "gain_margin_db_continuous": float(self.margins_continuous.gain_margin_db),
            "lead_phase_deg": float(self.lead_phase_deg),
            "lead_ratio": float(self.lead_ratio),
            "pi_zero_hz": float(self.pi_zero_hz),
            "gain_V_per_um": float(self.gain_V_per_um),
            "hf_gain_V_per_um": float(abs(np.squeeze(self.K.num[0][0])[0]
                                          / np.squeeze(self.K.den[0][0])[0])),
            "gain_crossovers_hz": [float(f) for f in self.margins_discrete.gain_crossovers_hz],
            "sensitivity_peak": float(self.margins_discrete.sensitivity_peak),
            "settling_time_2pct_s": float(self.settling_time_2pct_s),
            "fs_hz": float(self.fs),
        }


def pi_double_lead_design(G0, crossover_hz: Optional[float] = None,
                          phase_margin_deg: float = 50.0, fs: float = 20000.0,
                          pi_ratio: float = 2.0, max_lead_deg: float = 65.0,
                          include_hold_delay: bool = True) -> PIDoubleLeadDesign:
    """PI + two identical lead stages centred at the crossover.

    Parameters
    ----------
    G0 : control.StateSpace or TransferFunction
        Nominal SISO plant, um/V (no hysteresis), continuous.
    crossover_hz : float, optional
        Design gain crossover, Hz, on the mass line above the first mode
        (plant phase near -180 deg).  Default: 1.3 x the first lightly damped
        mode (:func:`first_mode_hz`), see the module docstring.
    phase_margin_deg : float
        Phase margin at the design crossover, deg (default 50), of the
        discrete loop if ``include_hold_delay`` (default) else of the
        continuous loop.
    fs : float
        Sampling rate, Hz, for ``K_d`` (Tustin, prewarped at the crossover,
        so K_d(e^{j wc T}) = K(j wc)); the plant is sampled with ZOH for the
        discrete-loop check.
    pi_ratio : float
        Crossover / PI-zero ratio (default 2, see the module docstring).
    max_lead_deg : float
        Largest phase per lead stage (deg); larger requests raise ValueError.
    include_hold_delay : bool
        Budget the ZOH half-sample delay wc/(2 fs) in the lead phase.

    Returns
    -------
    PIDoubleLeadDesign

    Raises
    ------
    ValueError
        If the requested crossover/phase margin needs negative or excessive
        lead, if the crossover is not below Nyquist, or if the continuous or
        discrete closed loop is unstable (e.g. a resonance above crossover
        that the leads fail to phase-stabilise).
    """
    G = _as_ss(G0)
    if G.isdtime(strict=True):
        raise ValueError("G0 must be continuous-time")
    if crossover_hz is None:
        crossover_hz = 1.3 * first_mode_hz(G)
    wc = 2 * math.pi * float(crossover_hz)
    if not 0 < wc < math.pi * fs:
        raise ValueError("crossover must lie between 0 and the Nyquist frequency")
    if not 0 < phase_margin_deg < 90:
        raise ValueError("phase_margin_deg must be in (0, 90)")
    wi = wc / pi_ratio
    s = ct.tf("s")
    Kpi = (s + wi) / s
    g_wc = _eval1(G, wc)
    pi_wc = (1j * wc + wi) / (1j * wc)
    arg_plant = math.degrees(np.angle(g_wc))
    # half a sample of ZOH delay (the plant is driven through a DAC hold)
    delay_deg = math.degrees(wc / (2.0 * fs)) if include_hold_delay else 0.0
    phase_needed = phase_margin_deg - 180.0 - math.degrees(np.angle(g_wc * pi_wc)) + delay_deg
    phase_needed = (phase_needed + 180.0) % 360.0 - 180.0  # into (-180, 180]
    phi = phase_needed / 2.0
    if phi <= 0:
        raise ValueError(
            "no lead needed at %.3g Hz: the plant phase there is %.1f deg, not on a mass "
            "line (~-180 deg).  Below the first mode the plant is a static gain, |L| = 1 "
            "there leaves ~180 deg of phase margin and the lightly damped mode then makes "
            "a second crossover above it, where the plant phase is ~-180 deg: put "
            "crossover_hz on that mass line (default: 1.3 x first mode)"
            % (crossover_hz, arg_plant))
    if phi > max_lead_deg:
        raise ValueError("each lead would need %.1f deg (> %.1f) at %.3g Hz (plant phase "
                         "%.1f deg): choose a crossover where the plant phase is near "
                         "-180 deg or a lower phase margin"
                         % (phi, max_lead_deg, crossover_hz, arg_plant))
    sphi = math.sin(math.radians(phi))
    a = (1 + sphi) / (1 - sphi)
    wz, wp = wc / math.sqrt(a), wc * math.sqrt(a)
    lead = (1 + s / wz) / (1 + s / wp)
    Ku = Kpi * lead * lead
    kc = 1.0 / abs(g_wc * complex(np.squeeze(Ku(1j * wc))))
    K = ct.tf(kc * Ku)

    Lc = ct.ss(G * ct.ss(K))
    stable_c = is_stable(ct.feedback(Lc, 1))
    if not stable_c:
        raise ValueError("PI + double-lead at %.3g Hz / PM %.3g deg gives an unstable "
                         "continuous closed loop (resonance not phase-stabilised)"
                         % (crossover_hz, phase_margin_deg))
    K_d = ct.sample_system(K, 1.0 / fs, method="tustin", prewarp_frequency=wc)
    Ld = ct.ss(ct.sample_system(G, 1.0 / fs, "zoh") * ct.ss(K_d))
    stable_d = is_stable(ct.feedback(Ld, 1))
    if not stable_d:
        raise ValueError("PI + double-lead at %.3g Hz is unstable after sampling at %g Hz"
                         % (crossover_hz, fs))
    mc = margins_dense(Lc)
    md = margins_dense(Ld, fs=fs)
    ts = settling_time(ct.feedback(Lc, 1), 0.02, t_end=1.0)
    # the crossover the design placed (a PI gain below 1/g_1 adds a low one)
    fc_d = min(md.gain_crossovers_hz, key=lambda f: abs(math.log(f / crossover_hz)))
    pm_d = 180.0 - abs(math.degrees(np.angle(_eval1(Ld, 2 * math.pi * fc_d))))
    return PIDoubleLeadDesign(
        K=K, K_d=K_d, crossover_hz=float(fc_d), phase_margin_deg=md.phase_margin_deg,
        gain_margin_db=md.gain_margin_db, closed_loop_stable=bool(stable_c and stable_d),
        closed_loop_stable_continuous=bool(stable_c), closed_loop_stable_discrete=bool(stable_d),
        design_crossover_hz=float(crossover_hz), design_phase_margin_deg=float(phase_margin_deg),
        phase_margin_at_crossover_deg=float(pm_d),
        lead_phase_deg=float(phi), lead_ratio=float(a), pi_zero_hz=float(wi / (2 * math.pi)),
        gain_V_per_um=float(kc), settling_time_2pct_s=ts, fs=float(fs),
        margins_continuous=mc, margins_discrete=md, G0=G)
