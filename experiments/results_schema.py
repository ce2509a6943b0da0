"""The results documents' versions and their JSON Schemas (``experiments/schemas``).

Every results document names its schema and version in its ``"schema"`` field
(:data:`ROBUSTNESS`, :data:`EPISODES`, :data:`GAIN_SWEEP`); the JSON Schema of each is a file
shipped with the package, ``experiments/schemas/<name>-<version>.schema.json``. Keys hold SI
quantities named by their unit (``_m``, ``_rad``, ``_s``, ``_kg``, ``_v``) or dimensionless
ones (scales, fractions, counts); the pages convert to millimetres and degrees for reading.

Documents of an earlier version (the robustness protocol's version 2 and the gain sweep's
version 1 stored heave in millimetres, tilt in degrees and the computation delay in
milliseconds) are brought to the present one by :func:`upgrade`, which converts the stored
episodes and computes the summaries again from them, as a run of this version would::

    python -m experiments.results_schema validate results/compare/robustness.json
    python -m experiments.results_schema upgrade old/robustness.json   # rewrites the file

:func:`validate` needs ``jsonschema`` (installed with the ``cluster`` and ``dev`` extras).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

ROBUSTNESS = "prs3-robustness/3"
EPISODES = "prs3-episodes/1"
GAIN_SWEEP = "prs3-gain-sweep/2"
#: The schemas of this version of the kit.
CURRENT = (ROBUSTNESS, EPISODES, GAIN_SWEEP)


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
    if name not in CURRENT:
        if name in _UPGRADES:
            raise SchemaError(f"schema {name!r} is an older version: upgrade the file with "
                              "python -m experiments.results_schema upgrade FILE")
        schema_file(name)  # raises, naming the schemas this kit writes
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


# --- upgrades ------------------------------------------------------------------------------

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
    from experiments.comparison_report import document_summaries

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


_UPGRADES = {"prs3-robustness/2": _robustness_2, "prs3-gain-sweep/1": _gain_sweep_1}


def upgrade(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` in the present version of its schema (itself when it is already)."""
    name = doc.get("schema")
    if name in CURRENT:
        return doc
    if name not in _UPGRADES:
        raise SchemaError(f"no upgrade from schema {name!r}; this kit upgrades "
                          f"{', '.join(_UPGRADES)} and writes {', '.join(CURRENT)}")
    return _UPGRADES[name](doc)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.results_schema",
        description="Validate results documents against their JSON Schema, or upgrade older "
                    "ones (the file is rewritten).")
    parser.add_argument("action", choices=("validate", "upgrade"))
    parser.add_argument("files", nargs="+", type=Path)
    args = parser.parse_args(argv)
    status = 0
    for path in args.files:
        try:
            doc = json.loads(path.read_text())
            if args.action == "upgrade":
                new = upgrade(doc)
                if new is not doc:
                    path.write_text(json.dumps(new, indent=1) + "\n")
                doc = new
            print(f"{path}: {validate(doc)}, valid")
        except (OSError, json.JSONDecodeError, SchemaError) as exc:
            print(f"{path}: {exc}", file=sys.stderr)
            status = 2
    return status


if __name__ == "__main__":
    raise SystemExit(main())
