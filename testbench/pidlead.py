"""PI + double-lead controller: the paper's conventional baseline (section 7).

Designed, as in the paper, on the nominal linear plant G0 (um/V) without
hysteresis or its cancellation.  Units: ``u = K e`` with ``e = r - y`` in um
and ``u`` in V, so K is in V/um; ``L = G0 K`` in negative feedback.

Loop shaping (all at the chosen crossover ``wc``)::

    K(s) = k_c * (s + w_i)/s * [ (1 + s/w_z) / (1 + s/w_p) ]^2,
    w_i = wc / pi_ratio,  w_z = wc / sqrt(a),  w_p = wc * sqrt(a),
    a = (1 + sin phi) / (1 - sin phi),
    phi = (PM - 180 - arg G0(j wc) - arg PI(j wc) + wc T (1/2 + d)) / 2,
    k_c = 1 / |G0(j wc) PI(j wc) Lead(j wc)^2|.

The two identical leads have their maximum phase at wc, so |L(j wc)| = 1 and
the phase margin at wc is PM.  The term wc T (1/2 + d) (T = 1/fs) budgets the
half sample of the ZOH that drives the plant and ``delay_samples`` = d samples
of computation delay, so the *discrete* loop ``G0_zoh K_d z^-d`` (K_d: Tustin
prewarped at wc, exact there) has PM at wc; pass ``include_hold_delay=False,
delay_samples=0`` to design the continuous loop exactly.

Where to put the crossover.  Below the first mode the piezo plant is a static
gain (phase ~0): a PI alone already has ~170 deg of phase margin there and no
lead is "needed".  But the first mode is lightly damped (zeta ~ 1.5 %): |G0|
peaks at g_1/(2 zeta_1), ~30 dB above DC, so with a crossover of a few tens of
Hz the loop gain is >> 1 at the resonance (gain stabilisation would need wc <
~2 zeta_1 w_1, i.e. ~4 Hz and a ~0.15 s settling time), and |L| falls through
1 again *above* the mode, on the mass line where arg G0 ~ -180 deg.  That
second crossover is the one that decides stability, and it is exactly the
classical PI + double-lead situation (plant phase -180 deg, leads supply the
phase margin) - the paper's "double-lead to render necessary stability".  So
the design crossover is placed on the mass line above the first mode, and
requests where the plant phase is not near -180 deg are rejected with an
explanation.

Why the default is 1.1 f_1, PM 30 deg, one sample budgeted, PI zero at wc/1.5
(docs/design_notes.md, "PI + double-lead re-tune").  The default is chosen for
the truth plant, not only for the design model.  The leads raise the gain
above crossover by a^2, and the modes the design model leaves out (mode 3 of
the FE beam at 2634 Hz, mode 4 at 5162 Hz) then see loop gains near 1 with
whatever phase they have.  The earlier default (1.3 f_1, PM 50 deg, zero at
wc/2, no delay budget; 21.5 deg / 19.5 dB on the design model) kept only
10.9 deg and 4.4 dB on the 4-mode truth (the gain margin at mode 3,
~2.7 kHz) and was *unstable* with one sample of computation delay (max |z|
1.0087), which dSPACE-like hardware has.  Scanned over crossover 1.1-1.3 f_1,
PM 30-60 deg and PI ratio 1.5-3 (truth, one sample of delay): every crossover
of 1.2 f_1 and above is unstable or keeps < 1.5 dB; 1.15 f_1 keeps < 4 dB;
1.1 f_1 keeps 5-7.5 dB and 16-19 deg.  The stated margin of the default, on
the truth with one sample of delay, is **at least 6 dB gain margin and 15 deg
phase margin** (measured 7.4 dB and 17.5 deg, both on the mode-2 lobe at 958-986 Hz), checked by
``tests/test_pidlead.py``.  The price is speed: nominal 2 % settling ~94 ms
instead of ~47 ms.  Within 1.1 f_1, a low PM (30 deg) needs less lead, i.e.
less gain at mode 3, and a PI zero at wc/1.5 (not the textbook wc/10) keeps the
integral action fast: on the mass line the low-frequency loop gain is only
~0.2, so the low-frequency crossover, where tracking is decided, is set by the
integral action.

On any beam (:func:`pi_double_lead_rule`, what the ``pi_double_lead`` kind designs with). 1.1 f_1 is
where the rule starts; on a stiffer beam the mode-2 lobe and the delays' phase there move up, and 1.1 f_1
no longer keeps the margin (3.8 dB / 10.8 deg on the example user actuator, f_1 = 188 Hz). The rule lowers
the crossover in steps of 0.01 f_1 until the design model, with the budgeted delay, keeps 6 dB / 15 deg
(there: 1.07 f_1, 6.8 dB / 26.8 deg on its truth), or says that no crossover down to 1.01 f_1 does
(docs/design_notes.md, "PI + double-lead on any beam").

The second mode (940 Hz) sits above crossover with |L| > 1 at its peak: it is
phase-stabilised by the remaining lead phase, so the loop has extra gain
crossovers on that resonance lobe.  The dense-grid margins report all of them:
``phase_margin_at_crossover_deg`` is the margin at the design crossover,
``phase_margin_deg`` the smallest over all crossovers (reported with its
frequency as ``phase_margin_min_at_hz``) and ``gain_margin_db`` the classical
gain margin.  The leads raise the high-frequency gain by a^2 over the
low-frequency level, which is what gives the large impulsive control effort on
steps that the paper reports.

Like the paper's conventional baseline it has no anti-windup: while the
amplifier clips a negative command at 0 V the integrator keeps integrating.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import control as ct
import numpy as np

from piezobench import defaults as D
from piezobench.defaults import LOOP_RATE_HZ
from piezobench.errors import SynthesisError
from piezobench.testbench.discretise import tustin_zpk
from piezobench.testbench.loopanalysis import (
    DesignResult, as_siso_ss, evalfr, is_stable, loop_margins, margins_dense, settling_time,
)

__all__ = ["PIDoubleLeadDesign", "pi_double_lead_design", "pi_double_lead_rule", "first_mode_hz",
           "CROSSOVER_PER_FIRST_MODE", "PHASE_MARGIN_DEG", "PI_RATIO", "DELAY_SAMPLES"]

#: default design crossover / first lightly damped mode (module docstring)
CROSSOVER_PER_FIRST_MODE = D.PIDL_CROSSOVER_PER_FIRST_MODE
#: default phase margin at the design crossover, deg, with the delays budgeted
PHASE_MARGIN_DEG = D.PIDL_PHASE_MARGIN_DEG
#: default crossover / PI-zero ratio
PI_RATIO = D.PIDL_PI_RATIO
#: default computation delay budgeted in the lead phase, samples
DELAY_SAMPLES = D.PIDL_DELAY_SAMPLES


def first_mode_hz(G0) -> float:
    """Lowest natural frequency of an underdamped (zeta < 0.5) pole of G0, Hz."""
    p = ct.ss(G0).poles()
    wn = np.abs(p)
    zeta = -p.real / np.maximum(wn, 1e-300)
    sel = (np.abs(p.imag) > 0) & (zeta < 0.5)
    if not np.any(sel):
        raise SynthesisError("a design model with a lightly damped mode (damping < 0.5): PI + double-lead "
                             "places its crossover at %.2g x the first one" % CROSSOVER_PER_FIRST_MODE,
                             key="damping")
    return float(np.min(wn[sel]) / (2 * math.pi))


@dataclass(frozen=True)
class PIDoubleLeadDesign(DesignResult):
    """Result of :func:`pi_double_lead_design` (common fields: :class:`DesignResult`).

    ``crossover_hz`` is the gain crossover of the discrete loop ``G0_zoh(z) K_d(z)`` nearest
    the design crossover and ``phase_margin_at_crossover_deg`` the phase margin there;
    ``phase_margin_deg`` is the smallest phase margin over *all* gain crossovers (the
    resonance lobes of phase-stabilised modes included). ``K`` is a transfer function (V/um),
    ``K_d`` a discrete state space (:func:`piezobench.testbench.discretise.tustin_zpk`).
    """
    design_crossover_hz: float
    design_phase_margin_deg: float
    design_delay_samples: int
    phase_margin_at_crossover_deg: float
    lead_phase_deg: float
    lead_ratio: float
    pi_zero_hz: float
    gain_V_per_um: float

    def _min_pm_crossover_hz(self) -> float:
        """The gain crossover of the discrete loop where ``phase_margin_deg`` (the smallest) is."""
        Ld = self.loop(discrete=True)
        pm = {f: 180.0 - abs(math.degrees(np.angle(evalfr(Ld, 2 * math.pi * f))))
              for f in self.margins_discrete.gain_crossovers_hz}
        return float(min(pm, key=pm.get)) if pm else float("nan")

    def to_dict(self) -> dict:
        """JSON-friendly summary.

        ``crossover_hz`` is the design crossover of the discrete loop and
        ``phase_margin_at_crossover_deg`` its margin there; ``phase_margin_deg`` is the
        smallest margin over all gain crossovers, at ``phase_margin_min_at_hz``.
        """
        return {
            **super().to_dict(),
            "design_crossover_hz": float(self.design_crossover_hz),
            "design_phase_margin_deg": float(self.design_phase_margin_deg),
            "design_delay_samples": int(self.design_delay_samples),
            "phase_margin_at_crossover_deg": float(self.phase_margin_at_crossover_deg),
            "phase_margin_min_at_hz": self._min_pm_crossover_hz(),
            "lead_phase_deg": float(self.lead_phase_deg),
            "lead_ratio": float(self.lead_ratio),
            "pi_zero_hz": float(self.pi_zero_hz),
            "gain_V_per_um": float(self.gain_V_per_um),
            "hf_gain_V_per_um": float(abs(np.squeeze(self.K.num[0][0])[0]
                                          / np.squeeze(self.K.den[0][0])[0])),
            "gain_crossovers_hz": [float(f) for f in self.margins_discrete.gain_crossovers_hz],
            "sensitivity_peak": float(self.margins_discrete.sensitivity_peak),
        }


def pi_double_lead_design(G0, crossover_hz: Optional[float] = None,
                          phase_margin_deg: float = PHASE_MARGIN_DEG, fs: float = LOOP_RATE_HZ,
                          pi_ratio: float = PI_RATIO, max_lead_deg: float = 65.0,
                          include_hold_delay: bool = True,
                          delay_samples: int = DELAY_SAMPLES, rate_key: Optional[str] = None) -> PIDoubleLeadDesign:
    """PI + two identical lead stages centred at the crossover.

    Parameters
    ----------
    G0 : control.StateSpace or TransferFunction
        Nominal SISO plant, um/V (no hysteresis), continuous.
    crossover_hz : float, optional
        Design gain crossover, Hz, on the mass line above the first mode
        (plant phase near -180 deg).  Default: ``CROSSOVER_PER_FIRST_MODE`` (1.1) x the
        first lightly damped mode (:func:`first_mode_hz`), see the module docstring.
    phase_margin_deg : float
        Phase margin at the design crossover, deg (default 30), of the discrete loop with
        the budgeted delays (``include_hold_delay``, ``delay_samples``).
    fs : float
        Sampling rate, Hz, for ``K_d`` (Tustin, prewarped at the crossover,
        so K_d(e^{j wc T}) = K(j wc)); the plant is sampled with ZOH for the
        discrete-loop check.
    pi_ratio : float
        Crossover / PI-zero ratio (default 1.5, see the module docstring).
    max_lead_deg : float
        Largest phase per lead stage, deg; larger requests raise SynthesisError.
    include_hold_delay : bool
        Budget the ZOH half-sample delay wc/(2 fs) in the lead phase.
    delay_samples : int
        Computation delay budgeted in the lead phase, samples (default 1: the command of
        sample k applied from sample k + 1). The returned margins are those of the loop
        without it (``DesignResult.margins(delay_samples=...)`` gives the others).
    rate_key : str, optional
        The key a :class:`SynthesisError` names when the loop rate is what is short (the delays' phase):
        default ``"loop_rate_hz"`` with the default crossover (the rate is then the user's choice), None
        with an explicit one (the crossover is).

    Returns
    -------
    PIDoubleLeadDesign

    Raises
    ------
    SynthesisError
        If the requested crossover/phase margin needs negative or excessive
        lead, if the crossover is not below Nyquist, or if the continuous or
        discrete closed loop is unstable (e.g. a resonance above crossover
        that the leads fail to phase-stabilise).
    """
    G = as_siso_ss(G0)
    if G.isdtime(strict=True):
        raise SynthesisError("G0 must be continuous-time: give the continuous design model (um/V)")
    # with the default crossover, what the loop rate cannot support is the loop rate's (the user's key)
    if rate_key is None and crossover_hz is None:
        rate_key = "loop_rate_hz"
    if crossover_hz is None:
        crossover_hz = CROSSOVER_PER_FIRST_MODE * first_mode_hz(G)
    wc = 2 * math.pi * float(crossover_hz)
    if not 0 < wc < math.pi * fs:
        raise SynthesisError("crossover_hz = %.4g must lie between 0 and the Nyquist frequency "
                             "%.4g Hz" % (crossover_hz, fs / 2), key=rate_key)
    if not 0 < phase_margin_deg < 90:
        raise SynthesisError("phase_margin_deg must be in (0, 90) deg, got %r" % (phase_margin_deg,))
    if int(delay_samples) != delay_samples or delay_samples < 0:
        raise SynthesisError("delay_samples must be an integer >= 0, got %r" % (delay_samples,))
    wi = wc / pi_ratio
    s = ct.tf("s")
    Kpi = (s + wi) / s
    g_wc = evalfr(G, wc)
    pi_wc = (1j * wc + wi) / (1j * wc)
    arg_plant = math.degrees(np.angle(g_wc))
    # half a sample of ZOH delay (the plant is driven through a DAC hold) + computation delay
    delay_deg = math.degrees(wc / fs * ((0.5 if include_hold_delay else 0.0) + int(delay_samples)))
    # the phase of G PI taken in (-360, 0]: a lag (on the mass line ~-180 deg less the PI's), so that the
    # delays' phase adds to the lead needed however large it is
    arg_lag = -((-math.degrees(np.angle(g_wc * pi_wc))) % 360.0)
    phase_needed = phase_margin_deg - 180.0 - arg_lag + delay_deg
    phi = phase_needed / 2.0
    if phi <= 0:
        raise SynthesisError(
            "no lead needed at %.3g Hz: the plant phase there is %.1f deg, not on a mass "
            "line (~-180 deg).  Below the first mode the plant is a static gain, |L| = 1 "
            "there leaves ~180 deg of phase margin and the lightly damped mode then makes "
            "a second crossover above it, where the plant phase is ~-180 deg: put "
            "crossover_hz on that mass line (default: %.2g x first mode)"
            % (crossover_hz, arg_plant, CROSSOVER_PER_FIRST_MODE))
    if phi > max_lead_deg:
        # without the delays' phase, would the leads do? then the loop rate is what is short
        phi_no_delay = (phase_needed - delay_deg) / 2.0
        if rate_key is not None and 0 < phi_no_delay < max_lead_deg:
            fs_needed = delay_deg * fs / (2.0 * (max_lead_deg - phi_no_delay))  # the delays' phase goes as 1 / fs
            raise SynthesisError("each lead would need %.1f deg (> %.1f) at %.3g Hz, %.1f deg of it for the "
                                 "delays of sampling at %g Hz: a loop rate of at least %.3g Hz"
                                 % (phi, max_lead_deg, crossover_hz, delay_deg / 2.0, fs, fs_needed),
                                 key=rate_key)
        raise SynthesisError("each lead would need %.1f deg (> %.1f) at %.3g Hz (plant phase "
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
        raise SynthesisError("PI + double-lead at %.3g Hz / PM %.3g deg gives an unstable "
                             "continuous closed loop (a resonance not phase-stabilised): try a "
                             "crossover nearer the first mode" % (crossover_hz, phase_margin_deg))
    # Tustin from the roots placed above (the polynomial's double lead root would split by ~1e-8)
    K_d = tustin_zpk([-wi, -wz, -wz], [0.0, -wp, -wp], kc * wp * wp / (wz * wz), 1.0 / fs,
                     prewarp_hz=float(crossover_hz))
    Ld = ct.ss(ct.sample_system(G, 1.0 / fs, "zoh") * K_d)
    stable_d = is_stable(ct.feedback(Ld, 1))
    if not stable_d:
        raise SynthesisError("PI + double-lead at %.3g Hz is unstable after sampling at %g Hz: "
                             "lower the crossover or sample faster" % (crossover_hz, fs), key=rate_key)
    mc = margins_dense(Lc)
    md = margins_dense(Ld, fs=fs)
    ts = settling_time(ct.feedback(Lc, 1), 0.02, t_end=1.0)
    # the crossover the design placed (a PI gain below 1/g_1 adds a low one)
    fc_d = min(md.gain_crossovers_hz, key=lambda f: abs(math.log(f / crossover_hz)))
    pm_d = 180.0 - abs(math.degrees(np.angle(evalfr(Ld, 2 * math.pi * fc_d))))
    return PIDoubleLeadDesign(
        K=K, K_d=K_d, fs=float(fs), G0=G,
        crossover_hz=float(fc_d), phase_margin_deg=md.phase_margin_deg,
        gain_margin_db=md.gain_margin_db, closed_loop_stable=bool(stable_c and stable_d),
        closed_loop_stable_continuous=bool(stable_c), closed_loop_stable_discrete=bool(stable_d),
        settling_time_2pct_s=ts, margins_continuous=mc, margins_discrete=md,
        design_crossover_hz=float(crossover_hz), design_phase_margin_deg=float(phase_margin_deg),
        design_delay_samples=int(delay_samples), phase_margin_at_crossover_deg=float(pm_d),
        lead_phase_deg=float(phi), lead_ratio=float(a), pi_zero_hz=float(wi / (2 * math.pi)),
        gain_V_per_um=float(kc))


def pi_double_lead_rule(G0, fs: float = LOOP_RATE_HZ,
                        crossover_per_first_mode: float = CROSSOVER_PER_FIRST_MODE,
                        phase_margin_deg: float = PHASE_MARGIN_DEG, pi_ratio: float = PI_RATIO,
                        delay_samples: int = DELAY_SAMPLES,
                        min_gain_margin_db: float = D.MIN_GAIN_MARGIN_DB,
                        min_phase_margin_deg: float = D.MIN_PHASE_MARGIN_DEG) -> PIDoubleLeadDesign:
    """PI + double-lead by the rule that holds on any beam, or a :class:`SynthesisError` that says it does not.

    The crossover starts at ``crossover_per_first_mode`` x the first mode (:func:`first_mode_hz`) and steps
    down by ``D.PIDL_CROSSOVER_STEP`` x f_1, to ``D.PIDL_MIN_CROSSOVER_PER_FIRST_MODE`` x f_1 at least, until
    the loop on ``G0`` with ``delay_samples`` of computation delay (:func:`loop_margins`) keeps
    ``min_gain_margin_db`` and ``min_phase_margin_deg``; the first design that does is returned (the
    fastest: a lower crossover settles slower). On the Table 1 beam the start already keeps them (7.4 dB,
    17.5 deg on the truth); on a stiffer beam the delays' phase at the mode-2 lobe (~1.2 kHz) eats the lead
    phase that stabilises it, and the rule lowers the crossover (docs/design_notes.md, "PI + double-lead on
    any beam").

    Parameters
    ----------
    G0 : control.StateSpace
        Continuous design model, um/V.
    fs : float
        Loop rate, Hz.
    crossover_per_first_mode, phase_margin_deg, pi_ratio, delay_samples
        The start of the rule and the design's parameters (:func:`pi_double_lead_design`).
    min_gain_margin_db, min_phase_margin_deg : float
        Margins the loop on G0 with ``delay_samples`` must keep, dB and deg.

    Raises
    ------
    SynthesisError
        No crossover of the range keeps the margins (``key="crossover_per_first_mode"``), or none gives a
        stable loop and one could not be made at all (the first such design's own error).
    """
    f1 = first_mode_hz(G0)
    ratios = np.arange(crossover_per_first_mode, D.PIDL_MIN_CROSSOVER_PER_FIRST_MODE - 1e-9,
                       -D.PIDL_CROSSOVER_STEP)
    best, first_error = (-math.inf, -math.inf, math.nan), None
    for ratio in ratios:
        try:
            design = pi_double_lead_design(G0, crossover_hz=float(ratio) * f1, phase_margin_deg=phase_margin_deg,
                                           fs=fs, pi_ratio=pi_ratio, delay_samples=delay_samples,
                                           rate_key="loop_rate_hz")
        except SynthesisError as exc:
            first_error = first_error or exc
            continue
        m = loop_margins(G0, design.K_d, fs, delay_samples)
        gm, pm = m["gain_margin_db"], m["phase_margin_deg"]
        if m["closed_loop_stable"] and gm >= min_gain_margin_db and pm >= min_phase_margin_deg:
            return design
        if m["closed_loop_stable"] and min(gm - min_gain_margin_db, pm - min_phase_margin_deg) > min(
                best[0] - min_gain_margin_db, best[1] - min_phase_margin_deg):
            best = (gm, pm, float(ratio))
    if not math.isfinite(best[0]) and first_error is not None:
        raise first_error
    found = ("the best, at %.2f f_1, keeps %.1f dB and %.1f deg" % (best[2], best[0], best[1])
             if math.isfinite(best[0]) else "none is stable")
    raise SynthesisError("no PI + double-lead crossover from %.2f down to %.2f x f_1 = %.4g Hz keeps %g dB and "
                         "%g deg on the design model with %d sample(s) of computation delay (%s): lower "
                         "phase_margin_deg, the delay budgeted, or design another controller"
                         % (crossover_per_first_mode, D.PIDL_MIN_CROSSOVER_PER_FIRST_MODE, f1, min_gain_margin_db,
                            min_phase_margin_deg, delay_samples, found), key="crossover_per_first_mode")
