"""The results documents validate against their JSON Schemas, name SI units in their keys,
and an older version upgrades to the present one without changing a page or a printout."""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from experiments import (
    action_span,
    comparison_report,
    gain_sweep,
    learning_curves,
    model_error,
    paced_timing,
    paper,
)
from experiments.paper_runs import AblationRow
from experiments.results_schema import (
    ACTION_SPAN,
    CURRENT,
    GAIN_SWEEP,
    LEARNING_CURVES,
    MODEL_ERROR,
    OLDER,
    PACED_TIMING,
    PAPER_LAB,
    ROBUSTNESS,
    UNVERSIONED,
    SchemaError,
    form_of,
    load_schema,
    require,
    validate,
)
from experiments.results_schema import main as validate_main
from experiments.upgrade_results import main as upgrade_main
from experiments.upgrade_results import upgrade

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
PROTOCOLS = [RESULTS / "robustness.json", RESULTS / "agent_sweep" / "robustness.json"]
#: Every committed results document: a new one without a schema fails the test below.
COMMITTED = sorted(RESULTS.glob("**/*.json"))
#: Key endings that name a unit other than SI's (a millimetre, a degree, a millisecond...).
NON_SI = re.compile(r"_(mm|cm|km|deg|degrees|ms|us|ns|min|h|percent|pct|mg|kv|mv|ma|rpm)$")


def _keys(value, path=""):
    """Every key of a JSON value with its path."""
    if isinstance(value, dict):
        for key, inner in value.items():
            yield f"{path}.{key}", key
            yield from _keys(inner, f"{path}.{key}")
    elif isinstance(value, list):
        for i, inner in enumerate(value[:20]):
            yield from _keys(inner, f"{path}[{i}]")


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(p.relative_to(RESULTS)))
def test_committed_results_validate_and_name_si_units(path):
    doc = _load(path)
    assert validate(doc) in CURRENT
    bad = [where for where, key in _keys(doc) if NON_SI.search(key)]
    assert not bad, f"keys naming a non-SI unit: {bad[:5]}"


def test_the_schemas_declare_si_keys_and_forbid_unknown_ones():
    for name in CURRENT:
        schema = load_schema(name)
        assert schema["properties"]["schema"] == {"const": name}
        assert schema["additionalProperties"] is False
        bad = [where for where, key in _keys(schema) if NON_SI.search(key)]
        assert not bad, f"{name}: {bad}"


def _as_version_2(doc: dict) -> dict:
    """A robustness document as version 2 stored it: heave in mm, tilt in degrees, the
    computation delay in ms (what the committed pages were made from until version 3)."""
    old = copy.deepcopy(doc)
    old["schema"] = "prs3-robustness/2"
    for e in old["episodes"]:
        h, t = e.pop("heave_rms_m"), e.pop("tilt_rms_rad")
        e["heave_mm"] = h if h == "inf" else 1e3 * h
        e["tilt_deg"] = t if t == "inf" else math.degrees(t)
    for c in old["conditions"]:
        c["compute_delay_ms"] = 1e3 * c.pop("compute_delay_s")
    return old


@pytest.mark.slow
def test_an_older_robustness_document_upgrades_to_the_same_page():
    doc = _load(PROTOCOLS[0])
    old = _as_version_2(doc)
    with pytest.raises(SchemaError, match="an older version, upgrade the file with python -m "
                       "experiments.upgrade_results"):
        validate(old)
    with pytest.raises(SchemaError, match="python -m experiments.upgrade_results FILE"):
        comparison_report.page(old)
    new = upgrade(old)
    assert validate(new) == ROBUSTNESS
    for a, b in zip(new["episodes"], doc["episodes"], strict=True):
        for key in ("heave_rms_m", "tilt_rms_rad"):
            assert a[key] == b[key] or a[key] == pytest.approx(b[key], rel=1e-14)
    assert new["conditions"][0]["compute_delay_s"] == pytest.approx(
        doc["conditions"][0]["compute_delay_s"], rel=1e-14)
    # the summaries are computed again from the converted episodes: the page is the same
    assert comparison_report.page(new) == comparison_report.page(doc)
    assert upgrade(doc) is doc


@pytest.mark.slow
def test_a_gain_sweep_of_version_1_upgrades():
    doc = _load(RESULTS / "gain_sweep" / "gain_sweep.json")
    old = copy.deepcopy(doc)
    old["schema"] = "prs3-gain-sweep/1"
    for c in old["conditions"]:
        c["compute_delay_ms"] = 1e3 * c.pop("compute_delay_s")
    new = upgrade(old)
    assert validate(new) == GAIN_SWEEP
    assert gain_sweep.page(new) == gain_sweep.page(doc)


def test_an_invalid_document_names_the_field():
    doc = _load(PROTOCOLS[0])
    doc["episodes"][3]["heave_rms_m"] = -0.001
    with pytest.raises(SchemaError, match=r"\['episodes'\]\[3\]\['heave_rms_m'\]"):
        validate(doc)
    doc = _load(PROTOCOLS[0])
    doc["episodes"][0]["heave_mm"] = 1.0  # a key of the old version in a new document
    with pytest.raises(SchemaError, match=r"\['episodes'\]\[0\].*heave_mm"):
        validate(doc)
    with pytest.raises(SchemaError, match="no \"schema\" field"):
        validate([])
    with pytest.raises(SchemaError, match="unknown results schema 'prs3-other/1'"):
        validate({"schema": "prs3-other/1"})


@pytest.mark.slow
def test_the_command_validates_and_upgrades_files(tmp_path, capsys):
    path = tmp_path / "robustness.json"
    path.write_text(json.dumps(_as_version_2(_load(PROTOCOLS[0]))))
    assert _load(path)["schema"] in OLDER
    assert validate_main([str(path)]) == 2
    assert "older version" in capsys.readouterr().err
    assert upgrade_main([str(path)]) == 0
    assert f"{path}: {ROBUSTNESS}, valid" in capsys.readouterr().out
    assert validate_main([str(path)]) == 0 and validate(_load(path)) == ROBUSTNESS


# --- the documents written before they named a schema (version 0, told by their shape) -----

def _assert_upgrades_from(old, current: dict, name: str) -> dict:
    """``old`` (an unversioned form) is refused by validate and by readers, with how to
    upgrade it; upgraded, it validates as ``name`` and equals ``current``."""
    assert form_of(old) in UNVERSIONED and form_of(old) in OLDER
    with pytest.raises(SchemaError, match=r"no \"schema\" field \(the unversioned "
                       r".*: an older version, upgrade the file with python -m "
                       r"experiments.upgrade_results FILE"):
        validate(old)
    with pytest.raises(SchemaError, match=f"expected a '{name}' document, got no .*"
                       "upgrade_results FILE"):
        require(old, name)
    new = upgrade(old)
    assert validate(new) == name
    assert new == current
    assert upgrade(current) is current
    return new


def test_learning_curves_of_format_2_upgrade_to_the_same_page_and_merge():
    doc = _load(RESULTS / "learning_curves.json")
    old = {"format": 2, **{k: v for k, v in doc.items() if k != "schema"}}
    new = _assert_upgrades_from(old, doc, LEARNING_CURVES)
    assert list(new)[0] == "schema"
    assert learning_curves.markdown(new) == (RESULTS / "learning_curves.md").read_text()
    with pytest.raises(SchemaError, match="upgrade_results"):
        learning_curves.merge([old])
    assert learning_curves.merge([new])["summary"] == doc["summary"]


def _labelled_errors() -> dict:
    """Force errors of the two models (keyed by their labels, as measure gives them) on a
    made-up run: what the document and the page are computed from."""
    from prs3_env.identification.truth import ForceError, TrueMotion

    rng = np.random.default_rng(0)
    truth = TrueMotion(*(rng.normal(size=(40, 3)) for _ in range(6)))
    return {label: ForceError(truth, truth.force, np.array([2.9, 2.3, 5.9]) * (1 + i),
                              0.102 + i, 0.0137 * (1 + i), 46.9 - i)
            for i, label in enumerate(model_error.MODELS.values())}


def test_a_model_error_keyed_by_labels_upgrades_to_the_same_table():
    doc = _load(RESULTS / "model_error.json")
    old = {m["label"]: {k: v for k, v in m.items() if k != "label"}
           for m in doc["models"].values()}
    new = _assert_upgrades_from(old, doc, MODEL_ERROR)
    assert list(new["models"]) == ["bundled_identified", "drawing"]
    # the page's rows are the document's: the committed page has the upgraded one's
    page = (RESULTS / "model_error.md").read_text()
    assert [row for row in model_error.table_rows(new) if row in page] == \
        model_error.table_rows(new)
    # what the writer writes is what the upgrade makes of the earlier writer's document
    errors = _labelled_errors()
    written = model_error.document(errors)
    assert validate(written) == MODEL_ERROR
    assert upgrade({label: e.summary() for label, e in errors.items()}) == written
    assert model_error.report(errors).endswith("\n".join(model_error.table_rows(written)) + "\n")
    with pytest.raises(SchemaError, match="model error: models \\['a third model'\\] have "
                       "no identifier in MODELS"):
        upgrade({**old, "a third model": old["the drawing's model (robot file)"]})


#: What python -m experiments.paced_timing printed for the committed run under no load with
#: the safety rules (before its JSON held seconds).
PACED_NONE_WITH_STOPS = (
    "none  load avg 9.3-10.1: 9600 cycles; wake-up median 0.000 p99 0.01 p99.9 1.4 worst 8 ms; "
    "DAC write median 5.35 p99 8.08 p99.9 10.2 worst 17 ms; missed 8252 (85.96 %); the "
    "supervisor took over: no heartbeat for 0.050 s: the loop hangs or stalls\n"
    "      start-up check (300 periods): missed 0 (0.00 %), sample-to-write median 2.620 p99 "
    "3.73 worst 4.0 ms\n"
    "      emulated cards: counter read median 1.11 p99 5.57 ms, DAC write median 0.50 p99 "
    "6.21 ms")


def test_a_paced_timing_list_in_milliseconds_upgrades_to_seconds_and_the_same_printout():
    doc = _load(RESULTS / "paced_timing.json")
    old = []
    for run in doc["runs"]:
        run = {("wake_ms" if k == "wake_s" else "write_ms" if k == "write_s" else k):
               ({q: 1e3 * x for q, x in v.items()} if k in ("wake_s", "write_s") else v)
               for k, v in run.items()}
        old.append(run)
    new = upgrade(old)
    assert validate(new) == PACED_TIMING and form_of(old) == "prs3-paced-timing/0"
    for a, b in zip(new["runs"], doc["runs"], strict=True):
        assert list(a) == list(b)
        for key in ("wake_s", "write_s"):
            assert a[key] == pytest.approx(b[key], rel=1e-14)
    printed = paced_timing.format_document(new)
    assert printed == paced_timing.format_document(doc)
    assert PACED_NONE_WITH_STOPS in printed
    # the runs made before the script timed the cards print without their line
    assert printed.count("\n      emulated cards: ") == sum("cards" in r for r in doc["runs"]) == 3
    with pytest.raises(SchemaError, match="upgrade_results FILE"):
        paced_timing.format_document(old)


def test_the_paced_timing_writer_stores_seconds(tmp_path):
    log = tmp_path / "run.csv"
    log.write_text("lateness_s,write_late_s\n0.0001,0.004\n0.0002,0.006\n0.0003,0.0061\n")
    figures = paced_timing.read_log(log, period=0.01)
    assert figures["write_s"]["worst"] == pytest.approx(0.0061)
    assert figures["missed"] == 2 and figures["missed_share"] == pytest.approx(2 / 3)
    run = {"load": "none", "duration_s": 1.0, "with_stops": False, "loadavg": [0.5, 0.6],
           "exit_code": 0, "ended": "completed", **figures,
           "check": _load(RESULTS / "paced_timing.json")["runs"][0]["check"], "not_granted": []}
    assert validate(paced_timing.document([run])) == PACED_TIMING
    assert "DAC write median 6.00 p99 6.10 p99.9 6.1 worst 6 ms; missed 2 (66.67 %)" in \
        paced_timing.format_result(run)


def test_an_action_span_of_version_0_upgrades_to_the_same_printout():
    doc = _load(RESULTS / "action_span.json")
    d = doc["deviation"]
    old = {"command": doc["command"],
           "deviation_v": {**{k: v for k, v in d.items() if k != "percentiles_v"},
                           **d["percentiles_v"]},
           "span_v": doc["span_v"],
           "random_survival_steps": {f"{r['span_v']:g}": {"median": r["median_steps"],
                                                          "episodes": r["episode_steps"]}
                                     for r in doc["random_survival"]},
           "spread": doc["spread"]}
    new = _assert_upgrades_from(old, doc, ACTION_SPAN)
    printed = action_span.printout(new).splitlines()
    # as python -m experiments.action_span printed it before its document had a schema
    assert printed[:4] == [
        "baselines' |volts - hold| over 226800 samples: p50 0.042 V, p90 0.124 V, p99 0.237 V, "
        "p99.9 0.367 V, p100 0.562 V", "span: 0.4 V",
        "random actions at 0.4 V: median survival 525.5 steps",
        "random actions at 1.5 V: median survival 123 steps"]
    assert printed[6] == "| `q` | 0.158 | 0.388 |"
    assert len(printed) == 6 + len(doc["spread"]["paden_panja"])


def test_a_paper_lab_list_upgrades_and_the_writer_writes_the_same():
    doc = _load(RESULTS / "paper_lab.json")
    _assert_upgrades_from(copy.deepcopy(doc["conditions"]), doc, PAPER_LAB)
    table = {"pd_g": {"mean_m": [-7e-4, 3e-5, 1e-3], "rms_m": [5.7e-3, 4.0e-3, 3.9e-3]}}
    rows = [AblationRow("none", "the kit's standard condition", table, table,
                        {"feasible_slope_ratio": 2.0, "slope_ratio": 2.5}, [])]
    written = paper._ablation_json(rows)
    assert validate(written) == PAPER_LAB
    assert upgrade(written["conditions"]) == written
