"""The dynamic models' force error against the as-built robot's truth, on a validation run.

``python -m experiments.model_error`` runs the identification's validation excitation (the
design of seed 1, which the bundled model's fit never saw) on the bundled as-built robot under
the real loop's timing, and compares with the true forces (see
:mod:`prs3_env.identification.truth`):

* the bundled identified model (``prs3 identify --seed 0``, identified on the as-built robot
  with the drawing as its prior, as a lab would),
* the drawing's own model (what a user has before identifying; a model identified on a robot
  that equals its drawing comes out the same to 0.1 %, which is what the kit's earlier bundled
  model was).

It writes ``docs/results/model_error.md`` and ``.json`` (schema
:data:`~experiments.results_schema.MODEL_ERROR`: per model, by its identifier in
:data:`MODELS`, its label and force errors in newtons, :func:`document`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from experiments.results_schema import MODEL_ERROR, require
from prs3_env.identification import design_excitation
from prs3_env.identification.truth import ForceError, force_error, record_truth
from prs3_env.robot.dynamics import DynamicModel, base_parameters
from prs3_env.robot.params import RobotParams

COMMAND = "python -m experiments.model_error"
#: The models compared: identifier (the JSON document's key) -> label (the page's).
MODELS = {"bundled_identified": "bundled identified model",
          "drawing": "the drawing's model (robot file)"}


def validation_reference(params: RobotParams):
    """The identification's validation excitation (seed 1): the same design as
    :func:`~prs3_env.identification.run_identification` validates the bundled model on."""
    exc, _ = design_excitation(params, duration=30.0, candidates=3, seed=1,
                               amplitude=(0.06, 0.2, 0.2), base=base_parameters(params))
    return exc


def measure(plant: RobotParams | None = None) -> dict[str, ForceError]:
    """Force errors of the two models on the as-built robot ``plant`` (default: bundled)."""
    design = RobotParams.default()
    plant = plant or RobotParams.default_as_built()
    truth = record_truth(plant, validation_reference(design))
    return {MODELS["bundled_identified"]: force_error(DynamicModel.default(), truth),
            MODELS["drawing"]: force_error(DynamicModel.from_params(design), truth)}


def document(errors: dict[str, ForceError]) -> dict[str, Any]:
    """The JSON document of :func:`measure`'s errors (keyed by label): per model, by its
    identifier in :data:`MODELS`, its label and figures (:meth:`ForceError.summary`: errors
    and the true force's RMS in newtons, relative ones as fractions)."""
    return summaries_document({label: e.summary() for label, e in errors.items()})


def summaries_document(summaries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The JSON document of the models' figures keyed by label (what :func:`document` and the
    upgrade of the unversioned form write); ``ValueError`` naming a label without an
    identifier in :data:`MODELS`."""
    ids = {label: key for key, label in MODELS.items()}
    unknown = sorted(set(summaries) - set(ids))
    if unknown:
        raise ValueError(f"models {unknown} have no identifier in MODELS; this kit knows "
                         f"{sorted(ids)}")
    return {"schema": MODEL_ERROR, "command": COMMAND,
            "models": {ids[label]: {"label": label, **figures}
                       for label, figures in summaries.items()}}


def table_rows(doc: dict[str, Any]) -> list[str]:
    """The page's table rows of a :data:`~experiments.results_schema.MODEL_ERROR` document
    (forces in N, relative errors in %); :class:`~experiments.results_schema.SchemaError` for
    another."""
    require(doc, MODEL_ERROR)
    return [f"| {m['label']} | {', '.join(f'{x:.2f}' for x in m['rms_error_n'])} | "
            f"{100 * m['relative_rms_error']:.2f} % | "
            f"{100 * m['relative_rms_error_moving']:.2f} % | {m['max_error_n']:.1f} |"
            for m in doc["models"].values()]


def report(errors: dict[str, ForceError]) -> str:
    """Markdown table of the figures (its rows those of :func:`document`'s, :func:`table_rows`)."""
    any_error = next(iter(errors.values()))
    rms_force = np.sqrt(np.mean(any_error.truth.force ** 2, axis=0))
    lines = [
        "# Model force error against the as-built robot",
        "",
        f"Measured by `{COMMAND}`: the validation excitation (seed 1, 30 s) on the bundled "
        "as-built robot (`prs3_env/robot/files/upv_3prs_as_built.toml`) with the real loop's "
        "5 ms computation delay; each model evaluated at the true motion (period means of "
        "position, velocity and acceleration) against the true force (the amplifiers' mean "
        "current over each period, as the command that produced it, times the drawing's "
        f"force per volt). RMS of the true force per slider: "
        f"{', '.join(f'{f:.1f}' for f in rms_force)} N.",
        "",
        "| model | RMS error per slider [N] | of RMS force | moving only | largest [N] |",
        "| --- | --- | ---: | ---: | ---: |", *table_rows(document(errors))]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/model_error",
                        help="directory for the report (default: %(default)s; the committed "
                             "copy: docs/results)")
    args = parser.parse_args(argv)
    errors = measure()
    text = report(errors)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "model_error.md").write_text(text)
    (out / "model_error.json").write_text(json.dumps(document(errors), indent=1) + "\n")
    print(text)
    print(f"wrote {out / 'model_error.md'}, {out / 'model_error.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
