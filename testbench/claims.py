"""The paper's claims (Chao et al. 2011, section 7), judged on a summary: one definition for the report and
the acceptance tests (``tests/acceptance/test_claims.py``).

Each :class:`Claim` reads scores of the paper's scenarios (``step_100um``, ``sine_1hz``, ``sine_10hz``) on a
truth: the paper's suite (``scenarios/paper/``, scenario names as they are) or the realistic one
(``scenarios/realistic/``, names prefixed ``realistic_``). A claim that does not hold in simulation says
why (:attr:`Claim.fails`, per truth): the acceptance tests mark it a strict xfail with that reason, the
report says "fails in simulation" with the numbers and the reason. Nothing is tuned to make a claim hold.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import pandas as pd

__all__ = ["CLAIMS", "TRUTHS", "Claim", "claims_section", "judge", "shipped_files"]

#: Scenario-name prefix of each truth's suite.
TRUTHS = {"paper": "", "realistic": "realistic_"}

#: A score of the truth's suite: ``score(scenario, controller, key)`` (scenario without the prefix).
Score = Callable[[str, str, str], float]

SATURATES = ("after the first rise the loop asks for less effective voltage than the canceller's model can "
             "give once the beam has risen (its remanence), while the H-infinity controller's notches ring; the "
             "command dips below 0 V for a few samples and the 0-60 V amplifier clips it. The step still settles. "
             "A bipolar amplifier would not help: the Preisach model is identified on 0-60 V only.")
PI_KICK = ("the PI + double-lead that stays stable with one sample of computation delay on the truth needs its "
           "crossover at 1.1 f1 with 30 deg budgeted for the delay (at 1.2 f1 and above every tuning is unstable "
           "or keeps < 1.5 dB; docs/design_notes.md), and so tuned it kicks to about the final voltage (9.5-9.9 V, "
           "the same as H-infinity). The earlier 1.3 f1 tuning kicked to 19 V but went unstable with one sample "
           "of delay (max |z| 1.0087).")
OPEN_LOOP_IN_FIRST_CELL = (
    "The open loop divides the command by the secant gain (14.26 um/V) and so stays below 7.7 V, inside the "
    "first 10 V cell of Table 2's grid, where the Everett function is a plane (Eq 9) and the plant has no "
    "hysteresis: its loops are the beam's phase lag (and, in the first periods, mode 1 still ringing).")
FEEDBACK_PAST_THE_GRID_LINE = (
    "The feedback loops that track the full 100 um drive the beam up to 10.2-10.8 V and over larger voltage "
    "and displacement swings (on the paper plant past the 10 V grid line, where the interpolated Everett "
    "function has hysteresis); a loop that tracks less (PI + double-lead at 10 Hz, peak 7.7-8 V) has a small "
    "voltage loop.")
REALISTIC_OPEN_LOOP = ("On the realistic truth the open loop's loops do show hysteresis and creep lag (smooth "
                       "density): ")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, as a check on the scores of a truth's suite.

    Attributes
    ----------
    name : str
        Identifier (the acceptance test's id).
    text : str
        What the paper claims, and where.
    check : callable
        ``check(score) -> (holds, numbers)``: whether it holds, and the numbers compared, as text.
    needs : tuple of (str, str)
        The (scenario, controller) runs it reads (scenario names without the truth's prefix).
    fails : mapping of str to str
        Truth -> why the claim does not hold in simulation there (a strict xfail); absent: it holds.
    """

    name: str
    text: str
    check: Callable[[Score], tuple[bool, str]] = field(repr=False)
    needs: tuple[tuple[str, str], ...]
    fails: Mapping[str, str] = field(default_factory=dict)


def _less(a: float, b: float, what_a: str, what_b: str) -> tuple[bool, str]:
    return a < b, f"{what_a} {a:.4g} {'<' if a < b else '>='} {what_b} {b:.4g}"


def _settles(score: Score) -> tuple[bool, str]:
    t = score("step_100um", "hinf_cancel", "settling_time_s")
    v = score("step_100um", "hinf_cancel", "peak_voltage_V")
    return t < 0.05 and 0.0 < v < 0.5 * 60.0, f"settling_time_s {t:.4g} (< 0.05), peak_voltage_V {v:.4g} (< 30)"


def _never_saturates(score: Score) -> tuple[bool, str]:
    t = score("step_100um", "hinf_cancel", "saturation_time_s")
    return t == 0.0, f"saturation_time_s {t:.4g} (= 0)"


def _pi_kicks(score: Score) -> tuple[bool, str]:
    pi = score("step_100um", "pi_double_lead", "peak_voltage_V")
    hinf = score("step_100um", "hinf_cancel", "peak_voltage_V")
    return pi > 1.5 * hinf, f"peak_voltage_V {pi:.4g} (pi_double_lead) against 1.5 x {hinf:.4g} (hinf_cancel)"


def _pi_accurate(score: Score) -> tuple[bool, str]:
    t = score("step_100um", "pi_double_lead", "settling_time_s")
    e = score("step_100um", "pi_double_lead", "steady_state_error_um")
    return t < 0.5 and abs(e) < 1.0, f"settling_time_s {t:.4g} (< 0.5), |steady_state_error_um| {abs(e):.4g} (< 1)"


def _1hz_errors(score: Score) -> tuple[bool, str]:
    holds, text = True, []
    for key in ("rms_error_um", "max_error_um"):
        hinf, pi = score("sine_1hz", "hinf_cancel", key), score("sine_1hz", "pi_double_lead", key)
        holds &= hinf < 0.5 * pi
        text.append(f"{key} {hinf:.4g} (hinf_cancel) against 0.5 x {pi:.4g} (pi_double_lead)")
    return holds, "; ".join(text)


def _error_grows(score: Score) -> tuple[bool, str]:
    f10, f1 = score("sine_10hz", "hinf_cancel", "rms_error_um"), score("sine_1hz", "hinf_cancel", "rms_error_um")
    return f10 > 2 * f1, f"rms_error_um {f10:.4g} at 10 Hz against 2 x {f1:.4g} at 1 Hz"


def _loop_area(controller: str, other: str) -> Callable[[Score], tuple[bool, str]]:
    def check(score: Score) -> tuple[bool, str]:
        return _less(score("sine_10hz", controller, "loop_area_um2"), score("sine_10hz", other, "loop_area_um2"),
                     f"loop_area_um2 {controller}", other)
    return check


def _voltage_loops_10hz(score: Score) -> tuple[bool, str]:
    hinf = score("sine_10hz", "hinf_cancel", "voltage_loop_area_V_um")
    pi, open_loop = (score("sine_10hz", c, "voltage_loop_area_V_um") for c in ("pi_double_lead", "open_loop"))
    return hinf < pi and hinf < open_loop, (f"voltage_loop_area_V_um {hinf:.4g} (hinf_cancel) against {pi:.4g} "
                                            f"(pi_double_lead) and {open_loop:.4g} (open_loop)")


def _voltage_loops_1hz(score: Score) -> tuple[bool, str]:
    open_loop = score("sine_1hz", "open_loop", "voltage_loop_area_V_um")
    loops = {c: score("sine_1hz", c, "voltage_loop_area_V_um") for c in ("hinf_cancel", "pi_double_lead")}
    return all(v < open_loop for v in loops.values()), (
        "voltage_loop_area_V_um " + ", ".join(f"{v:.4g} ({c})" for c, v in loops.items())
        + f" against {open_loop:.4g} (open_loop)")


_STEP = (("step_100um", "hinf_cancel"),)
_STEP_BOTH = (("step_100um", "hinf_cancel"), ("step_100um", "pi_double_lead"))
_SINES = tuple((f"sine_{f}", c) for f in ("1hz", "10hz") for c in ("hinf_cancel", "pi_double_lead", "open_loop"))

#: The paper's claims, in the order of the paper's section 7.
CLAIMS = (
    Claim("step_100um_settles_within_50ms_far_from_the_60V_limit",
          "positions within 0.05 s for a long range of 100 um, the drive far below the 60 V limit (Fig 14, "
          "conclusion 2)", _settles, _STEP),
    Claim("step_100um_never_saturates", "the step's drive stays inside the amplifier's range (Fig 14)",
          _never_saturates, _STEP,
          {"paper": "Does not hold in simulation: " + SATURATES,
           "realistic": "Does not hold, as on the paper plant: " + SATURATES}),
    Claim("pi_double_lead_needs_the_larger_impulsive_effort_on_the_step",
          "the large impulsive control effort required by PI-double-lead (Fig 15)", _pi_kicks, _STEP_BOTH,
          {"paper": "Does not hold with a delay-robust baseline: " + PI_KICK,
           "realistic": "Does not hold, as on the paper plant: " + PI_KICK}),
    Claim("pi_double_lead_reaches_similar_accuracy_on_the_step",
          "similar accuracy: PI + double-lead settles with a steady-state error within 1 % of the step (Fig 15)",
          _pi_accurate, _STEP_BOTH),
    Claim("1hz_hinf_cancel_error_clearly_smaller_than_pi_double_lead",
          "much smaller errors for the 1 Hz sinusoidal command (Figs 16-17): at least a factor 2", _1hz_errors,
          _SINES[:3]),
    Claim("hinf_cancel_error_grows_with_frequency",
          "much smaller positioning errors for 1 Hz command than 10 Hz (conclusion 3)", _error_grows,
          (("sine_1hz", "hinf_cancel"), ("sine_10hz", "hinf_cancel"))),
    Claim("10hz_loop_area_hinf_cancel_smaller_than_pi_double_lead",
          "Fig 19, first half: a smaller command-displacement loop with cancellation + H-infinity than with "
          "PI + double-lead", _loop_area("hinf_cancel", "pi_double_lead"), _SINES[3:]),
    Claim("10hz_loop_area_pi_double_lead_smaller_than_open_loop",
          "Fig 19, second half: a smaller loop with PI + double-lead than open loop",
          _loop_area("pi_double_lead", "open_loop"), _SINES[3:],
          {"paper": "Does not hold in simulation (command-displacement loop). " + OPEN_LOOP_IN_FIRST_CELL
                    + " At 10 Hz that is 29 um^2, while a feedback loop adds its phase-lag ellipse pi a^2 |T| "
                    "sin(phi) (2,000-3,000 um^2). The paper's open-loop loops are experiments on a real, "
                    "rate-dependent beam. See test_paper_claims.py::test_loop_areas_are_explained_by_phase_lag.",
           "realistic": "Does not hold on the realistic truth either. " + REALISTIC_OPEN_LOOP + "its 10 Hz loop "
                        "grows from 29 um^2 on the paper plant to 105 um^2, but a feedback loop's phase-lag "
                        "ellipse is ~2,500 um^2. With 1.5 %/decade creep and Table 2's density the open-loop "
                        "loop of a 100 um command stays far below the paper's experimental one."}),
    Claim("10hz_voltage_loop_hinf_cancel_smallest",
          "Fig 19: the smallest voltage-displacement loop at 10 Hz with cancellation + H-infinity",
          _voltage_loops_10hz, _SINES[3:],
          {"paper": "Does not hold in simulation (voltage-displacement loop, Fig 19): cancellation + H-infinity "
                    "has the largest voltage loop at 10 Hz (3.4 V um against 1.2 for PI + double-lead and 2.1 for "
                    "the open loop). " + OPEN_LOOP_IN_FIRST_CELL + " " + FEEDBACK_PAST_THE_GRID_LINE,
           "realistic": "Does not hold on the realistic truth (Fig 19): 18 V um for cancellation + H-infinity "
                        "against 3.3 for PI + double-lead and 6.3 for the open loop. " + REALISTIC_OPEN_LOOP
                        + "but t" + FEEDBACK_PAST_THE_GRID_LINE[1:]}),
    Claim("1hz_voltage_loops_of_feedback_slightly_smaller_than_open_loop",
          "Fig 18: at 1 Hz the feedback loops' voltage loops slightly smaller than the open loop's",
          _voltage_loops_1hz, _SINES[:3],
          {"paper": "Does not hold in simulation (voltage-displacement loop, Fig 18): at 1 Hz the feedback "
                    "loops' voltage loops (2.0 and 1.6 V um) are 13-16 times the open loop's (0.13 V um). "
                    + OPEN_LOOP_IN_FIRST_CELL + " " + FEEDBACK_PAST_THE_GRID_LINE,
           "realistic": "Does not hold on the realistic truth (Fig 18): 16.5 and 15.9 V um for the feedback "
                        "loops against 5.2 V um for the open loop. " + REALISTIC_OPEN_LOOP + "but t"
                        + FEEDBACK_PAST_THE_GRID_LINE[1:]}),
)


def _scores(summary: pd.DataFrame, truth: str) -> Score | None:
    """The :data:`Score` of ``truth``'s suite in ``summary``, or None if a run any claim needs is missing."""
    prefix = TRUTHS[truth]
    table = {(row.scenario, row.controller): row for row in summary.itertuples(index=False)}
    if any((prefix + sc, c) not in table for claim in CLAIMS for sc, c in claim.needs):
        return None
    return lambda scenario, controller, key: float(getattr(table[(prefix + scenario, controller)], key))


def judge(summary: pd.DataFrame) -> list[dict]:
    """Every claim on every truth whose whole suite is in ``summary``: one dict per (claim, truth) with
    ``claim``, ``truth``, ``holds``, ``numbers`` and ``reason`` (why it fails in simulation, if known)."""
    out = []
    for truth in TRUTHS:
        score = _scores(summary, truth)
        if score is None:
            continue
        for claim in CLAIMS:
            holds, numbers = claim.check(score)
            out.append({"claim": claim, "truth": truth, "holds": bool(holds), "numbers": numbers,
                        "reason": claim.fails.get(truth, "")})
    return out


def shipped_files(scenario_sha256: Mapping[str, str]) -> list[str]:
    """The scenarios of ``scenario_sha256`` (name -> SHA-256 of the file run) that are the shipped paper or
    realistic file of that name, byte for byte: the only ones the paper's claims are about."""
    import hashlib

    from piezobench.testbench.catalog import shipped
    files = {e.name: e.path for e in shipped().scenarios() if e.suite in TRUTHS}
    return [name for name, digest in scenario_sha256.items()
            if name in files and hashlib.sha256(files[name].read_bytes()).hexdigest() == digest]


def claims_section(summary: pd.DataFrame, scenario_sha256: Mapping[str, str]) -> list[str]:
    """report.md's section on the paper's claims (markdown lines; none when no truth's suite is complete).

    Only the rows of the shipped scenario files count (:func:`shipped_files`): a user's own ``step_100um``
    (another plant, delay or criteria) is not the paper's experiment.
    """
    verdicts = judge(summary[summary["scenario"].isin(shipped_files(scenario_sha256))])
    if not verdicts:
        return []
    lines = ["## The paper's claims", "",
             "Each claim of Chao et al. (2011), section 7, on the suites this folder holds (paper: scenarios/paper/; "
             "realistic: scenarios/realistic/), with the numbers compared. Where a claim fails in simulation the "
             "reason found is given; nothing is tuned to make a claim hold.", "",
             "| claim | truth | verdict | numbers |", "| :--- | :--- | :--- | :--- |"]
    for v in verdicts:
        verdict = "holds" if v["holds"] else "fails in simulation"
        cells = (v["claim"].text, v["truth"], verdict, v["numbers"])
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    reasons = [v for v in verdicts if not v["holds"]]
    if reasons:
        lines += ["", "Why:", ""]
        lines += [f"- {v['claim'].name} ({v['truth']}): {v['reason'] or 'no known reason: a change of behaviour'}"
                  for v in reasons]
    lines.append("")
    return lines
