"""The results documents' versions and their JSON Schemas (``experiments/schemas``).

Every results document names its schema and version in its ``"schema"`` field
(:data:`ROBUSTNESS`, :data:`EPISODES`, :data:`GAIN_SWEEP`); the JSON Schema of each is a file
shipped with the package, ``experiments/schemas/<name>-<version>.schema.json``. Keys hold SI
quantities named by their unit (``_m``, ``_rad``, ``_s``, ``_kg``, ``_v``) or dimensionless
ones (scales, fractions, counts); the pages convert to millimetres and degrees for reading.

Documents of an earlier version (:data:`OLDER`: the robustness protocol's version 2 and the
gain sweep's version 1 stored heave in millimetres, tilt in degrees and the computation delay
in milliseconds) are brought to the present one by :mod:`experiments.upgrade_results`::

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
#: The schemas of this version of the kit.
CURRENT = (ROBUSTNESS, EPISODES, GAIN_SWEEP, AGENT_COMPARISON)
#: The earlier versions :mod:`experiments.upgrade_results` converts to the present ones.
OLDER = ("prs3-robustness/2", "prs3-gain-sweep/1")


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


def require(doc: Any, name: str) -> None:
    """:class:`SchemaError` unless ``doc`` names the schema ``name`` (a reader's check, with
    no JSON Schema needed); an older version's message says how to upgrade it."""
    found = doc.get("schema") if isinstance(doc, dict) else None
    if found != name:
        raise SchemaError(f"expected a {name!r} document, got schema {found!r}"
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
    name = doc.get("schema") if isinstance(doc, dict) else None
    if not isinstance(name, str):
        raise SchemaError("the document has no \"schema\" field naming its schema and "
                          f"version (this kit writes {', '.join(CURRENT)})")
    if name in OLDER:
        raise SchemaError(f"schema {name!r}" + _older_hint(name))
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
