"""``paper_lab``: the virtual robot under the conditions of the paper's lab, by ingredient.

The kit's standard condition is the bundled robot as built, controlled with the model identified
from its logs (rotor inertia and friction included), the DAC written 5 ms after the encoders'
sample and velocities from a 20 Hz filtered difference. The paper's lab differed, by what the
paper states or implies; each difference is one switchable *ingredient* of :class:`PaperLab`,
each argued in ``docs/simulation.md`` ("The paper's lab: paper_lab"):

* ``rigid_body_model``: the controller's model has the structure of the paper's Eqs. 11-12,
  rigid bodies only: identified from the same logs as the bundled model, but without the
  drives' reflected rotor inertia and without friction (:func:`rigid_body_model`). The paper's
  M, C, G (Eqs. 13-18) are of the bodies' parameters; it names no rotor inertia and no
  friction term.
* ``payload``: a load on the platform the model does not contain, so a one-way (downward)
  force on every slider: the robot file ``upv_3prs_paper_lab.toml`` (the as-built robot with a
  payload of :data:`PAYLOAD_KG` on its platform, source ``estimate``).
* ``loop_timing``: the DAC written :data:`PAPER_COMPUTE_DELAY` after the sample (the paper's
  measured mean execution time, encoder reads and D/A conversion included: "less than 4 ms",
  section 4.3) instead of the kit's pessimistic 5 ms default.
* ``velocity_estimator``: slider velocities from the plain backward difference of the encoder
  positions (the paper names no filter; its encoder card gives positions only), i.e. a
  velocity filter with no cut-off, instead of the kit's 20 Hz low-pass.

``PaperLab()`` has every ingredient; ``PaperLab.none()`` none (the kit's standard condition).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from prs3_env.envs.base import DEFAULT_COMPUTE_DELAY
from prs3_env.envs.conditions import with_payload
from prs3_env.observation import ObsLayout
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import ParamMeta, RobotParams

#: The paper's computation delay [s]: its controller's mean execution time, encoder reads,
#: control law and D/A conversion included, "is less than 4 ms" (Vallés et al. 2012, sec. 4.3).
PAPER_COMPUTE_DELAY = 0.004
#: The kit's velocity filter's default cut-off [Hz] (``velocity_cutoff_hz`` of the environments).
KIT_VELOCITY_CUTOFF_HZ = 20.0
#: No filter: the estimator's plain backward difference (``a = exp(-2 pi f_c dt) = 0``).
PLAIN_DIFFERENCE_HZ = math.inf
#: The payload of the paper_lab robot file [kg] (its note gives the estimate's source).
PAYLOAD_KG = 2.0
PAPER_LAB_ROBOT_FILE = "upv_3prs_paper_lab.toml"
INGREDIENTS = ("rigid_body_model", "payload", "loop_timing", "velocity_estimator")
LABELS = {"rigid_body_model": "rigid-body model (no rotor inertia, no friction)",
          "payload": f"payload {PAYLOAD_KG:.0f} kg (one-way load)",
          "loop_timing": "DAC at 4 ms (paper) instead of 5 ms",
          "velocity_estimator": "plain backward difference (no 20 Hz filter)"}


def paper_lab_robot() -> RobotParams:
    """The robot file ``upv_3prs_paper_lab.toml``: the bundled robot as built with the
    :data:`PAYLOAD_KG` payload on its platform (its design is the bundled drawing)."""
    text = resources.files("prs3_env.robot.files").joinpath(PAPER_LAB_ROBOT_FILE).read_text()
    return RobotParams.from_toml_string(text, origin=PAPER_LAB_ROBOT_FILE)


PAPER_LAB_HEADER = (
    "# paper_lab: the bundled UPV 3-PRS as built (upv_3prs_as_built.toml) with a payload on\n"
    "# its platform that neither the drawing nor the identified model contains (a one-way load\n"
    "# on every slider). Written by python -m experiments.paper_lab --write (see\n"
    "# docs/simulation.md, \"The paper's lab\"). Its loop (set by paper_lab, not by a robot\n"
    "# file): the DAC written 4 ms after the sample, the paper's measured mean (\"less than\n"
    "# 4 ms\"), where the environments' default of 5 ms is pessimistic on purpose.\n")


def paper_lab_robot_text(payload_kg: float = PAYLOAD_KG) -> str:
    """The text of ``upv_3prs_paper_lab.toml``: the bundled robot as built with ``payload_kg``
    [kg] on its platform, the payload's size and source in the factor's note."""
    built = RobotParams.default_as_built()
    robot = with_payload(built, payload_kg)
    mass = built.platform_mass * built.platform_mass_factor
    per_slider = payload_kg * built.gravity / 3.0
    meta = dict(robot.meta)
    meta["platform_mass_factor"] = ParamMeta(source="estimate", note=(
        f"the as-built platform ({built.platform_mass_factor:.4f} x {built.platform_mass:.1f} kg"
        f" = {mass:.3f} kg) with a {payload_kg:.1f} kg payload the model does not contain "
        f"({mass + payload_kg:.3f} kg): estimate, the upper end of the kit's payload range "
        "(prs3_env/envs/conditions.py: 0-2 kg, a tool, a sensor, a plate); a one-way load of "
        f"about {per_slider:.1f} N per slider at home"))
    return PAPER_LAB_HEADER + replace(robot, meta=meta).to_toml_string()


RIGID_BODY_MODEL_FILE = "upv_3prs_rigid_body.json"
WRITE_COMMAND = "python -m experiments.paper_lab --write"


def identify_rigid_body_model(seed: int = 0) -> DynamicModel:
    """The paper's kind of model, identified: the bundled model's excitation (``prs3 identify
    --seed 0``) run on the bundled robot as built, fitted with the rigid-body structure of
    Eqs. 11-12 (no rotor inertia, no friction:
    :func:`~prs3_env.identification.fit.rigid_body_least_squares`). About 20 s."""
    from prs3_env.identification.fit import prepare, rigid_body_least_squares
    from prs3_env.identification.procedure import run_identification

    params = RobotParams.default()
    report = run_identification(params, plant_params=RobotParams.default_as_built(), seed=seed)
    data = prepare(params, report.log, report.model.base)
    model = rigid_body_least_squares(params, report.model.base, data).model
    meta = dict(model.metadata or {}, excitation=report.log.description, command=WRITE_COMMAND)
    return DynamicModel(model.params, model.base, model.values, model.std, model.source, meta)


def rigid_body_model() -> DynamicModel:
    """The bundled rigid-body model ``prs3_env/models/upv_3prs_rigid_body.json``
    (:func:`identify_rigid_body_model`, written by ``python -m experiments.paper_lab --write``)."""
    with resources.as_file(resources.files("prs3_env.models").joinpath(
            RIGID_BODY_MODEL_FILE)) as path:
        return DynamicModel.load(path)


@dataclass(frozen=True)
class LabPolicy:
    """A baseline controller with the bundled identified model, or the bundled rigid-body model
    (a picklable policy factory ``(params, layout) -> Policy`` named after the controller)."""

    controller: str
    rigid_body_model: bool

    @property
    def __name__(self) -> str:
        return self.controller

    def __call__(self, params: RobotParams, layout: ObsLayout | None):
        import baselines

        model = rigid_body_model() if self.rigid_body_model else DynamicModel.default()
        return baselines.make(self.controller, model=model, params=params, layout=layout)


@dataclass(frozen=True)
class PaperLab:
    """Which of the paper lab's ingredients are on (see the module doc); all by default."""

    rigid_body_model: bool = True
    payload: bool = True
    loop_timing: bool = True
    velocity_estimator: bool = True

    @classmethod
    def none(cls) -> PaperLab:
        """The kit's standard condition: no ingredient."""
        return cls(False, False, False, False)

    @classmethod
    def only(cls, ingredient: str) -> PaperLab:
        """One ingredient alone (a name of :data:`INGREDIENTS`)."""
        if ingredient not in INGREDIENTS:
            raise ValueError(f"unknown paper_lab ingredient {ingredient!r}; choose one of "
                             f"{INGREDIENTS}")
        return replace(cls.none(), **{ingredient: True})

    @property
    def on(self) -> tuple[str, ...]:
        """The ingredients switched on, in :data:`INGREDIENTS` order."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name))

    @property
    def name(self) -> str:
        """``none``, ``all``, or the ingredients on joined by ``+``."""
        on = self.on
        return "none" if not on else "all" if len(on) == len(INGREDIENTS) else "+".join(on)

    def robot(self) -> RobotParams:
        """The simulated robot: the paper_lab file (payload on), else the bundled as built."""
        return paper_lab_robot() if self.payload else RobotParams.default_as_built()

    def env_kwargs(self) -> dict[str, Any]:
        """The environment's arguments of this condition."""
        return {"robot": self.robot(),
                "compute_delay": PAPER_COMPUTE_DELAY if self.loop_timing
                else DEFAULT_COMPUTE_DELAY,
                "velocity_cutoff_hz": PLAIN_DIFFERENCE_HZ if self.velocity_estimator
                else KIT_VELOCITY_CUTOFF_HZ}

    def policy(self, controller: str) -> LabPolicy:
        """The baseline ``controller`` with this condition's model."""
        return LabPolicy(controller, self.rigid_body_model)


def ablation_conditions() -> list[PaperLab]:
    """None, each ingredient alone, and all together: the ablation's rows."""
    return [PaperLab.none(), *(PaperLab.only(i) for i in INGREDIENTS), PaperLab()]


def write(folder_robot: Path | None = None, folder_model: Path | None = None) -> list[Path]:
    """Write the paper_lab robot file and the rigid-body model into the package (or the
    folders given); returns the paths."""
    root = Path(__file__).resolve().parents[1] / "prs3_env"
    robot_path = (folder_robot or root / "robot" / "files") / PAPER_LAB_ROBOT_FILE
    model_path = (folder_model or root / "models") / RIGID_BODY_MODEL_FILE
    robot_path.write_text(paper_lab_robot_text())
    identify_rigid_body_model().save(model_path)
    return [robot_path, model_path]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="paper_lab: write its robot file and model")
    parser.add_argument("--write", action="store_true",
                        help="write upv_3prs_paper_lab.toml and upv_3prs_rigid_body.json")
    args = parser.parse_args(argv)
    if not args.write:
        parser.print_help()
        return 0
    for path in write():
        print(f"wrote {path}", file=sys.stderr)
    return 0


__all__ = ["INGREDIENTS", "PAPER_COMPUTE_DELAY", "PAYLOAD_KG", "LabPolicy", "PaperLab",
           "ablation_conditions", "identify_rigid_body_model", "paper_lab_robot",
           "rigid_body_model", "with_payload", "write"]


if __name__ == "__main__":
    sys.exit(main())
