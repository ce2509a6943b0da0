"""Older results documents brought to the present version of their schema
(:mod:`experiments.results_schema`): the robustness protocol's version 2 and the gain sweep's
version 1 stored heave in millimetres, tilt in degrees and the computation delay in
milliseconds; the upgrade converts the stored episodes to SI and computes the summaries again
from them, as a run of this version would (the pages stay the same). The documents written
before they named a schema (:data:`~experiments.results_schema.UNVERSIONED`, recognised by
their shape) get their ``"schema"`` field and this version's layout: the learning curves lose
``"format": 2``, the model error is keyed by identifiers with the label a field, the paced
timing's milliseconds become seconds, the action span's figures are regrouped (the same
numbers), the paper lab's list of conditions is wrapped::

    python -m experiments.upgrade_results FILE...   # rewrites each file, then validates it
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from experiments.comparison_report import document_summaries
from experiments.model_error import summaries_document
from experiments.results_schema import (
    ACTION_SPAN,
    CURRENT,
    GAIN_SWEEP,
    LEARNING_CURVES,
    OLDER,
    PACED_TIMING,
    PAPER_LAB,
    ROBUSTNESS,
    SchemaError,
    files_command,
    form_of,
)


def _scaled(value: Any, factor: float) -> Any:
    """A stored figure times ``factor`` (``"inf"`` stays)."""
    return value if value == "inf" else float(value) * factor


def _conditions_in_seconds(conditions: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for c in conditions:
        c = dict(c)
        c["compute_delay_s"] = c.pop("compute_delay_ms") / 1e3
        out.append({k: c[k] for k in ("name", "seed", "payload_kg", "friction_scale",
                                      "gain_scale", "compute_delay_s", "sensor_noise_counts")})
    return out


def _robustness_2(doc: dict[str, Any]) -> dict[str, Any]:
    """prs3-robustness/2 -> /3: heave [mm] -> heave_rms_m [m], tilt [deg] -> tilt_rms_rad
    [rad], the computation delay [ms] -> [s]; the summaries computed again from the
    episodes (their medians and intervals are statistics of the converted values)."""
    episodes = []
    for e in doc["episodes"]:
        e = dict(e)
        e["heave_rms_m"] = _scaled(e.pop("heave_mm"), 1e-3)
        e["tilt_rms_rad"] = _scaled(e.pop("tilt_deg"), math.pi / 180.0)
        episodes.append(e)
    out = {key: value for key, value in doc.items() if key not in ("summaries", "normalised")}
    out.update(schema=ROBUSTNESS, conditions=_conditions_in_seconds(doc["conditions"]),
               episodes=[{k: e[k] for k in _EPISODE_KEYS} for e in episodes])
    out.update(document_summaries(out))
    return out


_EPISODE_KEYS = ("policy", "gains", "condition", "reference", "family", "failure",
                 "rms_joint_m", "heave_rms_m", "tilt_rms_rad", "effort_rms_v",
                 "effort_change_rms_v", "saturation_fraction")


def _gain_sweep_1(doc: dict[str, Any]) -> dict[str, Any]:
    """prs3-gain-sweep/1 -> /2: the computation delay [ms] -> [s]."""
    return {**doc, "schema": GAIN_SWEEP, "conditions": _conditions_in_seconds(doc["conditions"])}


def _learning_curves_0(doc: dict[str, Any]) -> dict[str, Any]:
    """prs3-learning-curves/0 (``"format": 2``) -> /1: the schema field in the format's place
    (the figures were SI already)."""
    return {"schema": LEARNING_CURVES, **{k: v for k, v in doc.items() if k != "format"}}


def _model_error_0(doc: dict[str, Any]) -> dict[str, Any]:
    """prs3-model-error/0 (keyed by the models' labels) -> /1: keyed by the models'
    identifiers (:data:`experiments.model_error.MODELS`), each label a field."""
    try:
        return summaries_document(doc)
    except ValueError as exc:
        raise SchemaError(f"model error: {exc}") from exc


def _seconds(stats_ms: dict[str, float]) -> dict[str, float]:
    """Statistics of a time [ms] in seconds."""
    return {k: v / 1e3 for k, v in stats_ms.items()}


def _paced_timing_0(doc: list[dict[str, Any]]) -> dict[str, Any]:
    """prs3-paced-timing/0 (a list of runs) -> /1: the runs under ``"runs"``, their wake-up
    and DAC-write statistics [ms] (``wake_ms``, ``write_ms``) in seconds (``wake_s``,
    ``write_s``), in their place among the run's keys."""
    runs = []
    for run in doc:
        new: dict[str, Any] = {}
        for key, value in run.items():
            if key in ("wake_ms", "write_ms"):
                new[key.removesuffix("_ms") + "_s"] = _seconds(value)
            else:
                new[key] = value
        runs.append(new)
    return {"schema": PACED_TIMING, "runs": runs}


_PERCENTILE = re.compile(r"p[0-9]+(\.[0-9]+)?")  # p50, p99.9: a percentile's key


def _action_span_0(doc: dict[str, Any]) -> dict[str, Any]:
    """prs3-action-span/0 -> /1: ``deviation_v``'s percentiles [V] under
    ``deviation.percentiles_v`` (its counts and duration beside them), the survival per span
    a list with the span [V] a number (it was the key's text)."""
    old = doc["deviation_v"]
    deviation = {k: v for k, v in old.items() if not _PERCENTILE.fullmatch(k)}
    deviation["percentiles_v"] = {k: v for k, v in old.items() if _PERCENTILE.fullmatch(k)}
    survival = [{"span_v": float(span), "median_steps": r["median"], "episode_steps": r["episodes"]}
                for span, r in doc["random_survival_steps"].items()]
    return {"schema": ACTION_SPAN, "command": doc["command"], "deviation": deviation,
            "span_v": doc["span_v"], "random_survival": survival, "spread": doc["spread"]}


def _paper_lab_0(doc: list[dict[str, Any]]) -> dict[str, Any]:
    """prs3-paper-lab/0 (the list of the ablation's conditions) -> /1: under
    ``"conditions"`` (the figures were SI already)."""
    return {"schema": PAPER_LAB, "conditions": doc}


_UPGRADES: dict[str, Callable[[Any], dict[str, Any]]] = {
    "prs3-robustness/2": _robustness_2, "prs3-gain-sweep/1": _gain_sweep_1,
    "prs3-learning-curves/0": _learning_curves_0, "prs3-model-error/0": _model_error_0,
    "prs3-paced-timing/0": _paced_timing_0, "prs3-action-span/0": _action_span_0,
    "prs3-paper-lab/0": _paper_lab_0}
assert set(_UPGRADES) == set(OLDER)


def upgrade(doc: Any) -> Any:
    """``doc`` in the present version of its schema (itself when it is already); a document
    with no ``"schema"`` field is recognised by its shape
    (:func:`~experiments.results_schema.form_of`)."""
    name = form_of(doc)
    if name in CURRENT:
        return doc
    if name not in _UPGRADES:
        raise SchemaError(f"no upgrade from schema {name!r}; this kit upgrades "
                          f"{', '.join(_UPGRADES)} and writes {', '.join(CURRENT)}")
    return _UPGRADES[name](doc)


def _upgrade_file(path: Path, doc: Any) -> Any:
    """The file's document upgraded, the file rewritten when it changed."""
    new = upgrade(doc)
    if new is not doc:
        path.write_text(json.dumps(new, indent=1) + "\n")
    return new


def main(argv: Sequence[str] | None = None) -> int:
    return files_command("python -m experiments.upgrade_results",
                         "Upgrade results documents of an earlier schema version to the "
                         "present one (each file rewritten), then validate them.", argv,
                         _upgrade_file)


if __name__ == "__main__":
    raise SystemExit(main())
