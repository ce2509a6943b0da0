"""The committed comparison pages mean what they say: every summary in the results' JSON is
numpy's median of the episodes it names (failures infinite), no summary pools references, and
every table and "What it shows" sentence on the pages is recomputed from the stored episodes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from experiments import agent_comparison, comparison_report, gain_sweep
from experiments.statistics import from_json

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
#: The protocol comparisons committed under docs/results (their commands: docs/controllers.md,
#: docs/agents.md).
PROTOCOL_RUNS = [RESULTS / "robustness.json", RESULTS / "agent_sweep" / "robustness.json"]


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def check_protocol_document(doc: dict) -> int:
    """Every summary's median is numpy's of its episodes and covers one reference, one policy
    and one gain set; every normalised summary is numpy's median of its per-episode ratios;
    returns how many summaries were checked."""
    eps = doc["episodes"]
    checked = 0
    for s in doc["summaries"]:
        rows = [eps[k] for k in s["episodes"]]
        assert {(e["policy"], e["gains"], e["reference"]) for e in rows} == \
            {(s["policy"], s["gains"], s["reference"])}, s["policy"]
        # one episode per condition: nothing pooled, nothing repeated
        assert len({e["condition"] for e in rows}) == len(rows) == s["rms_joint_m"]["n"]
        for metric in ("rms_joint_m", "heave_rms_m", "tilt_rms_rad"):
            x = np.array([from_json(e[metric]) for e in rows])
            assert from_json(s[metric]["median"]) == pytest.approx(np.median(x), rel=1e-12)
            assert s[metric]["failures"] == int(np.sum(~np.isfinite(x)))
        checked += 1
    for s in doc["normalised"]:
        a = [eps[i] for i, _ in s["episode_pairs"]]
        b = [eps[j] for _, j in s["episode_pairs"]]
        assert all((x["condition"], x["reference"]) == (y["condition"], y["reference"])
                   for x, y in zip(a, b, strict=True))
        assert {(y["policy"], y["gains"]) for y in b} == {(comparison_report.REFERENCE_LAW,
                                                          comparison_report.TUNED)}
        assert {x["family"] for x in a} == {s["family"]}
        ratio = [math.inf if not math.isfinite(from_json(x["rms_joint_m"])) else
                 from_json(x["rms_joint_m"]) / from_json(y["rms_joint_m"])
                 for x, y in zip(a, b, strict=True)]
        assert from_json(s["ratio"]["median"]) == pytest.approx(np.median(ratio), rel=1e-12)
        assert "ratio" in s["statistic"] and comparison_report.REFERENCE_LAW in s["statistic"]
        checked += 1
    return checked


@pytest.mark.parametrize("path", PROTOCOL_RUNS, ids=lambda p: p.parent.name)
def test_committed_protocol_summaries_are_numpys_medians_per_reference(path):
    doc = _load(path)
    assert check_protocol_document(doc) >= len(doc["references"]) * 2
    # what the JSON stores is what the page computes from its episodes
    assert comparison_report.document_summaries(doc) == {
        "summaries": doc["summaries"], "normalised": doc["normalised"]}


@pytest.mark.slow
@pytest.mark.parametrize("path", PROTOCOL_RUNS, ids=lambda p: p.parent.name)
def test_committed_protocol_pages_are_computed_from_their_episodes(path):
    """The page, its tables and every "What it shows" sentence, recomputed from the JSON."""
    doc = _load(path)
    assert comparison_report.page(doc) == path.with_suffix(".md").read_text()


def test_common_gains_are_paden_panjas_and_map_onto_it_exactly():
    """The common pair is Paden-Panja's tuned one, so Paden-Panja at the common gains is the
    same loop as at its tuned gains: its stored episodes agree to the last digit, a check of
    the (w, zeta) mapping of baselines.gains on the robot."""
    doc = _load(PROTOCOL_RUNS[0])
    tuned = doc["tuned_gains"][comparison_report.REFERENCE_LAW]
    assert (doc["common_gains"]["omega"], doc["common_gains"]["zeta"]) == \
        (tuned["omega"], tuned["zeta"])
    key = {(e["policy"], e["gains"], e["condition"], e["reference"]): e["rms_joint_m"]
           for e in doc["episodes"]}
    pp = [k for k in key if k[0] == comparison_report.REFERENCE_LAW and k[1] == "tuned"]
    assert pp and all(key[k] == key[(k[0], "common", k[2], k[3])] for k in pp)


@pytest.mark.slow
def test_committed_gain_sweep_is_computed_from_its_episodes():
    path = RESULTS / "gain_sweep" / "gain_sweep.json"
    doc = _load(path)
    assert gain_sweep.page(doc) == path.with_suffix(".md").read_text()
    for law in doc["laws"]:
        for w in doc["omegas"]:
            for ref in doc["references"]:
                rows = [e for e in doc["episodes"] if e["law"] == law and e["omega"] == w
                        and e["reference"] == ref]
                assert len(rows) == len(doc["conditions"])
                x = np.array([from_json(e["rms_joint_m"]) for e in rows])
                got = gain_sweep.point(doc, law, w, ref)["spread"].median
                assert got == pytest.approx(np.median(x), rel=1e-12)


def test_committed_agent_page_is_computed_from_its_episodes():
    doc = _load(RESULTS / "agents.json")
    assert agent_comparison.page(doc, doc["agent"]) == (RESULTS / "agents.md").read_text()
    # one episode per (policy, gains, reference): nothing on the page pools references
    keys = [(e["policy"], e["gains"], e["reference"]) for e in doc["episodes"]]
    assert len(keys) == len(set(keys))
    r = agent_comparison.ratio_to_reference_law(doc, "rl_agent", "agent")
    refs = doc["references"]
    err = {(e["policy"], e["gains"], e["reference"]): from_json(e["rms_joint_m"])
           for e in doc["episodes"]}
    assert r.median == pytest.approx(np.median(
        [err[("rl_agent", "agent", x)] / err[("paden_panja", "tuned", x)] for x in refs]))


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n#", start + len(heading))
    return text[start:] if end < 0 else text[start:end]


def test_the_conclusions_in_the_docs_quote_the_computed_pages():
    """Every figure the comparison's conclusions quote (docs/controllers.md's "What it shows",
    docs/agents.md's comparison of the shipped agent) is printed by a page computed from the
    stored episodes, so that no conclusion rests on a number typed by hand."""
    import re

    pages = "\n".join((RESULTS / p).read_text() for p in (
        "robustness.md", "agent_sweep/robustness.md", "gain_sweep/gain_sweep.md", "agents.md"))
    docs = ROOT / "docs"
    sections = [_section((docs / "controllers.md").read_text(), "### What it shows"),
                _section((docs / "agents.md").read_text(), "## The shipped agent")]
    quoted = [m for s in sections for m in re.findall(r"\d+\.\d+ \[\d+\.\d+, \d+\.\d+\]", s)]
    assert len(quoted) >= 6
    missing = [q for q in quoted if q not in pages]
    assert not missing, f"figures quoted in the docs that no computed page prints: {missing}"
