"""The results documents validate against their JSON Schemas, name SI units in their keys,
and an older version upgrades to the present one without changing a page."""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path

import pytest

from experiments import comparison_report, gain_sweep
from experiments.results_schema import (
    CURRENT,
    GAIN_SWEEP,
    OLDER,
    ROBUSTNESS,
    SchemaError,
    load_schema,
    validate,
)
from experiments.results_schema import main as validate_main
from experiments.upgrade_results import main as upgrade_main
from experiments.upgrade_results import upgrade

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
PROTOCOLS = [RESULTS / "robustness.json", RESULTS / "agent_sweep" / "robustness.json"]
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


@pytest.mark.parametrize("path", PROTOCOLS + [RESULTS / "gain_sweep" / "gain_sweep.json",
                                              RESULTS / "agents.json"],
                         ids=lambda p: p.parent.name + "/" + p.name)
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
