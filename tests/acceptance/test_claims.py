"""Acceptance tests: the paper's claims (Chao et al. 2011, section 7), on two truths.

Each claim runs on the paper's suite (scenarios/paper/: the plant of the paper, Eqs 8-9 on Table 2, rate
independent) and on the realistic one (scenarios/realistic/: creep 1.5 %/decade, the smooth Preisach density,
one sample of computation delay, the paper's 0.1 um sensor), through the whole chain: plant FMU loaded with
fmpy, Python blocks at 20 kHz, scoring, result files. The controllers see only the design model (2 modes,
Everett table from the 20 V sub-grid of Table 2) on both. The claims are defined once, in
piezobench.testbench.claims (report.md judges them the same way); where a claim does not hold the test says
so (a strict xfail) with the reason found there; nothing is tuned to make a claim hold.
"""

import pytest

from piezobench.testbench.claims import CLAIMS, TRUTHS, judge

pytestmark = pytest.mark.slow


def _cases():
    """(claim, truth) pairs, each a strict xfail with the claim's reason where it does not hold there."""
    return [pytest.param(claim, truth, id=f"{claim.name}-{truth}",
                         marks=[pytest.mark.xfail(strict=True, reason=claim.fails[truth])] if truth in claim.fails
                         else [])
            for claim in CLAIMS for truth in TRUTHS]


@pytest.fixture
def score(paper_suite, realistic_suite):
    def of(truth):
        summary = (paper_suite if truth == "paper" else realistic_suite)[0]

        def value(scenario, controller, key):
            return float(summary.loc[(TRUTHS[truth] + scenario, controller), key])
        return value
    return of


@pytest.mark.parametrize("claim, truth", _cases())
def test_claim(claim, truth, score):
    holds, numbers = claim.check(score(truth))
    assert holds, f"{claim.text}: {numbers}"


def test_report_judges_the_claims_as_the_tests_do(paper_suite, realistic_suite):
    # report.md's claims section reads the same definitions: on each suite's own summary it judges every claim,
    # and a claim fails there exactly where the tests above expect it to (a strict xfail)
    for truth, (summary, out) in (("paper", paper_suite), ("realistic", realistic_suite)):
        verdicts = judge(summary.reset_index())
        assert [(v["claim"].name, v["truth"]) for v in verdicts] == [(c.name, truth) for c in CLAIMS]
        assert {v["claim"].name for v in verdicts if not v["holds"]} == {c.name for c in CLAIMS if truth in c.fails}
        report = (out / "report.md").read_text()
        assert "## The paper's claims" in report
        assert report.count("| fails in simulation |") == sum(truth in c.fails for c in CLAIMS)
