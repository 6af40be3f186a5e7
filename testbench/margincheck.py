"""The minimum margins every designed controller keeps on the truth, checked before any loop runs.

A registered kind's design (not a scenario's own ``[[controller]]``: that one runs and the summary gives its
verdict) must keep ``[loop] min_gain_margin_db`` and ``min_phase_margin_deg`` (``piezobench.defaults``: 6 dB,
15 deg) on the truth with the scenario's computation delay (:func:`~.truth.margins_on_truth`), or its run is
refused (docs/design_notes.md, "PI + double-lead on any beam, and the minimum margins"). ``piezobench design``
shows the same verdict (:func:`minimum_margins`).
"""

from __future__ import annotations

from piezobench.errors import ScenarioError
from piezobench.testbench import kinds
from piezobench.testbench.criteria import pole_text
from piezobench.testbench.truth import margins_on_truth

__all__ = ["margin_shortfall", "minimum_margins", "require_margins", "shortfall_of"]


def margin_shortfall(margins: dict, min_gain_margin_db: float, min_phase_margin_deg: float) -> str | None:
    """What a loop's margins (:func:`~.loopanalysis.loop_margins`) lack of the minimum, in words; None if
    nothing. A loop measured on a user FMU's response has no stability verdict (``closed_loop_stable`` None):
    its margins are judged."""
    if margins["closed_loop_stable"] is False:
        return f"is unstable (max |pole| = {pole_text(margins['max_pole_magnitude'])})"
    short = [f"keeps {margins[key]:.3g} {unit} {what} margin (at {margins[at]:.4g} Hz), below {low:g} {unit}"
             for key, at, what, unit, low in (
                 ("gain_margin_db", "phase_crossover_hz", "gain", "dB", min_gain_margin_db),
                 ("phase_margin_deg", "phase_margin_min_at_hz", "phase", "deg", min_phase_margin_deg))
             if margins[key] < low]
    return " and ".join(short) or None


def shortfall_of(name: str, loop, design, truth) -> str | None:
    """:func:`margin_shortfall` of designed kind ``name``'s loop on the truth with ``loop``'s computation delay
    against ``loop``'s minimum (``[loop]``, :class:`~piezobench.testbench.config.LoopConfig`); None if it keeps
    them, or if ``name`` has no design report (a feed-forward kind)."""
    kind = kinds.get(name)
    if kind is None or kind.report_name is None:
        return None
    margins = margins_on_truth(truth, design, name, loop.computation_delay_samples)
    return margin_shortfall(margins, loop.min_gain_margin_db, loop.min_phase_margin_deg)


def require_margins(runs: list) -> None:
    """Stage 4b of the runner (:mod:`~.runner`): refuse a run whose designed controller (a registered kind's
    design, not a scenario's own controller: that one runs and its verdict is shown) keeps less than
    ``[loop] min_gain_margin_db`` / ``min_phase_margin_deg`` on the truth with the scenario's computation delay
    (:func:`shortfall_of`): a :class:`~piezobench.errors.ScenarioError` naming the margin, the kind's options
    to change and the minimum's key."""
    checked = set()
    for run in runs:
        sc, name, loop = run.scenario, run.controller, run.scenario.loop
        key = (run.design.key, run.truth.key, name, loop)
        if sc.controller_spec(name) is not None or key in checked:
            continue
        checked.add(key)
        short = shortfall_of(name, loop, run.design, run.truth)
        if short is None:
            continue
        kind, d = kinds.get(name), loop.computation_delay_samples
        hint = (kind.margin_hint(sc.options(name), d) if kind.margin_hint is not None
                else f"a slower design (controller_options.{name}) or more plant.design.modes")
        raise ScenarioError(str(sc.source or sc.name), "controllers",
                            f"{name}, whose loop on the {run.truth.report['truth_model']} with {d} sample(s) "
                            f"of computation delay {short}",
                            f"{hint}; or accept less with loop.min_gain_margin_db / loop.min_phase_margin_deg")


def minimum_margins(scenario, compiled, truth) -> dict:
    """Per designed kind with a design report: whether its loop on the truth, with the scenario's computation
    delay, keeps ``[loop] min_gain_margin_db`` / ``min_phase_margin_deg`` (a run of it is refused if not)."""
    loop = scenario.loop
    out = {}
    for name in compiled.feedback:
        if kinds.get(name) is None or kinds.get(name).report_name is None:
            continue
        short = shortfall_of(name, loop, compiled, truth)
        out[name] = {"delay_samples": loop.computation_delay_samples, "min_gain_margin_db": loop.min_gain_margin_db,
                     "min_phase_margin_deg": loop.min_phase_margin_deg, "meets": short is None,
                     "shortfall": short or ""}
    return out
