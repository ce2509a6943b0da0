"""The robustness comparison: its margins measure what control theory says, and `prs3 compare`
writes its tables."""

from __future__ import annotations

import json

import pytest

from experiments.results_schema import ROBUSTNESS, validate
from experiments.robustness import delay_margin, stable
from experiments.tuning import GainCandidate
from prs3_cli.main import main


@pytest.mark.slow
def test_a_stiffer_loop_stands_less_delay():
    """Paden-Panja at 15 rad/s and at 45 rad/s: the phase the loop's delay takes at the
    crossover grows with the bandwidth, so the stiffer loop's delay margin is smaller."""
    soft, stiff = GainCandidate("paden_panja", 15.0, 1.0), GainCandidate("paden_panja", 45.0, 1.0)
    margins = delay_margin([soft, stiff], workers=2)
    assert margins[soft.__name__] > margins[stiff.__name__] >= 0.0, margins
    # at 45 rad/s, w x margin stays below the ~1 rad a critically damped loop can spare
    assert 45.0 * margins[stiff.__name__] < 1.0


@pytest.mark.slow
def test_compare_writes_the_protocol_tables(tmp_path):
    """``prs3 compare`` (``make run``) at its smallest: per-reference tables whose medians are
    numpy's of the stored episodes, every law also at the common gains."""
    from test_comparison_report import check_protocol_document

    out = tmp_path / "cmp"
    assert main(["compare", "--controllers", "pd_g", "paden_panja", "--agent", "none",
                 "--conditions", "2", "--references", "0", "--no-margins",
                 "--out", str(out), "--workers", "1"]) == 0
    text = (out / "robustness.md").read_text()
    assert "### tracking: reference `fig7_like` (n = 2 episodes per row" in text
    assert "| paden_panja |" in text and "eval_1" in text
    assert "at common gains (w = 24.49 rad/s, zeta = 1.4)" in text
    doc = json.loads((out / "robustness.json").read_text())
    assert validate(doc) == ROBUSTNESS                              # its JSON Schema
    assert check_protocol_document(doc) == 2 * 2 * 2 + 2 * 2 * 2   # summaries + ratios
    by = {(s["policy"], s["gains"], s["reference"]): s for s in doc["summaries"]}
    # on the Fig. 7-like motion a tracking law beats a point-to-point one by far
    assert by[("paden_panja", "tuned", "fig7_like")]["rms_joint_m"]["median"] < \
        0.3 * by[("pd_g", "tuned", "fig7_like")]["rms_joint_m"]["median"]
    # on set points (no reference velocity) Paden-Panja is PD+G: at equal gains the same loop
    pp = by[("paden_panja", "tuned", "table5_like")]["rms_joint_m"]["median"]
    assert by[("pd_g", "common", "table5_like")]["rms_joint_m"]["median"] == \
        pytest.approx(pp, rel=0.02)
    assert (out / "robustness.png").stat().st_size > 5_000
    assert main(["compare", "--controllers", "nope"]) == 2
    assert callable(stable)


def test_agents_are_named_in_the_tables_as_the_command_line_says():
    from prs3_cli.compare import agent_specs

    assert [(a.path, a.name) for a in agent_specs(None, ["pd_g"])] == [(None, "rl_agent")]
    assert agent_specs(["none"], ["pd_g"]) == []
    specs = agent_specs(["protocol=a.zip", "b.zip"], ["pd_g"])
    assert [(a.path, a.name) for a in specs] == [("a.zip", "protocol"), ("b.zip", "agent_1")]
    with pytest.raises(ValueError, match="'pd_g' is taken"):
        agent_specs(["pd_g=a.zip"], ["pd_g"])
    with pytest.raises(ValueError, match="NAME must be an identifier"):
        agent_specs(["my agent=a.zip"], ["pd_g"])
