"""The results documents' versions and their JSON Schemas (``experiments/schemas``).

Every results document names its schema and version in its ``"schema"`` field: the
robustness protocol's :data:`ROBUSTNESS` (``robustness.json``), the harness's episodes
:data:`EPISODES` (``results.json``), :data:`GAIN_SWEEP` (``gain_sweep.json``),
:data:`AGENT_COMPARISON` (``agents.json``), the learning-curve benchmark's
:data:`LEARNING_CURVES` (``learning_curves.json``), :data:`MODEL_ERROR` (``model_error.json``),
:data:`PACED_TIMING` (``paced_timing.json``), :data:`ACTION_SPAN` (``action_span.json``) and
the paper lab's ablation :data:`PAPER_LAB` (``paper_lab.json``). The JSON Schema of each is a
file shipped with the package, ``experiments/schemas/<name>-<version>.schema.json``. Keys hold
SI quantities named by their unit (``_m``, ``_rad``, ``_s``, ``_kg``, ``_v``, ``_n``) or
dimensionless ones (scales, fractions, counts); the pages convert to millimetres and degrees
for reading.

Documents of an earlier version (:data:`OLDER`: the robustness protocol's version 2 and the
gain sweep's version 1 stored heave in millimetres, tilt in degrees and the computation delay
in milliseconds; the forms written before a document named a schema, :data:`UNVERSIONED`, are
its version 0 and recognised by their shape, :func:`form_of`) are brought to the present one
by :mod:`experiments.upgrade_results`::

    python -m experiments.results_schema results/compare/robustness.json   # validates
    python -m experiments.upgrade_results old/robustness.json   # rewrites the file

:func:`validate` needs ``jsonschema`` (installed with the ``cluster`` and ``dev`` extras).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

ROBUSTNESS = "prs3-robustness/3"
EPISODES = "prs3-episodes/1"
GAIN_SWEEP = "prs3-gain-sweep/2"
AGENT_COMPARISON = "prs3-agent-comparison/1"
LEARNING_CURVES = "prs3-learning-curves/1"
MODEL_ERROR = "prs3-model-error/1"
PACED_TIMING = "prs3-paced-timing/1"
ACTION_SPAN = "prs3-action-span/1"
PAPER_LAB = "prs3-paper-lab/1"
#: The schemas of this version of the kit.
CURRENT = (ROBUSTNESS, EPISODES, GAIN_SWEEP, AGENT_COMPARISON, LEARNING_CURVES, MODEL_ERROR,
           PACED_TIMING, ACTION_SPAN, PAPER_LAB)
#: The forms written before these documents named a schema, as version 0 of each: they have
#: no ``"schema"`` field and :func:`form_of` tells them by their shape (given here).
UNVERSIONED = {
    "prs3-learning-curves/0": "\"format\": 2",
    "prs3-model-error/0": "keyed by the models' labels",
    "prs3-paced-timing/0": "a list of runs, times in ms",
    "prs3-action-span/0": "\"deviation_v\", survival keyed by the span",
    "prs3-paper-lab/0": "a list of conditions",
}
#: The earlier versions :mod:`experiments.upgrade_results` converts to the present ones.
OLDER = ("prs3-robustness/2", "prs3-gain-sweep/1", *UNVERSIONED)


class SchemaError(ValueError):
    """A document that is not of a schema this kit reads, or does not validate against it
    (the message names the document's field)."""


def schema_file(name: str) -> str:
    """The file name of the JSON Schema of ``name`` (``"prs3-robustness/3"``)."""
    if name not in CURRENT:
        raise SchemaError(f"unknown results schema {name!r}; this kit writes "
                          f"{', '.join(CURRENT)}")
    return name.replace("/", "-") + ".schema.json"


def load_schema(name: str) -> dict[str, Any]:
    """The JSON Schema of ``name`` (a dict), from the package's ``schemas`` folder."""
    text = resources.files("experiments").joinpath("schemas", schema_file(name)).read_text()
    return dict(json.loads(text))


def _all_have(doc: Any, keys: tuple[str, ...]) -> bool:
    """``doc`` is a non-empty list of objects that each have ``keys``."""
    return (isinstance(doc, list) and bool(doc)
            and all(isinstance(item, dict) and all(k in item for k in keys) for item in doc))


def form_of(doc: Any) -> str | None:
    """The schema ``doc`` names in its ``"schema"`` field; for a document with none, the
    unversioned form (:data:`UNVERSIONED`) its shape is of; else None."""
    if isinstance(doc, dict) and "schema" in doc:
        return doc["schema"] if isinstance(doc["schema"], str) else None
    if isinstance(doc, dict):
        if doc.get("format") == 2 and "runs" in doc and "references" in doc:
            return "prs3-learning-curves/0"
        if "deviation_v" in doc and "span_v" in doc:
            return "prs3-action-span/0"
        if doc and all(isinstance(v, dict) and "rms_error_n" in v for v in doc.values()):
            return "prs3-model-error/0"
    if _all_have(doc, ("load", "with_stops", "exit_code")):
        return "prs3-paced-timing/0"
    if _all_have(doc, ("name", "table5", "table6")):
        return "prs3-paper-lab/0"
    return None


def _named(form: str | None) -> str:
    """A document's form as messages name it."""
    if form in UNVERSIONED:
        return f"no \"schema\" field (the unversioned {form}: {UNVERSIONED[form]})"
    return f"schema {form!r}"


def require(doc: Any, name: str) -> None:
    """:class:`SchemaError` unless ``doc`` names the schema ``name`` (a reader's check, with
    no JSON Schema needed); an older version's message says how to upgrade it."""
    found = form_of(doc)
    if found != name:
        raise SchemaError(f"expected a {name!r} document, got {_named(found)}"
                          + _older_hint(found))


def _older_hint(name: Any) -> str:
    return (": an older version, upgrade the file with python -m experiments.upgrade_results "
            "FILE" if name in OLDER else "")


def validate(doc: Any) -> str:
    """Check ``doc`` against the JSON Schema its ``"schema"`` field names; returns that name.
    :class:`SchemaError` naming the first offending field (its path in the document) and what
    the schema asks of it; an older version's message says how to upgrade it."""
    try:
        from jsonschema import Draft202012Validator
        from referencing import Registry, Resource
    except ImportError as exc:  # pragma: no cover - the dev and cluster extras install it
        raise SchemaError("validating a results document needs jsonschema: pip install "
                          "'prs3[dev]'") from exc
    name = form_of(doc)
    if name in OLDER:
        raise SchemaError(_named(name) + _older_hint(name))
    if name is None:
        raise SchemaError("the document has no \"schema\" field naming its schema and "
                          f"version (this kit writes {', '.join(CURRENT)})")
    schema_file(name)  # raises for a schema this kit does not write, naming those it does
    registry: Registry = Registry().with_resources(
        (schema_file(other), Resource.from_contents(load_schema(other))) for other in CURRENT)
    validator = Draft202012Validator(load_schema(name), registry=registry)
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path))
    if errors:
        first = errors[0]
        where = "".join(f"[{p!r}]" for p in first.absolute_path) or "(the document)"
        raise SchemaError(f"{name}: {where}: {first.message}"
                          + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""))
    return name


def files_command(prog: str, description: str, argv: Sequence[str] | None,
                  convert: Callable[[Path, Any], Any] | None = None) -> int:
    """A command over results files: each is read, passed through ``convert(path, doc)``
    (none: as it is) and validated, one line each; exit 2 when any file failed (its line on
    stderr names why)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("files", nargs="+", type=Path)
    args = parser.parse_args(argv)
    status = 0
    for path in args.files:
        try:
            doc = json.loads(path.read_text())
            if convert is not None:
                doc = convert(path, doc)
            print(f"{path}: {validate(doc)}, valid")
        except (OSError, json.JSONDecodeError, SchemaError) as exc:
            print(f"{path}: {exc}", file=sys.stderr)
            status = 2
    return status


def main(argv: Sequence[str] | None = None) -> int:
    return files_command("python -m experiments.results_schema",
                         "Validate results documents against the JSON Schema each names "
                         "(exit 2 naming the first field that does not fit).", argv)


if __name__ == "__main__":
    raise SystemExit(main())
