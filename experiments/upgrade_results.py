"""Older results documents brought to the present version of their schema
(:mod:`experiments.results_schema`): the robustness protocol's version 2 and the gain sweep's
version 1 stored heave in millimetres, tilt in degrees and the computation delay in
milliseconds; the upgrade converts the stored episodes to SI and computes the summaries again
from them, as a run of this version would (the pages stay the same)::

    python -m experiments.upgrade_results FILE...   # rewrites each file, then validates it
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.comparison_report import document_summaries
from experiments.results_schema import (
    CURRENT,
    GAIN_SWEEP,
    OLDER,
    ROBUSTNESS,
    SchemaError,
    files_command,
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


_UPGRADES = {"prs3-robustness/2": _robustness_2, "prs3-gain-sweep/1": _gain_sweep_1}
assert set(_UPGRADES) == set(OLDER)


def upgrade(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` in the present version of its schema (itself when it is already)."""
    name = doc.get("schema")
    if name in CURRENT:
        return doc
    if name not in _UPGRADES:
        raise SchemaError(f"no upgrade from schema {name!r}; this kit upgrades "
                          f"{', '.join(_UPGRADES)} and writes {', '.join(CURRENT)}")
    return _UPGRADES[name](doc)


def _upgrade_file(path: Path, doc: dict[str, Any]) -> dict[str, Any]:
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
